# The two commands: `make run` (the main job) and `make test` (the whole suite).
# Each creates .venv when it is missing and installs the package with its extras.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
EXTRAS := solvers,dask,video,test,dev,qpbenchmark

.PHONY: run test bench lint clean models reproduce

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): pyproject.toml setup.py | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[$(EXTRAS)]"
	@# compile the closed loop's numba kernels once, into their on-disk cache (lwhr_qp/control/loop.py),
	@# so that no later run pays the compile's time and memory (docs/PERFORMANCE.md, "What numba costs")
	$(BIN)/python scripts/jit_cost.py closed-form
	$(BIN)/python scripts/jit_cost.py qp
	$(BIN)/python scripts/jit_cost.py wbc
	touch $(STAMP)

run: $(STAMP)
	MUJOCO_GL=egl $(BIN)/lwhr-qp run --course paper --strategy closed-form --out runs/paper
	@echo "figures: runs/paper/fig_orientation.png (Fig. 7), runs/paper/fig_contacts.png (Fig. 8)" 

test: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python -m pytest -q -n auto --maxprocesses 8

bench: $(STAMP)
	$(BIN)/lwhr-qp bench --out runs/bench
	$(BIN)/python scripts/bench.py

# every number and figure the docs quote: docs/results/*.json, docs/figures/*.png (docs/REPRODUCTION.md)
reproduce: $(STAMP)
	MUJOCO_GL=egl $(BIN)/lwhr-qp reproduce --out docs

lint: $(STAMP)
	$(BIN)/ruff check lwhr_qp tests scripts examples setup.py

models: $(STAMP)
	$(BIN)/python scripts/generate_models.py

clean:
	rm -rf $(VENV) runs .pytest_cache .benchmarks
