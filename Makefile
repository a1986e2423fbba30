# Set-up is two commands: `make demo` and `make test`. Both create .venv when missing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: demo test test-all lint bench install clean

$(STAMP): pyproject.toml requirements-nodeps.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	$(BIN)/python -m pip install -q --no-deps -r requirements-nodeps.txt
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/payload-app sitl run --duration 60 --out out/

lint: $(STAMP)
	$(BIN)/ruff check payload_app sitl tests
	$(BIN)/mypy

test: lint
	$(BIN)/python -m pytest -n 2 -m "not slow" $(PYTEST_ARGS)

test-all: lint
	$(BIN)/python -m pytest -n 2 $(PYTEST_ARGS)

bench: $(STAMP)
	for t in mavlink track sensors detector pipeline; do $(BIN)/payload-app bench $$t || exit 1; done

install: $(STAMP)
	$(BIN)/payload-app install-units

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
