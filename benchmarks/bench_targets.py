"""The fast-core targets (issue 12) measured in one run, each beside its target as a ratio.

Usage::

    .venv/bin/python benchmarks/bench_targets.py [--json FILE] [--long]

Rows (CDT39 unless named; the machine's own cores, nothing else should run meanwhile):

- Monte Carlo marginal cost per case, lumped and massless: one warm vmapped batch of 64 CDT39
  dispersed cases on the Monte Carlo's own per-case function and default output grid
  (``bench_montecarlo.bench_batch``), wall clock / 64;
- one warm lumped simulation at the simulator's defaults, and the same right-hand side
  integrated by scipy's ``solve_ivp`` Radau (rtol = atol = 1e-6; ``bench_scipy_peer.peer``):
  their ratio;
- compile of the lumped simulator and of the lumped fit's residual + forward-mode Jacobian in a
  new process with an empty cache, and again in a second process on that cache
  (``bench_compile.child``; "compile" = first call - second call);
- a cold ``cpasjax fit flights/CDT39 --line lumped --effect none`` (new process, empty cache)
  and the same command again in a second process (the cache filled by the first);
- with ``--long`` also: the same cold fit of the backstop flight CDT310, ``cpasjax close-loop``
  of CDT39 and of CDT310 (lumped, their defaults) and ``make test`` (hours in all).

"ratio" is measured / target (<= 1: met). Prints a Markdown table; ``--json`` writes the rows.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))


def _cli(args: list[str], cache: Path) -> float:
    """Wall seconds of ``python -m cpasjax ARGS`` in a new process on the cache folder."""
    env = dict(os.environ)
    for k in ("JAX_COMPILATION_CACHE_DIR", "CPASJAX_NO_CACHE", "CPASJAX_NO_EXPORT_CACHE"):
        env.pop(k, None)
    env["CPASJAX_CACHE_DIR"] = str(cache)
    t0 = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-m", "cpasjax", *args], env=env, capture_output=True, text=True, cwd=ROOT
    )
    wall = time.perf_counter() - t0
    if p.returncode not in (0, 1):  # 1: "did not finish" (e.g. not converged) is still timed
        raise SystemExit(f"cpasjax {' '.join(args)}: exit {p.returncode}\n{p.stderr[-2000:]}")
    return wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    ap.add_argument("--long", action="store_true", help="also the backstop, close-loop, make test")
    a = ap.parse_args(argv)
    import bench_compile
    import bench_montecarlo
    import bench_scipy_peer
    import jax

    import cpasjax as cj

    rows: list[dict] = []

    def row(measure, value, unit, target, note=""):
        r = {"measure": measure, "value": value, "unit": unit, "target": target, "note": note}
        r["ratio"] = None if value is None else value / target
        rows.append(r)
        v = "not run" if value is None else f"{value:.3g} {unit}"
        print(f"  {measure}: {v} (target {target:g} {unit}) {note}", file=sys.stderr, flush=True)

    print(f"jax {jax.__version__}, {os.cpu_count()} CPUs, load {os.getloadavg()}", file=sys.stderr)
    for line, target in (("lumped", 3.0), ("massless", 1.0)):
        r = bench_montecarlo.bench_batch("CDT39", line, 64)
        row(
            f"Monte Carlo marginal cost, {line}, CDT39 dispersions (batch 64)",
            r["ms_per_case"],
            "ms/case",
            target,
            f"{r['steps_mean']:.0f} steps mean, slowest lane {r['slowest_over_mean']:.2f}x",
        )

    fl = cj.load_flight(ROOT / "flights" / "CDT39")
    cond, params = cj.conditions_from_flight(fl), cj.nominal_params_for(fl)
    ts = jax.numpy.asarray(fl.bet.time_s)
    sim = cj.make_simulator(fl.configuration, cj.sim_options("lumped"))
    jax.block_until_ready(sim(params, cond, ts))
    walls = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(sim(params, cond, ts))
        walls.append(time.perf_counter() - t0)
    t_sim = min(walls)
    row("one warm lumped CDT39 simulation (simulate defaults)", t_sim * 1e3, "ms", 50.0)
    cache: dict = {}
    bench_scipy_peer.peer(fl, sim, "Radau", 1e-6, 1e-6, cache)
    pw = []
    for _ in range(2):
        t0 = time.perf_counter()
        bench_scipy_peer.peer(fl, sim, "Radau", 1e-6, 1e-6, cache)
        pw.append(time.perf_counter() - t0)
    speed = min(pw) / t_sim
    rows.append(
        {
            "measure": "the same vs scipy solve_ivp Radau (rtol 1e-6), speed-up",
            "value": speed,
            "unit": "x",
            "target": 30.0,
            "ratio": 30.0 / speed,
            "note": f"scipy {min(pw):.2f} s",
        }
    )
    print(f"  scipy peer {min(pw):.2f} s: {speed:.1f}x (target 30x)", file=sys.stderr)

    for job, t1, t2 in (("simulate-lumped", 15.0, 3.0), ("fit", 20.0, 3.0)):
        with tempfile.TemporaryDirectory() as tmp:
            first = bench_compile.child(job, Path(tmp), True)
            second = bench_compile.child(job, Path(tmp), True)
        what = "simulator (lumped)" if job.startswith("sim") else "fit residual + Jacobian"
        row(f"compile, {what}, new process", first["first_s"] - first["run_s"], "s", t1)
        row(
            f"compile, {what}, second process (cache)",
            second["first_s"] - second["run_s"],
            "s",
            t2,
        )

    fits = [("standard (CDT39)", "CDT39", 45.0)]
    if a.long:
        fits.append(("backstop (CDT310)", "CDT310", 240.0))
    for label, test, target in fits:
        with tempfile.TemporaryDirectory() as tmp:
            args = ["fit", f"flights/{test}", "--line", "lumped", "--effect", "none"]
            cold = _cli([*args, "--out", f"{tmp}/a"], Path(tmp) / "cache")
            warm = _cli([*args, "--out", f"{tmp}/b"], Path(tmp) / "cache")
        row(f"cold `cpasjax fit` of a {label} flight, lumped", cold, "s", target)
        row("the same, second process (cache filled)", warm, "s", target)
    if a.long:
        for label, test, target in (
            ("standard (CDT39)", "CDT39", 240.0),
            ("backstop (CDT310)", "CDT310", 720.0),
        ):
            with tempfile.TemporaryDirectory() as tmp:
                w = _cli(["close-loop", f"flights/{test}", "--out", f"{tmp}/c"], Path(tmp) / "c")
            row(f"`cpasjax close-loop`, {label}, lumped", w, "s", target)
        t0 = time.perf_counter()
        subprocess.run(["make", "test"], cwd=ROOT, check=False)
        row("`make test` on this machine", time.perf_counter() - t0, "s", 900.0)
    else:
        for m in ("cold `cpasjax fit` of a backstop flight", "`cpasjax close-loop`", "`make test`"):
            rows.append(
                {
                    "measure": m,
                    "value": None,
                    "target": None,
                    "ratio": None,
                    "unit": "",
                    "note": "not run (--long)",
                }
            )

    print("| measure | measured | target | measured / target | met | note |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        if r["value"] is None:
            print(f"| {r['measure']} | not run | | | | {r['note']} |")
            continue
        met = r["ratio"] <= 1.0
        tgt = f">= {r['target']:g}" if r["unit"] == "x" else f"<= {r['target']:g}"
        print(
            f"| {r['measure']} | {r['value']:.3g} {r['unit']} | {tgt} {r['unit']} | "
            f"{r['ratio']:.2f} | {'yes' if met else 'no'} | {r['note']} |"
        )
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
