# dmdsm workspace. `make demo` and `make test` set up everything they need first.
SHELL := /bin/bash
.DEFAULT_GOAL := help
ROOT := $(abspath .)
VENV := $(ROOT)/.venv
PY := $(VENV)/bin/python
PYTHON ?= $(shell command -v python3.11 || command -v python3)
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
ENV := source $(ROOT)/scripts/env.sh
SRC_FILES := $(shell find src -type f -not -path '*/__pycache__/*' -not -name '*.pyc' 2>/dev/null)
COLCON_CMAKE_ARGS := -DPython3_EXECUTABLE=$(PY) -DCMAKE_PROJECT_INCLUDE=$(ROOT)/cmake/fix_wheel_includes.cmake -DBUILD_TESTING=OFF

.PHONY: help setup build test lint demo bench clean freeze

help:
	@echo "make demo   - set up if needed, run the live graph on the simulated half-filled water bottle"
	@echo "make test   - set up if needed, run every test (colcon test + test/ + ruff)"
	@echo "make setup  - create .venv from requirements.txt and build the workspace (idempotent)"
	@echo "make bench  - benchmarks (not part of make test)"

setup: $(VENV)/.installed install/.built

$(VENV)/.installed: requirements.txt scripts/check_prereqs.sh
	@scripts/check_prereqs.sh
	@test -x $(VENV)/bin/pip || { rm -rf $(VENV) && $(PYTHON) -m venv $(VENV); } \
	  || { rm -rf $(VENV); echo "could not create $(VENV) with $(PYTHON)" >&2; exit 1; }
	$(PY) -m pip install --disable-pip-version-check -q -r requirements.txt
	@touch $@

install/.built: $(VENV)/.installed $(SRC_FILES) cmake/fix_wheel_includes.cmake
	@$(ENV) && colcon build --symlink-install --event-handlers console_cohesion- \
	  --cmake-args $(COLCON_CMAKE_ARGS)
	@touch $@

build: setup

test: setup
	@$(ENV) && scripts/run_tests.sh

lint: setup
	@$(VENV)/bin/ruff check .

demo: setup
	@$(ENV) && scripts/demo.sh

bench: setup
	@$(ENV) && $(PY) bench/run_all.py

freeze:
	$(PY) scripts/freeze.py > requirements.txt

clean:
	rm -rf build install log
