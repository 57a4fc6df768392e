"""The lockstep path's hand-packed CDR is what rclpy serializes, both ways: same length, same
fields after rclpy deserializes it, same fields when it is unpacked from rclpy's bytes. (Bytes are
not compared: Fast CDR leaves alignment padding uninitialized.)"""

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from amb_msgs.msg import (BearingSensors, CoilCurrents, PositionReference, RectifierDuty, RectifierMeasurement,
                          ReferenceCorrection)
from amb_driver.framework.wire import (CommandEncoder, CorrectionEncoder, CurrentsEncoder, SensorsEncoder,
                                   decode_or_report, unpack_command,
                                   header_bytes, pack_duty, stamped_header, unpack_correction, unpack_currents,
                                   unpack_duty, unpack_rectifier_measurement, unpack_reference,
                                   unpack_sensor_sample, unpack_sensors)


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
        full = unpack_sensor_sample(ref)
        assert (full.sample, full.encoder_angle, full.spin_hz, full.touchdown) == \
            (m.sample, m.encoder_angle, m.spin_hz, m.touchdown)
        for field in ("positions", "tip", "housing_accel", "tip_force"):
            assert getattr(full, field) == tuple(getattr(m, field))


@pytest.mark.parametrize("source", ["/amb_stabilizer", "", "/ns/x"])
@pytest.mark.parametrize("frame_id", ["amb_rotor", "", "xyz", "abcdefgh"])
def test_currents_match_rclpy_serialization(frame_id, source):
    """The stabilizer's command (``CommandEncoder``: the sample's header, the currents and its own
    name as ``source``) is the bytes rclpy serializes; both decoders read it."""
    rng = np.random.default_rng(3)
    s = BearingSensors()
    s.header.frame_id = frame_id
    s.header.stamp.sec, s.header.stamp.nanosec = 5, 123
    c = CoilCurrents(sample=77, source=source)
    c.header = s.header
    c.currents = rng.normal(size=4)
    packed = CommandEncoder().pack(header_bytes(serialize_message(s)), 77, c.currents, source)
    assert len(packed) == len(serialize_message(c))  # (rclpy leaves its alignment padding unset)
    back = deserialize_message(packed, CoilCurrents)
    assert back.header == c.header and back.sample == 77 and np.array_equal(back.currents, c.currents)
    assert back.source == source
    assert unpack_currents(serialize_message(c)) == (77, tuple(c.currents))
    assert unpack_command(serialize_message(c)) == (77, tuple(c.currents), source)


@pytest.mark.parametrize("frame_id", ["amb_rotor", "", "xyz", "abcdefgh"])
def test_reference_and_header_match_rclpy_serialization(frame_id):
    m = PositionReference(sample=12)
    m.header.frame_id = frame_id
    m.header.stamp.sec, m.header.stamp.nanosec = 3, 999_999_999
    m.positions = np.array([1e-6, -2e-6, 3.5e-7, 0.0])
    ref = serialize_message(m)
    assert stamped_header(3, 999_999_999, frame_id) == header_bytes(ref)
    packed = CurrentsEncoder().pack(stamped_header(3, 999_999_999, frame_id), 12, m.positions)
    assert len(packed) == len(ref) and deserialize_message(packed, PositionReference) == m
    assert unpack_reference(ref) == (12, tuple(m.positions))


@pytest.mark.parametrize("controller", ["repetitive", "", "off", "phase_comp", "peak"])
@pytest.mark.parametrize("frame_id", ["", "amb_rotor", "abc"])
def test_correction_matches_rclpy_serialization(controller, frame_id):
    m = ReferenceCorrection(sample=2**40 + 3, controller=controller)
    m.header.frame_id = frame_id
    m.header.stamp.sec, m.header.stamp.nanosec = 7, 100
    m.correction = np.array([-1e-7, 2e-7, 0.5, -0.25])
    ref = serialize_message(m)
    packed = CorrectionEncoder().pack(stamped_header(7, 100, frame_id), m.sample, m.correction, controller)
    assert len(packed) == len(ref) and deserialize_message(packed, ReferenceCorrection) == m
    assert unpack_correction(ref) == (m.sample, tuple(m.correction), controller)


def test_rectifier_messages_match_rclpy_serialization():
    m = RectifierMeasurement(sample=9, source_voltage=16.9, input_current=-0.25, dc_voltage=15.01, source_angle=6.2)
    m.header.frame_id = "rectifier"
    m.header.stamp.sec, m.header.stamp.nanosec = 1, 500
    ref = serialize_message(m)
    packed = CurrentsEncoder().pack(stamped_header(1, 500, "rectifier"), 9, (16.9, -0.25, 15.01, 6.2))
    assert len(packed) == len(ref) and deserialize_message(packed, RectifierMeasurement) == m
    assert unpack_rectifier_measurement(ref) == (9, (16.9, -0.25, 15.01, 6.2))
    d = RectifierDuty(sample=9, duty=-0.375)
    d.header = m.header
    packed = pack_duty(header_bytes(ref), 9, -0.375)
    assert len(packed) == len(serialize_message(d)) and deserialize_message(packed, RectifierDuty) == d
    assert unpack_duty(serialize_message(d)) == (9, -0.375)


class _Logger:
    def __init__(self):
        self.errors = []

    def error(self, text, **_):
        self.errors.append(text)


@pytest.mark.parametrize("decode, msg", [(unpack_sensor_sample, BearingSensors()),
                                         (unpack_reference, PositionReference()),
                                         (unpack_duty, RectifierDuty()),
                                         (unpack_rectifier_measurement, RectifierMeasurement()),
                                         (unpack_correction, ReferenceCorrection(controller="repetitive"))])
def test_a_truncated_message_is_reported_not_raised(decode, msg):
    """A node taking raw messages refuses a buffer that does not decode and names the type; it is
    never fatal (decode_or_report returns None)."""
    whole = serialize_message(msg)
    assert decode(whole) is not None
    log = _Logger()
    for cut in (0, 4, 20, len(whole) - 1):
        assert decode_or_report(decode, whole[:cut], type(msg).__name__, log) is None
    assert len(log.errors) == 4 and all(type(msg).__name__ in e for e in log.errors)
