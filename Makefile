# Every target sets itself up: `make demo` and `make test` work on a fresh machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# CPU build on disk; a bare `torch` pulls a multi-GB CUDA build, so it goes in first.
TORCH := torch==2.13.0
# Where no CPU wheel is on offer to pip (this project's machines have one on disk), PyPI's
# Linux wheel is the CUDA build: `make venv TORCH_INDEX=https://download.pytorch.org/whl/cpu`
# takes the CPU build from PyTorch's own index instead (2.13.0+cpu satisfies the pin).
TORCH_INDEX ?=

.DEFAULT_GOAL := help
.PHONY: help venv demo test lint bench constraints clean

help: ## List targets
	@awk 'BEGIN {FS = ":.*## "} /^[a-zA-Z_-]+:.*## / {printf "  %-12s %s\n", $$1, $$2}' $(MAKEFILE_LIST)

venv: $(STAMP) ## Create .venv and install the project with pinned dependencies (idempotent)

$(PY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml constraints.txt | $(PY)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install -c constraints.txt $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) $(TORCH)
	$(PY) -m pip install -c constraints.txt -e '.[dev]'
	touch $@

demo: venv ## Run the end-to-end demo (plots under demo_output/)
	$(PY) -m workflows.demo

test: venv ## Run the test suite, slow tests included
	$(PY) -m pytest -q

lint: venv ## ruff check, ruff format --check and mypy
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

bench: venv ## Time the labeler and print JSON (record results in docs/benchmarks.md)
	$(PY) benchmarks/labeler.py --json

constraints: venv ## Regenerate constraints.txt from the current .venv
	@{ sed -n '/^#/p' constraints.txt; \
	  $(VENV)/bin/pip freeze --exclude-editable | grep -vi '^capture-planner' \
	    | sed 's/^torch==\(.*\)+cpu$$/torch==\1/'; } > constraints.txt.new
	mv constraints.txt.new constraints.txt

clean: ## Remove caches and build outputs (keeps .venv, data and MLflow runs)
	rm -rf build dist *.egg-info .pytest_cache .mypy_cache .ruff_cache demo_output
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -print -exec rm -rf {} +
