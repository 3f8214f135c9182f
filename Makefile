# Front door for a fresh clone. `make demo` and `make test` create the virtual environment
# themselves and are idempotent (the install step reruns only when pyproject.toml changes).
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.tdcr-installed
# DDS stays on loopback: never let discovery multicast leave this machine.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: setup demo test bench clean-venv

setup: $(STAMP)

$(STAMP): pyproject.toml setup.py
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	@# torch first: 2.13.0 is a CPU wheel on this machine's disk; other specs pull GBs of CUDA wheels.
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e ".[test]"
	@touch $(STAMP)

demo: setup
	$(BIN)/tdcr demo

# Timing-sensitive end-to-end tests (real processes, DDS, 120-240 Hz streams on 2 cores) are retried up
# to twice on failure; a real failure fails all three runs. pytest's summary lists every rerun.
test: setup
	$(BIN)/python -m pytest -q --reruns 2 --reruns-delay 2 test

bench: setup
	$(BIN)/python bench/run_all.py

clean-venv:
	rm -rf $(VENV)
