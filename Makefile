# Two commands do all set-up on a fresh machine:
#   make demo   - create .venv, install, run the closed-loop demo on the embedded default
#   make test   - create .venv, install with test extras, run the test suite
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-all

.PHONY: demo test lint typecheck bench model evaluate clean safety safety-coverage wheel compiled compiled-check

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[all]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/dbw-gateway demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

# The safety gate and the output checker (docs/safety.md): 100 % line and branch coverage (CI runs
# this), then mutation testing with mutmut, every survivor explained (about 10 min: not in CI).
safety-coverage: $(STAMP)
	$(BIN)/python -m pytest -q -p no:cacheprovider tests/test_checker.py tests/test_safety.py \
	    tests/test_safety_extra.py --cov=dbw_gateway.checker --cov=dbw_gateway.safety --cov-branch \
	    --cov-report=term-missing --cov-fail-under=100

safety: safety-coverage
	$(BIN)/python tests/safety_mutation.py

# mypy --check-untyped-defs on gateway/ and tools/ ([tool.mypy] in pyproject.toml)
typecheck: $(STAMP)
	$(BIN)/python -m mypy

bench: compiled
	$(BIN)/python -m tests.bench.run_all

# The wheel for the car: the control cycle compiled with mypyc (setup.py), for this machine's CPython
# and CPU architecture (build it on, or for, the car): dist/dbw_gateway-*.whl.
wheel: $(STAMP)
	rm -rf build
	$(BIN)/pip install -q "setuptools>=77" "mypy>=1.8"
	DBW_GATEWAY_COMPILE=1 $(BIN)/pip wheel --no-build-isolation --no-deps -q -w dist .

# The same build installed apart (build/compiled), for the benchmarks and the check below.
compiled: $(STAMP)
	rm -rf build
	$(BIN)/pip install -q "setuptools>=77" "mypy>=1.8"
	DBW_GATEWAY_COMPILE=1 $(BIN)/pip wheel --no-build-isolation --no-deps -q -w build/wheel .
	$(BIN)/pip install -q --no-deps --target build/compiled build/wheel/dbw_gateway-*.whl

# The compiled build checked (CI): the cycle's tests run against it, and one closed loop compared to
# the bit with the pure-Python build (tests/test_compiled.py).
COMPILED_TESTS = tests/test_compiled.py tests/test_core.py tests/test_core_rate.py tests/test_compensator.py \
    tests/test_codec.py tests/test_safety.py tests/test_safety_extra.py tests/test_guard.py \
    tests/test_adaptation.py tests/test_online.py tests/test_predictor.py tests/test_schedule.py \
    tests/test_features.py tests/test_loop.py tests/test_checker.py
compiled-check: compiled
	DBW_GATEWAY_COMPILED=$(CURDIR)/build/compiled PYTHONPATH=$(CURDIR)/build/compiled \
	    $(BIN)/python -m pytest -q -p no:cacheprovider $(COMPILED_TESTS)

model: $(STAMP)
	DBW_GATEWAY=$(BIN)/dbw-gateway models/make_default.sh

evaluate: $(STAMP)
	$(BIN)/dbw-gateway evaluate headline -o reports/headline
	$(BIN)/dbw-gateway evaluate sweep -o reports/sweep
	$(BIN)/dbw-gateway evaluate drives -o reports/drives

clean:
	rm -rf $(VENV) build dist *.egg-info
