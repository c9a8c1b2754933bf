# Fresh-machine entry points. `make demo` sets up and runs the main job, `make test` sets up and
# runs the test suite. torch 2.13.0 is installed first: it is the CPU build on this machine's disk,
# and any other torch request would pull a multi-GB CUDA build (see README).
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: setup demo expert-demo test docs wheel-test bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --upgrade --quiet pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[all,dev]"
	touch $(STAMP)

# The main job: the benchmark harness's quick profile on the shipped checkpoints (Table 1,
# failure breakdown, plots), then the shipped learned policy through a full 3-object sequence
# on video with that sequence's 20-seed success rate. Outputs in runs/quick/.
demo: setup
	$(PY) -m benchmarks.tables --out runs/quick
	$(PY) -m benchmarks.sequence_video --out runs/quick

# The expert (privileged) through a 3-object sequence -> sequence.mp4.
expert-demo: setup
	$(PY) -m seqgrasp_env.expert.demo

# Lint and format (ruff), the layer contract (import-linter), then the test suite.
test: setup
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports
	$(PY) -m pytest -q -n 2 tests

# The documentation site (mkdocs.yml, docs/): mkdocs build --strict into site/ (ignored), so a
# broken link, a docstring warning or a missing generated results file (results/v1/tables/)
# fails the build. NO_MKDOCS_2_WARNING: silence mkdocs-material's banner about its successor.
docs: setup
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir site

# The release as a pip user installs it: both wheels built, installed into a fresh venv (torch
# 2.13.0 first) and run from outside the repository (scripts/wheel_test.sh; ~10 min on 2 cores).
wheel-test: setup
	PYTHON=$(abspath $(PY)) bash scripts/wheel_test.sh

bench: setup
	$(PY) -m benchmarks.speed.env_speed

clean:
	rm -rf $(VENV) *.egg-info site dist packages/seqgrasp-checkpoints/dist
