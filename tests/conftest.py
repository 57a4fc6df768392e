"""Session-wide test setup: an isolated DDS domain per test session, and the commissioning LQGi
that the graph tests levitate the rotor with."""

import os
import tempfile

import pytest

# Each test session gets its own DDS domain on localhost, so that two suites (or a suite and a
# demo) running on one machine never hear each other's topics. Node processes inherit it.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="amb-ros-log-"))


@pytest.fixture(scope="session")
def controller_file(tmp_path_factory):
    """The default weighted LQGi from the rig's reduced model (what ``experiment`` designs)."""
    from amb_control.cli.design import design_from_file, reduce_rig
    from amb_control.lqgi import LQGiDesignParams

    d = tmp_path_factory.mktemp("commissioning")
    reduce_rig(d / "model.npz")
    design_from_file(d / "model.npz", d / "lqgi.npz", LQGiDesignParams())
    return d / "lqgi.npz"
