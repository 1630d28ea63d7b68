# fcls: `make help` lists the targets. Every target sets up .venv when needed.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
FCLS := $(VENV)/bin/fcls
STAMP := $(VENV)/.installed
OUT := out

.DEFAULT_GOAL := help
.PHONY: help demo test test-slow bench lint format clean

help: ## List the targets
	@grep -hE '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP) ## Create .venv and install fcls with its test tools

demo: $(STAMP) ## Simulate the thesis's scenario and print where the results are
	@mkdir -p $(OUT)/demo
	$(FCLS) simulate --force --title "thesis scenario: PI alone" -o $(OUT)/demo/run.h5
	$(FCLS) info $(OUT)/demo/run.h5 | head -8
	@echo "demo log: $(abspath $(OUT)/demo/run.h5)"

test: $(STAMP) ## Run the test suite (fast checks; under a few minutes)
	$(PY) -m pytest -q

test-slow: $(STAMP) ## Run the slow checks too (CI runs these)
	$(PY) -m pytest -q -m slow

bench: $(STAMP) ## Speed and memory benchmark, as ratios against references run in the same process
	$(PY) -m fcls_cli.bench

lint: $(STAMP) ## ruff
	$(VENV)/bin/ruff check fcls_cli tests

format: $(STAMP) ## ruff format
	$(VENV)/bin/ruff format fcls_cli tests

clean: ## Remove outputs and caches (keeps .venv)
	rm -rf $(OUT) .pytest_cache .ruff_cache .hypothesis
	find . -name __pycache__ -not -path './.venv/*' -prune -exec rm -rf {} +
