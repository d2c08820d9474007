# brainpilot: `make demo` and `make test` work on a fresh clone (they create .venv themselves).
# `make fuzz` runs every fuzz target for FUZZ_CASES cases (atheris if installed, else hypothesis); not part of `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test lint demo bench fuzz soak venv clean

FUZZ_CASES ?= 100000
FUZZ_ARGS ?=

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

# two xdist workers; a module whose tests share a module-scoped fixture marks itself xdist_group (one worker runs it)
TEST_WORKERS ?= 2
test: $(STAMP) lint
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

lint: $(STAMP)
	$(BIN)/lint-imports
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

demo: $(STAMP)
	$(BIN)/brainpilot demo

bench: $(STAMP)
	$(BIN)/python -m benchmarks

fuzz: $(STAMP)
	$(BIN)/python -m tests.fuzz --cases $(FUZZ_CASES) $(FUZZ_ARGS)

# the chaos soak (not part of `make test`; its short version is tests/integration/test_soak_short.py)
SOAK_SEEDS ?= 20
SOAK_MINUTES ?= 30
soak: $(STAMP)
	nice $(BIN)/python -m tests.soak --seeds $(SOAK_SEEDS) --minutes $(SOAK_MINUTES) --out soak_out

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache build *.egg-info
