# Two commands do everything, each setting up the virtual environment on first use:
#   make demo   drive the default scenario with the classical controller and print its metrics
#   make test   run the test suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
BIN = $(VENV)/bin
STAMP = $(VENV)/.installed

.PHONY: demo test test-all bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/lkbench drive --controller pid --scenario scenarios/curved-traffic.yaml --episodes 5 --seed 0 --video out/demo.mp4

test: $(STAMP)
	$(BIN)/python -m pytest

test-all: $(STAMP)
	$(BIN)/python -m pytest -m ''

bench: $(STAMP)
	$(BIN)/lkbench bench env --scenario scenarios/curved-traffic.yaml
	$(BIN)/lkbench bench lane-detector

clean:
	rm -rf $(VENV) out
