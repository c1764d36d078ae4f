# Two commands on a fresh clone:  make demo   and   make test
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test lint install bench clean down browser compiler

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	$(PY) -m models.fast
	$(PY) -c 'import sim._impedance_kernel as k, sim._pose_kernel as p; k.warm_up(); p.warm_up()'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	MPLBACKEND=Agg $(VENV)/bin/rsds demo

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# The dashboard's browser test drives Debian's Chromium through Playwright (Playwright's own
# browser download is not used): installed once, about 25 s (needs root, as CI runs).
browser:
	@test -x /usr/bin/chromium || (apt-get update -qq && apt-get install -y -qq chromium >/dev/null)

# compile_steps (tests/models/test_compiled_steps.py): torch's inductor builds the graphs with g++.
compiler:
	@command -v g++ >/dev/null || (apt-get update -qq && apt-get install -y -qq g++ >/dev/null)

# Two workers (pytest-xdist), a test file each at a time: the suite's tests mostly wait on
# processes they start, so two in parallel take about half the time on 2 cores. TEST_WORKERS=0
# runs it in one process.
TEST_WORKERS ?= 2
test: $(STAMP) browser compiler
	MPLBACKEND=Agg $(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile --durations=15

bench: $(STAMP)
	$(PY) bench/run_all.py

down:
	-$(VENV)/bin/rsds down

clean: down
	rm -rf var out .pytest_cache
