# Two commands: `make demo` (install + run the main job on a default scenario)
# and `make test` (lint + the whole test suite). Both create .venv on first use.
# `make test-extras` runs the tests of the stacks that cannot share .venv (BenchMARL
# pins torchrl 0.10-0.11) in a venv of their own, .venv-benchmarl.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

BM_VENV := .venv-benchmarl
BM_STAMP := $(BM_VENV)/.installed
# torch stays the main venv's; torchvision (a BenchMARL dependency) must match it
BM_CONSTRAINTS := $(BM_VENV)/constraints.txt

.PHONY: demo test test-extras install lint clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# torch first, pinned: a bare torch requirement can pull a multi-GB CUDA build
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

$(BM_STAMP): pyproject.toml
	$(PYTHON) -m venv $(BM_VENV)
	$(BM_VENV)/bin/pip install --upgrade pip
	printf 'torch==2.13.0\ntorchvision==0.28.*\n' > $(BM_CONSTRAINTS)
	$(BM_VENV)/bin/pip install -c $(BM_CONSTRAINTS) torch==2.13.0
	$(BM_VENV)/bin/pip install -c $(BM_CONSTRAINTS) -e '.[benchmarl]' pytest
	touch $(BM_STAMP)

test-extras: $(BM_STAMP)
	$(BM_VENV)/bin/python -m pytest tests/ecosystem/test_benchmarl.py tests/ecosystem/test_torchrl.py

demo: $(STAMP)
	$(BIN)/uchain simulate --scenario paper-b --policy uchain-k --seed 0 --out out/demo

lint: $(STAMP)
	$(BIN)/ruff check .

test: lint
	$(BIN)/python -m pytest

clean:
	rm -rf $(VENV) $(BM_VENV) out
