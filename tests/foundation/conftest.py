"""The workspace tests need the built workspace's environment (scripts/env.sh)."""

import os

import pytest


def pytest_collectstart(collector: pytest.Collector) -> None:
    if "AMB_WORKSPACE" not in os.environ:
        raise pytest.UsageError(
            "the workspace environment is not loaded: run `make test`, or "
            "`source scripts/env.sh` before calling pytest"
        )
