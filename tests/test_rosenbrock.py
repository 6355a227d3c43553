"""The Rosenbrock solver (cpasjax.model.rosenbrock.Rodas4) on problems with known answers: its
order, its dense output, L-stability on a stiff oscillator, events, vmap and forward-mode
derivatives. Small problems: compiles of a few seconds each."""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

from cpasjax.model.rosenbrock import Rodas4


def _vf(t, y, args):
    return {"a": -y["b"], "b": y["a"] + 0.1 * jnp.sin(3.0 * t) * y["a"] ** 2}


Y0 = {"a": jnp.asarray(1.0), "b": jnp.asarray(0.0)}
TS = jnp.linspace(0.05, 1.95, 7)


@pytest.fixture(scope="module")
def reference():
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_vf),
        diffrax.Tsit5(),
        0.0,
        2.0,
        1e-3,
        Y0,
        saveat=diffrax.SaveAt(ts=TS, t1=True),
        stepsize_controller=diffrax.PIDController(rtol=1e-13, atol=1e-13),
        max_steps=100_000,
    )
    return sol.ys


@jax.jit
def _fixed_step(dt):
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_vf), Rodas4(), 0.0, 2.0, dt, Y0, saveat=diffrax.SaveAt(ts=TS, t1=True)
    )
    return sol.ys


def _fixed(n):
    return _fixed_step(2.0 / n)


def test_order_four_and_dense_output(reference) -> None:
    """Fixed steps halved: end error / 16 (order 4); dense output between steps converges at
    order >= 3 (its stated order)."""
    end, dense = [], []
    for n in (10, 20, 40, 80):
        ys = _fixed(n)
        # SaveAt(ts=TS, t1=True): the frames TS, then the end of the step sequence
        end.append(sum(abs(float(ys[k][-1] - reference[k][-1])) for k in "ab"))
        dense.append(max(float(jnp.max(jnp.abs(ys[k][:-1] - reference[k][:-1]))) for k in "ab"))
    p_end = np.log2(np.array(end[:-1]) / np.array(end[1:]))
    p_dense = np.log2(np.array(dense[:-1]) / np.array(dense[1:]))
    assert np.all(p_end > 3.8) and np.all(p_end < 4.3), p_end
    assert np.all(p_dense > 2.8), p_dense


def _oscillator(lam_re, lam_im):
    """A stiff lightly damped oscillation (lambda = lam_re +- i lam_im) about a slow motion
    p (sin t, cos t) (Prothero-Robinson form: y' = A (y - p g(t)) + p g'(t)); from y0 = p g(0)
    the solution is p g(t) exactly, a fast transient on top from any other start."""
    a = jnp.array([[lam_re, lam_im], [-lam_im, lam_re]])

    def vf(t, y, p):
        g = jnp.stack([jnp.sin(t), jnp.cos(t)])
        dg = jnp.stack([jnp.cos(t), -jnp.sin(t)])
        return a @ (y - p * g) + p * dg

    return vf


def test_stiff_oscillator_few_steps_and_accurate() -> None:
    """lambda = -59 +- 3466i rad/s (the deck contact mode of docs/performance.md), started off the
    slow motion: Rodas4's steps follow the slow motion once the transient has decayed, Tsit5 is
    held by its stability bound throughout."""
    vf = _oscillator(-59.0, 3466.0)
    kw = dict(
        t0=0.0, t1=2.0, dt0=None, y0=jnp.array([0.0, 0.0]), args=1.0, max_steps=100_000,
        stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-6),
    )  # fmt: skip
    kw["saveat"] = diffrax.SaveAt(steps=True)
    r = diffrax.diffeqsolve(diffrax.ODETerm(vf), Rodas4(), **kw)
    e = diffrax.diffeqsolve(diffrax.ODETerm(vf), diffrax.Tsit5(), **kw)

    def late_step(sol):  # median accepted step after the transient, s
        t = np.asarray(sol.ts)
        t = t[np.isfinite(t)]
        return float(np.median(np.diff(t)[t[1:] > 1.0]))

    assert late_step(r) > 20 * late_step(e), (late_step(r), late_step(e))
    assert int(r.stats["num_steps"]) < int(e.stats["num_steps"])
    kw["saveat"] = diffrax.SaveAt(t1=True)
    r = diffrax.diffeqsolve(diffrax.ODETerm(vf), Rodas4(), **kw)
    # the transient (amplitude 1, decaying at 59 / s) is gone by t = 2 s
    np.testing.assert_allclose(r.ys[0], [np.sin(2.0), np.cos(2.0)], atol=2e-5)


def test_event_vmap_and_forward_derivative() -> None:
    """An event located on the dense output; vmap over parameters = a loop; forward-mode
    derivative of the event time and the end state = central finite differences."""
    vf = _oscillator(-20.0, 300.0)

    def run(p):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(vf),
            Rodas4(),
            0.0,
            5.0,
            None,
            p * jnp.array([0.0, 1.0]),
            p,
            # dtmax: the dense output's error (order 3) at the event stays below 1e-7 s
            stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-8, dtmax=0.01),
            event=diffrax.Event(
                lambda t, y, args, **kw: y[0] - 0.5,
                root_finder=optx.Newton(rtol=1e-12, atol=1e-12),
            ),
            adjoint=diffrax.ForwardMode(),
            max_steps=100_000,
        )
        return jnp.concatenate([sol.ts, sol.ys[0]])

    run_j = jax.jit(run)
    ps = jnp.array([0.9, 1.0, 1.1])
    batch = jax.jit(jax.vmap(run))(ps)
    loop = jnp.stack([run_j(p) for p in ps])
    np.testing.assert_allclose(batch, loop, rtol=1e-9, atol=1e-12)
    t_event = float(loop[1, 0])
    # y = sin t from its start: the crossing of 0.5 at asin(0.5)
    assert abs(t_event - np.arcsin(0.5)) < 1e-6
    d = jax.jit(jax.jacfwd(run))(1.0)
    h = 1e-5
    fd = (run_j(1.0 + h) - run_j(1.0 - h)) / (2 * h)
    np.testing.assert_allclose(d, fd, rtol=1e-4, atol=1e-7)
