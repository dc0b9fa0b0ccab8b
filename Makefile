# The README's quick start: `make reproduce` and `make test`. Each sets itself up from nothing.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.aril-installed
export MUJOCO_GL ?= egl
export PYTHONHASHSEED ?= 0

.PHONY: install browser test test-all reproduce lint bench clean

install: $(STAMP) browser

# tests/test_serve.py drives Debian's Chromium (never a downloaded browser build). As root it
# is installed when missing; otherwise this prints the one command to run, and the serve
# tests fail with the same line.
CHROMIUM ?= /usr/bin/chromium
CHROMIUM_INSTALL := apt-get update && apt-get install -y --no-install-recommends chromium
browser:
	@if [ ! -x $(CHROMIUM) ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing Debian's chromium for the browser tests"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive \
	      apt-get install -y -qq --no-install-recommends chromium; \
	  else \
	    echo "aril: the browser tests need Debian's chromium: run  sudo sh -c '$(CHROMIUM_INSTALL)'"; \
	  fi; \
	fi

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	# torch first, pinned: it takes the CPU build on this disk instead of a multi-GB CUDA one.
	# --no-compile: Python compiles what it imports anyway; byte-compiling all of torch and
	# ray up front costs most of a fresh install's time.
	$(BIN)/python -m pip install --quiet --no-compile torch==2.13.0
	$(BIN)/python -m pip install --quiet --no-compile -e ".[dev,ray]"
	# Meta-World's Sawyer tasks: --no-deps, since metaworld 3.1.1 pins mujoco==3.3.0, which
	# aril's mujoco>=3.3.7,<3.9 excludes; it imports and runs on mujoco 3.8.1 (its own
	# dependencies, numpy, scipy, gymnasium and mujoco, are aril's).
	$(BIN)/python -m pip install --quiet --no-compile --no-deps metaworld==3.1.1
	touch $(STAMP)

test: install
	# Two processes (pytest-xdist) on the two cores: the suite is CPU-bound and single-threaded.
	$(BIN)/python -m pytest -m "not slow" -q -n auto --dist worksteal

test-all: install
	$(BIN)/python -m pytest -q

reproduce: install
	$(BIN)/aril reproduce --preset quick --out results/quick

bench: install
	$(BIN)/aril bench

lint: install
	$(BIN)/ruff check src tests examples scripts
	$(BIN)/ruff format --check src tests examples scripts

clean:
	rm -rf $(VENV) results/quick .pytest_cache
