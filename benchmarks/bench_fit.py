"""Benchmark: the staged forward-mode Levenberg-Marquardt fit vs derivative-free baselines.

Same flight, same simulator (same SimOptions, one ``Simulator`` object), same unconstrained
parametrisation and start (reference nominals), same objective (the joint-stage weighted cost
0.5 ||w e||^2). Baselines run until they reach the fit's final cost x (1 + --slack) or their
budget:

* cpasjax.fit staged (default) and joint-only: forward-mode Jacobians (one evaluation = one
  simulation carrying 9 tangents);
* optimistix.LevenbergMarquardt on the same residual (diffrax.ForwardMode inside the simulator),
  one joint stage;
* scipy.optimize.least_squares (trf) with a 2-point finite-difference Jacobian (diff_step 1e-4,
  above the solver noise);
* scipy.optimize.minimize(Nelder-Mead, adaptive).

Not a test. Usage::

    .venv/bin/python benchmarks/bench_fit.py [--flight flights/CDT39] [--line massless]
        [--nm-maxfev 600] [--lsq-maxfev 400] [--skip-optx] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import scipy.optimize as so

import cpasjax as cj
from cpasjax import fit

ROOT = Path(__file__).resolve().parent.parent


class _Reached(Exception):
    pass


class Counted:
    """Cost of u with evaluation counting and a target-cost stop."""

    def __init__(self, problem, w, target_cost):
        self.problem, self.w, self.target = problem, w, target_cost
        self.n = 0
        self.best = math.inf
        self.t_reach = None
        self.n_reach = None
        self.t0 = time.perf_counter()

    def r(self, u):
        e = fit.residual(self.problem, u)
        self.n += 1
        r = self.w * e
        c = 0.5 * float(r @ r) if np.all(np.isfinite(r)) else math.inf
        if c < self.best:
            self.best = c
        if c <= self.target and self.t_reach is None:
            self.t_reach, self.n_reach = time.perf_counter() - self.t0, self.n
            raise _Reached
        return np.where(np.isfinite(r), r, 1e6)

    def cost(self, u):
        r = self.r(u)
        return 0.5 * float(r @ r)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flight", default=str(ROOT / "flights" / "CDT39"))
    ap.add_argument("--line", default="massless", choices=("massless", "lumped"))
    ap.add_argument("--slack", type=float, default=0.01, help="target = fit cost x (1 + slack)")
    ap.add_argument("--nm-maxfev", type=int, default=600)
    ap.add_argument("--lsq-maxfev", type=int, default=400)
    ap.add_argument("--skip-optx", action="store_true")
    ap.add_argument("--skip-joint", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    flight = cj.load_flight(args.flight)
    opt = fit.FitOptions(line=args.line, verbose=False)
    target = fit.target_from_flight(flight)
    problem = fit.make_problem(target, opt)
    w = fit.stage_weights(target, "joint")
    u0 = fit.to_unconstrained(fit.params_to_vector(target.nominal), target.bounds)
    rows = []
    print(f"flight {flight.test_id}, {args.line} line, load average {os.getloadavg()}", flush=True)

    # --- cpasjax staged fit (compile included: first call of the residual + Jacobian) -------
    t = time.perf_counter()
    res = fit.fit(target, options=opt, problem=problem)
    wall = time.perf_counter() - t
    t = time.perf_counter()
    fit.evaluate(problem, u0)
    t_eval = time.perf_counter() - t
    fit_cost = res.cost
    target_cost = fit_cost * (1.0 + args.slack)
    compile_jac = wall - sum(s.wall_s for s in res.stages) - t_eval
    rows.append(
        dict(
            method="cpasjax.fit staged LM (fwd-mode J)",
            wall_s=wall,
            wall_warm_s=wall - compile_jac,
            sims=res.evaluations,
            cost=fit_cost,
            reached=res.converged,
            note=f"{res.iterations} iterations",
        )
    )
    print(
        f"staged fit: {wall:.1f} s ({compile_jac:.1f} s compile), {res.evaluations} "
        f"evaluations, cost {fit_cost:.6g}, {res.message}",
        flush=True,
    )

    if not args.skip_joint:
        t = time.perf_counter()
        rj = fit.fit(
            target,
            options=fit.FitOptions(line=args.line, verbose=False, stages=fit.JOINT_ONLY),
            problem=problem,
        )
        wj = time.perf_counter() - t
        rows.append(
            dict(
                method="cpasjax.fit joint-only LM",
                wall_s=wj + compile_jac,
                wall_warm_s=wj,
                sims=rj.evaluations,
                cost=rj.cost,
                reached=rj.cost <= target_cost,
                note=f"{rj.iterations} iterations",
            )
        )
        print(
            f"joint-only fit: {wj:.1f} s warm, {rj.evaluations} evaluations, cost {rj.cost:.6g}",
            flush=True,
        )

    # --- primal residual (separate compile), its cost per simulation ------------------------
    t = time.perf_counter()
    fit.residual(problem, u0)
    compile_primal = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(3):
        fit.residual(problem, u0)
    t_primal = (time.perf_counter() - t) / 3
    print(
        f"primal residual: compile {compile_primal:.1f} s, {t_primal:.3f} s per simulation; "
        f"residual + Jacobian {t_eval:.3f} s per evaluation ({t_eval / t_primal:.2f} x)",
        flush=True,
    )

    # --- optimistix LM ------------------------------------------------------------------------
    if not args.skip_optx:
        wj_ = jnp.asarray(w)

        def fn(u, pb):
            return wj_ * fit._residual(u, pb)[0]

        solver = optx.LevenbergMarquardt(rtol=1e-6, atol=1e-6)
        t = time.perf_counter()
        sol = optx.least_squares(
            fn, solver, jnp.asarray(u0), args=problem, max_steps=60, throw=False
        )
        u_opt = np.asarray(jax.block_until_ready(sol.value))
        wo = time.perf_counter() - t
        r = w * fit.residual(problem, u_opt)
        c = 0.5 * float(r @ r)
        steps = int(sol.stats["num_steps"])
        rows.append(
            dict(
                method="optimistix.LevenbergMarquardt (fwd-mode)",
                wall_s=wo,
                wall_warm_s=float("nan"),
                sims=steps,
                cost=c,
                reached=c <= target_cost,
                note=f"{steps} steps, result {sol.result}",
            )
        )
        print(
            f"optimistix LM: {wo:.1f} s (compile included), {steps} steps, cost {c:.6g}", flush=True
        )

    # --- scipy least_squares, FD Jacobian -----------------------------------------------------
    cnt = Counted(problem, w, target_cost)
    try:
        so.least_squares(
            cnt.r,
            u0,
            jac="2-point",
            diff_step=1e-4,
            method="trf",
            x_scale="jac",
            max_nfev=args.lsq_maxfev,
            ftol=1e-10,
            xtol=1e-10,
            gtol=1e-10,
        )
    except _Reached:
        pass
    wl = time.perf_counter() - cnt.t0
    rows.append(
        dict(
            method="scipy least_squares trf, 2-point FD J",
            wall_s=wl + compile_primal,
            wall_warm_s=wl,
            sims=cnt.n,
            cost=cnt.best,
            reached=cnt.t_reach is not None,
            note="",
        )
    )
    print(
        f"least_squares FD: {wl:.1f} s warm, {cnt.n} simulations, best cost {cnt.best:.6g}",
        flush=True,
    )

    # --- Nelder-Mead ------------------------------------------------------------------------
    cnt = Counted(problem, w, target_cost)
    try:
        so.minimize(
            cnt.cost,
            u0,
            method="Nelder-Mead",
            options=dict(
                maxfev=args.nm_maxfev,
                xatol=1e-8,
                fatol=1e-8,
                adaptive=True,
                initial_simplex=u0 + 0.5 * np.vstack([np.zeros(9), np.eye(9)]),
            ),
        )
    except _Reached:
        pass
    wn = time.perf_counter() - cnt.t0
    rows.append(
        dict(
            method="scipy Nelder-Mead (adaptive)",
            wall_s=wn + compile_primal,
            wall_warm_s=wn,
            sims=cnt.n,
            cost=cnt.best,
            reached=cnt.t_reach is not None,
            note=f"budget {args.nm_maxfev} simulations",
        )
    )
    print(
        f"Nelder-Mead: {wn:.1f} s warm, {cnt.n} simulations, best cost {cnt.best:.6g}", flush=True
    )

    # --- table --------------------------------------------------------------------------------
    base = rows[0]
    print()
    print(
        f"Target cost (fit cost x {1 + args.slack:g}) = {target_cost:.6g}; one residual + "
        f"Jacobian evaluation = {t_eval / t_primal:.2f} primal simulations of {t_primal:.3f} s; "
        f"compile: residual + Jacobian {compile_jac:.0f} s, primal {compile_primal:.0f} s; "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    head = (
        f"| {'method':<42} | {'wall s (compile incl.)':>22} | {'wall s (warm)':>13} | "
        f"{'simulations':>11} | {'final cost':>12} | {'reached':>7} | {'wall ratio':>10} | "
        f"{'warm ratio':>10} |"
    )
    print(head)
    print("|" + "|".join("-" * (len(c)) for c in head.split("|")[1:-1]) + "|")
    for r in rows:
        ratio = r["wall_s"] / base["wall_s"]
        wr = r["wall_warm_s"] / base["wall_warm_s"] if math.isfinite(r["wall_warm_s"]) else math.nan
        print(
            f"| {r['method']:<42} | {r['wall_s']:22.1f} | {r['wall_warm_s']:13.1f} | "
            f"{r['sims']:11d} | {r['cost']:12.6g} | {str(r['reached']):>7} | {ratio:10.2f} | "
            f"{wr:10.2f} |"
        )
    for r in rows:
        if r["note"]:
            print(f"  {r['method']}: {r['note']}")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                dict(
                    rows=rows,
                    target_cost=target_cost,
                    t_eval=t_eval,
                    t_primal=t_primal,
                    compile_jac=compile_jac,
                    compile_primal=compile_primal,
                ),
                indent=2,
                default=str,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
