# graspline: `make all` runs the whole DAG on the synthetic world; `make test` runs the tests.
PROFILE ?= default
SOURCE ?=
ARGS ?=
PYTHON ?= python3.11
VENV := .venv
GRASPLINE := $(VENV)/bin/graspline
STAMP := $(VENV)/.installed
# Shared libraries that pip cannot bring, with the Debian package that brings each.
SYSTEM_LIBS := libusb-1.0.so.0:libusb-1.0-0
# One make target per stage, named after it with dashes; added as stages land.
STAGES := ingest
RUN = $(GRASPLINE) run --profile $(PROFILE) $(if $(SOURCE),--param ingest.source=$(SOURCE)) $(ARGS)

.PHONY: setup system all test bench status gc lock verify dag $(STAGES)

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

all: setup
	$(GRASPLINE) run --profile $(PROFILE) $(ARGS)

$(STAGES): setup
	$(RUN) $(subst -,_,$@)

test: setup
	$(VENV)/bin/python -m pytest -q $(ARGS)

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
