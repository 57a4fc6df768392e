"""The real-time loop's process (issue #28): ``ros2 run amb_bringup realtime_loop``.

One process hosts, as ros2_control's controller manager does, the ``amb_loop`` node (the backend of
a real-time I/O target, the loop thread, the decimated topics, the wire's faults and the loop's
timing in diagnostics) and the controllers as ROS 2 nodes of their own, ``amb_stabilizer`` and
``amb_addon``, with their parameters, services, events and diagnostics unchanged, so ``ros2 param
set /amb_addon mode repetitive`` and a stabilizer swap work as on the graph of processes. The loop
thread (``amb_driver.realtime_loop.RealtimeLoop``) calls them in memory for every sample; the
executor serves everything else on the main thread.

Published, at one sample in ``publish_every`` (decimated, with the message types and sample indices
of the graph, so a recorder, a replay and ``ros2 topic echo`` work unchanged): /amb/sensors,
/amb/currents (its ``source`` the stabilizer's name) and /amb/addon/correction (for the next
sample, as the add-on node publishes it). Give each node its parameters by name:
``--ros-args -p amb_stabilizer:controller_file:=FILE -p amb_addon:mode:=repetitive``.

The loop runs against a paced backend only: the ``target`` backend (``docs/target_protocol.md``);
``amb_driver.reference_target`` is the simulated rig behind it. The lockstep graph of processes
stays the default for simulation (``amb_bringup.graph``).
"""

from __future__ import annotations

import math
import sys
import threading
from typing import Any

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from amb_msgs.msg import BearingSensors, CoilCurrents, FaultStatus, ReferenceCorrection
from amb_control.nodes.addon_node import AddonNode
from amb_control.nodes.stabilizer_node import StabilizerNode
from amb_driver.backends import BackendContext
from amb_driver.errors import BackendError, SettingError
from amb_driver.framework.diagnostics import ERROR, OK, WARN, Health, NodeDiagnostics, create_counted_publisher
from amb_driver.framework.executor import run_node
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.framework.qos import EVENT_QOS, SAMPLE_QOS
from amb_driver.framework.ros_parameters import StartupParameterError, declare_specs
from amb_driver.framework.sample_inputs import sample_stamp
from amb_driver.framework.scheduling import RealtimeScheduling
from amb_driver.framework.wire import CommandEncoder, CorrectionEncoder, SensorsEncoder, header_bytes, stamped_header
from amb_driver.nodes.driver_node import spin_parameter_specs
from amb_driver.realtime_loop import PublishedSample, RealtimeLoop
from amb_driver.rig import load_rig
from amb_driver.target_backend import TARGET

LOOP_NODE = "amb_loop"
REPORT_PERIOD_S = 0.1   # how often the wire's faults and the loop's end are looked at

LOOP_PARAMETERS = [
    ParameterSpec("rig_file", str, "", "rig YAML file; empty for the built-in spindle", runtime=False),
    ParameterSpec("publish_every", int, 10,
                  "publish one sample in this many on /amb/sensors, /amb/currents and /amb/addon/correction "
                  "(decimated: 10 gives 1 kHz of a 10 kHz loop)", lo=1, hi=100_000, runtime=False),
    ParameterSpec("rt_priority", int, 0, "SCHED_FIFO priority of the loop thread where permitted (0: the "
                  "normal policy); what was applied is in the log and the diagnostics", lo=0, hi=99, runtime=False),
    ParameterSpec("cpu_affinity", int, -1, "the CPU the loop thread runs on where permitted (-1: any)",
                  lo=-1, hi=1023, runtime=False),
    ParameterSpec("wait_for_subscribers", int, 0, "start the loop once /amb/sensors has this many subscribers "
                  "(a bag recorder that must hear sample 0); the target holds sample 0 meanwhile",
                  lo=0, hi=1000, runtime=False),
    ParameterSpec("rt_poll", bool, False, "wait for each sample by polling the socket instead of sleeping: "
                  "no wake-up latency, at the cost of the loop thread's CPU", runtime=False),
    *TARGET.parameters,
]


class LoopNode(Node):
    """``amb_loop``: the loop thread and what it needs of ROS (module docstring)."""

    def __init__(self) -> None:
        super().__init__(LOOP_NODE)
        params = declare_specs(self, LOOP_PARAMETERS, lambda changes: None)
        try:
            self.rig = load_rig(params["rig_file"] or None)
        except SettingError as err:
            raise StartupParameterError(f"rig_file: {err}") from err
        params.update(declare_specs(self, spin_parameter_specs(self.rig), self._apply_spin))
        cpu = params["cpu_affinity"]
        try:
            scheduling = RealtimeScheduling(params["rt_priority"], () if cpu < 0 else (cpu,))
            self.backend = TARGET.open(BackendContext(self.rig), {k: v for k, v in params.items() if k.startswith('target.')})
        except (SettingError, BackendError) as err:
            raise StartupParameterError(str(err)) from err
        self.backend.link.poll = params["rt_poll"]
        if params["spin_setpoint_hz"]:
            self.backend.set_spin(params["spin_setpoint_hz"], math.inf)
        self.stabilizer = StabilizerNode(hosted=True)
        self.addon = AddonNode(hosted=True)
        self.Ts = self.rig.Ts
        self.loop = RealtimeLoop(self.backend, self.stabilizer, self.addon, publish_every=params["publish_every"],
                                 scheduling=scheduling, timeout_s=0.02, publish=self._publish_sample)
        self._sensors_wire = SensorsEncoder()
        self._command_wire = CommandEncoder()
        self._correction_wire = CorrectionEncoder()
        self._source = self.stabilizer.get_fully_qualified_name()
        self.pub_sensors = create_counted_publisher(self, BearingSensors, "/amb/sensors", SAMPLE_QOS)
        self.pub_currents = create_counted_publisher(self, CoilCurrents, "/amb/currents", SAMPLE_QOS)
        self.pub_correction = create_counted_publisher(self, ReferenceCorrection, "/amb/addon/correction",
                                                       SAMPLE_QOS)
        self.pub_fault = create_counted_publisher(self, FaultStatus, "/amb/fault", EVENT_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(REPORT_PERIOD_S, self._report, clock=self._steady)
        self.diagnostics = NodeDiagnostics(self, "real-time loop", self._health)
        self._stop = threading.Event()
        self._started = threading.Event()
        self._reported_error = False
        self._touchdown_reported = False
        self._thread = threading.Thread(target=self.loop.run, args=(self._stop, self._started),
                                        name="amb_loop", daemon=True)
        self._publish_every = params["publish_every"]
        self._wait_for_subscribers = params["wait_for_subscribers"]
        self._start_timer = self.create_timer(0.05, self._start_when_ready, clock=self._steady)

    def _start_when_ready(self) -> None:
        """Start the loop thread once the executor runs, the add-on's pairing is judged (its
        start-up traffic is over) and ``wait_for_subscribers`` are matched: a target holds its first
        sample until it is answered."""
        if self.addon.pairing == "waiting" or self.pub_sensors.get_subscription_count() < self._wait_for_subscribers:
            return
        self._start_timer.cancel()
        self._thread.start()
        self._started.wait(5.0)
        self.get_logger().info(f"real-time loop on {self.backend.description}: {self.loop.figures()['scheduling']}; "
                               f"publishing one sample in {self._publish_every}")

    def hosted_nodes(self) -> list[Node]:
        return [self.stabilizer, self.addon]

    def _apply_spin(self, changes: dict[str, Any]) -> None:
        setpoint = changes.get("spin_setpoint_hz", self.get_parameter("spin_setpoint_hz").value)
        ramp = changes.get("spin_ramp_hz_per_s", self.get_parameter("spin_ramp_hz_per_s").value)
        try:
            self.backend.set_spin(setpoint, ramp)
        except BackendError as err:
            raise ValueError(str(err)) from err

    def _publish_sample(self, p: PublishedSample) -> None:
        """One decimated sample on the topics, from the loop's thread (``RealtimeLoop``)."""
        if not rclpy.ok():
            return  # shutting down
        s = p.sample
        sec, nanosec = sample_stamp(s.k, self.Ts)
        raw = self._sensors_wire.pack(sec, nanosec, s.k, s.positions, s.tip, float(s.encoder_angle),
                                      float(s.spin_hz), s.housing_accel, s.tip_force, bool(s.touchdown),
                                      float(s.injection_hz))
        self.pub_sensors.publish(raw)
        header = header_bytes(raw)
        self.pub_currents.publish(self._command_wire.pack(header, s.k, p.currents, self._source))
        self.pub_correction.publish(self._correction_wire.pack(stamped_header(*sample_stamp(s.k + 1, self.Ts)),
                                                               s.k + 1, p.correction, p.addon_mode or "off"))
        if s.touchdown and not self._touchdown_reported:
            self._touchdown_reported = True
            self.get_logger().error(f"touchdown: the rotor touched a backup bearing (by sample {s.k})")
            self._fault("touchdown", f"the rotor touched a backup bearing by sample {s.k}", FaultStatus.FAULT)

    def _report(self) -> None:
        """The wire's faults on /amb/fault, and the loop's end if it ended."""
        for kind, detail in self.backend.take_events():
            level = FaultStatus.FAULT if kind in ("silent", "restart") else FaultStatus.WARN
            self._fault(f"wire_{kind}", detail, level)
        if self.loop.error is not None and not self._reported_error:
            self._reported_error = True
            err = self.loop.error
            self.get_logger().error(f"the loop stopped: {type(err).__name__}: {err}; the target holds bias only")
            self._fault("loop_stopped", f"{type(err).__name__}: {err}", FaultStatus.FAULT)

    def _fault(self, code: str, detail: str, level: int) -> None:
        k = max(self.loop.last_sample, 0)
        msg = FaultStatus(sample=k, level=level, code=code, source=self.get_name(), detail=detail)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sample_stamp(k, self.Ts)
        self.pub_fault.publish(msg)

    def _health(self) -> Health:
        f = self.loop.figures()
        c = f["compute_us"]
        level = ERROR if self.loop.error is not None else WARN if f["overruns"] else OK
        message = (f"sample {self.loop.last_sample}: compute median {c['median']:.1f} us, worst {c['worst']:.1f} us; "
                   f"{f['overruns']} overruns")
        return Health(level, message, {
            "samples": f["samples"], "overruns": f["overruns"], "compute_us_median": c["median"],
            "compute_us_p99": c["p99"], "compute_us_p999": c["p999"], "compute_us_worst": c["worst"],
            "gc_pending": f["gc_pending"], "scheduling": f["scheduling"],
            **self.backend.health()})

    def stop_loop(self) -> None:
        """End the loop thread (the target falls back to bias by its contract) and close the wire."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._report()
        self.backend.close()


def main(argv: list[str] | None = None) -> int:
    return run_node(LOOP_NODE, LoopNode, argv, on_exit=lambda node: node.stop_loop(),
                    hosted=lambda node: node.hosted_nodes())


if __name__ == "__main__":
    sys.exit(main())
