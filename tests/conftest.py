import os

import jax

jax.config.update("jax_enable_x64", True)


def _pin_xdist_worker() -> None:
    """Pin this pytest-xdist worker (every thread of it) to one CPU of its own.

    Unpinned, each worker's XLA runtime threads share both cores with the other worker: a warm
    massless residual + Jacobian of CDT39 took 2.6-3.4 s with the other core busy, 1.2 s pinned
    (measured 2026-12-21 on the 2-core machine). Child processes (CLI runs, notebook kernels)
    inherit the CPU. Nothing happens outside xdist or with more workers than CPUs.
    """
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not worker.startswith("gw") or not hasattr(os, "sched_setaffinity"):
        return
    cpus = sorted(os.sched_getaffinity(0))
    n_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0") or 0)
    if n_workers < 2 or n_workers > len(cpus):
        return
    cpu = {cpus[int(worker[2:]) % len(cpus)]}
    for tid in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else ["0"]:
        try:
            os.sched_setaffinity(int(tid), cpu)
        except OSError:
            pass


def pytest_configure(config):
    _pin_xdist_worker()


#: Test files, the longest first (their compile and run time in a cold `make test`): with
#: pytest-xdist's ``--dist loadfile --no-loadscope-reorder`` (the Makefile's) the files go to the
#: workers in collection order, so the long ones start at once on both workers and the short ones
#: fill in behind them. A file not listed runs after these, in the usual order. Simulated with
#: xdist's scheduling rule and the measured per-test times: 903 s on two workers against 989 s
#: with xdist's default reordering by test count.
LONGEST_FIRST = (  # measured one file at a time, cold caches, 2026-12-21 (seconds)
    "test_close_loop.py",  # 572
    "test_fit.py",  # 400
    "test_simulate.py",  # 184
    "test_sequence6.py",  # 116
    "test_montecarlo.py",  # 92
    "test_exported.py",  # 73
    "test_accuracy.py",  # 71
    "test_rigid6.py",  # 67
    "test_model_physics.py",  # 60
    "test_dynamics6.py",  # 52
    "test_rosenbrock.py",  # 40
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: file order kept
