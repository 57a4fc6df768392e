"""CDR encoding of the per-sample messages: /amb/sensors, /amb/currents, /amb/reference,
/amb/addon/correction, /rectifier/measurement and /rectifier/duty.

The driver and the stabilizer exchange one BearingSensors and one CoilCurrents message per sample.
Converting a message to or from a rosidl Python object costs more than the control law itself. So
the lockstep path packs and unpacks them as the standard serialized form (XCDR1 little endian, the
bytes rclpy's ``serialize_message`` produces; tests hold the two to equality) and publishes and
takes them raw. So do the nodes beside the loop (add-on, orbit reference, fault monitor,
recorders), the rectifier's driver and controller, and the experiment runners: each of them handles
every sample. A buffer that does not decode raises ``struct.error``; a node refuses and reports it
(``decode_or_report``).
Events, diagnostics and parameters stay ordinary messages.
"""

from __future__ import annotations

import math
import struct
from typing import Callable, NamedTuple, TypeVar

from rclpy.serialization import serialize_message

from amb_msgs.msg import BearingSensors

T = TypeVar("T")

_STAMP = struct.Struct("<iI")          # builtin_interfaces/Time: sec, nanosec
_U32 = struct.Struct("<I")
_SENSORS = struct.Struct("<Q4d2ddd2d2dd?")  # sample .. touchdown, naturally aligned after the header
_CURRENTS = struct.Struct("<Q4d")        # sample and 4 values: CoilCurrents, PositionReference, RectifierMeasurement
_DUTY = struct.Struct("<Qd")             # sample, duty (RectifierDuty)
_ENCAPSULATION = 4                       # CDR header bytes before the payload


def _body_offset(buf: bytes | bytearray | memoryview) -> int:
    """Buffer offset of the first field after std_msgs/Header (8-byte aligned uint64 sample)."""
    (length,) = _U32.unpack_from(buf, _ENCAPSULATION + 8)
    payload = 12 + length                 # stamp (8) + string length (4) + characters and NUL
    payload = (payload + 7) & ~7          # the uint64 that follows is 8-aligned in the payload
    return _ENCAPSULATION + payload


_SAMPLE = struct.Struct("<Q")


def sample_of(buf: bytes | bytearray | memoryview) -> int:
    """The ``sample`` index of any serialized amb_msgs message (std_msgs/Header, then uint64 sample)."""
    (sample,) = _SAMPLE.unpack_from(buf, _body_offset(buf))
    return sample


def stamped_header(sec: int, nanosec: int, frame_id: str = "") -> bytes:
    """A serialized std_msgs/Header, for ``CurrentsEncoder``, ``CorrectionEncoder`` or ``pack_duty``."""
    name = frame_id.encode("utf-8")
    return _STAMP.pack(sec, nanosec) + _U32.pack(len(name) + 1) + name + b"\x00"


def header_bytes(buf: bytes | bytearray | memoryview) -> bytes:
    """The serialized header (stamp and frame_id) of a BearingSensors or CoilCurrents buffer."""
    (length,) = _U32.unpack_from(buf, _ENCAPSULATION + 8)
    return bytes(buf[_ENCAPSULATION:_ENCAPSULATION + 12 + length])


class SensorsEncoder:
    """Packs one sensor sample into a reusable serialized BearingSensors buffer."""

    def __init__(self, frame_id: str = "amb_rotor") -> None:
        template = BearingSensors()
        template.header.frame_id = frame_id
        self._buf = bytearray(serialize_message(template))
        self._body = _body_offset(self._buf)

    def pack(self, sec: int, nanosec: int, sample: int, positions, tip, encoder_angle: float,
             spin_hz: float, housing_accel, tip_force, touchdown: bool, injection_hz: float = math.nan) -> bytes:
        buf = self._buf
        _STAMP.pack_into(buf, _ENCAPSULATION, sec, nanosec)
        _SENSORS.pack_into(buf, self._body, sample, positions[0], positions[1], positions[2],
                           positions[3], tip[0], tip[1], encoder_angle, spin_hz,
                           housing_accel[0], housing_accel[1], tip_force[0], tip_force[1], injection_hz,
                           touchdown)
        return bytes(buf)


def unpack_sensors(buf: bytes) -> tuple[int, tuple[float, float, float, float]]:
    """(sample, positions) of a serialized BearingSensors message: all the stabilizer needs."""
    values = _SENSORS.unpack_from(buf, _body_offset(buf))
    return values[0], values[1:5]


class SensorSample(NamedTuple):
    """Every field of a BearingSensors message after its header."""

    sample: int
    positions: tuple[float, float, float, float]
    tip: tuple[float, float]
    encoder_angle: float
    spin_hz: float
    housing_accel: tuple[float, float]
    tip_force: tuple[float, float]
    injection_hz: float
    touchdown: bool


def unpack_sensor_sample(buf: bytes) -> SensorSample:
    """The whole sample of a serialized BearingSensors message."""
    v = _SENSORS.unpack_from(buf, _body_offset(buf))
    return SensorSample(v[0], v[1:5], v[5:7], v[7], v[8], v[9:11], v[11:13], v[13], v[14])


def decode_or_report(decode: Callable[[bytes], T], buf: bytes, type_name: str, logger) -> T | None:
    """``decode(buf)``, or None after logging (throttled) that the ``type_name`` message could not
    be decoded: a malformed message from the wire is refused, never fatal."""
    try:
        return decode(buf)
    except struct.error:
        logger.error(f"a {type_name} message of {len(buf)} bytes could not be decoded", throttle_duration_sec=1.0)
        return None


def _stamped(header: bytes, body: struct.Struct) -> tuple[bytearray, int]:
    """A zeroed buffer with the encapsulation and ``header``, and the offset of the body after it."""
    length = (len(header) + 7) & ~7  # the uint64 after the header is 8-aligned in the payload
    payload = bytearray(_ENCAPSULATION + length + body.size)
    payload[:_ENCAPSULATION] = b"\x00\x01\x00\x00"
    payload[_ENCAPSULATION:_ENCAPSULATION + len(header)] = header
    return payload, _ENCAPSULATION + length


class CurrentsEncoder:
    """Packs the command answering a sample, with that sample's header, as serialized CoilCurrents;
    the same bytes serve PositionReference and RectifierMeasurement (header, sample, 4 float64)."""

    def pack(self, header: bytes, sample: int, currents) -> bytes:
        payload, body = _stamped(header, _CURRENTS)
        _CURRENTS.pack_into(payload, body, sample, currents[0], currents[1], currents[2], currents[3])
        return bytes(payload)


def pack_duty(header: bytes, sample: int, duty: float) -> bytes:
    """A serialized RectifierDuty: the duty answering ``sample``, with that sample's header."""
    payload, body = _stamped(header, _DUTY)
    _DUTY.pack_into(payload, body, sample, duty)
    return bytes(payload)


def unpack_duty(buf: bytes) -> tuple[int, float]:
    """(sample, duty) of a serialized RectifierDuty message."""
    return _DUTY.unpack_from(buf, _body_offset(buf))


def unpack_currents(buf: bytes) -> tuple[int, tuple[float, float, float, float]]:
    """(sample, currents) of a serialized CoilCurrents message; PositionReference and
    RectifierMeasurement have the same layout (``unpack_reference``, ``unpack_rectifier_measurement``)."""
    values = _CURRENTS.unpack_from(buf, _body_offset(buf))
    return values[0], values[1:5]


unpack_reference = unpack_currents
unpack_rectifier_measurement = unpack_currents  # (sample, (v_s, i_L, v_C, source angle))


def unpack_correction(buf: bytes) -> tuple[int, tuple[float, float, float, float], str]:
    """(sample, correction, controller) of a serialized ReferenceCorrection message."""
    body = _body_offset(buf)
    values = _CURRENTS.unpack_from(buf, body)
    at = body + _CURRENTS.size
    (length,) = _U32.unpack_from(buf, at)   # characters and the NUL; 4-aligned after the doubles
    if length < 1 or at + 4 + length > len(buf):
        raise struct.error(f"a string of {length} bytes does not fit the {len(buf)}-byte buffer")
    return values[0], values[1:5], bytes(buf[at + 4:at + 3 + length]).decode("utf-8", "replace")


class CorrectionEncoder:
    """Packs an add-on's correction for sample k as serialized ReferenceCorrection."""

    def pack(self, header: bytes, sample: int, correction, controller: str) -> bytes:
        name = controller.encode("utf-8")
        payload, body = _stamped(header, _CURRENTS)
        payload += bytes(4 + len(name) + 1)
        _CURRENTS.pack_into(payload, body, sample, correction[0], correction[1], correction[2], correction[3])
        _U32.pack_into(payload, body + _CURRENTS.size, len(name) + 1)
        payload[body + _CURRENTS.size + 4:-1] = name
        return bytes(payload)


# A CoilCurrents command with its source has the ReferenceCorrection layout (header, sample, four
# float64, one string): the same encoder and decoder serve it.
CommandEncoder = CorrectionEncoder
unpack_command = unpack_correction  # (sample, currents, source) of a serialized CoilCurrents


def stamp_ns(raw: bytes | bytearray | memoryview) -> int:
    """The time stamp of a serialized message whose first field is a builtin_interfaces/Time (every
    amb_msgs message through its std_msgs/Header, rosgraph_msgs/Clock), in ns."""
    sec, nanosec = _STAMP.unpack_from(raw, _ENCAPSULATION)
    return sec * 1_000_000_000 + nanosec


def message_class(type_name: str) -> type:
    """The Python class of ``pkg/msg/Type``; rclpy needs it for a subscription or publisher even
    when the messages go raw. ImportError or AttributeError if this installation lacks it."""
    import importlib

    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)
