# handsearch: every target does its own set-up on a fresh machine.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
TORCH   := torch==2.13.0

.PHONY: run test test-rllib bench bench-backends robustness lint setup clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(TORCH)
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/handsearch run --regressor cnn --optimizer pso --force

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 tests

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_render.py --json
	$(BIN)/python benchmarks/bench_energy.py --json
	$(BIN)/python benchmarks/bench_optimizers.py --json
	$(BIN)/python benchmarks/bench_regressors.py --json
	$(BIN)/python benchmarks/bench_pipeline.py --json
	$(BIN)/python benchmarks/bench_envs.py --json
	$(BIN)/python benchmarks/bench_localizer.py --json
	$(BIN)/python benchmarks/bench_startup.py --json --full

# RLlib in an environment of its own: ray[rllib] pins another gymnasium than dev resolves
RLLIB_VENV := .venv-rllib
RLLIB_STAMP := $(RLLIB_VENV)/.installed

$(RLLIB_STAMP): pyproject.toml
	test -x $(RLLIB_VENV)/bin/python || $(PY) -m venv $(RLLIB_VENV)
	$(RLLIB_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(RLLIB_VENV)/bin/python -m pip install --quiet $(TORCH)
	$(RLLIB_VENV)/bin/python -m pip install --quiet -e '.[dev,rllib]'
	touch $(RLLIB_STAMP)

test-rllib: $(RLLIB_STAMP)
	$(RLLIB_VENV)/bin/python -m pytest tests/test_rllib.py

# not part of bench: three 40-frame grids of four variants (--jobs 1, --jobs 2, Ray on 2 CPUs)
bench-backends: $(STAMP)
	$(BIN)/python benchmarks/bench_backends.py --json

# not part of bench: about 10 minutes on 2 cores (16 sets of 100 frames, 3 variants)
robustness: $(STAMP)
	$(BIN)/python benchmarks/eval_robustness.py --out runs/robustness

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

clean:
	rm -rf $(VENV) $(RLLIB_VENV) build *.egg-info
