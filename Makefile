# The study as a DAG of real files: training receipts -> evaluation receipts -> snapshot -> tables, figures.
# `make` alone prints the targets. PROFILE=paper (default), quick or smoke.

.DEFAULT_GOAL := help
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DELETE_ON_ERROR:

PROFILE ?= paper
PROFILES := paper quick smoke
KINDS := nominal robust-l1 robust-l2
# Seeds of each profile; tests/test_make.py checks they match study/config.py.
SEEDS_paper := 0 1 2 3 4 5 6
SEEDS_quick := 0 1
SEEDS_smoke := 0
PORT ?= 5000
PYTHON ?= python3
RESULTS ?= results
FIGURES ?= paper_figures

# Independent jobs run on every core unless the user gave -j.
ifeq ($(filter -j%,$(MAKEFLAGS)),)
MAKEFLAGS += -j$(shell nproc 2>/dev/null || echo 2)
endif

VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

ifneq ($(filter reproduce train train-% evaluate analysis figures table snapshot,$(MAKECMDGOALS)),)
ifeq ($(filter $(PROFILE),$(PROFILES)),)
$(error unknown PROFILE '$(PROFILE)'; known: $(PROFILES))
endif
endif

R := $(RESULTS)/$(PROFILE)
F := $(FIGURES)/$(PROFILE)
SEEDS := $(SEEDS_$(PROFILE))
STORE := $(R)/store.json
runs_of = $(foreach seed,$(SEEDS),$(1)-seed$(seed))
RUNS := $(foreach kind,$(KINDS),$(call runs_of,$(kind)))
TRAIN_RECEIPTS := $(RUNS:%=$(R)/receipts/train/%.json)
EVAL_RECEIPTS := $(RUNS:%=$(R)/receipts/evaluate/%.json)
SNAPSHOT := $(R)/train_episodes.parquet $(R)/eval_episodes.parquet
TABLES := $(R)/summary.csv $(R)/summary.md $(R)/summary.tex $(R)/tests.csv $(R)/convergence.csv
FIGURE_FILES := $(foreach name,convergence histograms-l1 histograms-l2 controls,$(F)/$(name).png $(F)/$(name).pdf)

kind_of = $(word 1,$(subst -seed, ,$(1)))
seed_of = $(word 2,$(subst -seed, ,$(1)))

.PHONY: help install test bench reproduce train train-nominal train-robust-l1 train-robust-l2 evaluate \
        analysis figures table snapshot ui clean-profile

help: ## this list
	@echo "Usage: make <target> [PROFILE=paper|quick|smoke] [-j N]"
	@grep -E '^[a-z][a-zA-Z0-9_-]*:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | \
	  awk -F'\t' '{printf "  %-18s %s\n", $$1, $$2}'

install: $(STAMP) ## create .venv with the pinned versions (done by every target on first use)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt torch==2.13.0
	$(PY) -m pip install --quiet -c constraints.txt -e '.[test]'
	touch $@

test: $(STAMP) ## run the test suite (a few minutes on 2 cores)
	$(PY) -m pytest

bench: $(STAMP) ## environment vs training throughput, written to results/bench.json
	$(PY) -m study bench --results-dir $(RESULTS)

reproduce: $(STAMP) ## the whole study: train, evaluate, tables and figures (PROFILE=paper)
	@$(MAKE) --no-print-directory table figures PROFILE=$(PROFILE)
	@echo "done: tables in $(R)/, figures in $(F)/; browse runs with 'make ui'"

$(STORE): | $(STAMP)
	@mkdir -p $(R)/logs
	$(PY) -m study init-store --profile $(PROFILE) --results-dir $(RESULTS) > $(R)/logs/init-store.log 2>&1
	@echo '{"profile": "$(PROFILE)"}' > $@.tmp && mv $@.tmp $@

train: $(TRAIN_RECEIPTS) ## train 3 kinds x the profile's seeds
train-nominal: $(foreach run,$(call runs_of,nominal),$(R)/receipts/train/$(run).json) ## train the nominal agents
train-robust-l1: $(foreach run,$(call runs_of,robust-l1),$(R)/receipts/train/$(run).json) ## train the l1-robust agents
train-robust-l2: $(foreach run,$(call runs_of,robust-l2),$(R)/receipts/train/$(run).json) ## train the l2-robust agents

$(R)/receipts/train/%.json: | $(STORE)
	@echo "train $* ($(PROFILE)): log in $(R)/logs/train-$*.log"
	@$(PY) -m study train --agent $(call kind_of,$*) --seed $(call seed_of,$*) --profile $(PROFILE) \
	  --results-dir $(RESULTS) > $(R)/logs/train-$*.log 2>&1 \
	  || { tail -n 5 $(R)/logs/train-$*.log; exit 1; }
	@tail -n 1 $(R)/logs/train-$*.log

evaluate: $(EVAL_RECEIPTS) ## evaluate every trained agent in every environment

$(R)/receipts/evaluate/%.json: $(R)/receipts/train/%.json
	@echo "evaluate $* ($(PROFILE)): log in $(R)/logs/evaluate-$*.log"
	@$(PY) -m study evaluate --profile $(PROFILE) --train-receipt $< --results-dir $(RESULTS) \
	  > $(R)/logs/evaluate-$*.log 2>&1 || { tail -n 5 $(R)/logs/evaluate-$*.log; exit 1; }
	@tail -n 1 $(R)/logs/evaluate-$*.log

snapshot: $(SNAPSHOT) ## pull every finished run of the profile from the store into parquet tables

$(SNAPSHOT) &: $(TRAIN_RECEIPTS) $(EVAL_RECEIPTS) analysis/loader.py
	$(PY) -m analysis snapshot --profile $(PROFILE) --results-dir $(RESULTS)

table: $(TABLES) ## summary table (Table I), significance tests, convergence episodes

$(TABLES) &: $(SNAPSHOT) analysis/table.py analysis/stats.py
	$(PY) -m analysis table --profile $(PROFILE) --results-dir $(RESULTS) --figures-dir $(FIGURES)

figures: $(FIGURE_FILES) ## convergence plot, 2 x 2 histograms per projection, controls figure

$(FIGURE_FILES) &: $(SNAPSHOT) analysis/figures.py analysis/stats.py
	$(PY) -m analysis figures --profile $(PROFILE) --results-dir $(RESULTS) --figures-dir $(FIGURES)

analysis: table figures ## every analysis output from the finished runs

ui: $(STAMP) ## MLflow UI on the study's store at http://127.0.0.1:$(PORT)
	@test -f $(RESULTS)/mlflow.db || { echo "no store at $(RESULTS)/mlflow.db: create one with 'make train PROFILE=smoke' (or quick, paper)"; exit 1; }
	@echo "MLflow UI on http://127.0.0.1:$(PORT) (Ctrl-C stops it)"
	$(VENV)/bin/mlflow server --backend-store-uri sqlite:///$(abspath $(RESULTS))/mlflow.db \
	  --host 127.0.0.1 --port $(PORT) --workers 1

clean-profile: ## delete the receipts, tables and figures of PROFILE (the MLflow runs stay)
	rm -rf $(R) $(F)
