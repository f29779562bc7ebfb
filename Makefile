# One entry point for setting up, testing and running; every target installs what it needs.
# On a fresh Debian machine, as root: `make test` creates the venv, installs the package with
# its dev tools from PyPI, installs Debian's chromium if missing, then runs ruff, pyright, pytest.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CHROMIUM := /usr/bin/chromium
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

# Playwright drives Debian's Chromium (tests/browser_util.py); it must never fetch its own.
export PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD := 1

.PHONY: setup test lint serve bench reproduce study chromium

$(STAMP): pyproject.toml
	@$(PY) -c 'import sys; assert sys.version_info >= (3, 11), f"need Python >= 3.11, $(PY) is {sys.version.split()[0]}"'
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

# Debian's Chromium for the browser tests (with its recommends: fonts, Mesa, as tested here).
chromium:
	@test -x $(CHROMIUM) || { \
	  echo "installing Debian's chromium"; \
	  $(SUDO) apt-get update -qq && \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }
	@test -x $(CHROMIUM) || { echo "$(CHROMIUM) still missing"; exit 1; }

lint: setup
	$(BIN)/ruff check .
	$(BIN)/pyright

# pytest's exit code 5 (no tests collected) fails this target like any other failure.
test: setup chromium lint
	$(BIN)/pytest -q

serve: setup
	$(BIN)/tsdob serve

bench: setup
	$(BIN)/tsdob bench

reproduce: setup
	$(BIN)/tsdob experiment regulation --out out/regulation --force
	$(BIN)/tsdob experiment reaching --out out/reaching --force

# The fair comparison across the workspace (studies/fair.toml, 9600 runs; 7.8 min with
# STUDY_WORKERS=2 on 2 cores) and the README's study tables printed from
# out/study/fair/summary.json (scripts/fair_tables.py); the friction split
# (studies/friction.toml, 1200 runs, 30 s); reaching across the workspace
# (studies/reaching.toml, 1600 runs of 1.5 s, 2.7 min) and its tables (scripts/reaching_tables.py;
# docs/REPRODUCTION.md, "Reaching across the workspace").
STUDY_WORKERS ?= 2
study: setup
	rm -rf out/study/fair out/study/friction out/study/reaching
	$(BIN)/tsdob study studies/fair.toml --workers $(STUDY_WORKERS) --out out/study/fair
	$(BIN)/python scripts/fair_tables.py out/study/fair
	$(BIN)/tsdob study studies/friction.toml --workers $(STUDY_WORKERS) --out out/study/friction
	$(BIN)/tsdob study studies/reaching.toml --workers $(STUDY_WORKERS) --out out/study/reaching
	$(BIN)/python scripts/reaching_tables.py out/study/reaching
