# searchtrack: every target bootstraps its own virtual environment in .venv.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
OUT    ?= results

.PHONY: run test lint bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

run: $(VENV)/.installed  ## the main job
	$(VENV)/bin/searchtrack figures coupling --out $(OUT)/coupling

test: $(VENV)/.installed  ## the test suite
	$(PY) -m pytest -q

lint: $(VENV)/.installed
	$(VENV)/bin/ruff check .

bench: $(VENV)/.installed
	$(VENV)/bin/searchtrack bench filter --json $(OUT)/bench_filter.json

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .hypothesis
