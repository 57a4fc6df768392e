"""The `amb_bag_recorder` node: records a run's topics into a rosbag2 bag (MCAP, version 9).

Any run can be recorded: the node subscribes, raw (the CDR bytes are never deserialized), to the
topics its ``topics`` patterns name (``/amb/*``, ``/clock``, ``/diagnostics``, ``/rosout`` by
default; a trailing ``*`` matches a prefix), the graph's known topics at once and any other match
as it appears, and writes every message into the bag with its message definition embedded
(``amb_driver.framework.bags.BagRecorder``), so a reader without this workspace can decode it.

Lossless at the lockstep rate: the per-sample topics are subscribed reliable and transient-local
with the publishers' deep history, so a message published before this node matched its publisher
still arrives, and a lockstep driver counts this node among the sensor subscribers it waits for.
The bag's timeline is simulated time: a message whose first field is a time stamp (every
amb_msgs message, /clock) is logged at that stamp, anything else (/diagnostics, /rosout) at the
latest such stamp seen.

The bag is flushed as complete MCAP chunks every ``flush_period_s`` of wall time, so a SIGKILL
loses at most that much; SIGINT and SIGTERM drain what is still arriving and finalize it
(summary, footer, ``metadata.yaml``).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosReliability

from amb_driver.framework.bags import SAMPLE_QOS as BAG_SAMPLE_QOS
from amb_driver.framework.bags import RUN_KEY, BagRecorder
from amb_driver.errors import BagError
from amb_driver.framework.diagnostics import DIAGNOSTICS_QOS, OK, OWN_IN_BAG_KEY, Health, NodeDiagnostics
from amb_driver.framework.executor import run_node
from amb_driver.framework.qos import CLOCK_QOS, EVENT_QOS, SAMPLE_QOS
from amb_driver.framework.ros_parameters import StartupParameterError, declare_specs
from amb_driver.framework.wire import message_class, stamp_ns
from amb_driver.framework.parameter_spec import ParameterSpec

DEFAULT_TOPICS = ("/amb/*", "/clock", "/diagnostics", "/rosout")

# rosout as rcl publishes it: reliable, transient-local, keep-last 1000.
ROSOUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: The graph's topics, their types and the QoS their publishers offer: subscribed from the start.
KNOWN_TOPICS: dict[str, tuple[str, QoSProfile]] = {
    "/amb/sensors": ("amb_msgs/msg/BearingSensors", SAMPLE_QOS),
    "/amb/currents": ("amb_msgs/msg/CoilCurrents", SAMPLE_QOS),
    "/amb/reference": ("amb_msgs/msg/PositionReference", SAMPLE_QOS),
    "/amb/addon/correction": ("amb_msgs/msg/ReferenceCorrection", SAMPLE_QOS),
    "/amb/excitation": ("amb_msgs/msg/Excitation", SAMPLE_QOS),
    "/amb/fault": ("amb_msgs/msg/FaultStatus", EVENT_QOS),
    "/amb/switch": ("amb_msgs/msg/ControllerSwitch", EVENT_QOS),
    "/rectifier/measurement": ("amb_msgs/msg/RectifierMeasurement", SAMPLE_QOS),
    "/rectifier/duty": ("amb_msgs/msg/RectifierDuty", SAMPLE_QOS),
    "/rectifier/fault": ("amb_msgs/msg/FaultStatus", EVENT_QOS),
    "/clock": ("rosgraph_msgs/msg/Clock", CLOCK_QOS),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", DIAGNOSTICS_QOS),
    "/rosout": ("rcl_interfaces/msg/Log", ROSOUT_QOS),
}
# Types whose first field is a builtin_interfaces/Time (std_msgs/Header starts with one too).
STAMPED_TYPES = {"amb_msgs/msg/" + n for n in ("BearingSensors", "CoilCurrents", "PositionReference",
                                                "ReferenceCorrection", "Excitation", "FaultStatus",
                                                "ControllerSwitch", "RectifierMeasurement", "RectifierDuty")
                 } | {"rosgraph_msgs/msg/Clock"}

QUIET_S = 0.25  # after a stop signal: the bag closes once nothing arrived for this long

BAG_RECORDER_PARAMETERS = [
    ParameterSpec("bag_path", str, "", "bag directory to create (must not exist); empty: "
                  "bags/run_<date-time>", runtime=False),
    ParameterSpec("topics", list, list(DEFAULT_TOPICS), "topics to record; a trailing * matches a prefix",
                  runtime=False),
    ParameterSpec("description", str, "", "JSON stored in metadata.yaml custom_data 'amb.run' "
                  "(the experiment runner's description of the run)", runtime=False),
    ParameterSpec("flush_period_s", float, 0.5, "wall time between flushes of complete chunks to disk "
                  "(what a SIGKILL can lose)", lo=0.01, hi=60.0, runtime=False),
    ParameterSpec("discovery_period_s", float, 0.2, "wall time between looks at the graph for new "
                  "matching topics", lo=0.01, hi=60.0, runtime=False),
]

def bag_qos(profile: QoSProfile) -> Qos:
    """An rclpy QoS profile as rosbags stores it with a connection (the offered profile)."""
    return BAG_SAMPLE_QOS._replace(
        history=QosHistory.KEEP_ALL if profile.history == HistoryPolicy.KEEP_ALL else QosHistory.KEEP_LAST,
        depth=int(profile.depth),
        reliability=(QosReliability.RELIABLE if profile.reliability == ReliabilityPolicy.RELIABLE
                     else QosReliability.BEST_EFFORT),
        durability=(QosDurability.TRANSIENT_LOCAL if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                    else QosDurability.VOLATILE))


def topic_matches(topic: str, patterns: list[str]) -> bool:
    """Whether ``topic`` is named by one of ``patterns`` (exact, or a prefix ending in ``*``)."""
    return any(topic.startswith(p[:-1]) if p.endswith("*") else topic == p for p in patterns)


class BagRecorderNode(Node):
    """Writes every message of the matching topics into one bag until it is stopped."""

    def __init__(self) -> None:
        super().__init__("amb_bag_recorder")
        self.params = declare_specs(self, BAG_RECORDER_PARAMETERS, lambda changes: None)
        patterns = [str(p) for p in self.params["topics"]]
        bad = [p for p in patterns if not p.startswith("/") or "*" in p[:-1]]
        if not patterns or bad:
            raise StartupParameterError(f"topics: {bad or 'empty'}: each entry is an absolute topic name, "
                                        "optionally ending in * to match a prefix")
        self.patterns = patterns
        description = self.params["description"]
        if description:
            try:
                json.loads(description)
            except json.JSONDecodeError as err:
                raise StartupParameterError(f"description: not JSON ({err})") from err
        path = Path(self.params["bag_path"] or f"bags/run_{time.strftime('%Y%m%d-%H%M%S')}")
        known = {t: v for t, v in KNOWN_TOPICS.items() if topic_matches(t, patterns)}
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.bag = BagRecorder(path, {t: v[0] for t, v in known.items()},
                                   qos={t: bag_qos(v[1]) for t, v in known.items()},
                                   custom_data={RUN_KEY: description} if description else None)
        except (BagError, OSError) as err:
            raise StartupParameterError(f"bag_path: {err}") from err
        self.stamp_ns = 0         # the latest sample time stamp seen: the bag's timeline
        self.closed = False
        self.flushes = 0
        self.last_message_at = time.monotonic()
        self.own_diagnostics_in_bag: int | None = None
        self._drain_started: float | None = None
        self._recorded: dict[str, Any] = {}
        for topic, (type_name, profile) in known.items():
            self._subscribe(topic, type_name, profile, add=False)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.params["flush_period_s"], self._flush, clock=steady)
        self.create_timer(self.params["discovery_period_s"], self._discover, clock=steady)
        self.diagnostics = NodeDiagnostics(self, "bag recorder", self._health)
        self.get_logger().info(f"recording {', '.join(patterns)} into {path}")

    def _subscribe(self, topic: str, type_name: str, profile: QoSProfile, add: bool = True) -> None:
        if add:
            self.bag.add_topic(topic, type_name, bag_qos(profile))
        stamped = type_name in STAMPED_TYPES
        self._recorded[topic] = self.create_subscription(
            message_class(type_name), topic, lambda raw, t=topic, s=stamped: self._on_message(t, s, raw),
            QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(profile.depth, 1000),
                       reliability=profile.reliability, durability=profile.durability), raw=True)

    def _discover(self) -> None:
        """Subscribe to topics that appeared on the graph and match, with their publishers' QoS."""
        if self.closed:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or not topic_matches(topic, self.patterns) or len(types) != 1:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                                 reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            try:
                self._subscribe(topic, types[0], profile)
            except (BagError, ImportError, AttributeError, ValueError) as err:
                self._recorded[topic] = None  # not again
                self.get_logger().warning(f"cannot record {topic} ({types[0]}): {err}")
            else:
                self.get_logger().info(f"recording {topic} ({types[0]}), discovered")

    def _on_message(self, topic: str, stamped: bool, raw: bytes) -> None:
        if self.closed:
            return
        if stamped and len(raw) >= 12:
            ts = stamp_ns(raw)
            self.stamp_ns = max(self.stamp_ns, ts)
        else:
            ts = self.stamp_ns
        self.bag.write(topic, ts, raw)
        self.last_message_at = time.monotonic()

    def _flush(self) -> None:
        if not self.closed:
            self.bag.flush()
            self.flushes += 1

    def draining(self) -> bool:
        """After a stop signal: keep taking messages until none came for ``QUIET_S``. The
        periodic reports stop first, so this node's own last report is in the bag too."""
        now = time.monotonic()
        if self._drain_started is None:
            self._drain_started = now
            self.diagnostics.stop()
            self.last_message_at = max(self.last_message_at, now)
        return now - self.last_message_at < QUIET_S

    def close(self) -> None:
        """Finalize the bag (summary, footer, metadata.yaml). Idempotent."""
        if self.closed:
            return
        self.own_diagnostics_in_bag = self.diagnostics.published
        self.closed = True
        self.bag.close()
        drained = f" (drained for {time.monotonic() - self._drain_started:.2f} s after the stop)" \
            if self._drain_started is not None else ""
        self.get_logger().info(f"bag {self.bag.path} finalized{drained}: " + ", ".join(
            f"{t} {n}" for t, n in self.bag.counts.items() if n))

    def _health(self) -> Health:
        values: dict[str, Any] = {"bag": str(self.bag.path), "closed": self.closed, "flushes": self.flushes,
                                  **{f"recorded {t}": n for t, n in self.bag.counts.items()}}
        if self.own_diagnostics_in_bag is not None:
            # Its own reports after the bag closed (the final one) are not in it.
            values[OWN_IN_BAG_KEY] = self.own_diagnostics_in_bag
        state = "finalized" if self.closed else "recording"
        return Health(OK, f"{state} {sum(self.bag.counts.values())} messages into {self.bag.path}", values)


def main(argv: list[str] | None = None) -> int:
    # Slices of 0.1 s: the recorder paces nothing, and one return to Python per message made it
    # compete with a lockstep loop on the same cores (run_node).
    return run_node("amb_bag_recorder", BagRecorderNode, argv, on_exit=BagRecorderNode.close,
                    draining=BagRecorderNode.draining, event_slice_s=0.1)


if __name__ == "__main__":
    sys.exit(main())
