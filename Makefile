# Two commands: `make repro` (set up, run the whole DVC pipeline) and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(CURDIR)/$(VENV)/bin
STAMP  := $(VENV)/.installed-$(shell cksum < requirements.lock | cut -d' ' -f1)
export PATH := $(BIN):$(PATH)

.PHONY: setup repro test bench clean-venv

setup: $(STAMP)

$(STAMP): requirements.lock
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.lock
	@rm -f $(VENV)/.installed-*
	@touch $@

repro: setup
	$(BIN)/dvc repro

# The suite runs on every core, up to four (pytest-xdist), each test file on one of them: the end-to-end
# files share one reproduced workspace among their tests. PYTEST_JOBS=0 runs it in this process.
PYTEST_JOBS ?= auto
test: setup
	$(BIN)/python -m pytest -n $(PYTEST_JOBS) --maxprocesses 4 --dist loadfile $(PYTEST_ARGS)

bench: setup
	$(BIN)/python benchmarks/bench_pipeline.py
	$(BIN)/python benchmarks/bench_sim.py

clean-venv:
	rm -rf $(VENV)
