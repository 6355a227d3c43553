"""Compile time, warm wall time and solver steps of one full flight (lumped vs massless lines).

    python benchmarks/bench_simulate.py [FLIGHT ...]      (default CDT39 CDT310)

Prints a table and the lumped/massless ratios. Not a test: numbers depend on the machine.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax

import cpasjax as cj

ROOT = Path(__file__).resolve().parent.parent


def bench(fid: str, line: str, repeats: int = 5):
    fl = cj.load_flight(ROOT / "flights" / fid)
    cond = cj.conditions_from_flight(fl)
    p = cj.nominal_params_for(fl)
    sim = cj.make_simulator(fl.configuration, cj.sim_options(line))
    t0 = time.perf_counter()
    sol = jax.block_until_ready(sim(p, cond, fl.bet.time_s))
    first = time.perf_counter() - t0
    warm = []
    for i in range(repeats):
        q = p.replace(cmq=float(p.cmq) + 0.01 * (i + 1))
        t0 = time.perf_counter()
        jax.block_until_ready(sim(q, cond, fl.bet.time_s))
        warm.append(time.perf_counter() - t0)
    w = min(warm)
    return {
        "flight": fid,
        "line": line,
        "compile_s": first - w,
        "warm_s": w,
        "steps": int(sol.steps),
        "us_per_step": 1e6 * w / int(sol.steps),
    }


def main(argv):
    flights = argv or ["CDT39", "CDT310"]
    rows = []
    for fid in flights:
        for line in ("massless", "lumped"):
            r = bench(fid, line)
            rows.append(r)
            print(
                f"{fid:7s} {line:9s} compile {r['compile_s']:6.1f} s  warm {r['warm_s']:7.3f} s  "
                f"steps {r['steps']:6d}  {r['us_per_step']:6.1f} us/step",
                flush=True,
            )
    print()
    print("| flight | line | compile s | warm s | solver steps | us/step |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['flight']} | {r['line']} | {r['compile_s']:.1f} | {r['warm_s']:.3f} | "
            f"{r['steps']} | {r['us_per_step']:.1f} |"
        )
    for fid in flights:
        a = next(r for r in rows if r["flight"] == fid and r["line"] == "massless")
        b = next(r for r in rows if r["flight"] == fid and r["line"] == "lumped")
        print(
            f"{fid}: lumped/massless warm time ratio {b['warm_s'] / a['warm_s']:.1f}x, "
            f"steps ratio {b['steps'] / a['steps']:.1f}x"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
