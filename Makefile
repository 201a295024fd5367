# Two commands do everything, each setting up the virtual environment on first use:
#   make demo   train and evaluate blip-fuseppo on the reference scenario (a few minutes), beside pid
#   make test   run the test suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
BIN = $(VENV)/bin
STAMP = $(VENV)/.installed

.PHONY: demo test test-all lint bench gpu-check clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	rm -rf out/demo
	$(BIN)/lkbench run --method blip-fuseppo --scenario scenarios/curved-traffic.yaml --budget quick --steps 4096 --seed 0 --out out/demo/blip-fuseppo
	$(BIN)/lkbench run --method pid --scenario scenarios/curved-traffic.yaml --budget quick --seed 0 --out out/demo/pid
	$(BIN)/lkbench show out/demo/blip-fuseppo out/demo/pid
	$(BIN)/lkbench compare out/demo --out out/demo/comparison
	$(BIN)/lkbench drive --controller pid --scenario scenarios/curved-traffic.yaml --episodes 1 --seed 0 --video out/demo/pid.mp4

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

test-all: $(STAMP)
	$(BIN)/python -m pytest -m ''

gpu-check: $(STAMP)
	BIN=$(BIN) bash scripts/gpu-check.sh

bench: $(STAMP)
	$(BIN)/lkbench bench env --scenario scenarios/curved-traffic.yaml
	$(BIN)/lkbench bench lane-detector
	$(BIN)/lkbench bench sweep

clean:
	rm -rf $(VENV) out
