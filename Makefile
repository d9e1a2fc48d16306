# Two commands do everything on a fresh machine: `make run` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test lint bench browser promtool systemd-tools reliability deb check-deb

# Two venv stamps: `make run` installs what running needs (the runtime dependencies only), and
# the test targets add the test and browser extras to the same venv without rebuilding it.
RUN_STAMP := $(VENV)/.snapd-run
TEST_STAMP := $(VENV)/.snapd-test

$(RUN_STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --no-compile -e .
	touch $@

$(TEST_STAMP): $(RUN_STAMP)
	$(BIN)/pip install --quiet -e '.[test,browser]'
	touch $@

run: $(RUN_STAMP)
	$(BIN)/snapd run

browser:
	@bash scripts/install-browser

# promtool checks a live scrape of /metrics and the sample alerting rules (tests/e2e/test_prometheus.py).
promtool:
	@bash scripts/install-promtool

lint: $(TEST_STAMP)
	$(BIN)/ruff check snapd tests benchmarks
	$(BIN)/ruff format --check snapd tests benchmarks
	$(BIN)/mypy

# systemd-analyze checks the unit file (tests/test_systemd_unit.py); installed when we are root.
systemd-tools:
	@command -v systemd-analyze >/dev/null || { [ "$$(id -u)" = 0 ] \
		&& apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq systemd >/dev/null; } \
		|| echo "systemd-analyze missing and not root: the unit file test is skipped"

test: $(TEST_STAMP) browser promtool systemd-tools lint
	$(BIN)/python -m pytest
	bash scripts/check-deb

# wsn-snapd_VERSION_ARCH.deb (debian/, dh-virtualenv), built in a temporary copy of the tree; as
# root it installs the build tools (debian/control's Build-Depends) when they are missing.
deb:
	bash scripts/build-deb

# Build, install, check and purge the package (as root; `make test` ends with it).
check-deb:
	bash scripts/check-deb

bench: $(TEST_STAMP)
	$(BIN)/pip install --quiet -e '.[bench]'
	$(BIN)/python -m benchmarks

# The long reliability runs (docs/reliability.md): faults, fuzzing, API, load, hardening. The quick
# part runs in `make test` (tests/reliability).
reliability: $(TEST_STAMP)
	$(BIN)/python -m benchmarks.reliability
