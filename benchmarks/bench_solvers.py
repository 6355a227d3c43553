"""Explicit (Tsit5, Dopri5) vs implicit (Kvaerno5, Rodas4) on the stiff lumped-line flights.

    python benchmarks/bench_solvers.py [FLIGHT]     (default CDT310: backstop, stiff Kevlar line)

Prints compile time, warm time, steps and the difference in key outputs to a tight Tsit5 reference.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax

import cpasjax as cj

ROOT = Path(__file__).resolve().parent.parent


def run(fl, solver, line, rtol):
    cond = cj.conditions_from_flight(fl)
    p = cj.nominal_params_for(fl)
    sim = cj.make_simulator(
        fl.configuration,
        cj.sim_options(line, solver=solver, rtol=rtol, atol=rtol, max_steps=200000),
    )
    ts, n = cj.pad_grid(fl.bet.time_s, 1024)
    t0 = time.perf_counter()
    s = jax.block_until_ready(sim(p, cond, ts))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    s = jax.block_until_ready(sim(p.replace(cmq=float(p.cmq) + 0.01), cond, ts))
    warm = time.perf_counter() - t0
    return s, first - warm, warm


def main(argv):
    fid = argv[0] if argv else "CDT310"
    line = argv[1] if len(argv) > 1 else "lumped"
    fl = cj.load_flight(ROOT / "flights" / fid)
    ref, _, _ = run(fl, "tsit5", line, 1e-9)
    keys = ("ramp_clear_s", "physical_separation_s")
    print(f"{fid}, {line} lines; reference Tsit5 rtol=atol=1e-9")
    print(
        "| solver | rtol | compile s | warm s | steps | d ramp clear s | d separation s | "
        "d min pitch deg | status |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    combos = [
        ("tsit5", 1e-6),
        ("dopri5", 1e-6),
        ("kvaerno5", 1e-6),
        ("rodas4", 1e-6),
        ("rodas4", 1e-5),
        ("tsit5", 1e-8),
    ]
    if len(argv) > 2:
        combos = [(argv[2], float(argv[3]) if len(argv) > 3 else 1e-6)]
    for solver, rtol in combos:
        s, comp, warm = run(fl, solver, line, rtol)
        d = [abs(float(s.events[k]) - float(ref.events[k])) for k in keys]
        dp = abs(float(s.outputs["min_pitch_deg"]) - float(ref.outputs["min_pitch_deg"]))
        print(
            f"| {solver} | {rtol:g} | {comp:.1f} | {warm:.3f} | {int(s.steps)} | {d[0]:.1e} | "
            f"{d[1]:.1e} | {dp:.1e} | {s.status_message()} |",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:])
