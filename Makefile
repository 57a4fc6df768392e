# The two entry points of the README. Each sets the workspace up on first use (scripts/setup.sh is
# idempotent and incremental), then does its job inside the environment of scripts/env.sh.
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
PYTEST_ARGS ?=

.PHONY: setup test demo clean

setup:
	@bash scripts/setup.sh

test: setup
	@source scripts/env.sh && python -m pytest tests $(PYTEST_ARGS)

demo: setup
	@source scripts/env.sh && demo --out results

clean:
	rm -rf build install log
