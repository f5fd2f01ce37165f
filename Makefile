# The two commands of the quickstart. Both set everything up first (scripts/setup.sh).
VENV ?= .venv
EXPERIMENT ?= configs/three_boxes.yaml

.PHONY: setup experiment test bench

setup:
	@bash scripts/setup.sh

experiment: setup
	$(VENV)/bin/mail-lfd run $(EXPERIMENT)

test: setup
	$(VENV)/bin/python -m pytest -q

bench: setup
	@for b in tests/bench/*.py; do echo "== $$b"; $(VENV)/bin/python $$b --quick | tail -n 1; done
