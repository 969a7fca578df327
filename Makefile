# aoa-ipp — every target sets up its own virtual environment (.venv) from pyproject.toml.
# A variable documented by a `#: NAME meaning` line above it is listed by `make help` with
# its value (`make sweep RUNS=10` sets it for one command).
#: PYTHON the Python that creates .venv
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
#: RUNS Monte Carlo runs per cell (sweep, leaderboard, bench)
RUNS   ?= 100
# REPS is another name for REPLICATIONS
REPS   ?= 1
#: REPLICATIONS independent replications of the sweep, over seed=0,...,REPLICATIONS-1 (1 = the paper's experiment; REPS is an alias)
REPLICATIONS ?= $(REPS)
SWEEP_DIR = $(if $(filter 1,$(REPLICATIONS)),$(OUT)/table2_3,$(OUT)/table2_3_x$(REPLICATIONS))
SWEEP_SEEDS = $(if $(filter 1,$(REPLICATIONS)),,seed=$(shell seq -s, 0 $$(($(REPLICATIONS) - 1))))
#: OUT where the sweep's cells go
OUT    ?= results
#: CI_OUT where the CI sweep's cells go (removed first)
CI_OUT ?= results/ci
CI_EXPERIMENTS := ci_s1 ci_s4 ci_s4_lsla
# the leaderboard: three experiments into one root
LEADERBOARD_EXPERIMENTS := leaderboard leaderboard_lsla1 leaderboard_rig
LEADERBOARD_DIR = $(OUT)/leaderboard
#: MACHINE what docs/LEADERBOARD.md says of the machine
MACHINE ?= $(shell nproc) cores
# extra aoa-run overrides for every leaderboard experiment (a quick look: RUNS=10
# LEADERBOARD_ARGS="scenario.duration=100 scenario.window_s=50"; the document says so)
#: LEADERBOARD_ARGS extra aoa-run overrides for every leaderboard experiment
LEADERBOARD_ARGS ?=
export RERUN_ANALYTICS := 0

.DEFAULT_GOAL := help
.PHONY: help venv test test-all sweep analyze ci-sweep check baselines leaderboard bench soak clean

# the documented variables, and each one's value as this make sees it (for `make help`)
HELP_VARIABLES = $(shell sed -n 's/^\#: \([A-Z_][A-Z_0-9]*\) .*/\1/p' $(firstword $(MAKEFILE_LIST)))
HELP_VALUES = $(foreach v,$(HELP_VARIABLES) SWEEP_DIR,$(v)='$(subst ','\'',$($(v)))')

help:  ## list the targets and the variables with their values
	@echo "targets:"
	@grep -E '^[a-z-]+:.*## ' $(firstword $(MAKEFILE_LIST)) | $(HELP_VALUES) awk -v names='$(HELP_VARIABLES) SWEEP_DIR' \
	  'BEGIN{FS=":.*## "; n = split(names, v, " ")} \
	  {d = $$2; for (i = 1; i <= n; i++) gsub("\\$$\\(" v[i] "\\)", ENVIRON[v[i]], d); printf "  make %-12s %s\n", $$1, d}'
	@echo "variables (make TARGET NAME=VALUE; the value shown is the default unless set):"
	@sed -n 's/^#: \([A-Z_][A-Z_0-9]*\) \(.*\)/\1 \2/p' $(firstword $(MAKEFILE_LIST)) | $(HELP_VALUES) \
	  awk '{n = $$1; $$1 = ""; printf "  %-30s %s\n", n "=" ENVIRON[n], substr($$0, 2)}'

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev,dask,slurm,tune,rl]'
	@# pip compiles the bytecode of what it installs, but not of an editable install's own
	@# modules; where PYTHONDONTWRITEBYTECODE is set, Python never writes it either, and every
	@# process (a test run starts hundreds) would compile them from source each time
	$(BIN)/python -m compileall -q aoa_ipp pipeline analysis hydra_plugins tests bench
	@# the tune extra's former sweeper plugin (it needs optuna 2) would break Hydra's plugin scan
	-@$(BIN)/python -m pip uninstall -q -y hydra-optuna-sweeper >/dev/null 2>&1
	-@$(BIN)/rerun analytics disable >/dev/null 2>&1
	@touch $(STAMP)

venv: $(STAMP)  ## create .venv and install the project with its dev, dask, slurm, tune and rl extras

test: $(STAMP)  ## run the test suite (fast; excludes tests marked slow), one pytest-xdist worker per CPU
	$(BIN)/python -m pytest -q -m "not slow" -n logical

test-all: $(STAMP)  ## run every test, the slow ones too
	$(BIN)/python -m pytest -q -n logical

sweep: $(STAMP)  ## reproduce the paper's Tables 2-3 (scenario 1, l=1..4 x m=3..7, RUNS runs each; REPLICATIONS=10: ten replications; resumable) into $(SWEEP_DIR)
	$(BIN)/aoa-run -m experiment=table2_3 runs=$(RUNS) out=$(SWEEP_DIR) $(SWEEP_SEEDS)
	$(BIN)/aoa-analyze $(SWEEP_DIR)

analyze: $(STAMP)  ## analyze the sweep in $(SWEEP_DIR) again (REPLICATIONS=10: $(OUT)/table2_3_x10; tables, figures, metrics.json)
	$(BIN)/aoa-analyze $(SWEEP_DIR)

ci-sweep: $(STAMP)  ## run the small fixed CI sweep afresh (scenario 1 at l=1..3, m=3; scenario 4 shortened, LSLA and RIG)
	rm -rf $(CI_OUT)
	@for e in $(CI_EXPERIMENTS); do $(BIN)/aoa-run -m experiment=$$e out=$(CI_OUT)/$$e runner.progress=log || exit $$?; done
	$(BIN)/aoa-analyze $(CI_OUT) --no-figures

check: ci-sweep  ## compare the CI sweep's metrics with baselines/ (non-zero exit on a regression)
	$(BIN)/python -m analysis.baselines check $(CI_OUT) baselines

baselines: ci-sweep  ## rewrite baselines/ from a fresh CI sweep (only after an intended change of results)
	$(BIN)/python -m analysis.baselines write $(CI_OUT) baselines

# aoa-run's exit 3 (some runs failed) does not stop it: the document lists the failed runs;
# the analysis of a cell that cannot be analysed is reported in the document too.
leaderboard: $(STAMP)  ## every planner on every scenario, RUNS runs each (resumable) -> docs/LEADERBOARD.md, docs/figures/leaderboard_*.png
	@for e in $(LEADERBOARD_EXPERIMENTS); do \
	  $(BIN)/aoa-run -m experiment=$$e runs=$(RUNS) $(LEADERBOARD_ARGS) out=$(LEADERBOARD_DIR); s=$$?; \
	  test $$s -eq 0 -o $$s -eq 3 || exit $$s; done
	-$(BIN)/aoa-analyze $(LEADERBOARD_DIR)
	$(BIN)/python -m analysis.leaderboard $(LEADERBOARD_DIR) runs=$(RUNS) $(LEADERBOARD_ARGS) --doc docs/LEADERBOARD.md \
	  --figures docs/figures --machine "$(MACHINE)"

soak: $(STAMP)  ## the long randomized reliability suite (random kill times, many drawn configs)
	$(BIN)/python -m pytest -q -m soak tests/reliability

bench: $(STAMP)  ## benchmarks: decision latency, filterpy comparison, RIG, full sweep -> bench/results/bench.json
	$(BIN)/python bench/bench.py --sweep-runs $(RUNS)

clean:  ## remove the virtual environment and caches (keeps results/)
	rm -rf $(VENV) .pytest_cache .hypothesis *.egg-info
