# Two entry points (see README): `make demo` (main job) and `make test` (test suite).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-full lint install clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[dev,notebooks]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/cpasjax check flights/CDT39
	# exit 1 = "not converged": a result the report states, not a failure of the demo
	$(BIN)/cpasjax fit flights/CDT39 --out out/CDT39 || test $$? -eq 1

# The persistent XLA cache lets the notebook kernels and CLI subprocesses of the test run reuse
# what the test process compiled (equinox's runtime-error callbacks would block caching, so errors
# surface as NaN there; the simulator reports failures through its status code either way).
TEST_ENV := EQX_ON_ERROR=nan JAX_COMPILATION_CACHE_DIR=$(CURDIR)/.jax_cache \
	JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=2

# Two pytest worker processes (one per core; a test file stays on one worker, so its module
# fixtures compile once): about half the wall time of one process on the 2-core machine.
# --no-loadscope-reorder: keep tests/conftest.py's longest-first file order (pytest-xdist >= 3.8
# otherwise sorts the files by their number of tests, which starts the many short files first).
TEST_WORKERS ?= 2
XDIST := -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

test: $(STAMP)
	$(TEST_ENV) $(BIN)/python -m pytest -q $(XDIST)

test-full: $(STAMP)
	$(TEST_ENV) $(BIN)/python -m pytest -q $(XDIST) -m ""

lint: $(STAMP)
	$(BIN)/ruff check cpasjax tests fits benchmarks
	$(BIN)/ruff format --check cpasjax tests fits benchmarks

clean:
	rm -rf $(VENV) out
