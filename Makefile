# Two commands (see README): `make demo` sets everything up and runs the main job;
# `make test` runs the test suite (setting up first if needed). Set-up is idempotent: a second
# run only checks the stamp file and reinstalls nothing.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.aero_sysid-installed
PIP_LOG := $(VENV)/pip-install.log

.PHONY: setup demo test bench bags

setup: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	@echo "aero_sysid: installing pinned dependencies into $(VENV) (log: $(PIP_LOG))"
	@$(VENV)/bin/pip install --disable-pip-version-check -r requirements.txt >$(PIP_LOG) 2>&1 \
		|| { grep -v '^WARNING: Location' $(PIP_LOG) | tail -30; exit 1; }
	@$(VENV)/bin/pip install --disable-pip-version-check --no-deps --no-build-isolation -e . \
		>>$(PIP_LOG) 2>&1 || { grep -v '^WARNING: Location' $(PIP_LOG) | tail -30; exit 1; }
	@touch $@
	@echo "aero_sysid: environment ready in $(VENV)"

demo: setup
	$(VENV)/bin/aero-sysid demo

test: setup
	$(VENV)/bin/python -m pytest

bench: setup
	$(VENV)/bin/aero-sysid bench

bags: setup
	$(VENV)/bin/aero-sysid make-bags
