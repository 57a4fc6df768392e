"""Health on /diagnostics (diagnostic_msgs/DiagnosticArray), the same way from every node.

Each node owns one ``NodeDiagnostics``; about once a second of wall time (a steady-clock timer, so
it reports while a lockstep loop stands still) it calls the node's ``report()``, which returns the
level, a one-line message and the figures to publish (loop counts, late or missing messages,
rejected inputs, active mode). The status is named ``<node name>: <what>`` with the node name as
hardware id, as ros2 diagnostic aggregators expect.

Every node also counts what it publishes, per topic (``create_counted_publisher``), and reports the
counts as ``published <topic>`` values; at exit its last report is marked ``final``. A recording
of a run is checked against these counts: the bag must hold every message the nodes say they sent.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

# Levels as integers (the message field is a byte).
OK, WARN, ERROR, STALE = (int.from_bytes(b, "little") for b in (
    DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR, DiagnosticStatus.STALE))

# Reliable, and transient-local with a short history: a recorder (a transient-local reader) gets
# the reports sent before it matched, so its bag holds every one the node counts; a monitor that
# reads volatile, as `ros2 topic echo` does, gets only the next ones.
DIAGNOSTICS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Longest a node that ends waits for its readers to acknowledge its last messages (``final``).
#: A live reader answers the writer's next heartbeat, 0.1 s apart with config/fastdds_graph.xml;
#: the budget bounds the wait for a reader that went away without unmatching. With Fast DDS's
#: default 3 s heartbeat it is mostly spent in full.
FINAL_ACK_S = 1.0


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


#: The value key of a node's own count of messages published on a topic.
PUBLISHED_PREFIX = "published "
#: Set in a node's last report, sent as it exits.
FINAL_KEY = "final"
#: A recorder's count of its own reports that are in its bag (its final one goes out after closing).
OWN_IN_BAG_KEY = "own diagnostics in bag"


def publication_totals(finals: Mapping[str, Mapping[str, str]], recorder: str) -> dict[str, int]:
    """Messages published per topic over every node, from the values of their final reports;
    for the ``recorder`` node, /diagnostics counts only its reports that are in its bag."""
    totals: dict[str, int] = {}
    for name, values in finals.items():
        for key, value in values.items():
            if key.startswith(PUBLISHED_PREFIX):
                topic = key[len(PUBLISHED_PREFIX):]
                if name == recorder and topic == "/diagnostics":
                    value = values.get(OWN_IN_BAG_KEY, value)
                totals[topic] = totals.get(topic, 0) + int(value)
    return totals


class CountedPublisher:
    """An rclpy publisher that counts its messages into the node's publication counts."""

    def __init__(self, publisher: Any, counts: dict[str, int]) -> None:
        self._publisher = publisher
        self._counts = counts
        self.topic = publisher.topic_name
        counts.setdefault(self.topic, 0)
        # A real-time driver publishes from its loop thread and its executor (diagnostics on
        # entering the safe state, and periodically): the count must not lose an increment.
        self._lock = threading.Lock()

    def publish(self, msg: Any) -> None:
        with self._lock:
            self._publisher.publish(msg)
            self._counts[self.topic] += 1

    def __getattr__(self, name: str) -> Any:
        return getattr(self._publisher, name)


def publication_counts(node: Node) -> dict[str, int]:
    """Messages ``node`` has published per topic through its counted publishers."""
    return node.__dict__.setdefault("_amb_publication_counts", {})


def _counted_publishers(node: Node) -> list[CountedPublisher]:
    return node.__dict__.setdefault("_amb_counted_publishers", [])


def create_counted_publisher(node: Node, msg_type: type, topic: str, qos: Any) -> CountedPublisher:
    """``node.create_publisher`` whose messages are counted (``publication_counts``)."""
    pub = CountedPublisher(node.create_publisher(msg_type, topic, qos), publication_counts(node))
    _counted_publishers(node).append(pub)
    return pub


class NodeDiagnostics:
    """Publishes ``report()`` on /diagnostics every ``period_s`` of wall time and on ``publish()``."""

    def __init__(self, node: Node, what: str, report: Callable[[], Health], period_s: float = 1.0) -> None:
        self._node = node
        self._report = report
        self._name = f"{node.get_name()}: {what}"
        self._pub = create_counted_publisher(node, DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = node.create_timer(period_s, self.publish, clock=self._steady)
        self._final_sent = False

    @property
    def published(self) -> int:
        """Reports sent so far."""
        return publication_counts(self._node)["/diagnostics"]

    def publish(self, final: bool = False, extra: Mapping[str, Any] | None = None) -> None:
        """Send one report; ``final`` marks the last one, whose own message is in its count."""
        health = self._report()
        counts = dict(publication_counts(self._node))
        if final:
            counts["/diagnostics"] += 1
        values = {**health.values, **(extra or {}),
                  **{f"{PUBLISHED_PREFIX}{topic}": n for topic, n in sorted(counts.items())}}
        if final:
            values[FINAL_KEY] = True
        status = DiagnosticStatus(level=bytes([health.level]), name=self._name, message=health.message,
                                  hardware_id=self._node.get_name())
        status.values = [KeyValue(key=str(k), value=_text(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(msg)

    def stop(self) -> None:
        """No more periodic reports (a recorder closing its bag)."""
        self._timer.cancel()

    def final(self, timeout_s: float = FINAL_ACK_S, extra: Mapping[str, Any] | None = None) -> bool:
        """Send the last report, then wait until every matched reliable reader has every message this
        node published (``wait_for_all_acked``), so that nothing is lost when the process ends: a
        lagging recorder or probe would otherwise lose the samples still in flight. True when every
        reader acknowledged within ``timeout_s`` (one budget for all publishers)."""
        if self._final_sent:
            return True
        self._final_sent = True
        self.stop()
        self.publish(final=True, extra=extra)
        # Readers acknowledge in answer to the writer's heartbeat: every 0.1 s with the graph's Fast
        # DDS profile (config/fastdds_graph.xml), every 3 s with Fast DDS's defaults.
        end = time.monotonic() + timeout_s
        acked = True
        for pub in _counted_publishers(self._node):
            left = Duration(nanoseconds=max(0, int((end - time.monotonic()) * 1e9)))
            acked = pub.wait_for_all_acked(left) and acked
        return acked
