# Two commands a newcomer needs: `make serve` and `make test`. Both create .venv if needed.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# `make serve` installs the runtime set alone (requirements.lock); `make test`, bench and
# scripts/ the dev set (requirements-dev.lock, the runtime pins plus the tools). Both are pinned
# with hashes; `make lock` rewrites them from pyproject.toml (decision 0017).
RUNTIME := $(VENV)/.runtime-installed
STAMP := $(VENV)/.installed
LOCK_OPTIONS := --quiet --generate-hashes --strip-extras --allow-unsafe --no-emit-index-url \
	--no-emit-find-links

.PHONY: serve test lint typecheck unit paper bench lock clean

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(RUNTIME): requirements.lock pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $@

# the dev set holds the runtime set, so it counts as that installed too
$(STAMP): requirements-dev.lock pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -r requirements-dev.lock
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $@ $(RUNTIME)

serve: $(RUNTIME)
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

# after a change to the dependencies in pyproject.toml; keeps every other pin (pip-compile
# --upgrade-package NAME moves one)
lock: $(STAMP)
	$(BIN)/pip-compile $(LOCK_OPTIONS) -o requirements.lock pyproject.toml
	$(BIN)/pip-compile $(LOCK_OPTIONS) --extra dev -c requirements.lock \
		-o requirements-dev.lock pyproject.toml

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
