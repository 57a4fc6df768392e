"""Session-wide test setup: an isolated DDS domain per test session."""

import os
import tempfile

# Each test session gets its own DDS domain on localhost, so that two suites (or a suite and a
# demo) running on one machine never hear each other's topics. Node processes inherit it.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="amb-ros-log-"))
