# Two commands: `make serve` and `make test`. Each builds .venv on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
# The console page's lint, type check and Node tests (package.json); the page itself has no build step.
NODE_STAMP := node_modules/.installed-stamp

.PHONY: serve test checks test-unit test-integration test-browser lint typecheck bench browser-deps clean

# The development venv is filled by uv (from PyPI, into the venv itself): the same releases pip resolves,
# in a quarter of the time (10 s against 40 s on a fresh clone here). Users install with pip, and
# tests/test_wheel.py installs the wheel with pip as they would. uv, unlike pip, leaves the installed
# modules uncompiled unless asked; where PYTHONDONTWRITEBYTECODE is set (as on this machine) nothing
# caches them later either, and every Python process the suite starts compiled fastapi, numpy, viser
# and the rest from source again: 1.3 s of CPU more per start of `milr serve` (2.6 s against 1.3 s).
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check uv
	$(BIN)/uv pip install --quiet --compile-bytecode --python $(BIN)/python -e '.[test,sim,cluster]'
	@touch $(STAMP)

$(NODE_STAMP): package.json package-lock.json
	npm ci --no-audit --no-fund
	@touch $(NODE_STAMP)

serve: $(STAMP)
	$(BIN)/milr serve $(ARGS)

# Browser end-to-end tests need Debian's chromium; install it when missing.
browser-deps:
	@bash scripts/ensure-chromium.sh

# Every tier at once on parallel workers (the browser tests share one of them; see tests/conftest.py),
# with the static checks beside them at a lower priority (scripts/test-all.sh).
WORKERS ?= 2

# The suite writes bytecode caches (gitignored) even where PYTHONDONTWRITEBYTECODE is set: it starts
# hundreds of Python processes (consoles, emulators, scene processes, CLIs, pool workers), and without
# the caches each one compiles the project's modules again, and each pytest worker rewrites every test
# module's asserts again. The same for each tier run alone.
test test-unit test-integration test-browser: export PYTHONDONTWRITEBYTECODE :=

test: $(STAMP) $(NODE_STAMP) browser-deps
	@bash scripts/test-all.sh $(BIN)/python $(WORKERS) $(PYTEST_ARGS)

# The linters, the type checks and the page's Node tests.
checks: lint typecheck
	node --test tests/web/

# One tier alone: unit (no wire, server or browser; under 90 s), integration, browser.
test-unit: $(STAMP)
	$(BIN)/python -m pytest -m unit $(PYTEST_ARGS)

test-integration: $(STAMP)
	$(BIN)/python -m pytest -m integration -n $(WORKERS) $(PYTEST_ARGS)

test-browser: $(STAMP) browser-deps
	$(BIN)/python -m pytest -m browser $(PYTEST_ARGS)

lint: $(STAMP) $(NODE_STAMP)
	$(BIN)/ruff check .
	npx eslint web tests/web

# mypy, the page's JavaScript against web/state.d.ts, and that file against the State dataclasses.
typecheck: $(STAMP) $(NODE_STAMP)
	$(BIN)/mypy
	npx tsc -p .
	$(BIN)/python -m server.core.state_ts --check

bench: $(STAMP)
	@for b in tests/benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) node_modules .pytest_cache .ruff_cache .mypy_cache .hypothesis
