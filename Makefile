# Two entry points, both safe on a fresh machine: `make demo` and `make test`.
# `setup` creates .venv and installs the project; it re-runs only when pyproject.toml changes.
# pip runs without --quiet: a cold install is minutes of downloads, which must not look like a hang.
# The editable install is setuptools' compat mode (a path in a .pth file): its default
# mode imports a finder in every Python process, 20-50 ms of each command's start.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.placematch-installed

# The optional [rl] extra (stable-baselines3, torch) lives in its own venv, never in .venv:
# torch from the default index brings ~6 GB of CUDA libraries. torch is installed first,
# as TORCH (a requirement) from TORCH_INDEX (pip options): point them at a CPU-only wheel
# index or a local wheel (e.g. TORCH='torch==2.13.0') to avoid the CUDA build.
# `make test-rl` runs the rl-marked tests.
RL_VENV ?= .venv-rl
RL_BIN := $(RL_VENV)/bin
RL_STAMP := $(RL_VENV)/.placematch-installed
TORCH_INDEX ?=
TORCH ?= torch>=2.2,<3

.PHONY: setup setup-rl demo test test-rl bench

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup_system.sh Makefile
	bash scripts/setup_system.sh
	$(PYTHON) -m venv $(VENV)
	@echo "setup: installing placematch and its dependencies into $(VENV) (a few minutes on a fresh machine; pip shows its progress)"
	$(BIN)/python -m pip install --progress-bar on --upgrade pip
	$(BIN)/python -m pip install --progress-bar on -e '.[test]' --config-settings editable_mode=compat
	touch $(STAMP)

demo: setup
	$(BIN)/placematch demo

test: setup
	$(BIN)/python -m pytest -n 2 --dist loadfile

setup-rl: $(RL_STAMP)

$(RL_STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv $(RL_VENV)
	@echo "setup-rl: installing torch and stable-baselines3 into $(RL_VENV) (large downloads; pip shows its progress)"
	$(RL_BIN)/python -m pip install --progress-bar on --upgrade pip
	$(RL_BIN)/python -m pip install --progress-bar on $(TORCH_INDEX) '$(TORCH)'
	$(RL_BIN)/python -m pip install --progress-bar on -e '.[test,rl]' --config-settings editable_mode=compat
	touch $(RL_STAMP)

test-rl: setup-rl
	$(RL_BIN)/python -m pytest -m rl -q

bench: setup
	$(BIN)/python scripts/bench_aligner.py
	$(BIN)/python scripts/bench_render.py
