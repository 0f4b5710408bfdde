# Quick start targets. Both create .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,dask,gym]'
	touch $(STAMP)

INTERSECTIONS := scenarios/intersection_wes.toml scenarios/intersection_wen.toml \
	scenarios/intersection_snw.toml scenarios/intersection_sne.toml
DEMO_RUN := --crowd mairl --seeds 0:3 --no-counterfactual --jobs 2 --out results/demo/comparison

demo: $(STAMP)
	$(BIN)/socnav demo --out results/demo
	$(BIN)/socnav run $(INTERSECTIONS) --planner mpc --predictors mairl,cv $(DEMO_RUN)
	$(BIN)/socnav run $(INTERSECTIONS) --planner goal_seek --predictor none $(DEMO_RUN)
	$(BIN)/socnav compare results/demo/comparison --baseline goal_seek

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python bench/bench_game.py
	$(BIN)/python bench/bench_mpc.py
	$(BIN)/python bench/bench_batch.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
