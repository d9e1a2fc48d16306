# Two commands do everything on a fresh machine: `make run` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test lint bench browser

$(BIN)/snapd: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,browser]'
	touch $(BIN)/snapd

run: $(BIN)/snapd
	$(BIN)/snapd run

browser:
	@bash scripts/install-browser

lint: $(BIN)/snapd
	$(BIN)/ruff check snapd tests benchmarks
	$(BIN)/ruff format --check snapd tests benchmarks
	$(BIN)/mypy

test: $(BIN)/snapd browser lint
	$(BIN)/python -m pytest

bench: $(BIN)/snapd
	$(BIN)/pip install --quiet -e '.[bench]'
	$(BIN)/python -m benchmarks
