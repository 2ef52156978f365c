# Two commands on a fresh machine: `make demo` and `make test`. Both set up .venv on first use.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
OUT ?= out

.PHONY: setup test lint demo bench reproduce clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip setuptools wheel
	$(PY) -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) tools/import_graph.py            # fails on any import circle (lazy imports included)
	$(VENV)/bin/lint-imports               # the layer contracts in pyproject.toml ([tool.importlinter])

demo: $(STAMP)
	$(VENV)/bin/equicycle demo --out $(OUT)

reproduce: $(STAMP)
	$(VENV)/bin/equicycle reproduce --out $(OUT)/reproduce

bench: $(STAMP)
	@for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
