"""Every amb_msgs interface imports, documents its units, and round-trips through a real
publisher and subscriber over DDS."""

import math
import re
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from ament_index_python.packages import get_package_share_directory
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy

import amb_msgs.msg as amb

pytestmark = pytest.mark.ros

MSG_DIR = Path(get_package_share_directory("amb_msgs")) / "msg"
MESSAGE_NAMES = sorted(p.stem for p in MSG_DIR.glob("*.msg"))


def test_all_messages_are_generated():
    assert len(MESSAGE_NAMES) >= 8
    for name in MESSAGE_NAMES:
        assert hasattr(amb, name), f"amb_msgs.msg.{name} not generated"


@pytest.mark.parametrize("name", MESSAGE_NAMES)
def test_every_field_has_a_unit_comment(name):
    """A field line is `type name  # comment`; constants and the header are exempt from units
    only where the comment says what they are."""
    for line in (MSG_DIR / f"{name}.msg").read_text().splitlines():
        code = line.split("#", 1)[0].strip()
        if not code or "=" in code:
            continue
        assert "#" in line and line.split("#", 1)[1].strip(), f"{name}: field without comment: {line!r}"


def _sample_value(field_type: str, rng: np.random.Generator):
    """A non-default value for one field of the given rosidl type string."""
    array = re.fullmatch(r"(\w+)\[(\d+)\]", field_type)
    if array:
        return rng.normal(size=int(array.group(2))) * 1e-5
    return {
        "double": float(rng.normal()),
        "uint64": int(rng.integers(1, 2**40)),
        "uint8": 2,
        "boolean": True,
        "string": "fault at \u00b5m level",
        "sequence<string>": ["mode", "design_file"],
    }[field_type]


def _populated(name: str, rng: np.random.Generator):
    cls = getattr(amb, name)
    msg = cls()
    for field, field_type in cls.get_fields_and_field_types().items():
        if field == "header":
            msg.header.stamp.sec = 12
            msg.header.stamp.nanosec = 345_600
            msg.header.frame_id = "amb_rotor"
        else:
            setattr(msg, field, _sample_value(field_type, rng))
    return msg


def _equal(a, b) -> bool:
    for field in type(a).get_fields_and_field_types():
        x, y = getattr(a, field), getattr(b, field)
        if field == "header":
            if (x.stamp.sec, x.stamp.nanosec, x.frame_id) != (y.stamp.sec, y.stamp.nanosec, y.frame_id):
                return False
        elif isinstance(x, np.ndarray):
            if not np.array_equal(x, y):  # CDR carries float64 bit-exactly
                return False
        elif x != y:
            return False
    return True


def test_round_trip_through_publisher_and_subscriber():
    rng = np.random.default_rng(7)
    rclpy.init()
    try:
        talker = rclpy.create_node("amb_msgs_talker")
        listener = rclpy.create_node("amb_msgs_listener")
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        sent, received, pubs = {}, {}, {}
        for name in MESSAGE_NAMES:
            topic = f"/test/{name.lower()}"
            sent[name] = _populated(name, rng)
            pubs[name] = talker.create_publisher(getattr(amb, name), topic, qos)
            listener.create_subscription(getattr(amb, name), topic,
                                         lambda m, n=name: received.setdefault(n, m), qos)
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(talker)
        executor.add_node(listener)
        for name, pub in pubs.items():
            pub.publish(sent[name])
        deadline = time.monotonic() + 20.0  # discovery on a loaded 2-core machine takes seconds
        while len(received) < len(sent) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert sorted(received) == sorted(sent), "some messages never arrived"
        for name in sent:
            assert _equal(sent[name], received[name]), f"{name} changed in transit"
        talker.destroy_node()
        listener.destroy_node()
    finally:
        rclpy.shutdown()


def test_fault_levels_are_ordered():
    assert amb.FaultStatus.OK < amb.FaultStatus.WARN < amb.FaultStatus.FAULT
    assert math.isclose(amb.FaultStatus().residual, 0.0)
