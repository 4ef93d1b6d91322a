# hev_ems: `make demo` and `make test` set everything up on a fresh machine.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.hev_ems-installed
ARGS ?=

# DDS stays on this machine, and parallel runs do not cross-talk (override by setting them).
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_DOMAIN_ID ?= $(shell echo $$(( $$$$ % 100 + 1 )))
export AMENT_PREFIX_PATH ?= $(abspath $(VENV))
export MPLBACKEND ?= Agg
export PYTHONHASHSEED ?= 0

.PHONY: venv test demo bench lint typecheck bags clean

venv: $(STAMP)

# This machine's pip configuration names local index folders that may not exist; pip warns
# about each of them for every package. Those lines are dropped; pip's status is kept.
PIP_QUIET := 2>&1 | { grep -v 'is ignored: it is neither a file nor a directory' || true; }; \
	test $${PIPESTATUS[0]} -eq 0

$(STAMP): requirements.txt requirements-lock.txt setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check \
	    -r requirements.txt -c requirements-lock.txt $(PIP_QUIET)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps \
	    --no-build-isolation -e . $(PIP_QUIET)
	touch $(STAMP)

lint: venv
	$(BIN)/ruff check hev_ems test bench setup.py
	$(BIN)/mypy

typecheck: lint

test: venv lint
	$(BIN)/python -m pytest $(ARGS)

demo: venv
	$(BIN)/hev-ems demo --bag demo-output/nedc-demo.mcap --overwrite --out demo-output $(ARGS)

bench: venv
	$(BIN)/python bench/run.py $(ARGS)

bags: venv
	$(BIN)/hev-ems bags regenerate bags/

clean:
	rm -rf $(VENV) build install log demo-output .pytest_cache .mypy_cache .ruff_cache
