import jax

jax.config.update("jax_enable_x64", True)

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
