# The course's commands. `make lab` opens the course, `make test` runs every check.
# Both create .venv on first use and keep it in step with pyproject.toml.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
INSTALLED := $(VENV)/.installed
LAB_PORT ?= 8888

.PHONY: lab test lint format train doctor benchmark clean

$(INSTALLED): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(INSTALLED)

## Open the course in JupyterLab (notebooks/ and solutions/ in the file browser).
lab: $(INSTALLED)
	$(BIN)/jupyter lab --notebook-dir=. --port=$(LAB_PORT) --ServerApp.open_browser=False

## Lint, format check, unit tests, the learning test and every notebook (fast mode).
test: $(INSTALLED)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	COURSE_FAST=1 $(BIN)/python -m pytest

## Reformat code and notebooks in place.
format: $(INSTALLED)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

## Train with the course defaults into runs/latest (checkpoint, policy.pt, curve, GIF).
train: $(INSTALLED)
	$(BIN)/python -m course_utils train --out runs/latest

## Check this machine for the course: versions, Ray, a forward pass, rendering.
doctor: $(INSTALLED)
	$(BIN)/python -m course_utils doctor

## Time to solve the dict CartPole for each configuration and seed (see README, Performance).
benchmark: $(INSTALLED)
	$(BIN)/python benchmarks/time_to_solve.py

clean:
	rm -rf $(VENV) runs .pytest_cache
