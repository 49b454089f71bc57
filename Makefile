# `make run` and `make test` do all set-up on a fresh machine: they create (or reuse) the
# virtual environment in .venv and install the project with its dev extras into it.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: run test lint bench clean ext

# The editable install also compiles the planners' kernel (regenctl/runtime/control/_planner.c)
# in place; a changed C source reinstalls.
$(STAMP): pyproject.toml regenctl/runtime/control/_planner.c
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# Rebuild the compiled kernel in place (after editing _planner.c, or in a fresh source tree).
ext: $(STAMP)
	$(PY) -m pip install --quiet --no-deps -e .

run: $(STAMP)
	$(VENV)/bin/regenctl run --config config/sim.yaml $(ARGS)

# pytest-xdist: the suite's real-time tests mostly sleep, its CPU-bound ones do not; two workers
# keep both cores busy (docs/performance.md, "Tests under load"). TEST_WORKERS=0: one process.
TEST_WORKERS ?= 2

test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist worksteal

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
	find regenctl -name '*.so' -delete
