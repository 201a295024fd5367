# Two commands do everything, each setting up the virtual environment on first use:
#   make demo   a shipped blip-fuseppo agent beside pid on the reference scenario, then a short training run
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
	$(BIN)/lkbench eval --policy agent:blip-fuseppo-seed4 --scenario curved-traffic --trials 20 --out out/demo/reference/blip-fuseppo-seed4
	$(BIN)/lkbench run --method pid --scenario curved-traffic --budget standard --trials 20 --seed 0 --out out/demo/reference/pid
	$(BIN)/lkbench show out/demo/reference/blip-fuseppo-seed4 out/demo/reference/pid
	$(BIN)/lkbench compare out/demo/reference --out out/demo/comparison
	# The comparison's page, with the agent's trial 0 beside pid's (out/demo/comparison/clips/)
	$(BIN)/lkbench report out/demo/comparison --clips
	# A smoke run of the training loop (4,096 steps: far too few to drive; the shipped agent above trained 100,000)
	$(BIN)/lkbench run --method blip-fuseppo --scenario curved-traffic --budget quick --steps 4096 --seed 0 --out out/demo/smoke-blip-fuseppo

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
