"""cpasjax's simulator against a scipy peer on the same right-hand side (issue 12).

    python benchmarks/bench_scipy_peer.py [--flight CDT39] [--method Radau] [--rtol 1e-6]

The peer integrates the same declared lumped-line model, phase by phase as the simulator does
(locked -> lock release, deck -> ramp clear, free mated -> window entry, the command on its
avionics frame + the separation lag, separated -> hand-over), with
``scipy.integrate.solve_ivp``: the right-hand side is the simulator's own
``model.dynamics.evaluate`` of each phase, flattened and jitted, its Jacobian ``jax.jacfwd`` of
the same function (jitted) for the implicit methods, the phase switches as terminal events on
the simulator's own event functions. So the two differ only in the integrator and in the
Python/XLA boundary. Standard configuration only (the backstop's Kevlar phase is not in the
peer). Prints the event times of both (the peer's agreement is its validity), the wall times of
one warm run, the step / right-hand-side counts and the ratios. Not a test.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from scipy.integrate import solve_ivp

import cpasjax as cj
from cpasjax.model import simulate as S
from cpasjax.model.dynamics import evaluate

ROOT = Path(__file__).resolve().parent.parent
#: The events the peer times (the sequence's switches and the command).
PEER_EVENTS = (
    "first_motion_s",
    "ramp_clear_s",
    "window_entry_s",
    "separation_command_s",
    "physical_separation_s",
)


class Phase:
    """One phase's flat, jitted right-hand side, Jacobian and event for scipy (compiled once; the
    run's Context is an argument, set in ``ctx`` before the phase is integrated)."""

    def __init__(self, spec, y_like, params, cond, system, event_fn=None):
        _, self.unravel = ravel_pytree(y_like)
        self.ctx = None

        def f(t, yf, ctx):
            y = self.unravel(yf)
            return ravel_pytree(evaluate(spec, t, y, params, cond, system, ctx, None)[0])[0]

        self.f = jax.jit(f)
        self.jac = jax.jit(jax.jacfwd(f, argnums=1))
        self.event = None
        if event_fn is not None:
            g = jax.jit(
                lambda t, yf, ctx: event_fn(t, self.unravel(yf), (params, cond, system, ctx, None))
            )

            def ev(t, yf):
                return float(g(t, yf, self.ctx))

            ev.terminal, ev.direction = True, 1.0
            self.event = ev

    def rhs(self, t, yf):
        return np.asarray(self.f(t, yf, self.ctx))

    def jacobian(self, t, yf):
        return np.asarray(self.jac(t, yf, self.ctx))


def peer(fl, sim, method: str, rtol: float, atol: float, cache: dict):
    """One run of the scipy peer on ``sim``'s phases (``cache``: the phases' compiled functions,
    kept between runs; only the integration is inside the timed run). Returns (events dict,
    stats dict)."""
    system = sim.system
    cond = cj.conditions_from_flight(fl)
    params = cj.nominal_params_for(fl)
    pre, window_spec, sep_spec = sim.phases()
    t0 = float(params.t_inflation_s)
    y, ctx = S._initial_state(pre[0].network, system, cond, params.t_inflation_s)
    stats = {"steps": 0, "nfev": 0, "njev": 0, "phases": []}
    kw = dict(method=method, rtol=rtol, atol=atol)

    def run(name, spec, event_fn, y, ctx, ta, tb):
        if name not in cache:
            cache[name] = Phase(spec, y, params, cond, system, event_fn)
        phase = cache[name]
        phase.ctx = ctx
        flat = np.asarray(ravel_pytree(y)[0])
        extra = {"jac": phase.jacobian} if method in ("Radau", "BDF", "LSODA") else {}
        events = [phase.event] if phase.event is not None else None
        sol = solve_ivp(phase.rhs, (ta, tb), flat, events=events, **kw, **extra)
        if sol.status < 0:
            raise RuntimeError(f"solve_ivp failed in {name}: {sol.message}")
        stats["steps"] += sol.t.size - 1
        stats["nfev"] += sol.nfev
        stats["njev"] += sol.njev
        stats["phases"].append((name, sol.t.size - 1))
        return float(sol.t[-1]), phase.unravel(jnp.asarray(sol.y[:, -1]))

    t_fm, y = run("locked", pre[0], S._lock_cond(pre[0]), y, ctx, t0, t0 + 4.0)
    t_rc, y = run("deck", pre[1], S._ramp_clear_cond, y, ctx, t_fm, t_fm + 8.0)
    ctx = eqx.tree_at(lambda c: c.t_rc_s, ctx, jnp.asarray(t_rc))
    t_close = t_rc + float(cond.window_s[1]) + 0.01
    t_in, y = run("free mated to window", window_spec, S._window_cond, y, ctx, t_rc, t_close)
    n = math.ceil((t_in - t_rc) / S.FRAME_S - 1e-7)
    t_cmd = t_rc + n * S.FRAME_S
    t_sep = t_cmd + float(cond.separation_lag_s)
    _, y = run("to separation", window_spec, None, y, ctx, t_in, t_sep)
    y = S._separate(y, system, cond)
    t_end = t_sep + float(system.handover_duration_s)
    run("separated", sep_spec, None, y, ctx, t_sep, t_end)
    return dict(zip(PEER_EVENTS, (t_fm, t_rc, t_in, t_cmd, t_sep), strict=True)), stats


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--flight", default="CDT39")
    ap.add_argument("--method", default="Radau")
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    fl = cj.load_flight(ROOT / "flights" / a.flight)
    if fl.configuration != "standard":
        raise SystemExit("the peer covers the standard configuration only")
    cond = cj.conditions_from_flight(fl)
    params = cj.nominal_params_for(fl)
    ts = np.asarray(fl.bet.time_s)

    rows = []
    for label, opts in (
        ("cpasjax (default: deck rtol 1e-9)", cj.sim_options("lumped")),
        ("cpasjax (deck rtol 1e-6, as Monte Carlo)", cj.sim_options("lumped", deck_rtol=1e-6)),
    ):
        sim = cj.make_simulator(fl.configuration, opts)
        sol = jax.block_until_ready(sim(params, cond, ts))
        walls = []
        for _ in range(a.repeats):
            t1 = time.perf_counter()
            sol = jax.block_until_ready(sim(params, cond, ts))
            walls.append(time.perf_counter() - t1)
        ev = {k: float(sol.events[k]) for k in PEER_EVENTS}
        rows.append((label, min(walls), int(sol.steps), None, ev))

    sim = cj.make_simulator(fl.configuration, cj.sim_options("lumped"))
    cache: dict = {}
    t1 = time.perf_counter()
    peer(fl, sim, a.method, a.rtol, a.rtol, cache)  # first run: compiles every phase's functions
    first = time.perf_counter() - t1
    walls, out = [], None
    for _ in range(max(1, min(a.repeats, 2))):
        t1 = time.perf_counter()
        out = peer(fl, sim, a.method, a.rtol, a.rtol, cache)
        walls.append(time.perf_counter() - t1)
    print(f"scipy peer: first run (compile included) {first:.1f} s")
    ev_p, st = out
    rows.append(
        (f"scipy solve_ivp {a.method} (rtol=atol={a.rtol:g})", min(walls), st["steps"], st, ev_p)
    )

    print(f"{a.flight}, declared lumped line, nominal parameters, one warm run (best of repeats)")
    print()
    print("| integrator | wall s | steps | rhs evals | jac evals | ratio to cpasjax default |")
    print("|---|---|---|---|---|---|")
    base = rows[0][1]
    for label, wall, steps, st, _ in rows:
        nf = st["nfev"] if st else ""
        nj = st["njev"] if st else ""
        print(f"| {label} | {wall:.3f} | {steps} | {nf} | {nj} | {wall / base:.1f} |")
    print()
    print("| event (s, t-RC) | " + " | ".join(r[0] for r in rows) + " |")
    print("|---|" + "---|" * len(rows))
    for k in rows[0][4]:
        print(f"| {k} | " + " | ".join(f"{r[4][k]:.5f}" for r in rows) + " |")
    print()
    print("peer steps per phase: " + ", ".join(f"{n} {s}" for n, s in st["phases"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
