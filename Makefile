# Two commands on a fresh machine: `make demo` and `make test`. Both set up .venv on first use.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
OUT ?= out

.PHONY: setup test test-e2e test-all lint demo bench reproduce clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip setuptools wheel
	$(PY) -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

# `make test` leaves out the slowest end-to-end files (marker e2e, docs/testing.md); `make test-all` runs everything
test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile -m "not e2e"

test-e2e: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile -m e2e

test-all: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile

lint: $(STAMP)
	$(VENV)/bin/ruff check .

demo: $(STAMP)
	$(VENV)/bin/equicycle demo --out $(OUT)

reproduce: $(STAMP)
	$(VENV)/bin/equicycle reproduce --out $(OUT)/reproduce

bench: $(STAMP)
	@for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
