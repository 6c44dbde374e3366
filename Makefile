# Two set-up commands: `make run` (install everything, run the main job) and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out
SCENARIO ?= ch5_base
# numba's cache notices a change to a kernel's own file, not to the kernels it inlines from
# another: one cache per state of the library's sources, so a stale kernel is never loaded
SRC_HASH := $(shell cat $$(find adhesion -name '*.py' | sort) | sha1sum | cut -c1-12)
export NUMBA_CACHE_DIR ?= $(CURDIR)/.numba_cache/$(SRC_HASH)
export MPLBACKEND ?= Agg

.PHONY: install browser postgres run simulate test test-fast check lint format bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

install: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'

run: install
	$(BIN)/adhesion up

simulate: install
	$(BIN)/adhesion simulate $(SCENARIO) --out $(OUT)/$(SCENARIO).parquet --plot $(OUT)/$(SCENARIO).png

# the overview page's tests drive Debian's Chromium (no browser download); skipped without it
browser:
	@command -v chromium >/dev/null 2>&1 || apt-get install -y -q chromium >/dev/null 2>&1 \
		|| (apt-get update -q >/dev/null 2>&1 && apt-get install -y -q chromium >/dev/null 2>&1) \
		|| echo "chromium could not be installed: the browser test will be skipped"

# the store's tests also run on a throw-away PostgreSQL server (initdb, pg_ctl in a temporary
# folder) from Debian's packages; skipped without it
postgres:
	@command -v initdb >/dev/null 2>&1 || ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 \
		|| apt-get install -y -q postgresql >/dev/null 2>&1 \
		|| (apt-get update -q >/dev/null 2>&1 && apt-get install -y -q postgresql >/dev/null 2>&1) \
		|| echo "postgresql could not be installed: the store's PostgreSQL tests will be skipped"

test: install browser postgres
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m mypy
	$(BIN)/python -m pytest -q

# lint, types and the tests that start no stack, browser or long programme (tests/conftest.py
# says which are slow): under 3 minutes on 2 cores with a warm kernel cache, for the edit-test loop
check: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m mypy
	$(BIN)/python -m pytest -q -m "not slow"

# the code laid out as ruff format lays it (what make lint checks)
format: install
	$(BIN)/ruff format .

# lint and types alone: seconds, before every commit
lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m mypy

test-fast: check

bench: install
	$(BIN)/python benchmarks/bench_simulate.py
	$(BIN)/python benchmarks/bench_ukf.py

clean:
	rm -rf $(OUT) .pytest_cache .numba_cache
