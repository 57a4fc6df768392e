"""The executor every node of the graph spins in, and the run loop of every node process.

rclpy's EventsExecutor dispatches callbacks from a C++ event queue instead of rebuilding a wait
set over every subscription, timer and parameter service on each spin, which is most of the cost
of one lockstep sample in Python. The benchmarks' bare rclpy peer uses the same executor, so the
ratio they report is the graph's own overhead.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Callable
from typing import TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from amb_driver.framework.diagnostics import FINAL_ACK_S, NodeDiagnostics
from amb_driver.framework.node_processes import PARENT_PID_ENV
from amb_driver.framework.ros_parameters import StartupParameterError

#: Longest a node keeps spinning after a stop signal to take in what is still arriving.
DRAIN_LIMIT_S = 3.0

N = TypeVar("N", bound=Node)


def graph_executor(context: rclpy.Context | None = None) -> rclpy.executors.Executor:
    """An events executor for ``context`` (the default context if None)."""
    # EventsExecutor() enables faulthandler on sys.stderr, which needs a file descriptor: a runner
    # called in-process with its stderr captured (a test, a notebook) hands it the real one.
    stderr = sys.stderr
    try:
        stderr.fileno()
    except (AttributeError, OSError, ValueError):
        sys.stderr = sys.__stderr__
    try:
        return EventsExecutor(context=context)
    finally:
        sys.stderr = stderr


def run_node(name: str, make_node: Callable[[], N], argv: list[str] | None = None,
             done: Callable[[N], bool] = lambda node: False,
             on_exit: Callable[[N], None] = lambda node: None,
             draining: Callable[[N], bool] | None = None, event_slice_s: float | None = None,
             hosted: Callable[[N], list[Node]] = lambda node: []) -> int:
    """Run one node until SIGINT, SIGTERM, shutdown or ``done(node)``: exit code 0, or 2 with the
    reason on stderr when a start-up parameter is malformed.

    The stop signals only set a flag (rclpy's own handlers would shut the context down first), so
    the exit is orderly: ``draining(node)``, if given, keeps the node spinning while it returns
    True (up to ``DRAIN_LIMIT_S``: a recorder taking in the last messages), then ``on_exit``, then
    the node's final diagnostics report with its publication counts, sent while the context lives,
    and a wait (up to ``FINAL_ACK_S``) until its readers acknowledge everything it published.
    Another SIGINT during that exit is taken as the same request (exit code 0, the report sent);
    SIGTERM during it ends the process at once.

    ``event_slice_s`` None spins one event at a time (``spin_once``), the quickest answer for the
    nodes in a lockstep loop. A recorder, which paces nothing, gives a slice instead: every event
    that comes within it runs before control returns to this loop. Returning to Python after each
    message cost a bag recorder beside the loop about 15 % of the loop's rate on two cores, while
    the slices make the loop itself about 15 % slower (``benchmarks/loop_rate.py``, run with either
    choice for every node).

    ``hosted(node)`` are further nodes of the same process (``amb_bringup.loop_host``): spun by the
    same executor, each sending its final report at the exit before the main node.
    """
    stop: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: stop.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = make_node()
    except StartupParameterError as err:
        print(f"{name}: {err}", file=sys.stderr)
        rclpy.try_shutdown()
        _restore(previous)
        return 2
    executor = graph_executor()
    companions = hosted(node)
    for n in (*companions, node):
        executor.add_node(n)
    try:
        # spin_once or slices in a loop, not spin(): the events executor's spin() does not return on
        # a signal, and the stop flag and done() are looked at in between.
        idle = Future()  # never done: a slice runs every event that comes for event_slice_s
        starter = _starter_pid()
        while rclpy.ok() and not stop and not done(node):
            if starter is not None and os.getppid() != starter:
                node.get_logger().error("the process that started this node is gone: stopping")
                break
            if event_slice_s is None:
                executor.spin_once(timeout_sec=0.1)
            else:
                executor.spin_until_future_complete(idle, timeout_sec=event_slice_s)
        if draining is not None:
            end = time.monotonic() + DRAIN_LIMIT_S
            while rclpy.ok() and draining(node) and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.02)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # The exit is bounded (DRAIN_LIMIT_S, on_exit, FINAL_ACK_S). A further SIGINT only adds to
        # the flags: Ctrl-C in a terminal reaches every process of the group and `ros2 launch`
        # forwards its own as well, so a node under launch gets two, and the second must not cut
        # the final report short. SIGTERM, which launch sends to a node still running after its
        # grace period, ends the process at once.
        signal.signal(signal.SIGTERM, previous[signal.SIGTERM])
        try:
            on_exit(node)
            for n in (*companions, node):
                diagnostics = getattr(n, "diagnostics", None)
                if isinstance(diagnostics, NodeDiagnostics) and rclpy.ok() and not diagnostics.final():
                    n.get_logger().warning(
                        f"not every reader acknowledged this node's last messages within {FINAL_ACK_S:g} s: a "
                        "reader that went away, or Fast DDS's default 3 s heartbeat (FASTRTPS_DEFAULT_PROFILES_FILE "
                        "unset)")
            executor.shutdown()  # it keeps the node's entities alive until then (experiment_runner.py)
            for n in (*companions, node):
                n.destroy_node()
            rclpy.try_shutdown()
        finally:
            _restore(previous)
    return 0


def _starter_pid() -> int | None:
    """The pid of the ``NodeProcess`` starter (``PARENT_PID_ENV``): once it is no longer this
    process's parent, the node ends as on a stop signal. None for a node started any other way
    (``ros2 run``, ``ros2 launch``), which never ends for that."""
    starter = os.environ.get(PARENT_PID_ENV, "")
    return int(starter) if starter.isdigit() else None


def _restore(handlers: dict[int, object]) -> None:
    """Put back the signal handlers ``run_node`` replaced."""
    for sig, handler in handlers.items():
        signal.signal(sig, handler)
