# The course's commands. `make lab` opens the course, `make test` runs every check.
# Both create .venv on first use and keep it in step with pyproject.toml.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
INSTALLED := $(VENV)/.installed
LAB_PORT ?= 8888
# Jupyter refuses to run as root unless told; root is usual in containers and CI machines.
LAB_ARGS ?= $(if $(filter 0,$(shell id -u)),--allow-root)

.PHONY: lab test lint format notebooks train doctor benchmark clean

$(INSTALLED): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(INSTALLED)

## Open the course in JupyterLab (notebooks/ and solutions/ in the file browser).
lab: $(INSTALLED)
	$(BIN)/jupyter lab --notebook-dir=. --port=$(LAB_PORT) --ServerApp.open_browser=False $(LAB_ARGS)

## Lint, format check, docstring examples, unit tests, the learning test and every notebook
## (fast mode). pytest collects course_utils/ (its >>> examples), tests/, notebooks/ and
## solutions/, and runs the notebooks with nbval (--nbval-lax, one fresh kernel of this venv
## per notebook): see pyproject.toml.
test: $(INSTALLED)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	COURSE_FAST=1 $(BIN)/python -m pytest

## Re-run every solution notebook in full mode to refresh its stored outputs, then regenerate
## the student notebooks from the solutions. Takes as long as the notebooks take to run.
notebooks: $(INSTALLED)
	for notebook in solutions/*.ipynb; do \
		echo "executing $$notebook"; \
		env -u COURSE_FAST JUPYTER_PREFER_ENV_PATH=1 $(BIN)/jupyter nbconvert --to notebook \
			--execute --inplace --ExecutePreprocessor.timeout=3600 \
			--ExecutePreprocessor.kernel_name=python3 \
			--ExecutePreprocessor.record_timing=False "$$notebook" || exit 1; \
	done
	$(BIN)/python scripts/make_student_notebooks.py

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
