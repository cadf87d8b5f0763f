# fittsctl: `make run` (set-up plus the main job) and `make test` (set-up plus the tests).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.installed-docs
PIP := $(BIN)/python -m pip install --progress-bar off --disable-pip-version-check

.PHONY: setup run test test-biorbd benchmark docs docs-check reproduce clean

$(STAMP): pyproject.toml
	@echo "set-up: the virtual environment $(VENV) (created if missing)"
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@echo "set-up: installing fittsctl and its dependencies into $(VENV) (CasADi, numpy, h5py, matplotlib, ...; a few minutes the first time)"
	$(PIP) --upgrade pip
	$(PIP) -e ".[test]"
	touch $(STAMP)
	@echo "set-up: done"

$(DOCS_STAMP): $(STAMP)
	@echo "set-up: installing the documentation tools (MkDocs, mkdocs-material, mkdocstrings)"
	$(PIP) -e ".[test,docs]"
	touch $(DOCS_STAMP)

setup: $(STAMP)

# The paper's experiment: 128 plans and 384 MPC reaches (resumable: an interrupted run continues),
# then the figures and the Fitts fit, whose last lines are the verdict on Fitts' law per mode. Exit code 3 of the
# sweep means some trial failed; it is recorded, so fit anyway.
run: setup
	$(BIN)/fittsctl sweep configs/fitts.yaml --out runs/fitts || test $$? -eq 3
	$(BIN)/fittsctl plot runs/fitts --out runs/fitts/figures
	$(BIN)/fittsctl fit runs/fitts --out runs/fitts/fit.json --csv runs/fitts/fit-trials.csv
	@echo "results: runs/fitts/ (trials/, index.csv, fit.json, fit-trials.csv, figures/); layout: docs/FORMAT.md"

test: setup
	$(BIN)/python -m pytest

# The .bioMod import (fittsctl model import-biomod) in a second environment with the biorbd extra, which pins casadi
# exactly (3.8.1), so that the main environment keeps the casadi that `pip install .` gives.
BIORBD_VENV := .venv-biorbd
BIORBD_STAMP := $(BIORBD_VENV)/.installed
$(BIORBD_STAMP): pyproject.toml
	@echo "set-up: the biorbd environment $(BIORBD_VENV) (fittsctl with the biorbd extra: biorbd-casadi, casadi 3.8.1)"
	test -x $(BIORBD_VENV)/bin/python || $(PYTHON) -m venv $(BIORBD_VENV)
	$(BIORBD_VENV)/bin/python -m pip install --progress-bar off --disable-pip-version-check --upgrade pip
	$(BIORBD_VENV)/bin/python -m pip install --progress-bar off --disable-pip-version-check -e ".[test,biorbd]"
	touch $(BIORBD_STAMP)

test-biorbd: $(BIORBD_STAMP)
	$(BIORBD_VENV)/bin/python -m pytest tests/test_biomod.py tests/test_model_folder.py

# Each benchmark checks its targets and writes benchmarks/results/NAME.json; all eight run, then it fails if one failed.
# The compile benchmark runs first: it compiles the NLPs the others use (their build times are those of a warm cache).
benchmark: setup
	status=0; \
	for name in compile plan mpc sweep check_noise feedback planning sensing models; do $(BIN)/python benchmarks/$${name}_benchmark.py || status=1; done; \
	exit $$status

# The generated pages (docs/CONFIG.md from the config docstrings, docs/CLI.md from the CLI), then the site
# into site/ (strict: a broken link, a missing page or an anchor that does not exist fails the build).
docs: $(DOCS_STAMP)
	$(BIN)/python -m fittsctl.cli.config_reference
	$(BIN)/python -m fittsctl.cli.reference
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

# CI: the same site, but the generated pages are checked against the code instead of rewritten (exit 1 if stale).
docs-check: $(DOCS_STAMP)
	$(BIN)/python -m fittsctl.cli.config_reference --check
	$(BIN)/python -m fittsctl.cli.reference --check
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

# The full reproduction report (the paper's sweep, the width, feedback, planning and sensing experiments; about 35 minutes on 2 cores): starts
# from an empty runs/reproduce/ so that the stage times in docs/REPRODUCTION.md are those of a whole run. Not part of CI.
reproduce: setup
	rm -rf runs/reproduce
	$(BIN)/fittsctl reproduce configs/fitts.yaml --task configs/reach.yaml --width configs/fitts-width.yaml --feedback configs/fitts-feedback.yaml \
		--planning configs/fitts-planning.yaml --sensing configs/fitts-sensing.yaml --sensing-task configs/reach-sensing.yaml \
		--out runs/reproduce --report docs/REPRODUCTION.md

clean:
	rm -rf $(VENV) $(BIORBD_VENV) build site *.egg-info .pytest_cache
