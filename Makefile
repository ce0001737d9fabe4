# Two entry points: `make figures` (install, then regenerate every figure at profile quick)
# and `make test` (install with the test extras, then run the whole test suite, lint and format
# checks included). `make readme` rewrites the README's results table from results/.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
PROFILE ?= quick

.PHONY: install figures book test lint readme clean

$(BIN)/thesis-rl: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@

install: $(BIN)/thesis-rl

figures: install
	MPLBACKEND=Agg $(BIN)/thesis-rl figures --profile $(PROFILE)

book: install
	$(BIN)/thesis-rl book --profile $(PROFILE)

test: install
	$(BIN)/python -m pytest

lint: install
	$(BIN)/ruff check thesis_rl tests notebooks benchmarks conftest.py
	$(BIN)/ruff format --check thesis_rl tests benchmarks conftest.py notebooks/*.py

readme: install
	$(BIN)/thesis-rl readme

clean:
	rm -rf build .pytest_cache
