# Everything runs from .venv, created on first use (`make setup` is idempotent).
# The venv's Python: the first of the versions the ROS 2 Jazzy wheels exist for that runs
# here (a pyenv shim of a version not selected is on PATH but does not run);
# `make setup PYTHON=python3.X` picks one.
PYTHON_VERSIONS := 3.13 3.12 3.11 3.10
PYTHON ?= $(shell for v in $(PYTHON_VERSIONS); do python$$v -c '' 2>/dev/null && { echo python$$v; break; }; done)
NO_PYTHON := no CPython 3.13, 3.12, 3.11 or 3.10 on PATH (the ROS 2 Jazzy wheels need one); install one or set PYTHON=python3.X
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.setup-stamp
# The venv is an ament prefix: rclpy finds its RMW and message packages through it.
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export PYTHONDONTWRITEBYTECODE := 1
# ROS 2 discovery stays on this host unless the caller says otherwise (SPEC §9).
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: setup demo test test-faults test-unit test-vcan bench clean

setup: $(STAMP)

# The interpreter is looked for only when the venv has none yet.
$(BIN)/python:
	$(or $(PYTHON),$(error $(NO_PYTHON))) -m venv $(VENV)

# --use-pep517: the pip that a 3.10 venv starts with (23.0) would run `setup.py develop`,
# which gives the ROS layout (setup.py: lib/tsic_ros/NAME) instead of tsic-NAME on PATH.
$(STAMP): requirements.txt setup.py package.xml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation --use-pep517 -e .
	touch $(STAMP)

demo: setup
	$(BIN)/tsic-demo

# The fault scenarios' table first (it fails on a scenario that goes wrong), then pytest.
test: setup test-faults
	$(BIN)/python -m pytest -q test

test-faults: setup
	$(BIN)/python -m tsic_ros.tools.fault_table

bench: setup
	$(BIN)/tsic-bench

clean:
	rm -rf $(VENV) build install log runs .pytest_cache
