# The two commands of the quickstart. Both set everything up first (scripts/setup.sh).
VENV ?= .venv
EXPERIMENT ?= configs/three_boxes.yaml

.PHONY: setup experiment test bench

setup:
	@bash scripts/setup.sh

experiment: setup
	$(VENV)/bin/mail-lfd run $(EXPERIMENT)

# One pytest process per core, at most TEST_PROCESSES, each taking whole test files (README.md,
# "Tests and benchmarks": most tests keep one core busy, so 2 processes on 2 cores save a third).
TEST_PROCESSES ?= 4
test: setup
	$(VENV)/bin/python -m pytest -q -n auto --maxprocesses $(TEST_PROCESSES) --dist loadfile

bench: setup
	@for b in tests/bench/*.py; do echo "== $$b"; $(VENV)/bin/python $$b --quick | tail -n 1; done
