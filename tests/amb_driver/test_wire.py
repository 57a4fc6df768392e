"""The lockstep path's hand-packed CDR is what rclpy serializes, both ways: same length, same
fields after rclpy deserializes it, same fields when it is unpacked from rclpy's bytes. (Bytes are
not compared: Fast CDR leaves alignment padding uninitialized.)"""

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from amb_msgs.msg import BearingSensors, CoilCurrents
from amb_driver.nodes.wire import (CurrentsEncoder, SensorsEncoder, header_bytes, unpack_currents,
                                   unpack_sensors)


@pytest.mark.parametrize("frame_id", ["amb_rotor", "", "a", "abcdefgh", "rig/7"])
def test_sensors_match_rclpy_serialization(frame_id):
    rng = np.random.default_rng(len(frame_id))
    for _ in range(20):
        m = BearingSensors()
        m.header.frame_id = frame_id
        m.header.stamp.sec, m.header.stamp.nanosec = int(rng.integers(0, 2**31)), int(rng.integers(0, 10**9))
        m.sample = int(rng.integers(0, 2**63))
        m.positions, m.tip, m.housing_accel = rng.normal(size=4), rng.normal(size=2), rng.normal(size=2)
        m.tip_force = rng.normal(size=2)
        m.encoder_angle, m.spin_hz, m.touchdown = float(rng.random()), float(rng.random()), bool(rng.random() > .5)
        packed = SensorsEncoder(frame_id).pack(m.header.stamp.sec, m.header.stamp.nanosec, m.sample,
                                               m.positions, m.tip, m.encoder_angle, m.spin_hz,
                                               m.housing_accel, m.tip_force, m.touchdown)
        ref = serialize_message(m)
        assert len(packed) == len(ref)
        back = deserialize_message(packed, BearingSensors)
        assert back.header == m.header and back.sample == m.sample
        assert back.encoder_angle == m.encoder_angle and back.spin_hz == m.spin_hz
        assert back.touchdown == m.touchdown
        for field in ("positions", "tip", "housing_accel", "tip_force"):
            assert np.array_equal(getattr(back, field), getattr(m, field))
        sample, positions = unpack_sensors(ref)
        assert sample == m.sample and positions == tuple(m.positions)


@pytest.mark.parametrize("frame_id", ["amb_rotor", "", "xyz", "abcdefgh"])
def test_currents_match_rclpy_serialization(frame_id):
    rng = np.random.default_rng(3)
    s = BearingSensors()
    s.header.frame_id = frame_id
    s.header.stamp.sec, s.header.stamp.nanosec = 5, 123
    c = CoilCurrents(sample=77)
    c.header = s.header
    c.currents = rng.normal(size=4)
    packed = CurrentsEncoder().pack(header_bytes(serialize_message(s)), 77, c.currents)
    assert len(packed) == len(serialize_message(c))
    back = deserialize_message(packed, CoilCurrents)
    assert back.header == c.header and back.sample == 77 and np.array_equal(back.currents, c.currents)
    assert unpack_currents(serialize_message(c)) == (77, tuple(c.currents))
