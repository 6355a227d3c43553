"""Compile cost of a new process: cold, with the XLA cache only, with the traced-program store.

Usage::

    .venv/bin/python benchmarks/bench_compile.py [--jobs simulate-massless,simulate-lumped,fit]

Each measurement is a fresh Python process (``import cpasjax`` included in "process s"), run
twice on one cache folder (an empty temporary one per mode):

- ``no store``: ``CPASJAX_NO_EXPORT_CACHE=1``: the first process compiles, the second finds the
  executable in the XLA cache but traces the program again first;
- ``store``: the default (:mod:`cpasjax.exported`): the second process loads the traced program
  and the executable.

"first call s" is the first call of the job's compiled function (trace + compile + one run);
"run s" the second call in the same process (the run alone); "compile s" their difference.
Jobs: ``simulate-*`` = ``cj.simulate`` of CDT39 (nominal parameters); ``fit`` = one residual +
forward-mode Jacobian evaluation of the CDT39 lumped fit (``fit.evaluate``).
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

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import cpasjax as cj
from cpasjax import exported, fit
import jax, numpy as np
job = sys.argv[1]
fl = cj.load_flight(sys.argv[2])
if job.startswith("simulate"):
    line = job.split("-")[1]
    p = cj.nominal_params_for(fl)
    call = lambda: jax.block_until_ready(cj.simulate(fl, p, line=line).channels)
else:
    tg = fit.target_from_flight(fl)
    prob = fit.make_problem(tg, fit.FitOptions(line="lumped"))
    u = fit.to_unconstrained(fit.params_to_vector(tg.nominal), tg.bounds)
    call = lambda: fit.evaluate(prob, u)
t1 = time.perf_counter()
call()
t2 = time.perf_counter()
call()
t3 = time.perf_counter()
print("RESULT " + json.dumps({"process_s": t3 - t0, "import_s": t1 - t0, "first_s": t2 - t1,
                              "run_s": t3 - t2, "stats": exported.STATS}))
"""


def child(job: str, cache: Path, store: bool) -> dict:
    env = dict(os.environ)
    for k in ("JAX_COMPILATION_CACHE_DIR", "CPASJAX_NO_CACHE", "CPASJAX_NO_EXPORT_CACHE"):
        env.pop(k, None)
    env["CPASJAX_CACHE_DIR"] = str(cache / "xla")
    if not store:
        env["CPASJAX_NO_EXPORT_CACHE"] = "1"
    t0 = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-c", CHILD, job, str(ROOT / "flights" / "CDT39")],
        env=env,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{job}: child failed:\n{p.stderr[-2000:]}")
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    r = json.loads(line[7:])
    r["wall_s"] = wall
    return r


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--jobs", default="simulate-massless,simulate-lumped,fit")
    args = ap.parse_args()
    rows = []
    for job in args.jobs.split(","):
        for store in (False, True):
            with tempfile.TemporaryDirectory() as tmp:
                for run in ("first process", "second process"):
                    r = child(job, Path(tmp), store)
                    rows.append((job, "store" if store else "no store", run, r))
                    print(
                        f"{job:18s} {'store' if store else 'no store':9s} {run:15s} "
                        f"first call {r['first_s']:6.1f} s, run {r['run_s']:5.2f} s",
                        file=sys.stderr,
                        flush=True,
                    )
    print(
        "| job | mode | process | process s | import s | first call s | run s | compile s | "
        "vs no store, first process |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    base = {(j, p): r for j, m, p, r in rows if m == "no store"}
    for job, mode, run, r in rows:
        comp = r["first_s"] - r["run_s"]
        b = base[(job, "first process")]
        ratio = (b["first_s"] - b["run_s"]) / comp if comp > 0 else float("inf")
        print(
            f"| {job} | {mode} | {run} | {r['process_s']:.1f} | {r['import_s']:.1f} | "
            f"{r['first_s']:.1f} | {r['run_s']:.2f} | {comp:.1f} | {ratio:.1f}x |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
