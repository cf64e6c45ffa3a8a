# Two commands do all the set-up on a fresh machine (Debian/Ubuntu, root or sudo, PyPI reachable):
#   make quickstart   the main job, offline, on an embedded default
#   make test         every test
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# Torch first and pinned: this machine kind keeps the CPU wheel on disk; an unpinned torch pulls a CUDA build.
TORCH  ?= torch==2.13.0
# Headless MuJoCo rendering (EGL, with OSMesa as the fallback).
GL_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libosmesa6
export MUJOCO_GL ?= egl

.PHONY: help setup system-deps test test-fast quickstart lint format bench clean

help:
	@echo "make quickstart | make test | make test-fast | make lint | make bench | make clean"

system-deps:
	@missing=""; for p in $(GL_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then SUDO=""; elif command -v sudo >/dev/null; then SUDO="sudo"; else \
	    echo "missing Debian packages:$$missing; install them as root: apt-get install -y$$missing"; exit 1; fi; \
	  echo "installing headless GL packages:$$missing"; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $$missing; \
	fi

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade "pip>=24"
	$(BIN)/python -m pip install --quiet "$(TORCH)"
	$(BIN)/python -m pip install --quiet -e ".[all,test]"
	@touch $(STAMP)

setup: system-deps $(STAMP)

# tests/wrappers and tests/sb3 run in their own pytest processes: after the demo, BC and SB3 tests in one process,
# gymnasium's OffScreenViewer (the wrapper tests' InvertedPendulum) returned stale frames (a GL-context interplay
# under investigation; spark-gym's own envs render through mujoco.Renderer and are unaffected).
# The main process runs on 2 pytest-xdist workers (a test file stays on one worker: its module fixtures are built
# once); tests/conftest.py gives each worker its share of the cores' torch threads.
test: setup
	$(BIN)/python -m pytest -n 2 --dist loadfile --ignore=tests/sb3 --ignore=tests/wrappers
	$(BIN)/python -m pytest tests/sb3
	$(BIN)/python -m pytest tests/wrappers

test-fast: setup
	$(BIN)/python -m pytest -m "not slow" --ignore=tests/sb3 --ignore=tests/wrappers
	$(BIN)/python -m pytest -m "not slow" tests/sb3
	$(BIN)/python -m pytest -m "not slow" tests/wrappers

quickstart: setup
	$(BIN)/spark-gym quickstart

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: setup
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

bench: setup
	$(BIN)/python benchmarks/wrapper_overhead.py

clean:
	rm -rf $(VENV) build dist *.egg-info .pytest_cache .ruff_cache runs
