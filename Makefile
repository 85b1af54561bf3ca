# The two commands of the README's quick start:
#   make demo   install into .venv and run the main job
#   make test   install into .venv (if needed) and run the test suite
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-all bench install clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[all]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/gearwatch demo

# Fast subset plus every test that guards a contract (marked `contract`, slow or not).
test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow or contract"

test-all: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_wear.py
	$(BIN)/python benchmarks/bench_stiffness.py
	$(BIN)/python benchmarks/bench_dynamics.py
	$(BIN)/python benchmarks/bench_dsp.py
	$(BIN)/python benchmarks/bench_closed_loop.py

clean:
	rm -rf $(VENV) build *.egg-info
