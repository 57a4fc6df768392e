"""Controller switch events on /amb/switch (amb_msgs/ControllerSwitch), the same way from the
stabilizer and the add-on node (issue #7: each switch is logged and published with what changed,
when and why).

A node reports ``started`` once at start-up (the topic is latched, so a late joiner learns what runs),
``accepted`` when a change passed its checks, ``applied`` at the sample boundary where it takes
effect and ``rejected`` with the reason when it did not pass. The reason of a change is the
requester's ``change_reason`` parameter set in the same call, else ``"parameter request"``; a later
change without it does not inherit it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node

from amb_msgs.msg import ControllerSwitch
from amb_driver.framework.diagnostics import create_counted_publisher
from amb_driver.framework.qos import EVENT_QOS
from amb_driver.framework.sample_inputs import sample_stamp

SWITCH_TOPIC = "/amb/switch"
STABILIZER_NODE = "amb_stabilizer"  # the node whose controller the add-on and the fault monitor follow
CHANGE_REASON = "change_reason"
DEFAULT_REASON = "parameter request"
STARTUP_REASON = "start-up"


def _text(value: Any) -> str:
    return value if isinstance(value, str) else repr(value)


@dataclass(frozen=True)
class SwitchRequest:
    """What a parameter call asks to change: names, values before and after (as text), and why."""

    parameters: tuple[str, ...]
    old_values: tuple[str, ...]
    new_values: tuple[str, ...]
    reason: str

    @classmethod
    def of(cls, changes: Mapping[str, Any], current: Mapping[str, Any]) -> "SwitchRequest":
        """The request in ``changes`` against the ``current`` values (``change_reason`` is the reason,
        not a parameter of the request)."""
        names = tuple(k for k in changes if k != CHANGE_REASON)
        return cls(names, tuple(_text(current.get(k, "")) for k in names),
                   tuple(_text(changes[k]) for k in names),
                   str(changes.get(CHANGE_REASON) or DEFAULT_REASON))

    @classmethod
    def startup(cls, values: Mapping[str, Any]) -> "SwitchRequest":
        return cls(tuple(values), ("",) * len(values), tuple(_text(v) for v in values.values()), STARTUP_REASON)


class SwitchEvents:
    """Publishes and logs one node's switch events and counts them."""

    def __init__(self, node: Node, sample_time_s: float) -> None:
        self._node = node
        self._Ts = sample_time_s
        self._pub = create_counted_publisher(node, ControllerSwitch, SWITCH_TOPIC, EVENT_QOS)
        self.counts = {"started": 0, "accepted": 0, "applied": 0, "rejected": 0}

    def publish(self, event: str, sample: int, request: SwitchRequest, active: str, active_sha256: str,
                reason: str | None = None) -> None:
        """``reason`` overrides the request's (a rejection's reason)."""
        sample = max(int(sample), 0)
        reason = request.reason if reason is None else reason
        msg = ControllerSwitch(sample=sample, node=self._node.get_name(), event=event,
                               parameters=list(request.parameters), old_values=list(request.old_values),
                               new_values=list(request.new_values), reason=reason, active=active,
                               active_sha256=active_sha256)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sample_stamp(sample, self._Ts)
        self._pub.publish(msg)
        self.counts[event] += 1
        what = ", ".join(f"{n} {o!r} -> {v!r}" if o else f"{n} {v!r}"
                         for n, o, v in zip(request.parameters, request.old_values, request.new_values))
        logger = self._node.get_logger()
        if event == "started":
            logger.info(f"started with {active} ({what})")
        elif event == "accepted":
            logger.info(f"switch accepted at sample {sample}: {what}; reason: {reason}")
        elif event == "applied":
            logger.info(f"switched to {active} at sample {sample}: {what}; reason: {reason}")
        else:
            logger.warning(f"switch rejected at sample {sample}: {what}; reason: {reason}; still active: {active}")
