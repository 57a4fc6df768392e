"""Session-wide test setup: an isolated DDS domain and a check that the workspace is sourced."""

import os
import tempfile

import pytest

# Each test session gets its own DDS domain on localhost, so that two suites (or a suite and a
# demo) running on one machine never hear each other's topics. Node processes inherit it.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="amb-ros-log-"))


def pytest_sessionstart(session: pytest.Session) -> None:
    if "AMB_WORKSPACE" not in os.environ:
        raise pytest.UsageError(
            "the workspace environment is not loaded: run `make test`, or "
            "`source scripts/env.sh` before calling pytest"
        )
