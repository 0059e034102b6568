# The course's commands. `make lab` opens the course, `make test` runs every check.
# Both create .venv on first use and keep it in step with pyproject.toml.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
INSTALLED := $(VENV)/.installed
LAB_PORT ?= 8888

WHEELHOUSE ?= wheelhouse
# The fresh venv `make test-offline` installs into from the wheelhouse (removed afterwards).
OFFLINE_VENV ?= /tmp/rllib-course-offline-venv
# As root (CI), the offline install runs in a network namespace of its own: no network at all.
NO_NETWORK ?= $(if $(filter 0,$(shell id -u)),unshare --net)

.PHONY: lab test test-browser wheelhouse install-offline test-offline lint format notebooks \
	train doctor benchmark clean site

$(INSTALLED): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(INSTALLED)

## Open the course in JupyterLab (notebooks/ and solutions/ in the file browser); the command
## line's `lab` adds --allow-root when run as root (containers, CI).
lab: $(INSTALLED)
	$(BIN)/python -m course_utils lab --port $(LAB_PORT)

## Lint, format check, docstring examples, unit tests, the learning test and every notebook
## (fast mode). pytest collects course_utils/ (its >>> examples), tests/, notebooks/ and
## solutions/, and runs the notebooks with nbval (--nbval-lax, one fresh kernel of this venv
## per notebook): see pyproject.toml. The command line's `test` runs ruff check, ruff format
## --check, then pytest with COURSE_FAST=1 in three pytest-xdist workers, each given whole files
## (a notebook's cells stay in one kernel), the learning tests' files first.
test: $(INSTALLED)
	$(BIN)/python -m course_utils test

## The course in a real browser: JupyterLab on a copy of the course, every student notebook
## run with "Restart Kernel and Run All Cells" (fast mode) in headless Chromium (Debian's
## `chromium`, never a download; CHROMIUM=path for another), one solution checked as stored.
## Screenshots and report.txt in runs/browser/<timestamp>/. Not part of `make test`.
test-browser: $(INSTALLED)
	$(BIN)/python -m pytest browser_tests -p no:cacheprovider -v -s

## The course as a static website in site/ (ignored by git; open site/index.html): the README,
## INSTRUCTORS.md and a page per solution notebook with its stored outputs (nothing is run),
## its student notebook to download and how to run it. Sphinx with myst-nb and
## sphinx-book-theme (pinned in the dev extra) from site_src/conf.py; every warning is an
## error, and as root (CI) it builds in a network namespace of its own: no network at all. It
## is built in build/ and moved to site/, as myst-nb writes files beside its output folder.
site: $(INSTALLED)
	rm -rf site build/site build/site_doctrees build/jupyter_execute
	$(NO_NETWORK) $(BIN)/python -m sphinx -b html -W --keep-going -q -c site_src \
		-d build/site_doctrees . build/site
	mv build/site site

## Every pinned package as a wheel in wheelhouse/ (plus the build backend, so that the course
## itself installs offline too). pip reuses its cache and skips wheels already there.
wheelhouse: $(WHEELHOUSE)/.complete

$(WHEELHOUSE)/.complete: pyproject.toml $(INSTALLED)
	$(BIN)/python -m pip download --quiet --dest $(WHEELHOUSE) ".[dev]" \
		$$($(BIN)/python -c "import tomllib; print(*tomllib.load(open('pyproject.toml', 'rb'))['build-system']['requires'])")
	touch $@

## Create .venv from wheelhouse/ with no network (copy the course folder with its wheelhouse
## to a machine of the same platform first).
install-offline:
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --no-index --find-links $(WHEELHOUSE) -e ".[dev]"
	touch $(INSTALLED)

## CI's check of the offline install: a fresh venv installed from the wheelhouse with no index,
## no pip configuration and (as root) no network, then the course's stack imported from it.
test-offline: wheelhouse
	rm -rf $(OFFLINE_VENV)
	$(PYTHON) -m venv $(OFFLINE_VENV)
	env -u PIP_FIND_LINKS -u PIP_INDEX_URL -u PIP_EXTRA_INDEX_URL -u PIP_CONSTRAINT \
		PIP_CONFIG_FILE=/dev/null $(NO_NETWORK) $(OFFLINE_VENV)/bin/python -m pip install \
		--quiet --no-index --find-links $(WHEELHOUSE) -e ".[dev]"
	cd /tmp && $(OFFLINE_VENV)/bin/python -c "import ray, torch, gymnasium, course_utils; \
		from course_utils.training import build_module, DQNSettings; build_module(DQNSettings()); \
		print('offline venv:', 'ray', ray.__version__, 'torch', torch.__version__, \
		'gymnasium', gymnasium.__version__, 'course_utils from', course_utils.__file__)"
	rm -rf $(OFFLINE_VENV)

## Re-run every solution notebook in full mode to refresh its stored outputs (recording each
## run's wall time in benchmarks/notebook_compute.json), write the learner times the method
## gives into the notebooks, the README and INSTRUCTORS.md (scripts/notebook_times.py), then
## regenerate the student notebooks from the solutions. Takes as long as the notebooks take.
notebooks: $(INSTALLED)
	$(BIN)/python scripts/notebook_times.py run solutions/*.ipynb
	$(BIN)/python scripts/notebook_times.py update
	$(BIN)/python scripts/make_student_notebooks.py

## Reformat code and notebooks in place.
format: $(INSTALLED)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

## Train with the course defaults into runs/latest (checkpoint, policy.pt, curve, GIF).
## A second run refuses to replace the first: `make train TRAIN_ARGS=--overwrite`.
train: $(INSTALLED)
	$(BIN)/python -m course_utils train --out runs/latest $(TRAIN_ARGS)

## Check this machine for the course: versions, Ray, a forward pass, rendering.
doctor: $(INSTALLED)
	$(BIN)/python -m course_utils doctor

## Time to solve the dict CartPole for each configuration and seed (see README, Performance).
benchmark: $(INSTALLED)
	$(BIN)/python benchmarks/time_to_solve.py

clean:
	rm -rf $(VENV) runs .pytest_cache
