# cbfsweep: every target creates .venv itself (Python 3.11+ as `python3`; tested on 3.11).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
JOBS ?= 2

.PHONY: help install run smoke pipeline sweep score rescore dataset train validate search-compare report \
	test check lint bench bench-sweep bench-robust bench-arm demo clean
.PHONY: family family-grid family-report

help:
	@echo "make run    set up .venv and run the main job: paper sweep -> report"
	@echo "make smoke  the same on the smoke grid (under a minute)"
	@echo "make test   set up .venv and run the test suite"
	@echo "make check  the fast loop, about 60 s on a quiet 2-core machine: the tests that need no sweep, whole run, cluster or subprocess"
	@echo "make lint   ruff + mypy"
	@echo "make bench  performance benchmarks (figures go to docs/performance.md by hand)"
	@echo "make bench-sweep  sweep speed-up (jobs 1 vs 2), memory and storage per run;"
	@echo "                  AGAINST=WORKTREE: wall time ABBA against another checkout (BENCH_ARGS: --per-step, --scenario)"
	@echo "make bench-robust  a sampled sweep (SAMPLES=16 plants) against the nominal sweep of GRID"
	@echo "make bench-arm  whole-arm and multi-obstacle steps against the paper step"
	@echo "make family  the default scenario family: table by search, gain models, held-out checks, report"
	@echo "make family-grid  the same family's brute-force grid (8820 runs) and the comparison with search"

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || \
		{ echo "cbfsweep needs Python 3.11 or newer as $(PYTHON) (tomllib); try PYTHON=python3.11" >&2; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev,dask,search,export]"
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

# validate stores its held-out runs after the first score; rescore scores them too, so the
# report shows every run with its stored score. The grid's scores stay as dataset and train read
# them: the minima are per scenario and r_o (docs/scoring.md) and VALIDATE_RADII are off the grid.
pipeline: sweep score dataset train validate rescore search-compare report
	@echo "report: $(REPORT)/index.html"

sweep: $(STAMP)
	@echo "== sweep: grid $(GRID) into $(DB)"
	$(CBF) run --grid $(GRID) --db $(DB) --jobs $(JOBS)

score: $(STAMP)
	@echo "== score"
	$(CBF) score --db $(DB)

rescore: $(STAMP)
	@echo "== score again, with the held-out runs of validate"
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
	@echo "held-out radii all good runs: $$(grep -o '"all_good": [a-z]*' $(VALIDATION) | cut -d' ' -f2)"

search-compare: $(STAMP)
	@echo "== search strategies against the grid (oracle mode)"
	$(CBF) compare-search --db $(DB) --seeds $(SEEDS) --out-dir $(SEARCH)

report: $(STAMP)
	@echo "== report"
	$(CBF) report --db $(DB) --out $(REPORT) --model $(MODEL) --model $(MODEL_GP) \
		--model $(MODEL_INTERP) --validation $(VALIDATION) \
		--predicted-radii $(PREDICTED_RADII) --search $(SEARCH)/search_compare.csv \
		--search-plot $(SEARCH)/search_compare.png

# The default scenario family (docs/grids/family.toml; docs/search.md, "The default family"):
# 5 radii x 3 obstacle phases x 3 durations. `make family` builds the training table by search
# (warm-started greedy, at most FAMILY_BUDGET simulations per (point, r_o): 45 x 29 = 1305, 14.8 %
# of the 8820-run brute force), trains the three models with leave-one-scenario-out (train
# --loso), scores their held-out runs against every run known at each point (loso-regret), checks
# the network at off-grid points (offgrid) and writes reports/family. `make family-grid` sweeps
# the brute-force grid into its own database and compares. Every stage resumes on rerun.
FAMILY_FILE = docs/grids/family.toml
FAMILY_OUT = results/family
FAMILY_DB = $(FAMILY_OUT)/family.sqlite
FAMILY_TABLE = $(FAMILY_OUT)/search_top5.csv
MODEL_FAMILY = $(FAMILY_OUT)/gains.skops
MODEL_FAMILY_GRID = $(FAMILY_OUT)/gains_grid.skops
MODEL_FAMILY_SEARCH_VS_GRID = $(FAMILY_OUT)/gains_search_vs_grid.skops
FAMILY_BUDGET ?= 29
FAMILY_TOP_RANKS ?= 1
FAMILY_REFINE ?= 8
FAMILY_OFFGRID_DB = $(FAMILY_OUT)/offgrid.sqlite
FAMILY_GRID_DB = $(FAMILY_OUT)/grid.sqlite
FAMILY_GRID_TABLE = $(FAMILY_OUT)/grid_top5.csv
FAMILY_REPORT = reports/family
# train --db of the search-built table records the family's scenario (its first point) in the
# model; the database has no grid runs, so the gains are clipped to the paper grid's [1, 100],
# the family's box, and --loso's regret against a grid is NaN: loso-regret scores the same
# held-out runs against every run the database holds at their point.
FAMILY_TRAIN = $(CBF) train --top-ranks $(FAMILY_TOP_RANKS) --dataset $(FAMILY_TABLE) --db $(FAMILY_DB)

family: $(STAMP)
	@mkdir -p $(FAMILY_OUT)
	@echo "== family: the training table by search (greedy, warm start, budget $(FAMILY_BUDGET))"
	$(CBF) build-dataset --family $(FAMILY_FILE) --strategy greedy --budget $(FAMILY_BUDGET) \
		--top-k 5 --db $(FAMILY_DB) --out $(FAMILY_TABLE) --json > $(FAMILY_OUT)/build.json.tmp \
		&& mv $(FAMILY_OUT)/build.json.tmp $(FAMILY_OUT)/build.json
	@echo "== family: train mlp, gp, interp; leave-one-scenario-out, each held-out prediction simulated"
	@for kind in mlp gp interp; do \
		model=$(FAMILY_OUT)/gains_$$kind.skops; [ $$kind = mlp ] && model=$(MODEL_FAMILY); \
		$(FAMILY_TRAIN) --out $$model --model $$kind --loso --jobs $(JOBS) --json \
			> $(FAMILY_OUT)/train_$$kind.json.tmp \
		&& mv $(FAMILY_OUT)/train_$$kind.json.tmp $(FAMILY_OUT)/train_$$kind.json \
		&& $(CBF) loso-regret --train-json $(FAMILY_OUT)/train_$$kind.json --db $(FAMILY_DB) \
			--json > $(FAMILY_OUT)/loso_$$kind.json.tmp \
		&& mv $(FAMILY_OUT)/loso_$$kind.json.tmp $(FAMILY_OUT)/loso_$$kind.json || exit 1; done
	@echo "== family: off-grid check points (a 196-run gain grid at each, then predict, --refine $(FAMILY_REFINE))"
	$(CBF) offgrid --model $(MODEL_FAMILY) --db $(FAMILY_OFFGRID_DB) --dir $(FAMILY_OUT)/offgrid \
		--refine $(FAMILY_REFINE) --jobs $(JOBS) --json > $(FAMILY_OUT)/offgrid.json.tmp \
		&& mv $(FAMILY_OUT)/offgrid.json.tmp $(FAMILY_OUT)/offgrid.json
	@$(MAKE) --no-print-directory family-report

family-grid: $(STAMP)
	@mkdir -p $(FAMILY_OUT)
	@echo "== family-grid: the brute-force grid of the family into $(FAMILY_GRID_DB)"
	$(CBF) run --grid $(FAMILY_FILE) --db $(FAMILY_GRID_DB) --jobs $(JOBS)
	$(CBF) score --db $(FAMILY_GRID_DB)
	$(CBF) dataset --db $(FAMILY_GRID_DB) --top-k 5 --out $(FAMILY_GRID_TABLE)
	@echo "== family-grid: LOSO of a model of the grid's table and of the search's, against the grid"
	$(CBF) train --db $(FAMILY_GRID_DB) --top-ranks $(FAMILY_TOP_RANKS) --loso --jobs $(JOBS) --json \
		--dataset $(FAMILY_GRID_TABLE) --out $(MODEL_FAMILY_GRID) --model mlp \
		> $(FAMILY_OUT)/grid_train_mlp.json.tmp && mv $(FAMILY_OUT)/grid_train_mlp.json.tmp $(FAMILY_OUT)/grid_train_mlp.json
	$(CBF) train --db $(FAMILY_GRID_DB) --top-ranks $(FAMILY_TOP_RANKS) --loso --jobs $(JOBS) --json \
		--dataset $(FAMILY_TABLE) --out $(MODEL_FAMILY_SEARCH_VS_GRID) --model mlp \
		> $(FAMILY_OUT)/search_vs_grid_mlp.json.tmp && mv $(FAMILY_OUT)/search_vs_grid_mlp.json.tmp $(FAMILY_OUT)/search_vs_grid_mlp.json
	@$(MAKE) --no-print-directory family-report

family-report: $(STAMP)
	@echo "== family: report"
	$(CBF) report --db $(FAMILY_DB) --out $(FAMILY_REPORT) --family $(FAMILY_OUT)
	@echo "report: $(FAMILY_REPORT)/index.html"

demo: $(STAMP)
	$(BIN)/cbfsweep simulate --r-o 0.2 --k1 10 --k2 10 --plot results/demo.png

test: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q

# The fast loop: tests/conftest.py marks slow every test that sweeps, simulates whole runs,
# starts a Dask cluster or a subprocess (the smoke database among them), on top of those marked
# by hand. It runs on $(JOBS) pytest-xdist workers, and keeps Python's bytecode and pytest's
# rewritten test modules on disk even where PYTHONDONTWRITEBYTECODE is set (each worker imports
# every test module: about 6 s of its start, with the cache, against 12 s without).
check: $(STAMP)
	env -u PYTHONDONTWRITEBYTECODE OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -m "not slow" -n $(JOBS)

lint: $(STAMP)
	$(BIN)/ruff check cbfsweep tests benchmarks tools
	$(BIN)/ruff format --check cbfsweep tests benchmarks tools
	$(BIN)/mypy

bench: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_step.py $(BENCH_ARGS)

bench-sweep: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_sweep.py $(if $(AGAINST),--against $(AGAINST)) $(BENCH_ARGS)

SAMPLES ?= 16
bench-robust: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_sweep.py --samples $(SAMPLES) --grid $(GRID) --jobs $(JOBS) $(BENCH_ARGS)

bench-arm: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python benchmarks/bench_arm.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
