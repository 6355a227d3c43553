import jax

jax.config.update("jax_enable_x64", True)

#: Test files, the longest first (their compile and run time in a cold `make test`): with
#: pytest-xdist's ``--dist loadfile`` the files go to the workers in collection order, so the long
#: ones start at once on both workers and the short ones fill in behind them. A file not listed
#: runs after these, in the usual order.
LONGEST_FIRST = (
    "test_simulate.py",
    "test_close_loop.py",
    "test_fit.py",
    "test_montecarlo.py",
    "test_hostile.py",
    "test_exported.py",
    "test_accuracy.py",
    "test_model_physics.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: file order kept
