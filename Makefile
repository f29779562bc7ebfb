# One entry point for setting up, testing and running; every target installs what it needs.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup test lint serve bench reproduce chromium

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

# Debian's Chromium for the browser tests (Playwright drives it; it downloads no browser).
chromium:
	@command -v chromium >/dev/null 2>&1 || { \
	  echo "installing Debian's chromium (needs root)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }

lint: setup
	$(BIN)/ruff check .
	$(BIN)/pyright

test: setup chromium lint
	$(BIN)/pytest -q

serve: setup
	$(BIN)/tsdob serve

bench: setup
	$(BIN)/tsdob bench

reproduce: setup
	$(BIN)/tsdob experiment regulation --out out/regulation
	$(BIN)/tsdob experiment reaching --out out/reaching
