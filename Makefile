# The two entry points of the README. Each sets the workspace up on first use (scripts/setup.sh is
# idempotent and incremental), then does its job inside the environment of scripts/env.sh.
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
PYTEST_ARGS ?=
# pytest-xdist workers: one per core by default, one test file per worker (a file's module fixtures
# are built once), files in the order tests/conftest.py sets (the longest first);
# PYTEST_WORKERS=0 runs the suite in this process, serially.
PYTEST_WORKERS ?= auto

.PHONY: setup lint test demo clean

setup:
	@bash scripts/setup.sh

lint: setup
	@source scripts/env.sh && ruff check src tests benchmarks

test: setup
	@source scripts/env.sh && python -m pytest tests -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder $(PYTEST_ARGS)

demo: setup
	@source scripts/env.sh && demo --out results

clean:
	rm -rf build install log
