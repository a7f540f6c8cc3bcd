# graspline: `make all` runs the whole DAG on the synthetic world; `make test` runs the tests;
# `make help` lists every target.
SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
.DELETE_ON_ERROR:
MAKEFLAGS += --warn-undefined-variables

PROFILE ?= default
SOURCE ?=
ARGS ?=
STAGE ?=
MESH ?=
INSTRUCTION ?=
PYTHON ?= python3.11
VENV := .venv
GRASPLINE := $(VENV)/bin/graspline
STAMP := $(VENV)/.installed
# One make target per stage, named after it with dashes; added as stages land.
STAGES := ingest pseudo-label render-views crowd-scores action-affordance action-segmentation instructions point-affordance grasp-model execute report
RUN = $(GRASPLINE) run --profile $(PROFILE) $(if $(SOURCE),--param ingest.source=$(SOURCE)) $(ARGS)

.PHONY: help setup system all test sweep bench status gc lock verify dag $(STAGES) review-simulate grasp

setup: $(STAMP) ## the virtual environment in .venv, with graspline installed editable (the default goal)

$(STAMP): pyproject.toml | system
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --upgrade pip
	$(VENV)/bin/python -m pip install -q -e '.[test]' --config-settings editable_mode=compat
	@# pip compiles what it installs, but not an editable checkout: bytecode now, so that a no-op run does not
	@# compile the engine and the stage declarations where PYTHONDONTWRITEBYTECODE is set (Docker images, CI)
	$(VENV)/bin/python -m compileall -q pipeline schemas stages hoi bench
	@touch $@

system: ## the system packages pip cannot bring (libusb; chromium for the sheet test), installed when root
	@.ci/system-packages

# Each `target: … ## text` line gives one row; the stage targets share theirs, `%` standing for the stage.
help: ## this list
	@awk -F ':[^#]*## ' -v stages='$(STAGES)' '/^[$$a-z][^:]*:[^=#]*## / { \
	  n = split($$1 == "$$(STAGES)" ? stages : $$1, names, " "); \
	  for (i = 1; i <= n; i++) { stage = names[i]; gsub(/-/, "_", stage); text = $$2; gsub(/%/, stage, text); \
	    printf "  %-24s %s\n", names[i], text } }' $(MAKEFILE_LIST)

# The scheduler runs every stage whose upstream is built, side by side within the machine's cores
# (`--jobs`), longest remaining path first; same keys and bytes as one stage at a time.
all: setup ## build the whole DAG (PROFILE=tiny|default|full, SOURCE=format:path, ARGS=...)
	$(RUN)

$(STAGES): setup ## build % and what is stale upstream
	$(RUN) $(subst -,_,$@)

# One pytest worker per core (pytest-xdist): the tiny DAG's store is built once and shared (tests/e2e/conftest.py).
test: setup ## ruff, then the tests, a worker per core (ARGS: pytest's, e.g. ARGS=tests/pipeline, ARGS="-n 0")
	$(VENV)/bin/ruff check .
	$(VENV)/bin/python -m pytest -q -n auto $(ARGS)

# A stage over seeds and param values: make sweep STAGE=pseudo_label ARGS="--seeds 0,1,2 --metrics test_accuracy"
sweep: setup ## build STAGE over seeds and param values, and tabulate its metrics (ARGS="--seeds 0,1,2 ...")
	$(GRASPLINE) sweep $(STAGE) --profile $(PROFILE) $(if $(SOURCE),--param ingest.source=$(SOURCE)) $(ARGS)

bench: setup ## measure speed, JSON in bench/results/ (ARGS=engine ... picks benchmarks; default: all)
	$(GRASPLINE) bench $(ARGS)

status: setup ## each stage: up to date, stale (why) or missing
	$(GRASPLINE) status --profile $(PROFILE)

verify: setup ## re-hash every file of the current artifacts
	$(GRASPLINE) verify --profile $(PROFILE)

lock: setup ## write every stage's key and artifact digest to graspline.lock
	$(GRASPLINE) lock --profile $(PROFILE)

dag: setup ## the stages and what each reads
	$(GRASPLINE) dag

gc: setup ## delete artifacts no profile points at and no lock names (ARGS=--dry-run)
	$(GRASPLINE) gc $(ARGS)

# Grasps for your own object: make grasp MESH=mug.obj INSTRUCTION="Hold the mug by its handle." ARGS="--n 8 --up y"
grasp: setup ## grasps for your mesh from the trained generator (MESH=path INSTRUCTION="..." ARGS="--n 16 --scale 0.001")
	$(GRASPLINE) grasp --mesh "$(MESH)" --instruction "$(INSTRUCTION)" --profile $(PROFILE) $(ARGS)

# Fill the next round's verdicts from the sealed truth (synthetic world only; annotator "SIMULATED …").
review-simulate: setup ## simulated verdicts for pseudo_label's next sheet (ARGS="--round K --overwrite")
	$(GRASPLINE) review-simulate --profile $(PROFILE) $(ARGS)

# The image branch: Table 1's rows (pathways x size head, and one view per object) as action_affordance
# runs, then a table of their cross-validated figures; simulated verdicts on the segmentation sheet.
.PHONY: ablation review-simulate-images
ablation: setup ## Table 1's rows as action_affordance builds, and their table
	$(GRASPLINE) ablation --profile $(PROFILE) $(ARGS)

review-simulate-images: setup ## simulated verdicts on action_segmentation's sheet (ARGS="--annotators N")
	$(GRASPLINE) review-simulate-images --profile $(PROFILE) $(ARGS)
