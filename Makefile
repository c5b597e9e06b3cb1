# searchtrack: every target bootstraps its own virtual environment in .venv.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
OUT    ?= results

.PHONY: run live test test-fast lint docs bench figures studies search clean

# what running needs (make run); the versions are those the README's figures were measured with
$(VENV)/.installed: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e . -c constraints.txt
	touch $@

# and what testing and linting need (make test, make lint): the viz extra too, whose
# exports and live view the tests check, and the docs extra, whose site they build
$(VENV)/.installed-dev: $(VENV)/.installed
	$(PY) -m pip install --quiet -e '.[dev,viz,docs]' -c constraints.txt
	touch $@

# the documentation site (make docs)
$(VENV)/.installed-docs: $(VENV)/.installed
	$(PY) -m pip install --quiet -e '.[docs]' -c constraints.txt
	touch $@

# the live view, MCAP recordings and ROS 2 bags (make live)
$(VENV)/.installed-viz: $(VENV)/.installed
	$(PY) -m pip install --quiet -e '.[viz]' -c constraints.txt
	touch $@

run: $(VENV)/.installed  ## the main job: the default team over Zenoh (2 UAVs, greedy, bound, N = 3)
	$(VENV)/bin/searchtrack run

live: $(VENV)/.installed-viz  ## the main job with a live Foxglove view on ws://127.0.0.1:8765 (docs/foxglove/searchtrack.json)
	$(VENV)/bin/searchtrack run --live

figures: $(VENV)/.installed  ## the paper's figures and the prediction-accuracy table
	$(VENV)/bin/searchtrack figures coupling --out $(OUT)/coupling
	$(VENV)/bin/searchtrack figures planner --out $(OUT)/planner

studies: $(VENV)/.installed  ## the studies and their reports (about 25 min on 2 cores)
	$(VENV)/bin/searchtrack study studies/strategies.toml --out $(OUT)/studies/strategies
	$(VENV)/bin/searchtrack report $(OUT)/studies/strategies
	$(VENV)/bin/searchtrack study studies/adaptive.toml --out $(OUT)/studies/adaptive
	$(VENV)/bin/searchtrack report $(OUT)/studies/adaptive
	$(VENV)/bin/searchtrack study studies/comms.toml --out $(OUT)/studies/comms
	$(VENV)/bin/searchtrack report $(OUT)/studies/comms

search: $(VENV)/.installed  ## the search benchmark (3 priors x 7 strategies), teams of 3 and 4, the main job's length; 100 seeds each (about 2 h on 2 cores)
	$(VENV)/bin/searchtrack study studies/search.toml --out $(OUT)/studies/search
	$(VENV)/bin/searchtrack report $(OUT)/studies/search
	$(VENV)/bin/searchtrack study studies/search_team.toml --out $(OUT)/studies/search_team
	$(VENV)/bin/searchtrack report $(OUT)/studies/search_team
	$(VENV)/bin/searchtrack study studies/run_length.toml --out $(OUT)/studies/run_length
	$(VENV)/bin/searchtrack report $(OUT)/studies/run_length

test: $(VENV)/.installed-dev  ## the test suite, all of it (as CI runs it), on every core; the 20 slowest named at the end
	$(PY) -m pytest -q -n auto --maxschedchunk 1 --durations=20

test-fast: $(VENV)/.installed-dev  ## the tests without processes or slow ones, on every core (under a minute)
	$(PY) -m pytest -q -n auto --maxschedchunk 1 -m "not slow and not processes"

lint: $(VENV)/.installed-dev  ## ruff, then the layers (docs/ARCHITECTURE.md, "Layers"; contracts in pyproject.toml)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports --no-cache

docs: $(VENV)/.installed-docs  ## the documentation site in site/ (MkDocs, mkdocs.yml): README, docs/, the scenario's fields, the API; any warning fails it
	$(VENV)/bin/mkdocs build --strict --site-dir site

bench: $(VENV)/.installed
	$(VENV)/bin/searchtrack bench filter --json $(OUT)/bench_filter.json
	$(VENV)/bin/searchtrack bench planner --json $(OUT)/bench_planner.json
	$(VENV)/bin/searchtrack bench comms --json $(OUT)/bench_comms.json
	$(VENV)/bin/searchtrack bench run --json $(OUT)/bench_run.json
	$(VENV)/bin/searchtrack bench study --json $(OUT)/bench_study.json

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .hypothesis
