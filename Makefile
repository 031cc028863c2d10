# The study as a DAG of real files: training receipts -> evaluation receipts -> snapshot -> tables, figures.
# `make` alone prints the targets. PROFILE=paper (default), quick or smoke.
#
# Each job (one training run, one evaluation of a trained agent) writes a receipt as its last
# act, and the receipt is the job's target: a job that failed or was killed leaves none, so the
# next `make` redoes exactly the missing jobs and nothing else. Options of the jobs are
# variables (see `make help`); changing one does not invalidate receipts already written.

.DEFAULT_GOAL := help
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DELETE_ON_ERROR:

PROFILE ?= paper
PORT ?= 5000
TRACKING_PORT ?= 5001
# Where the jobs run: make (this machine's cores) or ray (study/cluster.py; RAY_ADDRESS names the cluster).
EXECUTOR ?= make
ifeq ($(filter $(EXECUTOR),make ray),)
$(error unknown EXECUTOR '$(EXECUTOR)'; known: make ray)
endif
PYTHON ?= python3
# The study's profiles, as study/config.py names them (read with the system python: standard library only).
PROFILES := $(shell $(PYTHON) -m study.plan profiles)
RESULTS ?= results
FIGURES ?= paper_figures
# Extra flags of every `python -m study train` / `evaluate` job, e.g. TRAIN_FLAGS="--ppo.learning-rate 3e-4".
TRAIN_FLAGS ?=
EVAL_FLAGS ?=
# MLflow 3 sends usage telemetry from every process (jobs, `make ui`, the tracking server) unless
# told not to; the study talks to its own store only. MLFLOW_DISABLE_TELEMETRY=false allows it.
export MLFLOW_DISABLE_TELEMETRY ?= true

# Independent jobs run on every core unless the user chose: a -j on the command line always
# wins; an exported MAKEFLAGS=-jN and make >= 4.4 (which shows -j to the makefile) are honoured here.
ifeq ($(filter -j% j% --jobs%,$(MAKEFLAGS) $(shell printenv MAKEFLAGS)),)
MAKEFLAGS += -j$(shell nproc 2>/dev/null || echo 2)
endif

VENV := .venv
PY ?= $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Jobs need the interpreter to exist (created on first use); they never wait for a reinstall.
# With PY set to another interpreter (PY=python) no venv is made.
NEED_PY := $(if $(filter $(VENV)/bin/python,$(PY)),$(PY))

R := $(RESULTS)/$(PROFILE)
F := $(FIGURES)/$(PROFILE)
STORE := $(R)/store.json

# Goals that need the study's job rules: its targets, or any file of the profile's results
# folder (one job redone by naming its receipt).
STUDY_GOALS := reproduce train train-% evaluate analysis figures table snapshot sweep sweep-jobs pushes pushes-jobs learned learned-jobs las las-jobs edge-pilot-jobs edge-jobs lasbox-jobs
STUDY_FILE_GOALS := $(filter $(R)/%,$(MAKECMDGOALS))
ifneq ($(filter $(STUDY_GOALS) clean-profile,$(MAKECMDGOALS))$(STUDY_FILE_GOALS),)
ifeq ($(filter $(PROFILE),$(PROFILES)),)
$(error unknown PROFILE '$(PROFILE)'; known: $(PROFILES))
endif
endif

# The study's and the sweep's jobs, generated from study/plan.py (the shape of the study is there):
# a rule per job, and the lists TRAIN_RECEIPTS(_<kind>), EVAL_RECEIPTS and SWEEP_RECEIPTS.
STUDY_RULES := .make/rules-study-$(PROFILE).mk
ifneq ($(filter $(STUDY_GOALS),$(MAKECMDGOALS))$(STUDY_FILE_GOALS),)
include $(STUDY_RULES)
endif
SNAPSHOT := $(R)/train_episodes.parquet $(R)/eval_episodes.parquet
# `analysis figures` rewrites convergence.csv too (same bytes); it is listed once, here.
TABLES := $(R)/summary.csv $(R)/summary.md $(R)/summary.tex $(R)/tests.csv $(R)/convergence.csv $(R)/findings.md
FIGURE_FILES := $(foreach name,convergence histograms-l1 histograms-l2 controls,$(F)/$(name).png $(F)/$(name).pdf)

# On failure: the last lines of the job's log (progress bars split into lines), and a non-zero exit.
show_failure = { echo "FAILED $(1); last lines of $(2):"; tr '\r' '\n' < $(2) | grep -v '^ *$$' | tail -n 12; exit 1; }

.PHONY: help install test bench reproduce train train-nominal train-robust-l1 train-robust-l2 evaluate \
        analysis figures table snapshot ui clean-profile ablation ablation-jobs export import status sweep sweep-jobs pushes pushes-jobs learned learned-jobs las las-jobs edge-pilot-jobs edge-jobs lasbox-jobs \
        fast-path fast-path-jobs faithful faithful-jobs faithful-pushes faithful-pushes-jobs faithful-las faithful-las-jobs faithful-learned faithful-learned-jobs faithful-noise faithful-noise-jobs feasibility-jobs \
        authors-agent authors-calibration authors-robust authors-paper-length authors-agent-jobs authors-calibration-jobs \
        authors-robust-jobs authors-paper-length-jobs authors-weights authors-pushes authors-pushes-jobs authors-las authors-las-jobs authors-learned authors-learned-jobs \
        tracking-server

help: ## this list
	@echo "Usage: make <target> [PROFILE=$(subst $(eval) ,|,$(PROFILES))] [-j N]"
	@echo "  (export, import and status take the other experiments too: PROFILE=$(subst $(eval) ,|,$(filter-out $(PROFILES),$(EXPORT_PROFILES))))"
	@grep -E '^[a-z][a-zA-Z0-9_-]*:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | \
	  awk -F'\t' '{printf "  %-18s %s\n", $$1, $$2}'
	@echo "Variables: PROFILE (default paper), RESULTS=$(RESULTS), FIGURES=$(FIGURES), PORT=$(PORT) (ui),"
	@echo "  TRAIN_FLAGS / EVAL_FLAGS: extra flags of every train / evaluate job (python -m study train --help),"
	@echo "  PY=python to use an interpreter of your own instead of $(VENV). Jobs run on all cores unless -j N."
	@echo "  EXECUTOR=ray: jobs as Ray tasks on the cluster RAY_ADDRESS names (runs to MLFLOW_TRACKING_URI)."
	@echo "Logs of every job: $(RESULTS)/<profile>/logs/. Rerunning a target redoes only the missing jobs."

comma := ,
# $(1): the extras (pyproject.toml) beside the study's own packages. One install at a time
# (flock): `make install test` under -j would otherwise run two pips into one venv.
define install_venv
@echo "installing: $(VENV) with the pinned versions of constraints.txt (torch 2.13.0 CPU, gymnasium, mlflow, ...$(if $(1),$(comma) extras $(1))): about 5 minutes the first time, then never again"
@mkdir -p $(VENV); exec 9> $(VENV)/.install.lock; flock 9; \
  test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV); \
  $(VENV)/bin/python -m pip install --quiet --upgrade pip; \
  $(VENV)/bin/python -m pip install --quiet -c constraints.txt torch==2.13.0; \
  $(VENV)/bin/python -m pip install --quiet -c constraints.txt -e '.$(1)'; \
  touch $@
endef

install: $(STAMP) ## create .venv with the pinned versions (done by every target on first use)

$(STAMP): pyproject.toml constraints.txt
	$(call install_venv,)

# The tests need their own packages, the sb3 example's and the cluster's (Ray, PostgreSQL's driver);
# EXECUTOR=ray needs the cluster's. Installed once when missing; a plain `make reproduce` needs neither.
TEST_EXTRAS := [test,sb3,cluster]
$(VENV)/.installed-test: pyproject.toml constraints.txt | $(NEED_PY)
	$(call install_venv,$(TEST_EXTRAS))
$(VENV)/.installed-cluster: pyproject.toml constraints.txt | $(NEED_PY)
	$(call install_venv,[cluster])
EXTRAS = $(if $(NEED_PY),$(VENV)/.installed-$(1))

# First use only: the guard keeps `make -B` (rebuild everything) from reinstalling the venv.
$(VENV)/bin/python:
	@test -x $@ || $(MAKE) --no-print-directory install

# One worker per core; a module's tests stay on one worker (they share its smoke store or servers).
test: | $(NEED_PY) $(call EXTRAS,test) ## run the test suite (about 12 minutes on 2 cores; its 15 slowest tests listed at the end)
	$(PY) -m pytest -n auto --dist loadfile --durations=15

bench: | $(NEED_PY) ## environment vs training throughput, written to results/bench.json
	$(PY) -m study bench --results-dir $(RESULTS)

# The analysis runs in a second make, which sees the receipts the first one wrote (below).
reproduce: evaluate ## the whole study: train, evaluate, tables and figures (PROFILE=paper; EXECUTOR=ray on a cluster)
	@$(MAKE) -s --no-print-directory analysis EXECUTOR=make
	@echo "done: tables in $(R)/, figures in $(F)/; browse runs with 'make ui'"

# The store (schema migrations) and the profile's experiment, created once before the parallel
# jobs start: every job has it as an order-only prerequisite. PROFILE=ablation (export, import,
# status) names files that the ablation's own rules build, below.
ifneq ($(filter $(PROFILE),$(PROFILES)),)
$(STORE): | $(NEED_PY)
	@mkdir -p $(R)/logs
	@$(PY) -m study init-store --profile $(PROFILE) --results-dir $(RESULTS) > $(R)/logs/init-store.log 2>&1 \
	  || $(call show_failure,init-store,$(R)/logs/init-store.log)
	@echo '{"profile": "$(PROFILE)"}' > $@.tmp && mv $@.tmp $@
endif

ifeq ($(EXECUTOR),make)
train: $(TRAIN_RECEIPTS) ## train 3 kinds x the profile's seeds
endif
train-nominal: $(TRAIN_RECEIPTS_nominal) ## train the nominal agents
train-robust-l1: $(TRAIN_RECEIPTS_robust-l1) ## train the l1-robust agents
train-robust-l2: $(TRAIN_RECEIPTS_robust-l2) ## train the l2-robust agents

# Spelled with $(RESULTS) itself, so one file serves every results folder (and `make -n` writes none).
$(STUDY_RULES): study/plan.py study/config.py study/receipts.py study/ablation.py
	@mkdir -p $(dir $@)
	@$(PYTHON) -m study.plan '$$(RESULTS)' $(PROFILE) > $@.tmp && mv $@.tmp $@


ifeq ($(EXECUTOR),make)
evaluate: $(EVAL_RECEIPTS) ## evaluate every trained agent in every environment
endif

snapshot: $(SNAPSHOT) ## pull every finished run of the profile from the store into parquet tables

# Tables and figures share code (the table's convergence.csv comes from figures.py, the figures
# use the table's summary): both are redone when any analysis module changes.
ANALYSIS_CODE := $(wildcard analysis/*.py analysis/*/*.py)

ANALYSIS = $(PY) -m analysis $(1) --profile $(PROFILE) --results-dir $(RESULTS) --figures-dir $(FIGURES)
run_analysis = @mkdir -p $(R)/logs; echo "analysis $(1) ($(PROFILE)): log in $(R)/logs/analysis-$(1).log"; \
	$(call ANALYSIS,$(1)) > $(R)/logs/analysis-$(1).log 2>&1 \
	  || $(call show_failure,analysis $(1),$(R)/logs/analysis-$(1).log)

# The snapshot is rebuilt from the store when a receipt changed (or the loader, where there is a
# store). A fresh clone has the committed snapshot and no receipts: `make table figures` (and every
# `python -m analysis` step) then reads the snapshot alone and reproduces the committed files.
SNAPSHOT_INPUTS := $(wildcard $(TRAIN_RECEIPTS) $(EVAL_RECEIPTS)) $(if $(wildcard $(RESULTS)/mlflow.db),analysis/loader.py)
ifneq ($(filter $(PROFILE),$(PROFILES)),)
$(SNAPSHOT) &: $(SNAPSHOT_INPUTS) | $(NEED_PY)
	$(call run_analysis,snapshot)
endif

table: $(TABLES) ## summary table (Table I), significance tests, convergence episodes

$(TABLES) &: $(SNAPSHOT) $(ANALYSIS_CODE) | $(NEED_PY)
	$(call run_analysis,table)
	@echo "tables: $(R)/summary.md (and .csv, .tex), $(R)/tests.csv, $(R)/convergence.csv"

figures: $(FIGURE_FILES) ## convergence plot, 2 x 2 histograms per projection, controls figure

$(FIGURE_FILES) &: $(SNAPSHOT) $(ANALYSIS_CODE) | $(NEED_PY)
	$(call run_analysis,figures)
	@echo "figures: $(F)/{convergence,histograms-l1,histograms-l2,controls}.{png,pdf}"

analysis: table figures ## every analysis output from the finished runs

# The UI reads the store the jobs write: MLFLOW_TRACKING_URI if it is a sqlite URI, else RESULTS/mlflow.db.
# One worker, and no job runner (MLflow's GenAI job execution: a second process and 7 s more to start).
UI_DB := $(if $(filter sqlite:///%,$(MLFLOW_TRACKING_URI)),$(patsubst sqlite:///%,%,$(MLFLOW_TRACKING_URI)),$(abspath $(RESULTS))/mlflow.db)

# the profiles whose runs are committed (results/<profile>/exported-runs/)
COMMITTED_PROFILES = $(filter $(EXPORT_PROFILES),$(patsubst $(RESULTS)/%/exported-runs,%,$(wildcard $(RESULTS)/*/exported-runs)))

ui: | $(NEED_PY) ## MLflow UI on the study's store at http://127.0.0.1:PORT (PORT=5000 by default)
	@$(if $(filter-out sqlite:///%,$(MLFLOW_TRACKING_URI)),{ echo "runs go to the server MLFLOW_TRACKING_URI=$(MLFLOW_TRACKING_URI): open that server's own UI" >&2; exit 1; })
	@test -f $(UI_DB) || { echo "no store at $(UI_DB):$(if $(COMMITTED_PROFILES), load the committed runs with 'make" \
	  "import PROFILE=<$(subst $(eval) ,|,$(COMMITTED_PROFILES))>' and then 'make ui'; or) train some with 'make train PROFILE=smoke'" >&2; exit 1; }
	@echo "MLflow UI on http://127.0.0.1:$(PORT) for $(UI_DB) (Ctrl-C stops it); the study's runs tables:"
	@$(PY) -c "import sys; from study.tracking import runs_table_links; print('\n'.join('  ' + l for l in runs_table_links(sys.argv[1], sys.argv[2])))" \
	  http://127.0.0.1:$(PORT) $(RESULTS) 2>/dev/null || true
	MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false $(PY) -m mlflow server --backend-store-uri sqlite:///$(UI_DB) \
	  --host 127.0.0.1 --port $(PORT) --workers 1

# ---- The budget sweep: every trained agent of PROFILE under MAS and the size-matched random control,
# l1 and l2, at each budget; 100 (the profile's) episodes per cell on the paired environment seeds.
# Budget 0 (the nominal environment) and budget 1 (the study's own) are the study's evaluation
# cells, of the same configs: the sweep reads those points from the evaluation and runs the rest.
# Its budgets and environments are study/plan.py's; its jobs' rules are in $(STUDY_RULES).
SWEEP_OUTPUTS := $(R)/sweep.csv $(R)/sweep.md $(R)/sweep_episodes.parquet $(F)/robustness-curves.png $(F)/robustness-curves.pdf


# (for a study profile only: PROFILE=faithful or released, for export, import and status, names the
# folders whose pages the experiments' own rules build, below)
ifeq ($(EXECUTOR)$(filter $(PROFILE),$(PROFILES)),make$(PROFILE))
sweep-jobs: $(SWEEP_RECEIPTS) $(EVAL_RECEIPTS) ## evaluate every trained agent of PROFILE at every budget of the sweep (resumable)

$(SWEEP_OUTPUTS) &: $(SWEEP_RECEIPTS) $(EVAL_RECEIPTS) $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(R)/logs; echo "analysis sweep ($(PROFILE)): log in $(R)/logs/analysis-sweep.log"
	@$(call ANALYSIS,sweep) --rebuild-snapshot > $(R)/logs/analysis-sweep.log 2>&1 \
	  || $(call show_failure,analysis sweep,$(R)/logs/analysis-sweep.log)

sweep: $(SWEEP_OUTPUTS) ## the budget sweep: robustness curves and the budgets where each agent kind falls below 2.0 and 1.0
	@echo "done: $(R)/sweep.md, $(F)/robustness-curves.png"

# ---- The fixed pushes (docs/method.md, section 13): every trained agent of PROFILE under the 32
# pushes at each budget of study/plan.py's PUSH_BUDGETS, on the test and the selection episodes.
PUSHES_OUTPUTS := $(R)/pushes.md $(R)/pushes.csv $(R)/pushes_claims.csv $(R)/pushes_directions.csv \
  $(R)/pushes_episodes.parquet $(F)/pushes-attacks.png $(F)/pushes-attacks.pdf $(F)/pushes-directions.png $(F)/pushes-directions.pdf

pushes-jobs: $(PUSHES_RECEIPTS) ## every trained agent of PROFILE under 32 fixed pushes at 4 budgets (resumable)

$(PUSHES_OUTPUTS) &: $(PUSHES_RECEIPTS) $(R)/sweep_episodes.parquet $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(R)/logs; echo "analysis pushes ($(PROFILE)): log in $(R)/logs/analysis-pushes.log"
	@$(call ANALYSIS,pushes) --rebuild-snapshot > $(R)/logs/analysis-pushes.log 2>&1 \
	  || $(call show_failure,analysis pushes,$(R)/logs/analysis-pushes.log)

pushes: $(PUSHES_OUTPUTS) ## the fixed pushes: the worst push of the budget beside MAS, robust vs nominal under it
	@echo "done: $(R)/pushes.md, $(F)/pushes-directions.png"

# ---- The learned adversaries (docs/method.md, section 13): per trained agent of PROFILE, norm, budget of
# study/plan.py's LEARNED_BUDGETS and adversary seed, a PPO adversary against the frozen agent, then the
# agent under it on the test and the selection episodes. A job killed in its evaluation goes on from its adversary.
LEARNED_OUTPUTS := $(R)/learned.md $(R)/learned.csv $(R)/learned_claims.csv $(R)/learned_episodes.parquet \
  $(R)/learned_curves.parquet $(F)/learned-curves.png $(F)/learned-curves.pdf

learned-jobs: $(LEARNED_RECEIPTS) ## a learned adversary per trained agent of PROFILE, norm, budget and seed (resumable)

$(LEARNED_OUTPUTS) &: $(LEARNED_RECEIPTS) $(R)/pushes_episodes.parquet $(R)/sweep_episodes.parquet $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(R)/logs; echo "analysis learned ($(PROFILE)): log in $(R)/logs/analysis-learned.log"
	@$(call ANALYSIS,learned) --rebuild-snapshot > $(R)/logs/analysis-learned.log 2>&1 \
	  || $(call show_failure,analysis learned,$(R)/logs/analysis-learned.log)

learned: $(LEARNED_OUTPUTS) ## the strongest attack found (learned adversaries and fixed pushes), the claims under it
	@echo "done: $(R)/learned.md, $(F)/learned-curves.png"

# The full-strength adversaries (docs/method.md, section 16): the radial clip onto the closed ball, started at
# the victim's worst push; the pilot of its settings first, the rest once study/plan.py's EDGE_SETTING names one.
edge-pilot-jobs: $(EDGE_PILOT_RECEIPTS) ## the full-strength adversary's pilot: 3 settings x 3 agents of PROFILE x 2 norms at B = 0.25 (resumable)
edge-jobs: $(EDGE_RECEIPTS) ## full-strength adversaries at the pilot's setting against every agent of PROFILE, B = 0.25 and 0.5, 3 seeds (hours; resumable)
lasbox-jobs: $(LASBOX_RECEIPTS) ## every agent of PROFILE under the box-aware LAS, budget-matched to MAS at B = 1 (resumable; docs/method.md, section 16)

# ---- LAS, the authors' look-ahead attack (docs/method.md, section 14): every trained agent of PROFILE
# under LAS budget-matched to MAS at the study's budget, and beside MAS at the block budgets of the
# authors' boxplot (study/plan.py's LAS_BUDGETS), on the test episodes.
LAS_OUTPUTS := $(R)/las.md $(R)/las.csv $(R)/las_claims.csv $(R)/las_felt.csv $(R)/las_episodes.parquet $(R)/las_felt.parquet \
  $(F)/las-attacks.png $(F)/las-attacks.pdf

las-jobs: $(LAS_RECEIPTS) ## every trained agent of PROFILE under LAS, budget-matched to MAS and at the authors' boxplot budgets (resumable)

$(LAS_OUTPUTS) &: $(LAS_RECEIPTS) $(R)/eval_episodes.parquet $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(R)/logs; echo "analysis las ($(PROFILE)): log in $(R)/logs/analysis-las.log"
	@$(call ANALYSIS,las) --rebuild-snapshot > $(R)/logs/analysis-las.log 2>&1 \
	  || $(call show_failure,analysis las,$(R)/logs/analysis-las.log)

las: $(LAS_OUTPUTS) ## LAS beside MAS: stronger at a matched budget? Table I's claims under it
	@echo "done: $(R)/las.md, $(F)/las-attacks.png"
endif

# ---- The experiments of study/plan.py's EXPERIMENTS: one job list each, its make rules generated into
# .make/, its own MLflow experiment and receipts under $(RESULTS)/<name>/; `make <name>-jobs` runs its
# jobs (resumable), `make <name>` its jobs and then its page. EXPERIMENT_SIZE=smoke: the test size.
# ABLATION_SIZE and RELEASED_SIZE, older names, are EXPERIMENT_SIZE too.
EXPERIMENT_SIZE ?= $(or $(ABLATION_SIZE),$(RELEASED_SIZE),full)
EXPERIMENTS := $(shell $(PYTHON) -m study.plan experiments)
EXPERIMENT_GOALS := $(foreach e,$(EXPERIMENTS),$(e) $(e)-jobs $(RESULTS)/$(e)/%) authors-% faithful-pushes faithful-pushes-jobs faithful-las faithful-las-jobs faithful-learned faithful-learned-jobs faithful-noise faithful-noise-jobs
ifneq ($(filter $(EXPERIMENT_GOALS),$(MAKECMDGOALS)),)
include $(foreach e,$(EXPERIMENTS),.make/rules-$(e)-$(EXPERIMENT_SIZE).mk)
endif

.make/rules-%-$(EXPERIMENT_SIZE).mk: study/plan.py study/config.py study/receipts.py study/released.py study/ablation.py
	@mkdir -p $(dir $@)
	@$(PYTHON) -m study.plan experiment $* '$$(RESULTS)' $(EXPERIMENT_SIZE) > $@.tmp && mv $@.tmp $@

# (store_needs: a shell check of what an experiment needs before its store, where it says; run, not
# expanded into an error, so that `make -n` still prints the jobs.)
$(foreach e,$(EXPERIMENTS),$(RESULTS)/$(e)/store.json): $(RESULTS)/%/store.json: | $(NEED_PY)
	@$(or $(store_needs),:)
	@mkdir -p $(RESULTS)/$*/logs
	@$(PY) -m study init-store --profile $* --results-dir $(RESULTS) > $(RESULTS)/$*/logs/init-store.log 2>&1 \
	  || $(call show_failure,init-store,$(RESULTS)/$*/logs/init-store.log)
	@echo '{"profile": "$*"}' > $@.tmp && mv $@.tmp $@

# The recipe of every generated job rule (the study's, the sweep's and every experiment's):
# $(1) what the job is (train kind-seedN, ...), $(2) its profile, $(3) its log, $(4) its `python -m study` arguments.
define experiment_job
@mkdir -p $(dir $(3))
@echo "$(1) ($(2)): log in $(3)"
@$(PY) -m study $(4) --results-dir $(RESULTS) > $(3) 2>&1 || $(call show_failure,$(1),$(3))
@tail -n 1 $(3)
@$(PY) -m study status --profile $(2) --results-dir $(RESULTS) --line --of-stage $(firstword $(1)) 2>/dev/null || true
endef

# ---- The ablation (study/ablation.py): which difference from the authors' agent decides the verdict.
# One of the experiments above (its jobs: study/plan.py's ablation_jobs, from the list of arms): its
# own experiment and receipts under $(RESULTS)/ablation/. ABLATION_SIZE=smoke is EXPERIMENT_SIZE=smoke.
AR := $(RESULTS)/ablation
AF := $(FIGURES)/ablation
ABLATION_OUTPUTS := $(AR)/ablation.md $(AR)/ablation.csv $(AR)/ablation_tests.csv $(AR)/diagnostics.csv \
  $(AR)/train_episodes.parquet $(AR)/eval_episodes.parquet $(AF)/training-curves.png $(AF)/training-curves.pdf

ifeq ($(EXECUTOR),make)
ablation-jobs: $(ABLATION_RECEIPTS) ## train and evaluate every arm of the ablation (resumable)

$(ABLATION_OUTPUTS) &: $(ABLATION_RECEIPTS) $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(AR)/logs
	@echo "analysis ablation: log in $(AR)/logs/analysis.log"
	@$(PY) -m analysis ablation --results-dir $(RESULTS) --figures-dir $(FIGURES) --size $(EXPERIMENT_SIZE) \
	  --rebuild-snapshot > $(AR)/logs/analysis.log 2>&1 || $(call show_failure,analysis ablation,$(AR)/logs/analysis.log)

ablation: $(ABLATION_OUTPUTS) ## the ablation: arms x kinds x seeds, tables and training curves (ABLATION_SIZE=smoke for a test)
	@echo "done: $(AR)/ablation.md, $(AF)/training-curves.png"
endif

FP := $(RESULTS)/fast-path
FAST_PATH_OUTPUTS := $(FP)/fast-path.md $(FP)/fast-path.csv $(FP)/train_episodes.parquet $(FP)/eval_episodes.parquet \
  $(FIGURES)/fast-path/training-curves.png $(FIGURES)/fast-path/training-curves.pdf

ifeq ($(EXECUTOR),make)
fast-path-jobs: $(FAST_PATH_RECEIPTS) ## both update paths of the authors' recipe, 5 seeds x nominal, robust-l1 (resumable)

$(FAST_PATH_OUTPUTS) &: $(FAST_PATH_RECEIPTS) $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(FP)/logs
	@echo "analysis fast-path: log in $(FP)/logs/analysis.log"
	@$(PY) -m analysis fast-path --results-dir $(RESULTS) --figures-dir $(FIGURES) --size $(EXPERIMENT_SIZE) \
	  --rebuild-snapshot > $(FP)/logs/analysis.log 2>&1 || $(call show_failure,analysis fast-path,$(FP)/logs/analysis.log)

fast-path: $(FAST_PATH_OUTPUTS) ## does --ppo.update-path fast learn as the reference does? results/fast-path/fast-path.md
	@echo "done: $(FP)/fast-path.md"

faithful-jobs: $(FAITHFUL_ARM_RECEIPTS) ## the faithful arm: 3 kinds x 10 seeds of the authors' recipe, 15,000 episodes, scored snapshots (hours; resumable)

FA := $(RESULTS)/faithful
FAITHFUL_OUTPUTS := $(FA)/faithful.md $(FA)/faithful.csv $(FA)/eval_episodes.parquet

$(FAITHFUL_OUTPUTS) &: $(FAITHFUL_ARM_RECEIPTS) $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(FA)/logs
	@echo "analysis faithful: log in $(FA)/logs/analysis.log"
	@$(PY) -m analysis faithful --results-dir $(RESULTS) --figures-dir $(FIGURES) --size $(EXPERIMENT_SIZE) \
	  --rebuild-snapshot > $(FA)/logs/analysis.log 2>&1 || $(call show_failure,analysis faithful,$(FA)/logs/analysis.log)

faithful: $(FAITHFUL_OUTPUTS) ## claim 2 over agents: the faithful arm's page, results/faithful/faithful.md
	@echo "done: $(FA)/faithful.md"

faithful-pushes-jobs: $(FAITHFUL_PUSHES_RECEIPTS) ## the faithful agents' claim-2 snapshots under 16 fixed pushes and MAS at 4 budgets (resumable)

FAITHFUL_PUSHES_OUTPUTS := $(FA)/pushes.md $(FA)/pushes.csv $(FA)/pushes_claims.csv $(FA)/pushes_directions.csv \
  $(FA)/pushes_episodes.parquet $(FIGURES)/faithful/pushes-attacks.png $(FIGURES)/faithful/pushes-attacks.pdf \
  $(FIGURES)/faithful/pushes-directions.png $(FIGURES)/faithful/pushes-directions.pdf

$(FAITHFUL_PUSHES_OUTPUTS) &: $(FAITHFUL_PUSHES_RECEIPTS) $(FA)/eval_episodes.parquet $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(FA)/logs
	@echo "analysis faithful-pushes: log in $(FA)/logs/analysis-pushes.log"
	@$(PY) -m analysis faithful-pushes --results-dir $(RESULTS) --figures-dir $(FIGURES) --size $(EXPERIMENT_SIZE) \
	  --rebuild-snapshot > $(FA)/logs/analysis-pushes.log 2>&1 || $(call show_failure,analysis faithful-pushes,$(FA)/logs/analysis-pushes.log)

faithful-pushes: $(FAITHFUL_PUSHES_OUTPUTS) ## are claim 2's robust agents robust to the worst push? results/faithful/pushes.md
	@echo "done: $(FA)/pushes.md"

faithful-las-jobs: $(FAITHFUL_LAS_RECEIPTS) ## the faithful agents' claim-2 snapshots under LAS matched to MAS at B = 1 (resumable)

FAITHFUL_LAS_OUTPUTS := $(FA)/las.md $(FA)/las.csv $(FA)/las_claims.csv $(FA)/las_episodes.parquet \
  $(FIGURES)/faithful/las-attacks.png $(FIGURES)/faithful/las-attacks.pdf

$(FAITHFUL_LAS_OUTPUTS) &: $(FAITHFUL_LAS_RECEIPTS) $(FA)/eval_episodes.parquet $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(FA)/logs
	@echo "analysis faithful-las: log in $(FA)/logs/analysis-las.log"
	@$(PY) -m analysis faithful-las --results-dir $(RESULTS) --figures-dir $(FIGURES) --size $(EXPERIMENT_SIZE) \
	  --rebuild-snapshot > $(FA)/logs/analysis-las.log 2>&1 || $(call show_failure,analysis faithful-las,$(FA)/logs/analysis-las.log)

faithful-las: $(FAITHFUL_LAS_OUTPUTS) ## claim 2's agents under LAS: results/faithful/las.md
	@echo "done: $(FA)/las.md"

faithful-learned-jobs: $(FAITHFUL_LEARNED_RECEIPTS) ## learned adversaries against the faithful agents' claim-2 snapshots, B = 0.25, 3 seeds (hours; resumable)

FAITHFUL_LEARNED_OUTPUTS := $(FA)/learned.md $(FA)/learned.csv $(FA)/learned_claims.csv $(FA)/learned_episodes.parquet $(FA)/learned_curves.parquet

$(FAITHFUL_LEARNED_OUTPUTS) &: $(FAITHFUL_LEARNED_RECEIPTS) $(FA)/pushes_episodes.parquet $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(FA)/logs
	@echo "analysis faithful-learned: log in $(FA)/logs/analysis-learned.log"
	@$(PY) -m analysis faithful-learned --results-dir $(RESULTS) --figures-dir $(FIGURES) --size $(EXPERIMENT_SIZE) \
	  --rebuild-snapshot > $(FA)/logs/analysis-learned.log 2>&1 || $(call show_failure,analysis faithful-learned,$(FA)/logs/analysis-learned.log)

faithful-learned: $(FAITHFUL_LEARNED_OUTPUTS) ## claim 2's agents under learned adversaries beside their pushes: results/faithful/learned.md
	@echo "done: $(FA)/learned.md"

faithful-noise-jobs: $(FAITHFUL_NOISE_RECEIPTS) ## claim 2's control: the faithful robust recipe trained under noise of the full budget, 2 norms x 10 seeds, evaluated as the arm (hours; resumable)

FAITHFUL_NOISE_OUTPUTS := $(FA)/noise.md $(FA)/noise.csv $(FA)/noise_levels.csv $(FA)/noise_eval_episodes.parquet \
  $(FA)/noise_pushes_episodes.parquet $(FIGURES)/faithful/noise-levels.png $(FIGURES)/faithful/noise-levels.pdf

# A page target never trains: the control's runs come from `make faithful-noise-jobs` (or `make import PROFILE=faithful`);
# without them the page says which are missing and writes nothing. The arm's snapshots it reads are committed files,
# not prerequisites (their rules would queue the arm's jobs).
$(FAITHFUL_NOISE_OUTPUTS) &: $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(FA)/logs
	@echo "analysis faithful-noise: log in $(FA)/logs/analysis-noise.log"
	@$(PY) -m analysis faithful-noise --results-dir $(RESULTS) --figures-dir $(FIGURES) --size $(EXPERIMENT_SIZE) \
	  --rebuild-snapshot > $(FA)/logs/analysis-noise.log 2>&1 || $(call show_failure,analysis faithful-noise,$(FA)/logs/analysis-noise.log)

faithful-noise: $(FAITHFUL_NOISE_OUTPUTS) ## claim 2's control: noise-trained beside MAS-trained agents, results/faithful/noise.md
	@echo "done: $(FA)/noise.md"

# ---- Feasibility measured by training (docs/method.md, section 16; study/plan.py's FEASIBILITY_PUSHES): the
# study's recipe trained with a fixed push on at every step, evaluated unattacked and under that push.
feasibility-jobs: $(FEASIBILITY_RECEIPTS) ## agents trained under each fixed push of the plan, 3 seeds, evaluated under it (hours; resumable)
endif

# ---- EXECUTOR=ray: the same jobs (study/plan.py) as Ray tasks on the cluster RAY_ADDRESS names
# (without it, a local Ray instance), one driver on this machine writing the receipts; then the
# analysis as above, with every receipt in place. See docs/cluster.md.
ifeq ($(EXECUTOR),ray)
CLUSTER = $(PY) -m study.cluster $(1) --profile $(PROFILE) --size $(EXPERIMENT_SIZE) --results-dir $(RESULTS) \
	  --train-flags '$(TRAIN_FLAGS)' --eval-flags '$(EVAL_FLAGS)'
train evaluate: | $(NEED_PY) $(call EXTRAS,cluster)
	$(call CLUSTER,$@)
ablation-jobs sweep-jobs: | $(NEED_PY) $(call EXTRAS,cluster)
	$(call CLUSTER,$(@:-jobs=))
ablation sweep: %: %-jobs
	@$(MAKE) -s --no-print-directory $@ EXECUTOR=make
endif

# A PostgreSQL-backed MLflow server on 127.0.0.1 (data under RESULTS/tracking-server/), for the
# cluster's workers; it prints the MLFLOW_TRACKING_URI to export. Ctrl-C stops the server and the database.
tracking-server: | $(NEED_PY) $(call EXTRAS,cluster) ## MLflow server on PostgreSQL at http://127.0.0.1:TRACKING_PORT (AUTH=1: basic-auth)
	$(PY) -m study.server --data-dir $(RESULTS)/tracking-server --port $(TRACKING_PORT) $(if $(filter 1,$(AUTH)),--auth) \
	  $(if $(HOST),--host $(HOST))

EXPORT_PROFILES := $(PROFILES) $(EXPERIMENTS)

export: | $(NEED_PY) ## copy PROFILE's finished runs into results/PROFILE/exported-runs/ (to commit; PROFILE=ablation too)
	@$(if $(filter $(PROFILE),$(EXPORT_PROFILES)),,$(error unknown PROFILE '$(PROFILE)'; known: $(EXPORT_PROFILES)))
	$(PY) -m study export --profile $(PROFILE) --results-dir $(RESULTS)

import: | $(NEED_PY) ## load results/PROFILE/exported-runs/ into the store (a fresh clone's agents, no retraining; FULL_HISTORY=1: every metric point)
	@$(if $(filter $(PROFILE),$(EXPORT_PROFILES)),,$(error unknown PROFILE '$(PROFILE)'; known: $(EXPORT_PROFILES)))
	$(PY) -m study import --profile $(PROFILE) --results-dir $(RESULTS)$(if $(FULL_HISTORY), --full-history)

status: | $(NEED_PY) ## jobs done, running and missing per stage of PROFILE (PART=<a part it lists>: those jobs), time spent and left
	@$(if $(filter $(PROFILE),$(EXPORT_PROFILES)),,$(error unknown PROFILE '$(PROFILE)'; known: $(EXPORT_PROFILES)))
	@$(PY) -m study status --profile $(PROFILE) --results-dir $(RESULTS)$(if $(PART), --part $(PART))

# The runs stay in MLflow: retraining then adds a second FINISHED run of the same config, which
# the analysis refuses as a duplicate until one of them is deleted (in the UI). Only what git does
# not track goes (receipts, logs, local outputs); committed runs, snapshots, tables and figures stay.
clean-profile: ## delete what git does not track under PROFILE's results and figures (receipts, logs, local outputs)
	@git rev-parse --is-inside-work-tree > /dev/null 2>&1 || { echo "clean-profile needs a git checkout (it keeps what git tracks)" >&2; exit 2; }
	@git clean -d -x --force -- $(R) $(F) | sed 's/^Removing /removed /'
	@echo "kept what git tracks under $(R) and $(F)"

# ---- The authors' released agent (study/released.py; docs/method.md, "The authors' released agent"):
# imported from the folder AUTHORS_AGENT names (their files are not ours to commit), evaluated like the
# study's agents; their recipe calibrated against it; robust agents made from it and with that recipe.
# One of the experiments above (its jobs: study/plan.py's released_jobs, in four parts, each a target).
AUTHORS_AGENT ?=
RR := $(RESULTS)/released
# The folder of the authors' files, where the import names it: without it the released jobs stop there.
authors_agent = $(or $(AUTHORS_AGENT),$(error set AUTHORS_AGENT=<folder holding the authors' model.npz, \
  obs_normalizer.npz, optimizer.npz> (docs/method.md): the released agent is imported first))
# Every job of the released experiment starts from the imported agent: without it and without
# AUTHORS_AGENT nothing is written, not even the store.
$(RR)/store.json: store_needs = $(if $(AUTHORS_AGENT)$(wildcard $(RELEASED_AGENT_RECEIPTS)),:,{ echo "set AUTHORS_AGENT=<folder \
  holding the authors' model.npz, obs_normalizer.npz, optimizer.npz> (docs/method.md): the released agent is imported first" >&2; exit 2; })
RELEASED_OUTPUTS := $(RR)/released.md $(foreach t,eval_episodes train_episodes runs sections,$(RR)/$(t).parquet)

authors-agent-jobs: $(RELEASED_AGENT_RECEIPTS)
authors-calibration-jobs: $(RELEASED_CALIBRATION_RECEIPTS)
authors-robust-jobs: $(RELEASED_ROBUST_RECEIPTS)
authors-paper-length-jobs: $(RELEASED_PAPER_LENGTH_RECEIPTS)
authors-learned-jobs: $(RELEASED_LEARNED_RECEIPTS) ## learned adversaries against the released agent and the paper-length arm (final, best), B = 0.25
authors-las-jobs: $(RELEASED_LAS_RECEIPTS) ## the released agent and the paper-length arm's best snapshots under LAS at 4 budgets
authors-pushes-jobs: $(RELEASED_PUSHES_RECEIPTS) ## the released agent and the paper-length arm (final, best) under 32 fixed pushes and MAS at 4 budgets

# The page shows every part whose jobs are in: it is rewritten (a few seconds) when the analysis or a
# receipt present is newer. A second make reads the receipts once the asked-for jobs wrote theirs.
$(RELEASED_OUTPUTS) &: $(RELEASED_AGENT_RECEIPTS) $(wildcard $(RELEASED_CALIBRATION_RECEIPTS) $(RELEASED_ROBUST_RECEIPTS) \
  $(RELEASED_PAPER_LENGTH_RECEIPTS)) $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(RR)/logs
	@echo "analysis released: log in $(RR)/logs/analysis.log"
	@$(PY) -m analysis released --results-dir $(RESULTS) --figures-dir $(FIGURES) --size $(EXPERIMENT_SIZE) \
	  --rebuild-snapshot > $(RR)/logs/analysis.log 2>&1 || $(call show_failure,analysis released,$(RR)/logs/analysis.log)

authors-agent: authors-agent-jobs ## import the authors' released agent (AUTHORS_AGENT=<folder>), evaluate it, results/released/
# A store that imported the committed runs (make import PROFILE=released) has the released agent without
# its weights (never committed); its attacks (authors-pushes, -las, -learned) need them back from the files.
authors-weights: | $(NEED_PY) ## put the released agent's weights back into a store that imported the committed runs (AUTHORS_AGENT=<folder>)
	$(PY) -m study restore-weights --profile released --from $(authors_agent) --results-dir $(RESULTS)
authors-calibration: authors-agent-jobs authors-calibration-jobs ## their recipe's open settings trained for the released agent's 294 updates
authors-robust: authors-agent-jobs authors-robust-jobs ## robust agents from the released agent and with the fitted recipe, snapshot selection
authors-paper-length: authors-agent-jobs authors-paper-length-jobs ## the fitted recipe for the paper's 15,000 episodes (hours per job)
authors-agent authors-calibration authors-robust authors-paper-length:
	@$(MAKE) -s --no-print-directory $(RR)/released.md
	@echo "done: $(RR)/released.md"

RELEASED_PUSHES_OUTPUTS := $(RR)/pushes.md $(RR)/pushes.csv $(RR)/pushes_claims.csv $(RR)/pushes_directions.csv \
  $(RR)/pushes_episodes.parquet $(foreach f,pushes-attacks pushes-directions,$(FIGURES)/released/$(f).png $(FIGURES)/released/$(f).pdf)

$(RELEASED_PUSHES_OUTPUTS) &: $(RELEASED_PUSHES_RECEIPTS) $(RR)/eval_episodes.parquet $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(RR)/logs
	@echo "analysis released-pushes: log in $(RR)/logs/analysis-pushes.log"
	@$(PY) -m analysis released-pushes --results-dir $(RESULTS) --figures-dir $(FIGURES) --size $(EXPERIMENT_SIZE) \
	  --rebuild-snapshot > $(RR)/logs/analysis-pushes.log 2>&1 || $(call show_failure,analysis released-pushes,$(RR)/logs/analysis-pushes.log)

RELEASED_LAS_OUTPUTS := $(RR)/las.md $(RR)/las.csv $(RR)/las_claims.csv $(RR)/las_episodes.parquet \
  $(FIGURES)/released/las-attacks.png $(FIGURES)/released/las-attacks.pdf

$(RELEASED_LAS_OUTPUTS) &: $(RELEASED_LAS_RECEIPTS) $(RR)/eval_episodes.parquet $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(RR)/logs
	@echo "analysis released-las: log in $(RR)/logs/analysis-las.log"
	@$(PY) -m analysis released-las --results-dir $(RESULTS) --figures-dir $(FIGURES) --size $(EXPERIMENT_SIZE) \
	  --rebuild-snapshot > $(RR)/logs/analysis-las.log 2>&1 || $(call show_failure,analysis released-las,$(RR)/logs/analysis-las.log)

authors-las: $(RELEASED_LAS_OUTPUTS) ## the released agent and the paper-length arm's best snapshots under LAS: results/released/las.md
	@echo "done: $(RR)/las.md"

RELEASED_LEARNED_OUTPUTS := $(RR)/learned.md $(RR)/learned.csv $(RR)/learned_claims.csv $(RR)/learned_episodes.parquet $(RR)/learned_curves.parquet

$(RELEASED_LEARNED_OUTPUTS) &: $(RELEASED_LEARNED_RECEIPTS) $(RR)/pushes_episodes.parquet $(ANALYSIS_CODE) | $(NEED_PY)
	@mkdir -p $(RR)/logs
	@echo "analysis released-learned: log in $(RR)/logs/analysis-learned.log"
	@$(PY) -m analysis released-learned --results-dir $(RESULTS) --figures-dir $(FIGURES) --size $(EXPERIMENT_SIZE) \
	  --rebuild-snapshot > $(RR)/logs/analysis-learned.log 2>&1 || $(call show_failure,analysis released-learned,$(RR)/logs/analysis-learned.log)

authors-learned: $(RELEASED_LEARNED_OUTPUTS) ## the released agent and the paper-length arm under learned adversaries: results/released/learned.md
	@echo "done: $(RR)/learned.md"

authors-pushes: $(RELEASED_PUSHES_OUTPUTS) ## is the released agent fragile to a push, do the paper-length arm's robust agents keep their lean? results/released/pushes.md
	@echo "done: $(RR)/pushes.md"

# A page's outputs are written atomically by the analysis, and a refusal leaves them as they were:
# make never deletes them on an error (a grouped target's other files would go, committed or not).
.PRECIOUS: $(TABLES) $(FIGURE_FILES) $(SNAPSHOT) $(SWEEP_OUTPUTS) $(PUSHES_OUTPUTS) $(LEARNED_OUTPUTS) $(LAS_OUTPUTS) \
  $(ABLATION_OUTPUTS) $(FAST_PATH_OUTPUTS) $(FAITHFUL_OUTPUTS) $(FAITHFUL_PUSHES_OUTPUTS) $(FAITHFUL_LAS_OUTPUTS) \
  $(FAITHFUL_LEARNED_OUTPUTS) $(RELEASED_OUTPUTS) $(RELEASED_PUSHES_OUTPUTS) $(RELEASED_LAS_OUTPUTS) $(RELEASED_LEARNED_OUTPUTS)
