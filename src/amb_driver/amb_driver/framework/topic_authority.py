"""Who may publish a topic a node takes orders from (issue #28): one node, by its fully qualified
name. Jazzy's rclpy gives a subscriber no publisher identity per message (the events executor
takes no message-info callback), so the graph's publisher list is where a stranger shows; a node
that finds one names it in a FAULT or an error and refuses the topic's messages while it is there."""

from __future__ import annotations

from dataclasses import dataclass, field

from rclpy.node import Node


def publisher_names(node: Node, topic: str) -> set[str]:
    """The fully qualified names of the nodes publishing ``topic`` now, as the graph lists them."""
    names = set()
    for info in node.get_publishers_info_by_topic(topic):
        names.add(f"{info.node_namespace.rstrip('/')}/{info.node_name}")
    return names


@dataclass
class TopicAuthority:
    """``topic`` may be published by ``allowed`` only ("" : by anyone, nothing is checked)."""

    topic: str
    allowed: str
    foreign: set[str] = field(default_factory=set)

    def check(self, node: Node) -> set[str]:
        """Look at the publisher list: the foreign publishers not seen at the last check (to
        report); ``foreign`` holds all of them now."""
        if not self.allowed:
            self.foreign = set()
            return set()
        now = publisher_names(node, self.topic) - {self.allowed}
        new, self.foreign = now - self.foreign, now
        return new
