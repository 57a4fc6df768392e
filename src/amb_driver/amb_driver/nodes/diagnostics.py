"""Health on /diagnostics (diagnostic_msgs/DiagnosticArray), the same way from every node.

Each node owns one ``NodeDiagnostics``; about once a second of wall time (a steady-clock timer, so
it reports while a lockstep loop stands still) it calls the node's ``report()``, which returns the
level, a one-line message and the figures to publish (loop counts, late or missing messages,
rejected inputs, active mode). The status is named ``<node name>: <what>`` with the node name as
hardware id, as ros2 diagnostic aggregators expect.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

# Levels as integers (the message field is a byte).
OK, WARN, ERROR, STALE = (int.from_bytes(b, "little") for b in (
    DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR, DiagnosticStatus.STALE))

# Reliable, not latched: a monitor that joins late wants the next report, not old ones.
DIAGNOSTICS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


@dataclass
class Health:
    """One report: the level (OK, WARN, ERROR), a short message and named figures."""

    level: int
    message: str
    values: Mapping[str, Any] = field(default_factory=dict)


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


class NodeDiagnostics:
    """Publishes ``report()`` on /diagnostics every ``period_s`` of wall time and on ``publish()``."""

    def __init__(self, node: Node, what: str, report: Callable[[], Health], period_s: float = 1.0) -> None:
        self._node = node
        self._report = report
        self._name = f"{node.get_name()}: {what}"
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.published = 0
        node.create_timer(period_s, self.publish, clock=self._steady)

    def publish(self) -> None:
        health = self._report()
        status = DiagnosticStatus(level=bytes([health.level]), name=self._name, message=health.message,
                                  hardware_id=self._node.get_name())
        status.values = [KeyValue(key=str(k), value=_text(v)) for k, v in health.values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(msg)
        self.published += 1
