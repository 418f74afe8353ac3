# The two commands of the README: `make demo` and `make test`. Both create .venv when it is missing
# and install the tested set of dependencies pinned in constraints.txt (README: Dependencies).
SHELL := bash
.SHELLFLAGS := -eo pipefail -c
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Empty for the newest releases (test-latest); the tested set otherwise.
CONSTRAINTS ?= constraints.txt
PIN := $(if $(CONSTRAINTS),-c $(CONSTRAINTS),--upgrade --upgrade-strategy eager)
# pip's own output is a screenful of index warnings; the install prints one line per package it
# collects and keeps pip's full output in the venv for a failure.
PIP_LOG := $(VENV)/pip.log
PIP_PROGRESS := awk '/^Collecting /{n++; sub(/[<>=!~;[].*/, "", $$2); printf "flowodom: install: %d %s\n", n, $$2; fflush()} \
	/^Installing collected packages/{print "flowodom: install: unpacking them (about a minute)"; fflush()}'
# --no-compile: pip would byte-compile every module of every package (75 of the install's 122 s
# here); Python compiles the few a command imports the first time it imports them.
PIP := $(BIN)/python -m pip install --no-input --progress-bar off --no-compile $(PIN)

.PHONY: demo test test-latest lint bench lock clean

# The package is built without isolation so that its build tools are the pinned ones too.
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@echo "flowodom: install: $(if $(CONSTRAINTS),the tested set ($$(grep -c '==' $(CONSTRAINTS)) packages in $(CONSTRAINTS)),the newest releases) into $(VENV)"
	@if ! { $(PIP) pip setuptools wheel && $(PIP) --no-build-isolation -e ".[test]"; } 2>&1 \
		| tee $(PIP_LOG) | $(PIP_PROGRESS); then \
		tail -n 20 $(PIP_LOG); echo "flowodom: install failed (pip's output: $(PIP_LOG))"; exit 1; fi
	touch $(STAMP)

# Compiling the estimator (numba caches it; a third of a second once cached) before the first
# command, so that the test workers do not compile it side by side (a wheel's build does the
# same: setup.py).
COMPILE := $(BIN)/python -m flowodom.precompile

demo: $(STAMP)
	$(COMPILE)
	$(BIN)/flowodom demo -o demo-out

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/mypy src
	$(BIN)/lint-imports --no-cache

# The linters run on one core while the estimator compiles on the other.
# A background job ignores Ctrl-C in a script's shell: the trap stops it with the linters.
test: $(STAMP)
	$(COMPILE) & compiling=$$!; \
	trap 'kill $$compiling 2>/dev/null' EXIT INT TERM; \
	$(MAKE) --no-print-directory lint; \
	wait $$compiling; trap - EXIT
	$(BIN)/python -m pytest -n 2 --dist loadgroup tests

# The same suite on the newest releases of every dependency, in its own environment and numba
# cache: run it before `make lock`, and when a dependency announces a release.
test-latest:
	rm -f .venv-latest/.installed
	NUMBA_CACHE_DIR=$(abspath .venv-latest)/numba-cache $(MAKE) test VENV=.venv-latest CONSTRAINTS=

# Refresh the tested set: the newest releases that the ranges in pyproject.toml admit, frozen.
# Run `make test-latest` first; commit constraints.txt with the run that passed on it.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install -q --upgrade pip setuptools wheel
	.venv-lock/bin/python -m pip install -q -e ".[test,bench]"
	{ echo "# The tested set (make lock, $$(date -u +%F), Python $$(.venv-lock/bin/python -V | cut -d' ' -f2))."; \
	  echo "# pyproject.toml keeps the ranges; make installs exactly these."; \
	  .venv-lock/bin/python -m pip freeze --all --exclude-editable | LC_ALL=C sort -f; } >constraints.txt
	rm -rf .venv-lock

bench: $(STAMP)
	$(PIP) -q -e ".[bench]"
	$(BIN)/python benchmarks/run.py

clean:
	rm -rf $(VENV) .venv-latest .venv-lock demo-out
