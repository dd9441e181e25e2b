# Two commands set everything up on a fresh machine with Python 3.11: `make test` and `make run`.
VENV   := .venv
BIN    := $(CURDIR)/$(VENV)/bin
STAMP  := $(VENV)/.installed
PYTHON ?= python3.11
export DVC_NO_ANALYTICS := 1
export MUJOCO_GL ?= egl

.PHONY: install test run paper lint clean-venv

install: $(STAMP)

# The venv is rebuilt only when the pinned dependency files change.
$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check -r requirements.lock
	$(BIN)/python -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $(STAMP)

# A test file per worker (its fixtures are built once), on up to 4 cores, one thread each: BLAS and torch
# threads spinning beside another worker cost more than they gain on the tests' small tensors.
test: $(STAMP)
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 \
	  $(BIN)/python -m pytest -q -n auto --maxprocesses 4 --dist loadfile

run: $(STAMP)
	PATH=$(BIN):$$PATH $(BIN)/dvc repro

# The paper grid (paper.yaml): hours; computes only the cells missing from results/paper, on Ray tasks
# (an embedded local instance, or the cluster at RAY_ADDRESS). `rail paper --plan` says what is left.
paper: $(STAMP)
	PATH=$(BIN):$$PATH RAIL_EXECUTOR=$${RAIL_EXECUTOR:-ray} $(BIN)/dvc repro paper/dvc.yaml

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

clean-venv:
	rm -rf $(VENV)
