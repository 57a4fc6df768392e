"""The executor every node of the graph spins in, and the run loop of every node process.

rclpy's EventsExecutor dispatches callbacks from a C++ event queue instead of rebuilding a wait
set over every subscription, timer and parameter service on each spin, which is most of the cost
of one lockstep sample in Python. The benchmarks' bare rclpy peer uses the same executor, so the
ratio they report is the graph's own overhead.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

from amb_driver.nodes.ros_parameters import StartupParameterError

N = TypeVar("N", bound=Node)


def graph_executor(context: rclpy.Context | None = None) -> rclpy.executors.Executor:
    return EventsExecutor(context=context)


def run_node(name: str, make_node: Callable[[], N], argv: list[str] | None = None,
             done: Callable[[N], bool] = lambda node: False,
             on_exit: Callable[[N], None] = lambda node: None) -> int:
    """Run one node until SIGINT, shutdown or ``done(node)``: exit code 0, or 2 with the reason on
    stderr when a start-up parameter is malformed."""
    rclpy.init(args=argv)
    try:
        node = make_node()
    except StartupParameterError as err:
        print(f"{name}: {err}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = graph_executor()
    executor.add_node(node)
    try:
        # spin_once in a loop, not spin(): the events executor's spin() does not return on SIGINT.
        while rclpy.ok() and not done(node):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        on_exit(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
