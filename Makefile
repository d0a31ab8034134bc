# cbfsweep: every target creates .venv itself (Python 3.11+ as `python3`; tested on 3.11).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
JOBS ?= 2

.PHONY: help install run smoke pipeline sweep score dataset train validate search-compare report \
	test test-all lint bench bench-sweep bench-arm demo clean

help:
	@echo "make run    set up .venv and run the main job: paper sweep -> report"
	@echo "make smoke  the same on the smoke grid (under a minute)"
	@echo "make test   set up .venv and run the test suite"
	@echo "make lint   ruff + mypy"
	@echo "make bench  performance benchmarks (figures go to docs/performance.md by hand)"
	@echo "make bench-sweep  sweep speed-up (jobs 1 vs 2), memory and storage per run"
	@echo "make bench-arm  whole-arm and multi-obstacle steps against the paper step"

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || \
		{ echo "cbfsweep needs Python 3.11 or newer as $(PYTHON) (tomllib); try PYTHON=python3.11" >&2; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev,dask,search]"
	touch $(STAMP)

install: $(STAMP)

# The main job, end to end: sweep (resumable) -> score -> top-5 table -> network -> held-out
# validation -> search comparison -> report. Each stage is also a target of its own
# (make sweep, make score, ..., make report) and takes GRID=paper|smoke.
GRID ?= paper
OUT = results/$(GRID)
DB = results/$(GRID).sqlite
TABLE = $(OUT)/top5.csv
MODEL = $(OUT)/gains.skops
MODEL_GP = $(OUT)/gains_gp.skops
MODEL_INTERP = $(OUT)/gains_interp.skops
VALIDATION = $(OUT)/validation.json
SEARCH = $(OUT)/search
REPORT = reports/$(GRID)
CBF = OMP_NUM_THREADS=1 $(BIN)/cbfsweep
ifeq ($(GRID),smoke)
VALIDATE_RADII ?= 0.2
PREDICTED_RADII ?= 0.12,0.25
SEEDS ?= 2
else
VALIDATE_RADII ?= 0.12,0.35,0.45,0.55
PREDICTED_RADII ?= 0.12,0.45
SEEDS ?= 5
endif

run: $(STAMP)
	@$(MAKE) --no-print-directory pipeline GRID=paper

smoke: $(STAMP)
	@$(MAKE) --no-print-directory pipeline GRID=smoke

pipeline: sweep score dataset train validate search-compare report
	@echo "report: $(REPORT)/index.html"

sweep: $(STAMP)
	@echo "== sweep: grid $(GRID) into $(DB)"
	$(CBF) run --grid $(GRID) --db $(DB) --jobs $(JOBS)

score: $(STAMP)
	@echo "== score"
	$(CBF) score --db $(DB)

dataset: $(STAMP)
	@echo "== training table (top 5 per r_o)"
	$(CBF) dataset --db $(DB) --top-k 5 --out $(TABLE)

train: $(STAMP)
	@echo "== train the gain network (the paper's MLP) and the two it is compared with (GP, interp)"
	$(CBF) train --dataset $(TABLE) --out $(MODEL) --db $(DB) --model mlp
	$(CBF) train --dataset $(TABLE) --out $(MODEL_GP) --db $(DB) --model gp
	$(CBF) train --dataset $(TABLE) --out $(MODEL_INTERP) --db $(DB) --model interp

validate: $(STAMP)
	@echo "== validate the network at held-out radii $(VALIDATE_RADII)"
	$(CBF) validate --model $(MODEL) --db $(DB) --radii $(VALIDATE_RADII) --jobs $(JOBS) --json \
		> $(VALIDATION).tmp && mv $(VALIDATION).tmp $(VALIDATION)
	@$(BIN)/python -c "import json; d = json.load(open('$(VALIDATION)')); \
		print('held-out radii all good runs:', d['all_good'])"

search-compare: $(STAMP)
	@echo "== search strategies against the grid (oracle mode)"
	$(CBF) compare-search --db $(DB) --seeds $(SEEDS) --out-dir $(SEARCH)

report: $(STAMP)
	@echo "== report"
	$(CBF) report --db $(DB) --out $(REPORT) --model $(MODEL) --model $(MODEL_GP) \
		--model $(MODEL_INTERP) --validation $(VALIDATION) \
		--predicted-radii $(PREDICTED_RADII) --search $(SEARCH)/search_compare.csv \
		--search-plot $(SEARCH)/search_compare.png

demo: $(STAMP)
	$(BIN)/cbfsweep simulate --r-o 0.2 --k1 10 --k2 10 --plot results/demo.png

test: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check cbfsweep tests benchmarks tools
	$(BIN)/ruff format --check cbfsweep tests benchmarks tools
	$(BIN)/mypy

bench: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_step.py $(BENCH_ARGS)

bench-sweep: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_sweep.py

bench-arm: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_arm.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
