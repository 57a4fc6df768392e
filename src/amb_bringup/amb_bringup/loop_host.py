"""The real-time loop's host (issue #28): ``ros2 run amb_bringup realtime_loop``.

One process hosts, as ros2_control's controller manager does, the ``amb_loop`` node (the loop's
process, the decimated topics, the wire's faults and the loop's timing in diagnostics) and the
controllers as ROS 2 nodes of their own, ``amb_stabilizer`` and ``amb_addon``, with their
parameters, services, pairing, events and diagnostics unchanged, so ``ros2 param set /amb_addon
mode repetitive`` and a stabilizer swap work as on the graph of processes. The per-sample work
runs in a child process with no ROS in it (``amb_bringup.loop_process``: the target backend,
``StabilizerCore``, ``AddonCore``, ``RealtimeLoop``), where no executor's callback takes the
interpreter from the loop; the nodes here load, check and pair what goes live and send it there,
and take its reports on a thread of the handle's.

Published, at one sample in ``publish_every`` (decimated, in batches of ten at most, with the
message types and sample indices of the graph, so a recorder, a replay and ``ros2 topic echo``
work unchanged): /amb/sensors, /amb/currents (its ``source`` the stabilizer's name) and
/amb/addon/correction (for the next sample, as the add-on node publishes it). Give each node its
parameters by name: ``--ros-args -p amb_stabilizer:controller_file:=FILE -p amb_addon:mode:=repetitive``.

The loop runs against a paced backend only: the ``target`` backend (``docs/target_protocol.md``);
``amb_driver.reference_target`` is the simulated rig behind it. The lockstep graph of processes
stays the default for simulation (``amb_bringup.graph``).
"""

from __future__ import annotations

import math
import sys
from typing import Any

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from amb_msgs.msg import BearingSensors, CoilCurrents, FaultStatus, ReferenceCorrection
from amb_control.nodes.addon_node import AddonNode
from amb_control.nodes.stabilizer_node import StabilizerNode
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
from amb_driver.realtime_loop import LoopTiming
from amb_driver.rig import load_rig
from amb_driver.target_backend import TARGET, checked_spin
from amb_bringup.loop_process import LoopProcess, LoopProcessError, LoopSpec, SampleReport, sample_reports

LOOP_NODE = "amb_loop"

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
    ParameterSpec("rt_poll_window_us", int, 0, "with rt_poll: sleep until this long before the next sample is "
                  "due (the last one's arrival plus the target's period) and poll from there, leaving the CPU "
                  "idle meanwhile (0: poll throughout)", lo=0, hi=1_000_000, runtime=False),
    *TARGET.parameters,
]


class LoopNode(Node):
    """``amb_loop``: the loop's process and what it needs of ROS (module docstring)."""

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
            spin = checked_spin(self.rig, params["spin_setpoint_hz"], math.inf) if params["spin_setpoint_hz"] else None
        except (SettingError, BackendError) as err:
            raise StartupParameterError(str(err)) from err
        self.stabilizer = StabilizerNode(hosted=True)
        self.addon = AddonNode(hosted=True)
        self.Ts = self.rig.Ts
        self.timing = LoopTiming()   # the loop's, as its figures report it
        self.figures: dict[str, Any] = {}
        self.scheduling = ""
        self.last_sample = -1
        self.error = ""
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
        self.diagnostics = NodeDiagnostics(self, "real-time loop", self._health)
        self._touchdown_reported = self._non_finite_reported = False  # each a FAULT once per run, as the driver's
        self._stopping = False
        self._publish_every = params["publish_every"]
        self._wait_for_subscribers = params["wait_for_subscribers"]
        spec = LoopSpec(rig_file=params["rig_file"], target={k: v for k, v in params.items() if k.startswith("target.")},
                        publish_every=params["publish_every"], scheduling=scheduling, poll=params["rt_poll"],
                        poll_window_s=params["rt_poll_window_us"] * 1e-6 or None, spin=spin,
                        controller=self.stabilizer.transfer.live, fade_samples=self.addon.handover.fade_samples,
                        addon_mode=self.addon.mode)
        try:
            self.process = LoopProcess(spec, self._on_report)
        except LoopProcessError as err:
            raise StartupParameterError(str(err)) from err
        self.description = self.process.description
        # This process's threads (the executor's, the middleware's, the reports' reader) off the
        # loop's CPU: each wake-up of one there would interrupt the loop.
        self.get_logger().info(f"host: {scheduling.keep_others_off()}")
        self.stabilizer.loop = self.addon.loop = self.process
        self.process.start_reading()
        self._start_timer = self.create_timer(0.05, self._start_when_ready, clock=self._steady)

    def _start_when_ready(self) -> None:
        """Start the loop once the executor runs, the add-on's pairing is judged (its start-up
        traffic is over) and ``wait_for_subscribers`` are matched: a target holds its first sample
        until it is answered."""
        if self.addon.pairing == "waiting" or self.pub_sensors.get_subscription_count() < self._wait_for_subscribers:
            return
        self._start_timer.cancel()
        self.process.send("start")

    def hosted_nodes(self) -> list[Node]:
        return [self.stabilizer, self.addon]

    def _apply_spin(self, changes: dict[str, Any]) -> None:
        setpoint = changes.get("spin_setpoint_hz", self.get_parameter("spin_setpoint_hz").value)
        ramp = changes.get("spin_ramp_hz_per_s", self.get_parameter("spin_ramp_hz_per_s").value)
        try:
            self.process.send("spin", *checked_spin(self.rig, setpoint, ramp))
        except BackendError as err:
            raise ValueError(str(err)) from err

    # --- the loop's reports (``amb_bringup.loop_process``), on the handle's reading thread ------

    def _on_report(self, report: tuple) -> None:
        try:
            self._take_report(report)
        except Exception as err:  # noqa: BLE001 - the reader must live on: the next reports count
            self.get_logger().error(f"a report of the loop ({report[0]!r}) could not be taken: "
                                    f"{type(err).__name__}: {err}", throttle_duration_sec=1.0)

    def _take_report(self, report: tuple) -> None:
        kind = report[0]
        if kind == "samples":
            for sample in sample_reports(report[1], report[2]):
                self._publish_sample(sample)
        elif kind == "switched":
            self.stabilizer.loop_switched(report[1])
        elif kind == "applied":
            self.addon.loop_applied(report[1], report[2])
        elif kind == "figures":
            self._take_figures(report[1])
        elif kind == "started":
            self.scheduling = report[1]
            self.get_logger().info(f"real-time loop on {self.description} in its own process (pid "
                                   f"{self.process.proc.pid}): {self.scheduling}; publishing one sample in "
                                   f"{self._publish_every}")
        elif kind == "refused":
            self.get_logger().error(f"the loop refused a {report[1]!r} command: {report[2]}")
            self._fault("loop_refused_command", f"{report[1]}: {report[2]}", FaultStatus.WARN)
        elif kind == "stopped" and report[1]:
            self.error = report[1]
            self.get_logger().error(f"the loop stopped: {self.error}; the target holds bias only")
            self._fault("loop_stopped", self.error, FaultStatus.FAULT)
        elif kind == "ended" and not self._stopping and not self.error:
            self.error = f"the loop's process ended (exit code {report[1]})"
            self.get_logger().error(f"{self.error}; the target holds bias only")
            self._fault("loop_stopped", self.error, FaultStatus.FAULT)

    def _take_figures(self, f: dict[str, Any]) -> None:
        self.timing.merge(f["compute_ns"], f["overruns"], f["gc_pending"])
        self.figures = f
        self.last_sample = max(self.last_sample, f["last_sample"])
        self.stabilizer.loop_report(f)
        self.addon.loop_report(f)
        if f["refused"] and not self._non_finite_reported:
            self._non_finite_reported = True
            detail = (f"the loop's stabilizer refused {f['refused']} sample(s) with non-finite sensor values or "
                      f"corrections by sample {f['last_sample']}, holding the last command for each")
            self.get_logger().error(detail)
            self._fault("non_finite_state", detail, FaultStatus.FAULT)
        for kind, detail in f["events"]:
            level = FaultStatus.FAULT if kind in ("silent", "restart") else FaultStatus.WARN
            self._fault(f"wire_{kind}", detail, level)

    def _publish_sample(self, p: SampleReport) -> None:
        """One decimated sample on the topics."""
        if not rclpy.ok():
            return  # shutting down
        s = p.sample
        self.last_sample = s.k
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

    def _fault(self, code: str, detail: str, level: int) -> None:
        k = max(self.last_sample, 0)
        msg = FaultStatus(sample=k, level=level, code=code, source=self.get_name(), detail=detail)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sample_stamp(k, self.Ts)
        self.pub_fault.publish(msg)

    def _health(self) -> Health:
        f = self.timing.figures([self.scheduling])
        c = f["compute_us"]
        level = ERROR if self.error else WARN if f["overruns"] or self.figures.get("dropped_samples") else OK
        message = (f"sample {self.last_sample}: compute median {c['median']:.1f} us, worst {c['worst']:.1f} us; "
                   f"{f['overruns']} overruns")
        return Health(level, message, {
            "samples": f["samples"], "overruns": f["overruns"], "compute_us_median": c["median"],
            "compute_us_p99": c["p99"], "compute_us_p999": c["p999"], "compute_us_worst": c["worst"],
            "gc_pending": f["gc_pending"], "scheduling": f["scheduling"], "loop_pid": self.process.proc.pid,
            "dropped_samples": self.figures.get("dropped_samples", 0), **self.figures.get("backend", {})})

    def stop_loop(self) -> None:
        """End the loop's process (the target falls back to bias by its contract)."""
        self._stopping = True
        self.process.stop()


def main(argv: list[str] | None = None) -> int:
    return run_node(LOOP_NODE, LoopNode, argv, on_exit=lambda node: node.stop_loop(),
                    hosted=lambda node: node.hosted_nodes())


if __name__ == "__main__":
    sys.exit(main())
