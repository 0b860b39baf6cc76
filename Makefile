# Two commands do all set-up on a fresh machine:
#   make demo   - create .venv, install, run the closed-loop demo on the embedded default
#   make test   - create .venv, install with test extras, run the test suite
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-all

.PHONY: demo test lint typecheck bench model evaluate clean safety safety-coverage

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

bench: $(STAMP)
	$(BIN)/python -m tests.bench.run_all

model: $(STAMP)
	DBW_GATEWAY=$(BIN)/dbw-gateway models/make_default.sh

evaluate: $(STAMP)
	$(BIN)/dbw-gateway evaluate headline -o reports/headline
	$(BIN)/dbw-gateway evaluate sweep -o reports/sweep
	$(BIN)/dbw-gateway evaluate drives -o reports/drives

clean:
	rm -rf $(VENV) build *.egg-info
