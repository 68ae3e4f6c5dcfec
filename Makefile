# Two commands: `make demo` (install + run the main job on a default scenario)
# and `make test` (lint + the whole test suite). Both create .venv on first use.
# `make test-extras` runs the tests of the stacks that cannot share .venv in venvs of
# their own: BenchMARL (it pins torchrl 0.10-0.11) in .venv-benchmarl, AgileRL (it needs
# a packaging that cflib refuses, so the package goes in without its core dependencies
# and with those the environment needs) in .venv-agilerl.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

BM_VENV := .venv-benchmarl
BM_STAMP := $(BM_VENV)/.installed
# torch stays the main venv's; torchvision (a BenchMARL dependency) must match it
BM_CONSTRAINTS := $(BM_VENV)/constraints.txt

AG_VENV := .venv-agilerl
AG_STAMP := $(AG_VENV)/.installed
AG_CONSTRAINTS := $(AG_VENV)/constraints.txt
# the agilerl extra's requirements, and what uchain_marl.envs imports (no cflib, no SB3)
AG_REQUIREMENTS := 'agilerl>=2.58,<2.59' 'peft>=0.22' 'numpy>=1.26' 'scipy>=1.11' 'gymnasium>=1.0' \
	'pettingzoo>=1.24' 'filterpy>=1.4.5' 'numba>=0.68' pytest

.PHONY: demo test test-extras install lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# torch first, pinned: a bare torch requirement can pull a multi-GB CUDA build
	$(BIN)/pip install torch==2.13.0
	# the ray extra too: CI runs the Ray and RLlib tests (tests/ecosystem)
	$(BIN)/pip install -e '.[test,ray]'
	touch $(STAMP)

install: $(STAMP)

$(BM_STAMP): pyproject.toml
	$(PYTHON) -m venv $(BM_VENV)
	$(BM_VENV)/bin/pip install --upgrade pip
	printf 'torch==2.13.0\ntorchvision==0.28.*\n' > $(BM_CONSTRAINTS)
	$(BM_VENV)/bin/pip install -c $(BM_CONSTRAINTS) torch==2.13.0
	$(BM_VENV)/bin/pip install -c $(BM_CONSTRAINTS) -e '.[benchmarl]' pytest
	touch $(BM_STAMP)

$(AG_STAMP): pyproject.toml
	$(PYTHON) -m venv $(AG_VENV)
	$(AG_VENV)/bin/pip install --upgrade pip
	printf 'torch==2.13.0\n' > $(AG_CONSTRAINTS)
	$(AG_VENV)/bin/pip install -c $(AG_CONSTRAINTS) torch==2.13.0
	$(AG_VENV)/bin/pip install -c $(AG_CONSTRAINTS) $(AG_REQUIREMENTS)
	$(AG_VENV)/bin/pip install --no-deps -e .
	touch $(AG_STAMP)

test-extras: $(BM_STAMP) $(AG_STAMP)
	$(BM_VENV)/bin/python -m pytest tests/ecosystem/test_benchmarl.py tests/ecosystem/test_torchrl.py
	$(AG_VENV)/bin/python -m pytest tests/ecosystem/test_agilerl.py

demo: $(STAMP)
	$(BIN)/uchain simulate --scenario paper-b --policy uchain-k --seed 0 --out out/demo

lint: $(STAMP)
	$(BIN)/ruff check .

test: lint
	$(BIN)/python -m pytest

clean:
	rm -rf $(VENV) $(BM_VENV) $(AG_VENV) out
