# Two commands from a fresh clone (see README):
#   make demo   set up, then run the chain-game reproduction (TensorBoard logs, plots, results)
#   make test   set up, then run the test suite
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= runs/demo

.PHONY: setup demo test bench clean

$(BIN)/activate:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

setup: $(BIN)/activate
	# torch is pinned to 2.13.* in pyproject.toml: the CPU build, never a CUDA download
	$(BIN)/pip install -q -e '.[dev]'

demo: setup
	$(BIN)/python scripts/chain_game.py --out $(OUT)

test: setup
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/python benchmarks/bench_planner.py

clean:
	rm -rf $(VENV) runs build *.egg-info
