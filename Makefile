# The README's quick start: `make reproduce` and `make test`. Each sets itself up from nothing.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.aril-installed
export MUJOCO_GL ?= egl
export PYTHONHASHSEED ?= 0

.PHONY: install browser test test-all reproduce lint bench docs clean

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
	# --no-compile here, then one parallel byte-compile of the whole environment below.
	$(BIN)/python -m pip install --quiet --no-compile torch==2.13.0
	$(BIN)/python -m pip install --quiet --no-compile -e ".[dev,ray]"
	# Meta-World's Sawyer tasks: --no-deps, since metaworld 3.1.1 pins mujoco==3.3.0, which
	# aril's mujoco>=3.3.7,<3.9 excludes; it imports and runs on mujoco 3.8.1 (its own
	# dependencies, numpy, scipy, gymnasium and mujoco, are aril's).
	$(BIN)/python -m pip install --quiet --no-compile --no-deps metaworld==3.1.1
	# robosuite 1.5.2's Panda tasks: --no-deps too, since its dependencies pull mink==0.0.5,
	# which forces numpy 1.26; it runs on aril's numpy 2 and mujoco 3.8.1 with these of its
	# own (scipy and Pillow are aril's already).
	$(BIN)/python -m pip install --quiet --no-compile --no-deps robosuite==1.5.2
	$(BIN)/python -m pip install --quiet --no-compile ".[robosuite]"
	# Byte-compile once (30-60 s on 2 cores). Python compiles what it imports anyway, but with
	# PYTHONDONTWRITEBYTECODE set, as on this machine, it writes nothing and compiles it all
	# again in every process: `import torch` then takes ~5 s instead of ~2, in every test,
	# CLI and job worker. A file or two written for a newer Python fails to compile
	# (torch/testing); that is harmless, so its error is ignored.
	env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m compileall -q -j 0 \
	  "$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')" > /dev/null || true
	# robosuite's numba kernels compile on its first step (~10-15 s); once here, the cache
	# lands in site-packages and every later process loads it.
	MUJOCO_GL=egl $(BIN)/python -m aril.tasks.robosuite.overhead rs_lift --episodes 1 --steps 1 --repeats 1 > /dev/null
	touch $(STAMP)

test: install
	# Two processes (pytest-xdist) on the two cores: the suite is CPU-bound and single-threaded.
	$(BIN)/python -m pytest -m "not slow" -q -n auto --dist worksteal

test-all: install
	$(BIN)/python -m pytest -q

# The paper's experiments and the gates at the quick sizes, then the gate benchmark's
# learning curves at theirs (PL and the default gate on one robosuite task), into the same
# records and report.
reproduce: install
	$(BIN)/aril reproduce --preset quick --out results/quick
	$(BIN)/aril curves --preset quick --out results/quick --report

bench: install
	$(BIN)/aril bench

# The documentation site (mkdocs.yml): the docs extra into the venv, then a strict build into
# site/, which fails on a broken link, anchor or cross-reference and on an aril name that names
# nothing (docs/hooks/aril_docs.py).
docs: install
	$(BIN)/python -m pip install --quiet -e ".[docs]"
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

lint: install
	$(BIN)/ruff check src tests examples scripts
	$(BIN)/ruff format --check src tests examples scripts

clean:
	rm -rf $(VENV) results/quick .pytest_cache
