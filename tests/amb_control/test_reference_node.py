"""The reference node against a scripted sensor stream: it answers sample k with the orbit for k + 1,
rejects a malformed runtime change with the reason, and survives non-finite sensor fields."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_msgs.msg import BearingSensors, PositionReference
from amb_control.orbits import OrbitReference, OrbitSettings
from amb_driver.framework.node_processes import NodeProcess
from amb_driver.framework.qos import MONITOR_QOS, SAMPLE_QOS
from graph_probe import GraphProbe

pytestmark = pytest.mark.ros

TS = 1e-4
SPIN = 50.0
ORBIT = dict(shape="oval", frequency_hz=2 * SPIN, amplitude_m=1e-5, oval_ratio=0.5,
             motion="translational", sync="encoder", phase_deg=10.0, ramp_s=1e-3)


def _angle(k: int) -> float:
    return (0.3 + 2 * math.pi * SPIN * k * TS) % (2 * math.pi)


def test_publishes_the_next_samples_orbit_and_survives_bad_input(tmp_path):
    probe = GraphProbe("test_reference_probe")
    got: dict[int, PositionReference] = {}
    pub = probe.node.create_publisher(BearingSensors, "/amb/sensors", SAMPLE_QOS)
    probe.node.create_subscription(PositionReference, "/amb/reference",
                                   lambda m: got.setdefault(m.sample, m), MONITOR_QOS)
    node = NodeProcess("amb_control", "amb_reference_node", ORBIT, log_dir=tmp_path)
    node.start()

    def sensors(k: int, angle: float, spin: float = SPIN) -> None:
        pub.publish(BearingSensors(sample=k, encoder_angle=angle, spin_hz=spin))

    orbit = OrbitReference(OrbitSettings(**ORBIT), TS)  # ramp from the first sample, 0
    try:
        assert probe.spin_until(lambda: pub.get_subscription_count() >= 1 and
                                probe.node.count_publishers("/amb/reference") >= 1, 60), node.log_text()
        samples = [0, 1, 2, 3, 50, 51]  # the ramp, then the full orbit (t >= ramp_s)
        for k in samples:
            sensors(k, _angle(k))
        assert probe.spin_until(lambda: all(k + 1 in got for k in samples), 20), node.log_text()
        assert 0 not in got
        for k in samples:
            want = orbit.reference(k + 1, (k + 1) * TS, _angle(k + 1), SPIN)
            np.testing.assert_allclose(got[k + 1].positions, want, rtol=0, atol=1e-12)
            assert got[k + 1].header.stamp.nanosec == (k + 1) * 100_000
        assert abs(got[52].positions[0]) > 1e-6  # the full orbit, not a ramped one

        # A malformed change is rejected with the reason and changes nothing.
        results = probe.set_parameters("/amb_reference", {"amplitude_m": -1.0})
        assert not results[0].successful and "amplitude_m" in results[0].reason, results[0].reason
        # a set, applied as one or not at all
        (result,) = probe.set_parameters("/amb_reference", {"shape": "circle", "oval_ratio": 0.0}, atomically=True)
        assert not result.successful and "oval_ratio" in result.reason, result.reason

        # Non-finite encoder angle: nothing for k + 1, no crash; the next good sample is answered.
        sensors(60, math.nan)
        sensors(61, _angle(61))
        assert probe.spin_until(lambda: 62 in got, 20), node.log_text()
        assert 61 not in got
        np.testing.assert_allclose(got[62].positions, orbit.reference(62, 62 * TS, _angle(62), SPIN),
                                   rtol=0, atol=1e-12)

        # A spin the orbit is no whole multiple of: zeros, with an error in the log.
        sensors(70, _angle(70), spin=33.0)
        assert probe.spin_until(lambda: 71 in got, 20), node.log_text()
        assert np.all(np.asarray(got[71].positions) == 0.0)
        assert node.running(), node.log_text()
    finally:
        node.stop()
        probe.close()
    log = node.log_text()
    assert "non-finite encoder_angle" in log and "is not a whole multiple of the spin" in log
    assert "Traceback" not in log
