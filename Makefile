# The two commands of the README: `make demo` (the main job) and `make test` (the test suite).
# Both create ./.venv on first use with nothing but Python 3.11 on the machine.

PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: venv demo test lint stack compose-check clean

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH (set PYTHON=...)"; exit 1; }
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP)

## the main job: start the stack (local VLM backend, in-process cache without Redis) and run it
demo: $(STAMP)
	$(BIN)/python -m services.demo

## the test suite (unit, contract and end-to-end tests)
test: $(STAMP)
	OMP_WAIT_POLICY=PASSIVE $(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check services tests bench
	$(BIN)/ruff format --check services tests bench
	$(BIN)/mypy services/common

## all four services as local processes until Ctrl-C
stack: $(STAMP)
	$(BIN)/python -m services.launcher

compose-check:
	docker-compose -f docker-compose.yml config -q

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
