# Everything runs from .venv, created on first use (`make setup` is idempotent).
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.setup-stamp
# The venv is an ament prefix: rclpy finds its RMW and message packages through it.
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export PYTHONDONTWRITEBYTECODE := 1
# ROS 2 discovery stays on this host unless the caller says otherwise (SPEC §9).
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: setup demo test test-unit test-vcan bench clean

setup: $(STAMP)

$(STAMP): requirements.txt setup.py package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: setup
	$(BIN)/tsic-demo

test: setup
	$(BIN)/python -m pytest -q test

bench: setup
	$(BIN)/tsic-bench

clean:
	rm -rf $(VENV) build install log runs .pytest_cache
