# Two commands do everything on a fresh machine: `make run` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test lint bench browser systemd-tools reliability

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

# systemd-analyze checks the unit file (tests/test_systemd_unit.py); installed when we are root.
systemd-tools:
	@command -v systemd-analyze >/dev/null || { [ "$$(id -u)" = 0 ] \
		&& apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq systemd >/dev/null; } \
		|| echo "systemd-analyze missing and not root: the unit file test is skipped"

test: $(BIN)/snapd browser systemd-tools lint
	$(BIN)/python -m pytest

bench: $(BIN)/snapd
	$(BIN)/pip install --quiet -e '.[bench]'
	$(BIN)/python -m benchmarks

# The long reliability runs (docs/reliability.md): faults, fuzzing, API, load, hardening. The quick
# part runs in `make test` (tests/reliability).
reliability: $(BIN)/snapd
	$(BIN)/python -m benchmarks.reliability
