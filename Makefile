# Two commands a newcomer needs: `make serve` and `make test`. Both create .venv if needed.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: serve test lint typecheck unit paper bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

serve: $(STAMP)
	$(BIN)/bodycomp serve

LINTED := $(wildcard app tests bench scripts alembic)

lint: $(STAMP)
	$(BIN)/ruff check $(LINTED)
	$(BIN)/ruff format --check $(LINTED)

typecheck: $(STAMP)
	$(BIN)/mypy

unit: $(STAMP)
	$(BIN)/pytest -q

test: lint typecheck unit

paper: $(STAMP)
	$(BIN)/python bench/paper.py

# each bench prints its table and writes bench/results/NAME.json (http_load needs wrk;
# http_load and write_path use PostgreSQL at 127.0.0.1:5432 when it is there)
bench: $(STAMP)
	$(BIN)/python bench/replay.py
	$(BIN)/python bench/cohort.py
	$(BIN)/python bench/allocator.py
	$(BIN)/python bench/startup.py
	$(BIN)/python bench/http_load.py
	$(BIN)/python bench/write_path.py
	$(BIN)/python bench/request_reads.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
