# graspline: `make all` runs the whole DAG on the synthetic world; `make test` runs the tests.
PROFILE ?= default
SOURCE ?=
ARGS ?=
STAGE ?=
PYTHON ?= python3.11
VENV := .venv
GRASPLINE := $(VENV)/bin/graspline
STAMP := $(VENV)/.installed
# Shared libraries that pip cannot bring, with the Debian package that brings each.
SYSTEM_LIBS := libusb-1.0.so.0:libusb-1.0-0
# One make target per stage, named after it with dashes; added as stages land.
STAGES := ingest pseudo-label render-views crowd-scores action-affordance action-segmentation instructions point-affordance
RUN = $(GRASPLINE) run --profile $(PROFILE) $(if $(SOURCE),--param ingest.source=$(SOURCE)) $(ARGS)

.PHONY: setup system all test sweep bench status gc lock verify dag $(STAGES) review-simulate

setup: $(STAMP)

$(STAMP): pyproject.toml | system
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --upgrade pip
	$(VENV)/bin/python -m pip install -q -e '.[test]' --config-settings editable_mode=compat
	@touch $@

system:
	@missing=""; for pair in $(SYSTEM_LIBS); do lib=$${pair%%:*}; pkg=$${pair##*:}; \
	  ldconfig -p 2>/dev/null | grep -q "$$lib" || missing="$$missing $$pkg"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing system packages:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	  else echo "graspline needs system packages:$$missing -- run: sudo apt-get install -y$$missing"; exit 1; fi; fi
	@command -v chromium >/dev/null || { if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing system package: chromium (headless browser for the validation-sheet test)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	  else echo "the validation-sheet browser test needs chromium (skipped without it) -- run: sudo apt-get install -y chromium"; fi; }

# The scheduler runs every stage whose upstream is built, side by side within the machine's cores
# (`--jobs`), longest remaining path first; same keys and bytes as one stage at a time.
all: setup
	$(RUN)

$(STAGES): setup
	$(RUN) $(subst -,_,$@)

test: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/python -m pytest -q $(ARGS)

# A stage over seeds and param values: make sweep STAGE=pseudo_label ARGS="--seeds 0,1,2 --metrics test_accuracy"
sweep: setup
	$(GRASPLINE) sweep $(STAGE) --profile $(PROFILE) $(if $(SOURCE),--param ingest.source=$(SOURCE)) $(ARGS)

bench: setup
	$(VENV)/bin/python -m bench $(ARGS)

status: setup
	$(GRASPLINE) status --profile $(PROFILE)

verify: setup
	$(GRASPLINE) verify --profile $(PROFILE)

lock: setup
	$(GRASPLINE) lock --profile $(PROFILE)

dag: setup
	$(GRASPLINE) dag

gc: setup
	$(GRASPLINE) gc $(ARGS)

# Fill the next round's verdicts from the sealed truth (synthetic world only; annotator "SIMULATED …").
review-simulate: setup
	$(VENV)/bin/python -m stages.pseudo_label.simulate_review --profile $(PROFILE) $(ARGS)

# The image branch: Table 1's rows (pathways x size head, and one view per object) as action_affordance
# runs, then a table of their cross-validated figures; simulated verdicts on the segmentation sheet.
.PHONY: ablation review-simulate-images
ablation: setup
	$(VENV)/bin/python -m stages.action_affordance.ablation --profile $(PROFILE) $(ARGS)

review-simulate-images: setup
	$(VENV)/bin/python -m stages.action_segmentation.simulate --profile $(PROFILE) $(ARGS)
