# Two commands on a fresh machine: `make demo` and `make test`. Both set up .venv on first use.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
OUT ?= out

.PHONY: setup test test-e2e test-all lint demo bench reproduce docs graph clean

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
	$(PY) tools/import_graph.py            # fails on any import circle (lazy imports included)
	$(VENV)/bin/lint-imports               # the layer contracts in pyproject.toml ([tool.importlinter])

# the documentation site into site/: the CLI reference and the benchmarks page generated first (from the typer
# app and bench/results/*.json), then `mkdocs build --strict` (no broken link, no missing page); `mkdocs serve`
# browses it. The docs extra is installed on first use.
docs: $(STAMP)
	@$(PY) -c "import mkdocs, material, mkdocstrings" 2>/dev/null || $(PY) -m pip install --quiet -e '.[docs]'
	$(PY) tools/cli_reference.py docs/cli.md
	$(PY) tools/bench_page.py docs/benchmarks.md
	$(VENV)/bin/mkdocs build --strict

# the layers' import graph for docs/architecture.md, drawn from the code (Graphviz's `dot`: apt-get install graphviz)
graph: $(STAMP)
	$(PY) tools/import_graph.py --dot docs/img/layers.dot --stages-dot docs/img/stages.dot
	dot -Tsvg docs/img/layers.dot -o docs/img/layers.svg
	dot -Tsvg docs/img/stages.dot -o docs/img/stages.svg

demo: $(STAMP)
	$(VENV)/bin/equicycle demo --out $(OUT)

reproduce: $(STAMP)
	$(VENV)/bin/equicycle reproduce --out $(OUT)/reproduce

bench: $(STAMP)
	@for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache site
