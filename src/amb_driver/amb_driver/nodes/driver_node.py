"""The `amb_driver` node: the rig's sensors out on /amb/sensors, current commands in from
/amb/currents, in lockstep with the controller (the default) or in real time.

Lockstep (DESIGN.md, "Time"): the driver owns time. For each sample k it publishes /clock and the
sensors, waits for the CoilCurrents message answering k, applies it and steps to k+1. A command that
does not come within ``command_timeout_s`` (wall time) is a fault: the driver reports it on
/amb/fault, goes to its safe state (control currents zero, bias only) and stops stepping.

Real time: a fixed-rate loop applies the latest command with a zero-order hold; commands that
answer an older sample are late, samples with no answer at all are missing, and both are counted.
"""

from __future__ import annotations

import dataclasses
import math
import struct
import sys
import threading
import time
from typing import Any

import numpy as np
import rclpy
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from amb_msgs.msg import BearingSensors, CoilCurrents, FaultStatus
from amb_driver.backends import DriverBackend, SimulatorBackend
from amb_driver.commands import CommandCounters, check_command
from amb_driver.errors import AmbDriverError
from amb_driver.nodes.executor import run_node
from amb_driver.nodes.qos import EVENT_QOS, LOCKSTEP_QOS, SAMPLE_QOS
from amb_driver.nodes.wire import SensorsEncoder, unpack_currents
from amb_driver.nodes.ros_parameters import StartupParameterError, declare_specs
from amb_driver.parameter_spec import ParameterSpec
from amb_driver.rig import AXES, Rig, load_rig

DRIVER_PARAMETERS = [
    ParameterSpec("rig_file", str, "", "rig YAML file; empty for the built-in spindle", runtime=False),
    ParameterSpec("seed", int, 0, "seed of every random disturbance", lo=0, hi=2**31 - 1, runtime=False),
    ParameterSpec("mode", str, "lockstep", "lockstep: the driver owns time; realtime: fixed-rate loop",
                  choices=("lockstep", "realtime"), runtime=False),
    ParameterSpec("backend", str, "simulator", "where sensors come from and currents go",
                  choices=("simulator",), runtime=False),
    ParameterSpec("command_timeout_s", float, 2.0,
                  "wall time without an answering command before the driver goes to its safe state",
                  lo=1e-3, hi=600.0),
    ParameterSpec("startup_timeout_s", float, 120.0,
                  "wall time to wait for the controller to come up and answer sample 0",
                  lo=0.1, hi=3600.0),
    ParameterSpec("wait_for_subscribers", int, 1,
                  "sensor subscribers (stabilizer, recorders) to wait for before sample 0", lo=0, hi=64,
                  runtime=False),
    ParameterSpec("max_samples", int, 0, "stop after this many samples; 0 runs until shut down",
                  lo=0, hi=2**62, runtime=False),
    ParameterSpec("clock_divider", int, 10,
                  "publish /clock every N samples (1 kHz at the default; header stamps are exact)",
                  lo=1, hi=10_000, runtime=False),
    ParameterSpec("realtime_rate_factor", float, 1.0,
                  "real-time mode: simulated seconds per wall second", lo=1e-4, hi=1.0, runtime=False),
]


def spin_parameter_specs(rig: Rig) -> list[ParameterSpec]:
    """The spin drive's setpoint, bounded by the rig's rated speed, and its ramp rate."""
    return [
        ParameterSpec("spin_setpoint_hz", float, 0.0,
                      "spin-speed setpoint, Hz; the rig starts at it, later changes ramp",
                      lo=0.0, hi=rig.spin.max_speed_hz),
        ParameterSpec("spin_ramp_hz_per_s", float, rig.spin.default_ramp_hz_per_s,
                      "spin-speed ramp rate, Hz/s", lo=1e-3, hi=1e4),
    ]


def disturbance_parameter_specs(rig: Rig) -> list[ParameterSpec]:
    """`disturbances.<name>.<field>` for every scalar setting of every disturbance in the rig file,
    with the rig file's value as default and its accepted range."""
    specs = []
    for dist in dataclasses.fields(rig.disturbances):
        spec = getattr(rig.disturbances, dist.name)
        for f in dataclasses.fields(spec):
            value = getattr(spec, f.name)
            if isinstance(value, bool):
                kind: type = bool
            elif isinstance(value, (int, float)):
                kind, value = float, float(value)
            elif isinstance(value, str) and f.metadata.get("choices"):
                kind = str
            else:
                continue  # per-axis and per-harmonic tuples stay in the rig file
            specs.append(ParameterSpec(
                f"disturbances.{dist.name}.{f.name}", kind, value,
                f"{dist.name} disturbance: {f.name.replace('_', ' ')}",
                lo=f.metadata.get("lo"), hi=f.metadata.get("hi"),
                choices=tuple(f.metadata["choices"]) if f.metadata.get("choices") else None))
    return specs


class DriverNode(Node):
    """Publishes the rig's sensors and applies the controller's current commands."""

    def __init__(self) -> None:
        super().__init__("amb_driver")
        params = declare_specs(self, DRIVER_PARAMETERS, self._apply_driver_parameters)
        self.params = params
        try:
            self.rig = load_rig(params["rig_file"] or None)
        except (OSError, AmbDriverError) as err:
            raise StartupParameterError(f"rig_file: {err}") from err
        params.update(declare_specs(self, spin_parameter_specs(self.rig), self._apply_driver_parameters))
        declare_specs(self, disturbance_parameter_specs(self.rig), self._apply_disturbance_parameters)
        self.backend: DriverBackend = SimulatorBackend(self.rig, seed=params["seed"])
        try:
            # The rig starts at the setpoint speed; later setpoint changes ramp.
            self.backend.set_spin(params["spin_setpoint_hz"], math.inf)
        except ValueError as err:
            raise StartupParameterError(f"spin_setpoint_hz: {err}") from err
        self.Ts = self.backend.Ts
        self.mode = params["mode"]
        self.command_timeout_s = params["command_timeout_s"]
        self.startup_timeout_s = params["startup_timeout_s"]
        self.max_samples = params["max_samples"]
        self.clock_divider = params["clock_divider"]

        self.counters = CommandCounters()
        self.k = 0                       # the sample whose answer the driver waits for
        self.started = False
        self.finished = False
        self._finish_logged = False
        self.safe_state = False
        self._created = time.monotonic()
        self._published_at = time.monotonic()
        self._first_published_at: float | None = None
        self._lock = threading.Lock()   # real-time loop vs. callbacks
        self._latest: tuple[int, np.ndarray] | None = None
        self._last_fault_publish: dict[str, float] = {}

        self.pub_clock = self.create_publisher(Clock, "/clock", 10)
        self.pub_sensors = self.create_publisher(BearingSensors, "/amb/sensors", SAMPLE_QOS)
        self.pub_fault = self.create_publisher(FaultStatus, "/amb/fault", EVENT_QOS)
        # The lockstep path publishes and takes serialized messages (see nodes/wire.py).
        self.sub_currents = self.create_subscription(CoilCurrents, "/amb/currents", self._on_currents,
                                                     LOCKSTEP_QOS, raw=True)
        self._sensors_wire = SensorsEncoder("amb_rotor")
        self._clock_msg = Clock()
        self._start_timer = self.create_timer(0.02, self._try_start)
        self._watchdog = self.create_timer(0.05, self._check_watchdog)
        self._rt_thread: threading.Thread | None = None
        self.get_logger().info(
            f"rig '{self.rig.name}', {1.0 / self.Ts:.0f} Hz, {self.mode} mode, "
            f"waiting for {params['wait_for_subscribers']} sensor subscriber(s)")

    # --- parameters ---------------------------------------------------------------------------

    def _apply_driver_parameters(self, changes: dict[str, Any]) -> None:
        if not hasattr(self, "backend"):
            return
        with self._lock:
            if "command_timeout_s" in changes:
                self.command_timeout_s = changes["command_timeout_s"]
            if "startup_timeout_s" in changes:
                self.startup_timeout_s = changes["startup_timeout_s"]
            if "spin_setpoint_hz" in changes or "spin_ramp_hz_per_s" in changes:
                setpoint = changes.get("spin_setpoint_hz", self.get_parameter("spin_setpoint_hz").value)
                ramp = changes.get("spin_ramp_hz_per_s", self.get_parameter("spin_ramp_hz_per_s").value)
                self.backend.set_spin(setpoint, ramp)

    def _apply_disturbance_parameters(self, changes: dict[str, Any]) -> None:
        grouped: dict[str, dict[str, Any]] = {}
        for name, value in changes.items():
            _, dist, field = name.split(".", 2)
            grouped.setdefault(dist, {})[field] = value
        with self._lock:
            for dist, settings in grouped.items():
                self.backend.set_disturbance(dist, **settings)

    # --- sample publication -------------------------------------------------------------------

    def _publish_sample(self) -> None:
        s = self.backend.measure()
        t = s.k * self.Ts
        sec = int(t)
        nanosec = int(round((t - sec) * 1e9))
        if nanosec >= 1_000_000_000:
            sec, nanosec = sec + 1, nanosec - 1_000_000_000
        if self.mode == "lockstep" and s.k % self.clock_divider == 0:
            self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = sec, nanosec
            self.pub_clock.publish(self._clock_msg)
        self.pub_sensors.publish(self._sensors_wire.pack(
            sec, nanosec, s.k, s.positions, s.tip, float(s.encoder_angle), float(s.spin_hz),
            s.housing_accel, s.tip_force, bool(s.touchdown)))
        self._published_at = time.monotonic()
        if self._first_published_at is None:
            self._first_published_at = self._published_at

    def _try_start(self) -> None:
        if self.started:
            return
        waiting = self.params["wait_for_subscribers"]
        # Matched endpoints, not graph entries: a subscriber seen in the graph may not yet be
        # matched to this publisher, and samples published before matching would be its history.
        ready = (self.pub_sensors.get_subscription_count() >= waiting
                 and (waiting == 0 or self.sub_currents.get_publisher_count() >= 1))
        if not ready:
            if time.monotonic() - self._created > self.startup_timeout_s:
                self._fault("startup_timeout", time.monotonic() - self._created, self.startup_timeout_s,
                            "no controller came up within startup_timeout_s")
                self._start_timer.cancel()
            return
        self.started = True
        self._start_timer.cancel()
        self.get_logger().info("controller present; publishing sample 0")
        if self.mode == "lockstep":
            self._publish_sample()
        else:
            self._rt_thread = threading.Thread(target=self._realtime_loop, daemon=True)
            self._rt_thread.start()

    # --- commands -----------------------------------------------------------------------------

    def _on_currents(self, raw: bytes) -> None:
        try:
            sample, values = unpack_currents(raw)
        except struct.error:
            self._refuse("malformed", f"a CoilCurrents message of {len(raw)} bytes could not be decoded", -1)
            return
        if self.mode == "realtime":
            self._on_currents_realtime(sample, values)
            return
        if self.finished or self.safe_state or not self.started:
            self.counters.refuse("not_running")
            return
        refusal = check_command(sample, values, self.k, len(AXES))
        if refusal is not None:
            self._refuse(refusal.kind, refusal.detail, sample)
            return
        self.counters.accepted += 1
        self.backend.apply(np.array(values))
        self.k += 1
        if self.max_samples and self.k >= self.max_samples:
            self._finish()
            return
        self._publish_sample()

    def _on_currents_realtime(self, sample: int, values: tuple[float, ...]) -> None:
        with self._lock:
            refusal = check_command(sample, values, sample, len(AXES))
            if refusal is not None:
                self._refuse(refusal.kind, refusal.detail, sample)
                return
            if sample < self.k - 1 or (self._latest is not None and sample <= self._latest[0]):
                self.counters.late += 1
                return
            self.counters.accepted += 1
            self._latest = (sample, np.array(values))

    def _refuse(self, kind: str, detail: str, sample: int) -> None:
        self.counters.refuse(kind)
        self.get_logger().warning(f"refused command for sample {sample}: {detail}",
                                  throttle_duration_sec=1.0)
        self._fault(kind, float(self.counters.refusals_by_reason[kind]), 0.0,
                    f"refused command for sample {sample}: {detail} "
                    f"({self.counters.refusals_by_reason[kind]} so far)",
                    level=FaultStatus.WARN, throttle_s=1.0)

    # --- real time ----------------------------------------------------------------------------

    def _realtime_loop(self) -> None:
        period = self.Ts / self.params["realtime_rate_factor"]
        hold = np.zeros(len(AXES))
        next_tick = time.monotonic()
        last_command_at = time.monotonic()
        self._publish_sample()
        while rclpy.ok() and not self.finished:
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            with self._lock:
                latest = self._latest
                if latest is not None and latest[0] == self.k:
                    hold = latest[1]
                    last_command_at = time.monotonic()
                else:
                    self.counters.missing += 1
                if not self.safe_state and time.monotonic() - last_command_at > self.command_timeout_s:
                    self._enter_safe_state(time.monotonic() - last_command_at)
                self.backend.apply(np.zeros(len(AXES)) if self.safe_state else hold)
                self.k += 1
                if self.max_samples and self.k >= self.max_samples:
                    self.finished = True
                    break
                self._publish_sample()
        self._finish()

    # --- faults -------------------------------------------------------------------------------

    def _check_watchdog(self) -> None:
        if self.mode != "lockstep" or not self.started or self.safe_state or self.finished:
            return
        waited = time.monotonic() - self._published_at
        limit = self.command_timeout_s if self.k > 0 else max(self.command_timeout_s, self.startup_timeout_s)
        if waited > limit:
            self._enter_safe_state(waited)

    def _enter_safe_state(self, waited: float) -> None:
        self.safe_state = True
        self.get_logger().error(
            f"no command answered sample {self.k} within {waited:.3f} s: safe state, "
            f"control currents zero (bias only); stepping stops")
        self._fault("command_timeout", waited, self.command_timeout_s,
                    f"no command answered sample {self.k} within {waited:.3f} s; "
                    f"driver in safe state (control currents zero, bias only)")

    def _fault(self, code: str, residual: float, threshold: float, detail: str,
               level: int = FaultStatus.FAULT, throttle_s: float = 0.0) -> None:
        now = time.monotonic()
        if throttle_s and now - self._last_fault_publish.get(code, -math.inf) < throttle_s:
            return
        self._last_fault_publish[code] = now
        msg = FaultStatus(sample=self.k, level=level, code=code, source=self.get_name(),
                          residual=float(residual), threshold=float(threshold), detail=detail)
        t = self.k * self.Ts
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), int(round((t - int(t)) * 1e9)) % 1_000_000_000
        self.pub_fault.publish(msg)

    def _finish(self) -> None:
        self.finished = True
        if self._finish_logged:
            return
        self._finish_logged = True
        c = self.counters
        elapsed = time.monotonic() - self._first_published_at if self._first_published_at else 0.0
        rate = self.k / elapsed if elapsed > 0 else 0.0
        self.get_logger().info(
            f"done after {self.k} samples: {c.accepted} commands applied, {c.refused} refused, "
            f"{c.late} late, {c.missing} missing; {rate:.1f} steps/s")


def main(argv: list[str] | None = None) -> int:
    return run_node("amb_driver", DriverNode, argv,
                    done=lambda node: node.finished and bool(node.max_samples),
                    on_exit=lambda node: node._finish())


if __name__ == "__main__":
    sys.exit(main())
