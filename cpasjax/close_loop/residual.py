"""The single compiled residual + Jacobian of close-the-loop over the extended vector v."""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import fit
from ..exported import cached_jit
from .coords import (
    _BOUNDS,
    _SCALE,
    DEFAULT_EFFECT_VALUES,
    N_ALL,
    N_BASE,
    K,
    effects_from_values,
)

# ---------------------------------------------------------------------------------------------
# The single compiled residual + Jacobian
# ---------------------------------------------------------------------------------------------

_TRACES = {"ext": 0}


def trace_count() -> int:
    """How many times the extended residual + Jacobian was traced in this process (no-recompile
    checks).

    Returns:
        The trace count (int; 0 before the first :func:`evaluate_ext`).
    """
    return _TRACES["ext"]


def make_ext_problem(target: fit.Target, options: fit.FitOptions | None = None) -> fit.Problem:
    """fit.Problem of the target (the shared simulator of its configuration; default line:
    :func:`cpasjax.fit.default_line`).

    Arguments:
        target: the flight's fit target (data, sigmas, masks, bounds, conditions).
        options: the fit options whose simulator settings (line model, ...) the problem takes
            (:meth:`cpasjax.fit.FitOptions.sim_options`); None: ``FitOptions(line=default line
            of the target's configuration, verbose=False)``.

    Returns:
        The :class:`cpasjax.fit.Problem` (simulator + the target's data as jax arrays) that
        :func:`evaluate_ext` takes.
    """
    line = fit.default_line(target.configuration)
    return fit.make_problem(target, options or fit.FitOptions(line=line, verbose=False))


def bind_target(problem: fit.Problem, target: fit.Target) -> fit.Problem:
    """``problem`` (its simulator, so its compiled function) bound to ``target``'s data.

    Arguments:
        problem: a problem whose simulator (configuration, line model) is reused.
        target: the flight whose data replace the problem's: conditions, frame times, values,
            1/sigma, masks, observed events and their 1/sigma, parameter bounds. It must share
            the problem's configuration (the simulator is not replaced) and padded grid size.

    Returns:
        A new :class:`cpasjax.fit.Problem` (``problem`` is not modified).
    """
    f = jnp.asarray
    return eqx.tree_at(
        lambda p: (
            p.conditions,
            p.t_s,
            p.values,
            p.inv_sigma,
            p.present,
            p.event_obs_s,
            p.event_inv_sigma,
            p.event_present,
            p.lo,
            p.hi,
        ),
        problem,
        (
            target.conditions,
            f(target.t_s),
            f(np.where(target.present, target.values, 0.0)),
            f(np.where(target.present, 1.0 / target.sigma, 0.0)),
            f(target.present),
            f(target.event_obs_s),
            f(np.where(target.event_present, 1.0 / target.event_sigma_s, 0.0)),
            f(target.event_present),
            f(target.bounds.lo),
            f(target.bounds.hi),
        ),
    )


def _residual_c(c, v0, D, problem: fit.Problem):
    v = v0 + D @ c
    x = fit.to_physical(v[:N_BASE], problem.bounds)
    eff = effects_from_values(v[N_BASE:] * jnp.asarray(_SCALE))
    sol = problem.simulator(fit.params_from_vector(x), problem.conditions, problem.t_s, effects=eff)
    return fit.residual_of_solution(sol, problem)


@cached_jit(name="close-loop-evaluate")
def _evaluate_ext(problem, v0, D):
    _TRACES["ext"] += 1
    c = jnp.zeros(D.shape[1])
    return fit.evaluation_from(*jax.jacfwd(_residual_c, has_aux=True)(c, v0, D, problem))


def evaluate_ext(problem: fit.Problem, v, cols: Sequence[int] = ()) -> fit.Evaluation:
    """Residual at v and its Jacobian along the unit directions ``cols`` (indices into v); jac is
    (n_res, len(cols)).

    One compiled function of :data:`K` tangent directions serves every width: more than K
    directions (the spline discrepancy's 9 base + 2 x 10 spline weights + up to 3 coordinates of a
    nested library effect) are evaluated K at a time and the columns joined. A second function of
    that many tangents would save one primal solve per discrepancy
    evaluation (the suite's clean fast-tier flight: 137 s warm with two calls, 117 s with it)
    but costs its own compile (100-130 s measured, in every cold process and test session).
    The residual and the solution are those of the first call (the primal is the same in every
    call: the step sizes do not depend on the tangents).

    Arguments:
        problem: the extended problem (:func:`make_ext_problem` / :func:`bind_target`).
        v: (N_ALL,) extended vector: the 9 base coordinates in fit's unconstrained space, then
            the effect coordinates (physical value / scale, :data:`EFFECT_SCALES`).
        cols: indices into v of the Jacobian's columns (default (): the residual only, jac
            (n_res, 0)).

    Returns:
        The :class:`cpasjax.fit.Evaluation` as numpy: ``e`` (n_res,) the standardized residual
        (frames channel-major, then events), ``jac`` (n_res, len(cols)) de/dv along ``cols``
        (per unit of each coordinate), the simulated channels (BET units), validity, simulated
        event times (s t-RC), solver status and the command frames.
    """
    cols = list(cols)
    chunks = [cols[i : i + K] for i in range(0, len(cols), K)] or [[]]
    x = jnp.asarray(v, dtype=float)
    out, jacs = None, []
    for chunk in chunks:
        D = np.zeros((N_ALL, K))
        for j, i in enumerate(chunk):
            D[i, j] = 1.0
        ev = jax.tree_util.tree_map(np.asarray, _evaluate_ext(problem, x, jnp.asarray(D)))
        out = ev if out is None else out
        jacs.append(ev.jac[:, : len(chunk)])
    return eqx.tree_at(lambda o: o.jac, out, np.concatenate(jacs, axis=1))


def initial_v(u_base: np.ndarray) -> np.ndarray:
    """The extended vector v of base coordinates ``u_base`` (fit's unconstrained space) with every
    effect at its default (off).

    Arguments:
        u_base: (N_BASE,) base coordinates, :data:`cpasjax.config.PARAM_NAMES` order
            (:func:`cpasjax.fit.to_unconstrained` of the physical parameters).

    Returns:
        (N_ALL,) float array: ``u_base``, then every effect coordinate at its
        :class:`cpasjax.model.effects.Effects` default divided by its scale (amplitudes 0;
        pulse centres and widths at their defaults).
    """
    v = np.zeros(N_ALL)
    v[:N_BASE] = u_base
    v[N_BASE:] = DEFAULT_EFFECT_VALUES / _SCALE
    return v


def _clip_effects(v: np.ndarray) -> np.ndarray:
    v = v.copy()
    lo, hi = _BOUNDS[:, 0] / _SCALE, _BOUNDS[:, 1] / _SCALE
    v[N_BASE:] = np.clip(v[N_BASE:], lo, hi)
    return v
