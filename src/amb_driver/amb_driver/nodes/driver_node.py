"""The `amb_driver` node: the rig's sensors out on /amb/sensors, current commands in from
/amb/currents, in lockstep with the controller (the default) or in real time.

The lockstep and real-time machinery (time ownership, start-up, watchdog and safe state, command
checks and counters) is ``PlantDriverNode``'s, shared with the rectifier driver.

The plant is a driver backend (``amb_driver.backends``) chosen by name with ``backend``, whose
choices are the registry's (entry points ``amb_driver.backends``: the simulator, bag replay, and
whatever else is installed), and opened from its own parameters (``<backend>.*``, declared from the
registry's specs for the chosen backend only). The node asks the backend what it can do, never
which backend it is: spin, disturbance and fault changes go to it when it has them, and are refused
otherwise with the backend's reason; its side topics are published before each sample's sensors;
its safe state (the simulator's: control currents zero, the coils at their bias) is what the plant
gets when the driver goes safe.

Fault injection (``amb_driver.fault_injection``, for the fault monitor of sec. 4.4): setting
``fault.kind`` to a fault class injects one fault with the ``fault.*`` values given in the same call
(or the current ones) from ``fault.at_sample`` (-1: the next sample); ``fault.kind none`` clears
every fault. A fault that cannot be injected (a sample that has passed, a size out of range) is
refused with the reason and nothing changes.

Boring (``amb_driver.cutting``, sec. 4.2): ``cutting.enabled true`` starts a cut with the
``cutting.*`` settings of the moment (the depth ramping in over ``cutting.engage_revolutions``);
``false`` retracts the tool over ``cutting.retract_revolutions``. A setting changed during a cut
(a feed override) applies from the next sample on the surface cut so far. Each change is checked
against ``CuttingSettings`` and refused with the field's range; a backend without a cutting
process refuses the cut with its reason. The cut's state, force and chip are in the diagnostics,
and its force in the load cell's reading (``tip_force`` of /amb/sensors).

Replay (``backend replay``, ``amb_driver.replay``): the sensors come from the /amb/sensors of the
bag ``replay.bag`` from ``replay.start_s`` on, numbered from 0, with the recorded messages of
``replay.topics`` republished per sample just before the sensors of that sample; ``replay.loop``
wraps at the end, else the driver stops there (``max_samples`` 0: a backend's whole supply,
``samples_available``). Lockstep replays as fast as the controller answers, ``mode realtime`` at
the recorded timing (``realtime_rate_factor`` 1) or at a rate factor. Spin, disturbances and faults
are the recording's: changing them is refused with the reason.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
import typing
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
import rclpy

from amb_msgs.msg import BearingSensors, CoilCurrents, FaultStatus
from amb_driver.backends import BackendContext, BackendRegistry, DriverBackend, FaultInput, refusal
from amb_driver.cutting import MIN_CUT_SPIN_HZ, CuttingSettings
from amb_driver.errors import AmbDriverError, BackendError, CuttingError
from amb_driver.fault_injection import FAULT_PARAMETERS, InjectedFault
from amb_driver.framework.diagnostics import create_counted_publisher
from amb_driver.framework.commands import check_command
from amb_driver.framework.executor import run_node
from amb_driver.framework.plant_driver import PlantDriverNode
from amb_driver.framework.qos import SAMPLE_QOS
from amb_driver.framework.ros_parameters import StartupParameterError, declare_specs
from amb_driver.framework.wire import SensorsEncoder, message_class, unpack_command
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.rig import AXES, Rig, load_rig


def driver_parameters(registry: BackendRegistry) -> list[ParameterSpec]:
    """The driver's own parameters besides the plant driver's: the rig file, and the backend
    with the registry's names as its choices."""
    return [
        ParameterSpec("rig_file", str, "", "rig YAML file; empty for the built-in spindle", runtime=False),
        ParameterSpec("backend", str, "simulator", "where sensors come from and currents go: a backend "
                      "registered under the entry points amb_driver.backends; its own parameters are "
                      "named <backend>.*", choices=registry.names, runtime=False),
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


def record_parameter_specs(prefix: str, record: Any, describe: Callable[[str], str]) -> list[ParameterSpec]:
    """``<prefix>.<field>`` for every scalar field of ``record`` (a ``records`` dataclass): its value
    the default, its range and choices from the field's declaration, ``describe(field)`` the text.
    Per-axis and per-harmonic tuples are left out (they stay in the file); an open bound (a feed
    above 0) is declared closed here and checked by the record when the value is used."""
    specs = []
    hints = typing.get_type_hints(type(record))
    for f in dataclasses.fields(record):
        value = getattr(record, f.name)
        if isinstance(value, bool):
            kind: type = bool
        elif hints[f.name] is int:
            kind = int  # a sample index or a count, not a level
        elif isinstance(value, (int, float)):
            kind, value = float, float(value)
        elif isinstance(value, str) and f.metadata.get("choices"):
            kind = str
        else:
            continue
        specs.append(ParameterSpec(
            f"{prefix}.{f.name}", kind, value, describe(f.name), lo=f.metadata.get("lo"), hi=f.metadata.get("hi"),
            choices=tuple(f.metadata["choices"]) if f.metadata.get("choices") else None))
    return specs


def disturbance_parameter_specs(rig: Rig) -> list[ParameterSpec]:
    """`disturbances.<name>.<field>` for every scalar setting of every disturbance in the rig file,
    with the rig file's value as default and its accepted range."""
    specs = []
    for dist in dataclasses.fields(rig.disturbances):
        specs += record_parameter_specs(f"disturbances.{dist.name}", getattr(rig.disturbances, dist.name),
                                        lambda field, d=dist.name: f"{d} disturbance: {field.replace('_', ' ')}")
    return specs


def cutting_parameter_specs() -> list[ParameterSpec]:
    """``cutting.enabled`` and ``cutting.<field>`` for every field of ``CuttingSettings``, with its
    default and its range."""
    return [ParameterSpec("cutting.enabled", bool, False, "true starts a cut with the cutting.* settings "
                          "(engaging over cutting.engage_revolutions); false retracts the tool"),
            *record_parameter_specs("cutting", CuttingSettings(), CuttingSettings.meaning.__getitem__)]


class DriverNode(PlantDriverNode):
    """Publishes its backend's sensors and applies the controller's current commands to it."""

    def __init__(self, registry: BackendRegistry | None = None) -> None:
        registry = registry or BackendRegistry.installed()
        super().__init__("amb_driver", driver_parameters(registry), measurement_topic="/amb/sensors",
                         measurement_type=BearingSensors, command_topic="/amb/currents",
                         command_type=CoilCurrents, fault_topic="/amb/fault", command_width=len(AXES))
        params = self.params
        try:
            self.rig = load_rig(params["rig_file"] or None)
        except (OSError, AmbDriverError) as err:
            raise StartupParameterError(f"rig_file: {err}") from err
        params.update(declare_specs(self, spin_parameter_specs(self.rig), self._apply_driver_parameters))
        disturbance_specs = disturbance_parameter_specs(self.rig)
        disturbances = declare_specs(self, disturbance_specs, self._apply_disturbance_parameters)
        self.fault_settings = declare_specs(self, FAULT_PARAMETERS, self._apply_fault_parameters)
        self.cutting_values = declare_specs(self, cutting_parameter_specs(), self._apply_cutting_parameters)
        self.injected: list[InjectedFault] = []
        self.backend_name = params["backend"]
        self.backend = self._open_backend(registry)
        backend = self.backend
        # A backend whose target owns time (a real-time I/O target) paces the loop: realtime only.
        self.paced = bool(getattr(backend, "paced", False))
        if self.paced and self.mode != "realtime":
            raise StartupParameterError(f"mode: backend {self.backend_name} is paced by its target, which owns "
                                        "time; accepted: realtime")
        self._answered = -1                  # paced: the last sample whose command went out
        self._touchdown_reported = self._non_finite_reported = False  # each a FAULT once per run
        self._last_command_at = 0.0
        self.Ts = backend.Ts
        self.safe_state_text = backend.safe_state_text
        self.safe_command = np.zeros(len(AXES))
        if backend.samples_available is not None:
            self.max_samples = self.max_samples or backend.samples_available
        self._side_publishers = self._side_topic_publishers()
        try:
            if params["spin_setpoint_hz"] != 0.0:
                # The rig starts at the setpoint speed; later setpoint changes ramp. A setpoint of 0
                # asks for nothing: the backend starts where it is (a rig at rest, a recording's spin).
                self._set_spin(("spin_setpoint_hz",), params["spin_setpoint_hz"], math.inf)
            # Start-up values of disturbances that differ from the rig file's go to the backend.
            changed = {s.name: disturbances[s.name] for s in disturbance_specs
                       if disturbances[s.name] != s.default}
            if changed:
                self._set_disturbances(changed)
            if self.fault_settings["fault.kind"] != "none":
                self._inject(self.fault_settings)
            settings = self._cutting_settings(self.cutting_values)
            if self.cutting_values["cutting.enabled"]:
                self._start_cut(settings)
        except ValueError as err:
            raise StartupParameterError(str(err)) from err
        self._sensors_wire = SensorsEncoder("amb_rotor")
        for note in backend.notes:
            self.get_logger().info(note)
        for warning in backend.warnings:
            self.get_logger().warning(warning)
        self.start_machinery()
        self.get_logger().info(
            f"{backend.description}, {1.0 / self.Ts:.0f} Hz, {self.mode} mode, "
            f"waiting for {params['wait_for_subscribers']} sensor subscriber(s)")

    def _open_backend(self, registry: BackendRegistry) -> DriverBackend:
        """The chosen backend from the registry, opened from its own parameters (declared here from
        its specs); StartupParameterError naming the parameter that is wrong."""
        try:
            backend_type = registry.get(self.backend_name)
            # A backend's parameters are start-up values (BackendType holds them to runtime=False),
            # so a later change is refused by its spec before any apply function would see it.
            values = declare_specs(self, list(backend_type.parameters), lambda changes: None)
            context = BackendContext(self.rig, seed=self.params["seed"], max_samples=self.max_samples)
            return backend_type.open(context, values)
        except BackendError as err:
            raise StartupParameterError(str(err)) from err

    def _side_topic_publishers(self) -> dict[str, Any]:
        """A publisher per side topic of the backend (none without the capability)."""
        side = self.backend.side_topics
        publishers: dict[str, Any] = {}
        if side is None:
            return publishers
        for topic, type_name in side.side_types.items():
            try:
                msg_type = message_class(type_name)
            except (ImportError, AttributeError) as err:
                raise StartupParameterError(f"{side.side_parameter}: {topic} has the type {type_name}, "
                                            f"which this installation cannot publish ({err})") from err
            publishers[topic] = create_counted_publisher(self, msg_type, topic, SAMPLE_QOS)
        return publishers

    # --- the plant ----------------------------------------------------------------------------

    def measure_and_encode(self, sec: int, nanosec: int) -> bytes:
        s = self.backend.read()
        if s.touchdown and not self._touchdown_reported:
            self._touchdown_reported = True
            self.get_logger().error(f"touchdown: the rotor touched a backup bearing (sample {self.k})")
            self._fault("touchdown", float(np.max(np.abs(s.positions))), 0.0,
                        f"the rotor touched a backup bearing at sample {self.k}; probes "
                        f"{np.round(np.asarray(s.positions) * 1e6, 1).tolist()} um")
        if not (np.all(np.isfinite(s.positions)) and np.all(np.isfinite(s.tip))) and not self._non_finite_reported:
            self._non_finite_reported = True
            self.get_logger().error(f"non-finite sensor values at sample {self.k}")
            self._fault("non_finite_state", math.nan, 0.0, f"the {self.backend_name} backend gave non-finite "
                                                           f"sensor values at sample {self.k}")
        return self._sensors_wire.pack(
            sec, nanosec, s.k, s.positions, s.tip, float(s.encoder_angle), float(s.spin_hz),
            s.housing_accel, s.tip_force, bool(s.touchdown), float(getattr(s, "injection_hz", math.nan)))

    def decode_command(self, raw: bytes) -> tuple[int, tuple[float, ...], str | None]:
        return unpack_command(raw)

    def apply(self, values: np.ndarray) -> None:
        self.backend.write(values)

    def apply_safe(self) -> None:
        self.backend.write_safe()

    # --- a paced backend (its target owns time) ------------------------------------------------

    def _realtime_loop(self) -> None:
        if not self.paced:
            super()._realtime_loop()
            return
        self._paced_loop()

    def _paced_loop(self) -> None:
        """Publish each new sample of the target as it comes (the target paces the loop); the
        commands go out from ``_on_command_realtime`` the moment they come. A sample left
        unanswered is counted missing; the target then holds and falls back to bias by itself."""
        backend = self.backend
        backend.start()
        self._last_command_at = time.monotonic()
        while rclpy.ok() and not self.finished:
            got = backend.next_sample(0.02)
            self._report_wire_events()
            now = time.monotonic()
            with self._lock:
                if not self.safe_state and now - self._last_command_at > self.command_timeout_s:
                    self._enter_safe_state(now - self._last_command_at)
                if not got:
                    continue
                if self._first_published_at is not None and self._answered != self.k:
                    self.counters.missing += 1
                self.k = backend.read().k
                if self.safe_state:
                    backend.write_safe()
                    self._answered = self.k
                self._publish_sample()
                if self.max_samples and self.k + 1 >= self.max_samples:
                    break
        self._finish()

    def _on_command_realtime(self, sample: int, values: tuple[float, ...]) -> None:
        if not self.paced:
            super()._on_command_realtime(sample, values)
            return
        with self._lock:
            refusal = check_command(sample, values, sample, self.command_width)
            if refusal is not None:
                self._refuse(refusal.kind, refusal.detail, sample)
                return
            if self.safe_state or sample != self.k or self._answered == self.k:
                self.counters.late += 1  # a newer sample is out (or this one was answered): too late
                return
            self.counters.accepted += 1
            self._answered = self.k
            self._last_command_at = time.monotonic()
            self.backend.write(np.array(values))

    def _report_wire_events(self) -> None:
        """The link's new wire faults on /amb/fault, a message per class and second at most (the
        counts are in the diagnostics); a silent or restarted target is a FAULT, the rest a WARN."""
        for kind, detail in self.backend.take_events():
            level = FaultStatus.FAULT if kind in ("silent", "restart") else FaultStatus.WARN
            self._fault(f"wire_{kind}", 0.0, 0.0, detail, level=level, throttle_s=1.0)  # the count: in the detail
            if level == FaultStatus.FAULT:
                self.get_logger().error(f"target: {detail}")

    def publish_side_messages(self, k: int) -> None:
        side = self.backend.side_topics
        if side is not None:
            for topic, raw in side.side_messages(k):
                self._side_publishers[topic].publish(raw)

    # --- parameters ---------------------------------------------------------------------------

    def _set_spin(self, names: Iterable[str], setpoint_hz: float, ramp_hz_per_s: float) -> None:
        """The spin drive's setpoint and ramp to the backend; a refusal names ``names``."""
        try:
            self.backend.set_spin(setpoint_hz, ramp_hz_per_s)
        except BackendError as err:
            raise BackendError(", ".join(sorted(names)), err.reason) from None

    def apply_parameters(self, changes: dict[str, Any]) -> None:
        spin = sorted(k for k in changes if k in ("spin_setpoint_hz", "spin_ramp_hz_per_s"))
        if spin:
            setpoint = changes.get("spin_setpoint_hz", self.get_parameter("spin_setpoint_hz").value)
            ramp = changes.get("spin_ramp_hz_per_s", self.get_parameter("spin_ramp_hz_per_s").value)
            self._set_spin(spin, setpoint, ramp)

    def _apply_disturbance_parameters(self, changes: dict[str, Any]) -> None:
        if not hasattr(self, "_sensors_wire"):
            return  # start-up values: applied by the constructor once the backend exists
        self._set_disturbances(changes)

    def _set_disturbances(self, changes: dict[str, Any]) -> None:
        target = self.backend.disturbances
        if target is None:
            raise refusal(self.backend, self.backend_name, changes, "disturbances")
        grouped: dict[str, dict[str, Any]] = {}
        for name, value in changes.items():
            _, dist, field = name.split(".", 2)
            grouped.setdefault(dist, {})[field] = value
        with self._lock:
            for dist, settings in grouped.items():
                target.set_disturbance(dist, **settings)

    def _fault_input(self, names: Iterable[str]) -> FaultInput:
        """The backend's fault injection, or the refusal of a change of ``names`` without it."""
        faults = self.backend.faults
        if faults is None:
            raise refusal(self.backend, self.backend_name, names, "fault injection")
        return faults

    def _apply_fault_parameters(self, changes: dict[str, Any]) -> None:
        if not hasattr(self, "_sensors_wire"):
            return  # start-up values, read by the constructor
        faults = self._fault_input(changes)
        merged = {**self.fault_settings, **changes}
        with self._lock:
            if "fault.kind" in changes:
                if changes["fault.kind"] == "none":
                    faults.clear_faults()
                    self.injected.clear()
                    self.get_logger().info("fault injection: every fault cleared")
                else:
                    self._inject(merged)  # raises ValueError: the change is refused
            self.fault_settings = merged

    def _inject(self, settings: dict[str, Any]) -> None:
        at = settings["fault.at_sample"]
        if at < 0:
            at = self.k + 1 if self.started else 0
        duration = settings["fault.duration_s"] or math.inf
        fault = InjectedFault(settings["fault.kind"], int(at), settings["fault.axis"], gain=settings["fault.gain"],
                              limit_a=settings["fault.limit_a"],
                              tip_stiffness_n_per_m=settings["fault.tip_stiffness_n_per_m"], duration_s=duration)
        self._fault_input(("fault.kind",)).inject_fault(fault)  # SettingError (a ValueError) names the field
        self.injected.append(fault)
        self.get_logger().warning(f"fault injection: {fault.describe()}")

    @staticmethod
    def _cutting_settings(values: dict[str, Any]) -> CuttingSettings:
        """The cut's record from ``cutting.*`` values; a ValueError naming the parameter and its range."""
        fields = {name.split(".", 1)[1]: v for name, v in values.items() if name != "cutting.enabled"}
        try:
            return CuttingSettings(**fields)
        except CuttingError as err:
            raise BackendError(f"cutting.{err.field}", err.reason) from None

    def _cutting_input(self, names: Iterable[str]):
        """The backend's cutting process, or the refusal of a change of ``names`` without one."""
        cutting = self.backend.cutting
        if cutting is None:
            raise refusal(self.backend, self.backend_name, names, "cutting process")
        return cutting

    def _start_cut(self, settings: CuttingSettings) -> None:
        """A new cut from the next sample; refused (naming ``cutting.enabled``) while the spindle is
        slower than a cut can run at, or by a backend without a cutting process."""
        cutting = self._cutting_input(("cutting.enabled",))
        if not self.backend.spin_hz >= MIN_CUT_SPIN_HZ:
            raise BackendError("cutting.enabled", f"the spindle turns at {self.backend.spin_hz:g} Hz; "
                                                  f"a cut needs at least {MIN_CUT_SPIN_HZ:g} Hz")
        cutting.start_cut(settings)
        self.get_logger().info(f"cut started: feed {settings.feed_mm_per_s:g} mm/s, depth {settings.depth_um:g} um, "
                               f"K_c {settings.stiffness_n_per_mm2:g} N/mm^2 (K_cl "
                               f"{settings.linear_stiffness(self.backend.spin_hz) * 1e-6:.3g} N/um now)")

    def _apply_cutting_parameters(self, changes: dict[str, Any]) -> None:
        if not hasattr(self, "_sensors_wire"):
            return  # start-up values, read by the constructor
        merged = {**self.cutting_values, **changes}
        settings = self._cutting_settings(merged)  # refused whole if one field is out of range
        if self.backend.cutting is None and set(changes) == {"cutting.enabled"} and not changes["cutting.enabled"]:
            self.cutting_values = merged  # nothing cuts here: the tool is out already (a fault's fallback)
            return
        cutting = self._cutting_input(changes)
        with self._lock:
            if changes.get("cutting.enabled") is True and not self.cutting_values["cutting.enabled"]:
                self._start_cut(settings)
            elif changes.get("cutting.enabled") is False and self.cutting_values["cutting.enabled"]:
                cutting.retract_cut()
                self.get_logger().warning(f"cut retracting at sample {self.k}")
            elif cutting.cut is not None and merged["cutting.enabled"]:
                try:
                    cutting.cut.change_settings(settings)
                except CuttingError as err:
                    raise BackendError(f"cutting.{err.field}", err.reason) from None
            self.cutting_values = merged

    def health_values(self) -> dict[str, Any]:
        return {"spin_hz": float(self.backend.spin_hz),
                "injected_faults": "; ".join(f.describe() for f in self.injected),
                **self.backend.health()}


def _exit(node: DriverNode) -> None:
    node.finish()
    close = getattr(node.backend, "close", None)
    if close is not None:
        close()


def main(argv: list[str] | None = None) -> int:
    return run_node("amb_driver", DriverNode, argv,
                    done=lambda node: node.finished and bool(node.max_samples), on_exit=_exit)


if __name__ == "__main__":
    sys.exit(main())
