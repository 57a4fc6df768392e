"""The executor every node of the graph spins in.

rclpy's EventsExecutor dispatches callbacks from a C++ event queue instead of rebuilding a wait
set over every subscription, timer and parameter service on each spin, which is most of the cost
of one lockstep sample in Python. The benchmarks' bare rclpy peer uses the same executor, so the
ratio they report is the graph's own overhead.
"""

from __future__ import annotations

import rclpy
from rclpy.experimental import EventsExecutor


def graph_executor(context: rclpy.Context | None = None) -> rclpy.executors.Executor:
    return EventsExecutor(context=context)
