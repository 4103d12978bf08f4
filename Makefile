# Two commands (see README): `make demo` sets everything up and runs the main job;
# `make test` runs the test suite (setting up first if needed). Set-up is idempotent: a second
# run only checks the stamp file and reinstalls nothing.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.aero_sysid-installed
PIP_LOG := $(VENV)/pip-install.log

.PHONY: setup demo test bench bags test-cpus test-seeds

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

# The numerical tests as two other CPUs would run them (math libraries pick kernels per CPU):
# conservative SSE kernels, then AVX2 ones (docs/testing.md).
NUMERICAL_TESTS := test/identification test/sampling test/estimation test/control test/studies \
	test/sim test/messages test/test_parameter_files.py
CPU_COMPATIBLE := MKL_CBWR=COMPATIBLE OPENBLAS_CORETYPE=Prescott ATEN_CPU_CAPABILITY=default
CPU_AVX2 := MKL_ENABLE_INSTRUCTIONS=AVX2 OPENBLAS_CORETYPE=Haswell

test-cpus: setup
	$(CPU_COMPATIBLE) $(VENV)/bin/python -m pytest -q $(NUMERICAL_TESTS)
	$(CPU_AVX2) $(VENV)/bin/python -m pytest -q $(NUMERICAL_TESTS)

# The seed sweep (network never loses to OLS, 5 seeds x 3 variants; ~15 min) natively and
# under both kernel settings.
test-seeds: setup
	$(VENV)/bin/python -m pytest -q -m slow test/studies/test_noise_sweep.py
	$(CPU_COMPATIBLE) $(VENV)/bin/python -m pytest -q -m slow test/studies/test_noise_sweep.py
	$(CPU_AVX2) $(VENV)/bin/python -m pytest -q -m slow test/studies/test_noise_sweep.py
