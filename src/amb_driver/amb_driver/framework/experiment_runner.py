"""The process beside a lockstep graph that runs an experiment on it: its own rclpy context and node
on the nodes' executor, the node processes it starts, the driver's ~/start, the timeline of
parameter calls that land exactly at their sample, and the final reports the nodes send as they
exit. The AMB experiments and the rectifier's run through it; what each hears and computes is
theirs."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from amb_driver.framework.diagnostics import FINAL_KEY
from amb_driver.framework.executor import graph_executor
from amb_driver.framework.node_processes import NodeGraph, NodeStartError
from amb_driver.framework.qos import MONITOR_QOS
from amb_driver.framework.ros_parameters import RemoteParameters
from amb_driver.framework.timeline import ParameterAction, Timeline

SPIN_S = 0.05         # one turn of the runner's executor
START_RETRY_S = 3.0   # an unanswered ~/start is repeated after this long
REPORTS_WAIT_S = 5.0  # how long the nodes' final reports are waited for after the run


class ExperimentRunner:
    """One experiment's runner node (a context manager): subscribe what the experiment hears, then
    ``run`` the node processes; ``final_reports`` holds each node's last /diagnostics values."""

    def __init__(self, name: str, *, driver: str, timeout_s: float) -> None:
        self.driver = driver
        self.timeout_s = timeout_s
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        # The nodes' own executor: this process hears every sample's messages, and rclpy's
        # wait-set executor would make it the slowest process of the loop.
        self.executor = graph_executor(self.context)
        self.executor.add_node(self.node)
        self.final_reports: dict[str, dict[str, str]] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics,
                                      QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self.timeline = Timeline([], driver=driver)
        self._clients: dict[str, RemoteParameters] = {}
        self.graph: NodeGraph | None = None
        self.deadline = time.monotonic() + timeout_s

    def __enter__(self) -> ExperimentRunner:
        return self

    def __exit__(self, *exc) -> None:
        try:
            # The events executor keeps what it was given alive until it is shut down: without this
            # every run of one process left its runner behind and slowed the next, the fifth of five
            # lockstep runs ten times slower than the first (benchmarks/repeated_runs.py).
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            rclpy.shutdown(context=self.context)

    # --- what the experiment hears ----------------------------------------------------------

    def subscribe(self, msg_type: type, topic: str, callback: Callable, qos=MONITOR_QOS, *,
                  raw: bool = True):
        """A subscription of the runner's node; per-sample topics are taken raw (``wire.py``)."""
        return self.node.create_subscription(msg_type, topic, callback, qos, raw=raw)

    def _on_diagnostics(self, m: DiagnosticArray) -> None:
        for status in m.status:
            values = {kv.key: kv.value for kv in status.values}
            if FINAL_KEY in values:
                self.final_reports[status.hardware_id] = values

    # --- the timeline -----------------------------------------------------------------------

    def plan(self, actions: Iterable[ParameterAction]) -> int:
        """Take the run's timeline; returns the driver's first ``hold_at_sample``, to be given to
        it at start-up. Each called node's parameter client starts discovering now."""
        self.timeline = Timeline(actions, driver=self.driver)
        self._clients = {name: RemoteParameters(self.node, name) for name in self.timeline.nodes}
        return self.timeline.hold

    def _set_atomically(self, name: str, values: dict[str, Any]):
        return self._clients[name].set(values)

    @staticmethod
    def _answer(future) -> tuple[bool, str] | None:
        return RemoteParameters.outcome(future) if future.done() else None

    def act(self, finished_before: Callable[[int], bool]) -> None:
        """Advance the timeline: the calls for sample k go out once ``finished_before(k)`` says that
        every node has finished sample k - 1 (k = 0 needs nothing) and the called nodes can
        answer. Call it from the spin loop."""
        if self.timeline.done:
            return
        # Every client is polled each time, so its discovery wait runs from the graph's start.
        services = all([c.ready() for c in self._clients.values()])
        self.timeline.step(lambda k: services and (k == 0 or finished_before(k)),
                           lambda a: self._set_atomically(a.node, dict(a.values)), self._answer,
                           lambda k: self._set_atomically(self.driver, {"hold_at_sample": k}))

    # --- running ------------------------------------------------------------------------------

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=SPIN_S)

    def check_time(self, what: str) -> None:
        if time.monotonic() > self.deadline:
            raise NodeStartError(f"timed out after {self.timeout_s:.0f} s: {what}")

    def wait_for(self, condition: Callable[[], bool], what: str) -> None:
        """Spin until ``condition()``; NodeStartError naming ``what`` past the deadline or when a
        node process has died."""
        while not condition():
            self.spin()
            if self.graph is not None:
                self.graph.check_alive()
            self.check_time(what)

    def press_start(self, running: Callable[[], bool]) -> None:
        """Call the driver's ~/start; ``running()`` says the first sample has arrived.

        A loaded machine can lose the answer (Fast DDS gives up sending a response whose reader
        is not matched yet) while the driver does start: the first sample counts as the answer,
        and an unanswered call is repeated (the driver then answers "already running")."""
        start = self.node.create_client(Trigger, f"/{self.driver}/start")
        self.wait_for(start.service_is_ready, f"the {self.driver}'s ~/start service never came up")
        started, asked = start.call_async(Trigger.Request()), time.monotonic()
        while not started.done() and not running():
            self.spin()
            if not running() and self.graph is not None:
                self.graph.check_alive()
            if time.monotonic() - asked > START_RETRY_S:
                started, asked = start.call_async(Trigger.Request()), time.monotonic()
            self.check_time(f"the {self.driver} never answered ~/start")
        answer = started.result() if started.done() else None
        if answer is not None and not answer.success and not answer.message.startswith("already"):
            raise NodeStartError(f"the {self.driver} refused to start: {answer.message}")

    def finish_timeline(self, finished_before: Callable[[int], bool], wait_s: float = 2.0) -> None:
        """Wait up to ``wait_s`` for the timeline's calls still in flight."""
        end = time.monotonic() + wait_s
        while not self.timeline.done and time.monotonic() < end:
            self.spin()
            self.act(finished_before)

    def collect_final_reports(self, names: Iterable[str], wait_s: float = REPORTS_WAIT_S) -> list[str]:
        """Wait up to ``wait_s`` for every named node's final report; returns those missing."""
        names = list(names)
        end = time.monotonic() + wait_s
        while any(n not in self.final_reports for n in names) and time.monotonic() < end:
            self.spin()
        return [n for n in names if n not in self.final_reports]
