"""The `amb_driver` node: the rig's sensors out on /amb/sensors, current commands in from
/amb/currents, in lockstep with the controller (the default) or in real time.

The lockstep and real-time machinery (time ownership, start-up, watchdog and safe state, command
checks and counters) is ``PlantDriverNode``'s, shared with the rectifier driver. In the safe state the
control currents are zero: the coils carry their bias only.

Fault injection (``amb_driver.fault_injection``, for the fault monitor of sec. 4.4): setting
``fault.kind`` to a fault class injects one fault with the ``fault.*`` values given in the same call
(or the current ones) from ``fault.at_sample`` (-1: the next sample); ``fault.kind none`` clears
every fault. A fault that cannot be injected (a sample that has passed, a size out of range) is
refused with the reason and nothing changes.

Replay (``backend replay``, ``amb_driver.replay``): the sensors come from the /amb/sensors of the
bag ``replay.bag`` from ``replay.start_s`` on, numbered from 0, with the recorded messages of
``replay.topics`` republished per sample just before the sensors of that sample; ``replay.loop``
wraps at the end, else the driver stops there (``max_samples`` 0: the whole recording). Lockstep
replays as fast as the controller answers, ``mode realtime`` at the recorded timing
(``realtime_rate_factor`` 1) or at a rate factor. Spin, disturbances and faults are the
recording's: changing them is refused with the reason.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from amb_msgs.msg import BearingSensors, CoilCurrents
from amb_driver.backends import DriverBackend, SimulatorBackend
from amb_driver.errors import AmbDriverError, ReplayError
from amb_driver.fault_injection import FAULT_PARAMETERS, InjectedFault
from amb_driver.framework.diagnostics import create_counted_publisher
from amb_driver.framework.executor import run_node
from amb_driver.framework.plant_driver import PlantDriverNode
from amb_driver.framework.qos import SAMPLE_QOS
from amb_driver.framework.ros_parameters import StartupParameterError, declare_specs
from amb_driver.framework.wire import SensorsEncoder, message_class, unpack_currents
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.replay import ReplayBackend, ReplaySettings, load_recording
from amb_driver.rig import AXES, Rig, load_rig

DRIVER_PARAMETERS = [
    ParameterSpec("rig_file", str, "", "rig YAML file; empty for the built-in spindle", runtime=False),
    ParameterSpec("backend", str, "simulator", "where sensors come from and currents go: the built-in "
                  "simulator, or replay of a recorded bag (replay.*)", choices=("simulator", "replay"),
                  runtime=False),
    ParameterSpec("replay.bag", str, "", "backend replay: the bag whose /amb/sensors are replayed (required)",
                  runtime=False),
    ParameterSpec("replay.start_s", float, 0.0, "backend replay: start this far into the recording, s",
                  lo=0.0, hi=1e9, runtime=False),
    ParameterSpec("replay.loop", bool, False, "backend replay: wrap to the start at the end of the recording "
                  "(else the driver stops there)", runtime=False),
    ParameterSpec("replay.topics", list, [], "backend replay: recorded per-sample topics republished "
                  "besides /amb/sensors, each sample's just before its sensors", runtime=False),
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


class DriverNode(PlantDriverNode):
    """Publishes the rig's sensors and applies the controller's current commands."""

    safe_state_text = "control currents zero, bias only"

    def __init__(self) -> None:
        super().__init__("amb_driver", DRIVER_PARAMETERS, measurement_topic="/amb/sensors",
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
        self.injected: list[InjectedFault] = []
        self.replay: ReplayBackend | None = None
        self._side_publishers: dict[str, Any] = {}
        if params["backend"] == "replay":
            self.backend: DriverBackend = self._open_replay(params)
        else:
            self.backend = SimulatorBackend(self.rig, seed=params["seed"])
            try:
                # The rig starts at the setpoint speed; later setpoint changes ramp.
                self.backend.set_spin(params["spin_setpoint_hz"], math.inf)
            except ValueError as err:
                raise StartupParameterError(f"spin_setpoint_hz: {err}") from err
        # Start-up values of disturbances that differ from the rig file's go to the simulator.
        changed = {s.name: disturbances[s.name] for s in disturbance_specs if disturbances[s.name] != s.default}
        if changed:
            try:
                self._set_disturbances(changed)
            except ValueError as err:
                raise StartupParameterError(str(err)) from err
        self.Ts = self.backend.Ts
        self.safe_command = np.zeros(len(AXES))
        self._sensors_wire = SensorsEncoder("amb_rotor")
        if self.fault_settings["fault.kind"] != "none":
            try:
                self._inject(self.fault_settings)
            except ValueError as err:
                raise StartupParameterError(str(err)) from err
        self.start_machinery()
        source = f"rig '{self.rig.name}'" if self.replay is None else f"replay of {params['replay.bag']}"
        self.get_logger().info(
            f"{source}, {1.0 / self.Ts:.0f} Hz, {self.mode} mode, "
            f"waiting for {params['wait_for_subscribers']} sensor subscriber(s)")

    def _open_replay(self, params: dict[str, Any]) -> ReplayBackend:
        """The replay backend from the replay.* parameters; StartupParameterError naming the one
        that is wrong (a bag that is missing, unreadable, has gaps, or a start past its end)."""
        if not params["replay.bag"]:
            raise StartupParameterError("replay.bag: required with backend replay; accepted: the path "
                                        "of a recorded bag (a directory or an .mcap file)")
        if params["spin_setpoint_hz"] != 0.0:
            raise StartupParameterError("spin_setpoint_hz: a replay cannot change the recorded run; "
                                        "the spin is the recording's (leave it at 0)")
        if self.fault_settings["fault.kind"] != "none":
            raise StartupParameterError("fault.kind: a replay cannot change the recorded run; accepted "
                                        "with backend replay: 'none'")
        try:
            settings = ReplaySettings(Path(params["replay.bag"]), params["replay.start_s"],
                                      params["replay.loop"], tuple(params["replay.topics"]))
            recording = load_recording(settings, self.rig.Ts)
        except ReplayError as err:
            raise StartupParameterError(f"replay.{err}") from err
        replay = ReplayBackend(recording, self.rig.Ts)
        n = recording.n
        if not settings.loop:
            if self.max_samples > n:
                raise StartupParameterError(
                    f"max_samples: got {self.max_samples}; accepted with backend replay and without "
                    f"replay.loop: an integer in [0, {n}] (the samples recorded from replay.start_s)")
            self.max_samples = self.max_samples or n
        for problem in recording.problems:
            self.get_logger().warning(f"replay.bag: {problem}")
        for topic, side in recording.side.items():
            try:
                msg_type = message_class(side.type_name)
            except (ImportError, AttributeError) as err:
                raise StartupParameterError(f"replay.topics: {topic} is recorded as {side.type_name}, "
                                            f"which this installation cannot publish ({err})") from err
            self._side_publishers[topic] = create_counted_publisher(self, msg_type, topic, SAMPLE_QOS)
        self.replay = replay
        self.get_logger().info(
            f"replaying recorded samples {recording.first_sample}-{recording.last_sample} as 0-{n - 1}"
            + (", looping" if settings.loop else "")
            + (f"; with {', '.join(recording.side)}" if recording.side else ""))
        return replay

    # --- the plant ----------------------------------------------------------------------------

    def measure_and_encode(self, sec: int, nanosec: int) -> bytes:
        s = self.backend.measure()
        return self._sensors_wire.pack(
            sec, nanosec, s.k, s.positions, s.tip, float(s.encoder_angle), float(s.spin_hz),
            s.housing_accel, s.tip_force, bool(s.touchdown))

    def decode_command(self, raw: bytes) -> tuple[int, tuple[float, ...]]:
        return unpack_currents(raw)

    def apply(self, values: np.ndarray) -> None:
        self.backend.apply(values)

    def publish_side_messages(self, k: int) -> None:
        if self.replay is not None:
            for topic, raw in self.replay.side_messages(k):
                self._side_publishers[topic].publish(raw)

    # --- parameters ---------------------------------------------------------------------------

    def _refuse_under_replay(self, changes: dict[str, Any]) -> None:
        replay = getattr(self, "replay", None)
        if replay is not None:
            replay.refuse(", ".join(sorted(changes)))  # ReplayError, a ValueError: refused

    def apply_parameters(self, changes: dict[str, Any]) -> None:
        if "spin_setpoint_hz" in changes or "spin_ramp_hz_per_s" in changes:
            self._refuse_under_replay({k: v for k, v in changes.items() if k.startswith("spin_")})
            setpoint = changes.get("spin_setpoint_hz", self.get_parameter("spin_setpoint_hz").value)
            ramp = changes.get("spin_ramp_hz_per_s", self.get_parameter("spin_ramp_hz_per_s").value)
            self.backend.set_spin(setpoint, ramp)

    def _apply_disturbance_parameters(self, changes: dict[str, Any]) -> None:
        if not hasattr(self, "_sensors_wire"):
            return  # start-up values: applied by the constructor once the backend exists
        self._set_disturbances(changes)

    def _set_disturbances(self, changes: dict[str, Any]) -> None:
        self._refuse_under_replay(changes)
        grouped: dict[str, dict[str, Any]] = {}
        for name, value in changes.items():
            _, dist, field = name.split(".", 2)
            grouped.setdefault(dist, {})[field] = value
        with self._lock:
            for dist, settings in grouped.items():
                self.backend.set_disturbance(dist, **settings)


    def _apply_fault_parameters(self, changes: dict[str, Any]) -> None:
        if not hasattr(self, "injected"):
            return  # start-up values, read by the constructor
        self._refuse_under_replay(changes)
        merged = {**self.fault_settings, **changes}
        with self._lock:
            if "fault.kind" in changes:
                if changes["fault.kind"] == "none":
                    self.backend.clear_faults()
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
        self.backend.inject_fault(fault)  # SettingError (a ValueError) names the field
        self.injected.append(fault)
        self.get_logger().warning(f"fault injection: {fault.describe()}")

    def health_values(self) -> dict[str, Any]:
        values = {"spin_hz": float(self.backend.spin_hz),
                  "injected_faults": "; ".join(f.describe() for f in self.injected)}
        if self.replay is not None:
            k = self.replay.k if self.replay.loop else min(self.replay.k, self.replay.recording.n - 1)
            values["replay_recorded_sample"] = self.replay.recorded_sample(k)
        return values


def main(argv: list[str] | None = None) -> int:
    return run_node("amb_driver", DriverNode, argv,
                    done=lambda node: node.finished and bool(node.max_samples),
                    on_exit=lambda node: node.finish())


if __name__ == "__main__":
    sys.exit(main())
