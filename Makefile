# One venv, one torch: torch is pinned to the CPU wheel first so that nothing later pulls a CUDA build.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
TORCH  ?= torch==2.13.0

.PHONY: setup train demo test test-all wheel-smoke bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install "$(TORCH)"
	$(PY) -m pip install -e ".[test]"
	touch $@

setup: $(VENV)/.installed

# The main job: the paper's first experiment (straight corridor, Table 1 preset, 15,000
# iterations) on the shipped perception weights; run folder and plots in runs/straight_corridor-<time>.
train: setup
	$(PY) recipes/straight_corridor.py --out runs/straight_corridor-$$(date +%Y%m%d-%H%M%S)

demo: setup
	$(PY) -m torchrl_explore.cli demo --world circular_corridor --out out/demo

test: setup
	$(PY) -m pytest -q

test-all: setup
	$(PY) -m pytest -q -m ""

# The package as a user installs it: a wheel in a fresh venv (CPU torch first, then the wheel with its
# dependencies), used from another folder: shipped perception weights, a shipped policy by name.
wheel-smoke: setup
	PY=$(PY) PYTHON=$(PYTHON) TORCH="$(TORCH)" bash .ci/wheel_smoke.sh

bench: setup
	$(PY) benchmarks/bench_env.py

clean:
	rm -rf $(VENV) out
