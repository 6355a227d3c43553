"""Monte Carlo throughput: trajectories per second of ``jit(vmap(sim))`` by batch size, against a
Python loop over the same jitted single-trajectory function, with compile times and a profile
(solver steps per case, cost per step, spread of step counts inside a batch, cost of the output
frames). Not a test: numbers depend on the machine and its load.

    python benchmarks/bench_montecarlo.py                       # massless + lumped, 1/64/1024
    python benchmarks/bench_montecarlo.py --lines lumped --batches 1,64,256 --loop 4
    python benchmarks/bench_montecarlo.py --sharded             # + 2 forced host devices
    python benchmarks/bench_montecarlo.py --lines lumped --batches 64 --loop 0 --frames-hz 0 \
        --dofs 3,6                                              # 6-DOF beside planar, one run

``--sharded`` reruns the batched cases in a child process with
``XLA_FLAGS=--xla_force_host_platform_device_count=2``: the same ``jit(vmap)`` on inputs sharded
over the two host devices along the batch (each device solves half of the lanes; the vmapped
while loop's "any lane still running" is reduced across the devices every step).
The cases are dispersed draws of the default dispersion file (seed 0), CDT39 by default.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _cases(flight: str, line: str, n: int, frames_hz: float | None, dof: int = 3):
    import numpy as np

    from cpasjax import montecarlo as mc

    s = mc.setup(ROOT / "flights" / flight, None, seed=0, line=line, lanes=n, dof=dof)
    if frames_hz is not None:
        s.grid_spec = (s.grid_spec[0], s.grid_spec[1], frames_hz)
    fm = float(s.flight.events["first_motion_s"])
    task = s.case_task(np.arange(n), fm)
    return s, task


def _pytrees(task, sel):
    from cpasjax import montecarlo as mc

    return mc._to_pytrees(task["configuration"], task["params"], task["conditions"], sel)


def _one_fn(task):
    """The same per-case function as the Monte Carlo's (``montecarlo.lane_solver``)."""
    from cpasjax import api
    from cpasjax.model.simulate import SimOptions

    sim = api.make_simulator(task["configuration"], SimOptions(**dict(task["options"])))
    ts = api.default_grid(*task["grid"])

    def one(p, c):
        sol = sim(p, c, ts)
        return {
            "events": sol.events,
            "outputs": sol.outputs,
            "status": sol.status,
            "window_entered": sol.window_entered,
            "steps": sol.steps,
            "pitch_deg": sol.channels["pitch_deg"],
            "q_dps": sol.channels["q_dps"],
        }

    return one


def _single_fn(task):
    import jax

    return jax.jit(_one_fn(task))


def bench_loop(flight, line, k):
    import jax
    import numpy as np

    s, task = _cases(flight, line, k, None)
    f = _single_fn(task)
    P, C = _pytrees(task, np.arange(k))
    one = jax.tree_util.tree_map(lambda x: x[0], (P, C))
    t0 = time.perf_counter()
    comp = f.lower(*one).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(comp(*one))
    t0, c0 = time.perf_counter(), time.process_time()
    steps = []
    for i in range(k):
        case = jax.tree_util.tree_map(lambda x, i=i: x[i], (P, C))
        out = jax.block_until_ready(comp(*case))
        steps.append(int(out["steps"]))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "line": line,
        "mode": "python loop",
        "cpu_ms_per_case": 1e3 * cpu / k,
        "batch": 1,
        "cases": k,
        "compile_s": compile_s,
        "wall_s": wall,
        "ms_per_case": 1e3 * wall / k,
        "traj_per_s": k / wall,
        "steps_mean": float(np.mean(steps)),
        "steps_max": int(np.max(steps)),
        "steps_min": int(np.min(steps)),
        "us_per_step": 1e6 * wall / float(np.sum(steps)),
    }


def bench_batch(flight, line, b, frames_hz=None, sharded=False, dof=3):
    import jax
    import numpy as np

    s, task = _cases(flight, line, b, frames_hz, dof)
    # the Monte Carlo's lanes (montecarlo._lanes), as a plain jit to time compile and run apart
    fn = jax.jit(jax.vmap(_one_fn(task)))
    P, C = _pytrees(task, np.arange(b))
    if sharded:
        # jit of the vmapped function on batch-sharded inputs: XLA's SPMD partitioner gives each
        # device half of the lanes. (shard_map and pmap fail here: equinox's closure_convert in
        # diffrax's event root find rejects the shard_map-typed arguments.)
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        mesh = Mesh(np.array(jax.devices()), ("b",))
        sh = NamedSharding(mesh, PartitionSpec("b"))
        fn = jax.jit(jax.vmap(_one_fn(task)))
        P, C = jax.device_put((P, C), sh)
    t0 = time.perf_counter()
    comp = fn.lower(P, C).compile()
    compile_s = time.perf_counter() - t0
    if b < 64:  # warm-up (the large batches are timed on their first call after compile)
        jax.block_until_ready(comp(P, C))
    t0, c0 = time.perf_counter(), time.process_time()
    out = jax.block_until_ready(comp(P, C))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = np.asarray(out["steps"])
    n_frames = int(round((task["grid"][1] - task["grid"][0]) * task["grid"][2])) + 1
    mode = f"jit(vmap) sharded x{len(jax.devices())} devices" if sharded else "jit(vmap)"
    if frames_hz is not None:
        mode += f", {n_frames} frames"
    if dof == 6:
        mode += ", 6-DOF"
    ok = np.asarray(out["status"]) == 0
    return {
        "dof": dof,
        "line": line,
        "mode": mode,
        "cpu_ms_per_case": 1e3 * cpu / b,
        "batch": b,
        "cases": b,
        "compile_s": compile_s,
        "wall_s": wall,
        "ms_per_case": 1e3 * wall / b,
        "traj_per_s": b / wall,
        "steps_mean": float(steps.mean()),
        "steps_max": int(steps.max()),
        "steps_min": int(steps.min()),
        "frames": n_frames,
        "ok": int(ok.sum()),
        "us_per_step": 1e6 * wall / float(steps.max()) / b,
        "slowest_over_mean": float(steps.max() / steps.mean()),
    }


def _row(r):
    return (
        f"| {r['line']} | {r['mode']} | {r['batch']} | {r['compile_s']:.1f} | "
        f"{r['wall_s']:.2f} | {r['ms_per_case']:.1f} | {r['cpu_ms_per_case']:.1f} | "
        f"{r['traj_per_s']:.1f} | "
        f"{r['steps_mean']:.0f} ({r['steps_min']}-{r['steps_max']}) | "
        f"{r.get('slowest_over_mean', 1.0):.3f} | {r['us_per_step']:.2f} |"
    )


HEADER = (
    "| line | mode | batch | compile s | wall s | ms/case | CPU ms/case | traj/s | solver steps "
    "mean (min-max) | slowest/mean steps | us per lane-step |\n|---|---|---|---|---|---|---|---|"
    "---|---|---|"
)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flight", default="CDT39")
    ap.add_argument("--lines", default="massless,lumped")
    ap.add_argument("--batches", default="1,64,1024")
    ap.add_argument(
        "--lumped-max-batch",
        type=int,
        default=256,
        help="largest lumped batch (lumped 1024 takes many minutes on 2 cores)",
    )
    ap.add_argument("--loop", type=int, default=8, help="cases of the Python loop")
    ap.add_argument(
        "--frames-hz",
        type=float,
        default=10.0,
        help="profile: batch 64 again on a coarser output grid (0: skip)",
    )
    ap.add_argument(
        "--sharded",
        action="store_true",
        help="also run batches >= 64 on 2 forced host devices (child process)",
    )
    ap.add_argument("--child-sharded", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    ap.add_argument(
        "--dofs",
        default="3",
        help="body models of the batched rows, e.g. 3,6: the 6-DOF lanes beside the planar ones "
        "in the same run, the same in-plane draws (the loop and profile rows stay planar)",
    )
    a = ap.parse_args(argv)
    dofs = [int(x) for x in a.dofs.split(",")]
    lines = a.lines.split(",")
    batches = [int(x) for x in a.batches.split(",")]
    import jax

    import cpasjax  # noqa: F401  (x64)

    rows = []

    def emit(r):
        rows.append(r)
        print(_row(r), flush=True)

    if a.child_sharded:
        for line in lines:
            for b in batches:
                emit(bench_batch(a.flight, line, b, sharded=True))
        print("JSON " + json.dumps(rows))
        return 0
    print(f"jax {jax.__version__}, devices {jax.devices()}, load {os.getloadavg()}")
    print("ms/case: wall clock; CPU ms/case: this process's CPU time (all its threads) per case,")
    print("less sensitive to other processes on the machine; us per lane-step: wall / (slowest")
    print("lane's steps) / batch.")
    print(HEADER, flush=True)
    for line in lines:
        if a.loop:
            emit(bench_loop(a.flight, line, a.loop))
        for b in batches:
            if line == "lumped" and b > a.lumped_max_batch:
                print(f"| {line} | jit(vmap) | {b} | skipped (> --lumped-max-batch) |")
                continue
            for dof in dofs:
                emit(bench_batch(a.flight, line, b, dof=dof))
        if a.frames_hz:
            emit(bench_batch(a.flight, line, 64, frames_hz=a.frames_hz))
    if a.sharded:
        env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
        sb = [b for b in batches if b >= 64]
        big = [b for b in sb if b <= a.lumped_max_batch]
        for line in lines:
            use = big if line == "lumped" else sb
            if not use:
                continue
            cmd = [
                sys.executable,
                __file__,
                "--child-sharded",
                "--flight",
                a.flight,
                "--lines",
                line,
                "--batches",
                ",".join(map(str, use)),
            ]
            p = subprocess.run(cmd, env=env, capture_output=True, text=True)
            for ln in p.stdout.splitlines():
                if ln.startswith("JSON "):
                    rows.extend(json.loads(ln[5:]))
                elif ln.startswith("|"):
                    print(ln, flush=True)
            if p.returncode:
                print(p.stderr[-3000:], file=sys.stderr)
    print()
    print(HEADER)
    for r in rows:
        print(_row(r))
    for line in lines:
        for b in batches:
            three = next(
                (
                    r
                    for r in rows
                    if r.get("dof") == 3
                    and r["line"] == line
                    and r["batch"] == b
                    and r["mode"] == "jit(vmap)"
                ),
                None,
            )
            six = next(
                (r for r in rows if r.get("dof") == 6 and r["line"] == line and r["batch"] == b),
                None,
            )
            if three and six:
                ratio = six["ms_per_case"] / three["ms_per_case"]
                print(
                    f"{line}, batch {b}: 6-DOF {six['ms_per_case']:.1f} ms/case against planar "
                    f"{three['ms_per_case']:.1f} ({ratio:.2f}x; "
                    f"CPU {six['cpu_ms_per_case'] / three['cpu_ms_per_case']:.2f}x; steps "
                    f"{six['steps_mean']:.0f} / {three['steps_mean']:.0f}; compile "
                    f"{six['compile_s']:.0f} / {three['compile_s']:.0f} s)"
                )
    for line in lines:
        loop = next((r for r in rows if r["line"] == line and r["mode"] == "python loop"), None)
        best = min((r for r in rows if r["line"] == line), key=lambda r: r["ms_per_case"])
        if loop:
            print(
                f"{line}: best {best['ms_per_case']:.1f} ms/case ({best['mode']}, batch "
                f"{best['batch']}), {loop['ms_per_case'] / best['ms_per_case']:.1f}x the "
                f"Python loop; target 3 ms/case (lumped)"
            )
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
