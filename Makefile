# fcls: `make help` lists the targets. Every target sets up .venv when needed.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
FCLS := $(VENV)/bin/fcls
STAMP := $(VENV)/.installed
OUT := out
# Test processes (pytest-xdist); `make test TEST_JOBS=0` runs the suite in this process.
TEST_JOBS ?= 2

.DEFAULT_GOAL := help
.PHONY: help venv demo sample-data thesis study test test-slow bench bench-short lint format clean wheel mutation

help: ## List the targets
	@grep -hE '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP) ## Create .venv and install fcls with its test tools

demo: $(STAMP) ## The lab workflow on sample_data/: identify, replay through every compensator, report
	@mkdir -p $(OUT)/demo
	$(FCLS) identify sample_data/ident_*.h5 -o $(OUT)/demo/params.toml --report $(OUT)/demo/identify.html --force
	$(FCLS) compensate sample_data/rig_turnaround.h5 --params $(OUT)/demo/params.toml -o $(OUT)/demo/replay --force
	$(FCLS) report $(OUT)/demo/replay -o $(OUT)/demo/report.html --json $(OUT)/demo/metrics.json --force
	@echo "identification: $(abspath $(OUT)/demo/identify.html)"
	@echo "report: $(abspath $(OUT)/demo/report.html)"

sample-data: $(STAMP) ## Regenerate sample_data/ from fixed seeds
	$(PY) -m fcls_cli.sampledata sample_data

THESIS := $(OUT)/thesis
RIG := --reference turnaround --duration 60 --set sensors.encoder_resolution=1.32e-5 \
	--set sensors.tacho_noise=0.05 --set plant.Fc_pos=2.0388e-3 --set plant.Fc_neg=2.2427e-3 \
	--set plant.Fs_neg=2.816e-3 --set disturbances.drift=ramp --set disturbances.drift_amount=0.3

thesis: $(STAMP) ## The thesis's comparison in two reports: ideal simulation and a rig-like plant
	@mkdir -p $(THESIS)
	$(FCLS) simulate --force --duration 60 -o $(THESIS)/sim.h5
	$(FCLS) simulate --force --preset spreeuwers1999 --duration 20 -o $(THESIS)/spreeuwers.h5
	$(FCLS) simulate --force $(RIG) -o $(THESIS)/rig.h5
	$(FCLS) compensate $(THESIS)/sim.h5 -o $(THESIS)/sim --force --compensator coulomb \
	  --compensator coulomb-lim1000=coulomb:margin=4,tanh_gain=1000 \
	  --compensator coulomb-lim10=coulomb:margin=4,tanh_gain=10 --compensator lugre1
	$(FCLS) compensate $(THESIS)/spreeuwers.h5 -o $(THESIS)/spreeuwers --force --compensator lugre4 \
	  --compensator lugre4-20kHz=lugre4:controller.comp_rate=20 \
	  --compensator lugre4-zero=lugre4:theta1_init=0,theta2_init=0,theta3_init=0,theta4_init=0 \
	  --compensator lugre4_robust
	$(FCLS) compensate $(THESIS)/rig.h5 -o $(THESIS)/rig --force --compensator lfffc --compensator lfffc2 \
	  --compensator coulomb-all=coulomb:tanh_gain=4,margin=4,two_directions=true --compensator lugre1 \
	  --compensator lugre1-naive=lugre1:integration=naive --compensator lugre4 --compensator lugre4_robust \
	  --compensator fixed
	$(FCLS) report $(THESIS)/sim $(THESIS)/spreeuwers --thesis simulation --force \
	  --title "Thesis chapter 3: simulation (fcls2001 sine; spreeuwers1999 for LuGre(4))" \
	  -o $(THESIS)/simulation.html --csv $(THESIS)/simulation.csv
	$(FCLS) report $(THESIS)/rig --thesis rig --force --csv $(THESIS)/rig.csv \
	  --title "Thesis chapter 4: rig-like plant (turnaround, sensors, per-direction friction, drift)" \
	  -o $(THESIS)/rig.html
	@echo "reports: $(abspath $(THESIS)/simulation.html) $(abspath $(THESIS)/rig.html)"

STUDY := $(OUT)/study

$(STUDY)/params.toml: $(STAMP) $(wildcard sample_data/ident_*.h5)
	@mkdir -p $(STUDY)
	$(FCLS) identify sample_data/ident_*.h5 -o $@ --force

study: $(STUDY)/params.toml ## Example studies: coulomb tanh gain x margin; lugre1 vs coulomb over 200 identified plants
	$(FCLS) sweep docs/studies/tanh_margin.toml -o $(STUDY)/tanh_margin --force
	$(FCLS) sweep docs/studies/robust.toml --params $(STUDY)/params.toml -o $(STUDY)/robust --force
	@echo "reports: $(abspath $(STUDY)/tanh_margin/report.html) $(abspath $(STUDY)/robust/report.html)"

test: $(STAMP) ## Run the test suite (fast checks, on TEST_JOBS=2 processes; under 5 minutes)
	$(PY) -m pytest -q -n $(TEST_JOBS)

test-slow: $(STAMP) ## Run the slow checks (CI runs them after make test)
	$(PY) -m pytest -q -m slow -n $(TEST_JOBS)

MUTSTAMP := $(VENV)/.installed-mutation
MODULES ?=

$(MUTSTAMP): $(STAMP)
	$(PY) -m pip install --quiet -e '.[dev,mutation]'
	@touch $(MUTSTAMP)

mutation: $(MUTSTAMP) ## mutmut over the pure-Python modules: score per module, survivors (long; MODULES=...)
	$(PY) -m tests.mutation $(MODULES)

bench: $(STAMP) ## Speed and memory benchmark, PASS/FAIL per target; fails if any misses
	$(PY) -m fcls_cli.bench

bench-short: $(STAMP) ## The benchmark's short form (CI): fewer runs, noise margin on the targets
	$(PY) -m fcls_cli.bench --short

wheel: $(STAMP) ## Build the wheel into dist/
	rm -rf build
	$(PY) -m pip wheel --no-deps --no-build-isolation --no-index -q -w dist .
	rm -rf build

lint: $(STAMP) ## ruff
	$(VENV)/bin/ruff check fcls_cli tests

format: $(STAMP) ## ruff format
	$(VENV)/bin/ruff format fcls_cli tests

clean: ## Remove outputs and caches (keeps .venv)
	rm -rf $(OUT) .pytest_cache .ruff_cache .hypothesis
	find . -name __pycache__ -not -path './.venv/*' -prune -exec rm -rf {} +
