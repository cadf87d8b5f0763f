# fittsctl: `make run` (set-up plus the main job) and `make test` (set-up plus the tests).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup run test benchmark clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

setup: $(STAMP)

run: setup
	$(BIN)/fittsctl plan configs/reach.yaml --out runs/reach --force
	$(BIN)/fittsctl mpc configs/reach.yaml --out runs/reach-mpc --force
	@echo "results: runs/reach/result.h5 (plan), runs/reach-mpc/ (mpc: summary.json, repeat-*/result.h5); layout: docs/FORMAT.md"

test: setup
	$(BIN)/python -m pytest

benchmark: setup
	$(BIN)/python benchmarks/plan_benchmark.py
	$(BIN)/python benchmarks/mpc_benchmark.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
