# The two commands of the README: `make demo` and `make test`. Everything is installed from
# this repository's own files: a venv from pyproject.toml, Debian packages by tools/setup-system.sh.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed-stamp
SYSSTAMP := $(VENV)/.system-stamp

.PHONY: setup demo test test-host test-socketcan lint bench bench-all report study clean

setup: $(STAMP) $(SYSSTAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $@

$(SYSSTAMP): tools/setup-system.sh | $(STAMP)
	bash tools/setup-system.sh
	@touch $@

demo: setup
	$(BIN)/rig launch --road bump --case II --controller qlf --duration 5 --mode lockstep --out runs/demo --force

# Lint first (seconds); then the host suite and the guest's SocketCAN suite side by side: the
# guest runs on one UML CPU, the host suite mostly on one process, and this machine has two.
# Each part's output is printed whole when it ends (--output-sync), and either failing fails.
test: setup lint
	$(MAKE) --no-print-directory -j2 --output-sync=target test-host test-socketcan

test-host: setup
	$(BIN)/python -m pytest -q

test-socketcan: setup
	bash tools/uml/run-socketcan-tests.sh

lint: setup
	$(BIN)/ruff check rig ecu tests tools
	$(BIN)/ruff format --check rig ecu tests tools
	$(BIN)/mypy

# The speed figures (lockstep vs its ceiling, offline hil/zoh, real time vs an empty paced
# loop), each measured in one run with its load average: a few minutes; bench-all: every bench.
bench: setup
	for b in tools/bench_lockstep.py tools/bench_offline.py tools/bench_realtime.py; do \
		$(BIN)/python $$b || exit 1; done

bench-all: setup
	for b in tools/bench*.py; do $(BIN)/python $$b || exit 1; done

report: setup
	$(BIN)/rig report --paper --out docs/report

# The digital-ECU campaign (docs/study/README.md), from scratch: results, report.md, PNGs.
study: setup
	rm -rf docs/study/results docs/study/*.png
	$(BIN)/rig campaign run docs/study/study.toml --out docs/study/results
	$(BIN)/rig campaign report docs/study/results --out docs/study

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
