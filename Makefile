# Two commands set everything up on a fresh machine with Python 3.11: `make test` and `make run`.
VENV   := .venv
BIN    := $(CURDIR)/$(VENV)/bin
STAMP  := $(VENV)/.installed
PYTHON ?= python3.11
export DVC_NO_ANALYTICS := 1
export MUJOCO_GL ?= egl

.PHONY: install test run lint clean-venv

install: $(STAMP)

# The venv is rebuilt only when the pinned dependency files change.
$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check -r requirements.lock
	$(BIN)/python -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

run: $(STAMP)
	PATH=$(BIN):$$PATH $(BIN)/dvc repro

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

clean-venv:
	rm -rf $(VENV)
