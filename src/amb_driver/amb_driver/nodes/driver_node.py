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
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any

import numpy as np

from amb_msgs.msg import BearingSensors, CoilCurrents
from amb_driver.backends import DriverBackend, SimulatorBackend
from amb_driver.errors import AmbDriverError
from amb_driver.fault_injection import FAULT_KINDS, GAIN_RANGE, LIMIT_RANGE_A, STIFFNESS_RANGE_N_PER_M, InjectedFault
from amb_driver.nodes.executor import run_node
from amb_driver.nodes.plant_driver import PlantDriverNode
from amb_driver.nodes.ros_parameters import StartupParameterError, declare_specs
from amb_driver.nodes.wire import SensorsEncoder, unpack_currents
from amb_driver.parameter_spec import ParameterSpec
from amb_driver.rig import AXES, Rig, load_rig

DRIVER_PARAMETERS = [
    ParameterSpec("rig_file", str, "", "rig YAML file; empty for the built-in spindle", runtime=False),
    ParameterSpec("backend", str, "simulator", "where sensors come from and currents go",
                  choices=("simulator",), runtime=False),
]


FAULT_PARAMETERS = [
    ParameterSpec("fault.kind", str, "none", "inject a fault of this class with the fault.* values; "
                  "none clears every injected fault", choices=("none",) + FAULT_KINDS),
    ParameterSpec("fault.at_sample", int, -1, "first sample of the fault; -1: the next sample", lo=-1, hi=2**62),
    ParameterSpec("fault.axis", str, "V13", "axis of a sensor or actuator fault", choices=AXES),
    ParameterSpec("fault.gain", float, 0.5, "sensor_gain, actuator_gain: the factor", lo=GAIN_RANGE[0],
                  hi=GAIN_RANGE[1]),
    ParameterSpec("fault.limit_a", float, 0.5, "amplifier_saturation: the control-current limit, A",
                  lo=LIMIT_RANGE_A[0], hi=LIMIT_RANGE_A[1]),
    ParameterSpec("fault.tip_stiffness_n_per_m", float, 1e6, "plant_change: spring from tip to ground, N/m",
                  lo=STIFFNESS_RANGE_N_PER_M[0], hi=STIFFNESS_RANGE_N_PER_M[1]),
    ParameterSpec("fault.duration_s", float, 0.0, "how long the fault lasts, s of simulated time; 0: until cleared",
                  lo=0.0, hi=1e6),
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
        declare_specs(self, disturbance_parameter_specs(self.rig), self._apply_disturbance_parameters)
        self.fault_settings = declare_specs(self, FAULT_PARAMETERS, self._apply_fault_parameters)
        self.injected: list[InjectedFault] = []
        self.backend: DriverBackend = SimulatorBackend(self.rig, seed=params["seed"])
        try:
            # The rig starts at the setpoint speed; later setpoint changes ramp.
            self.backend.set_spin(params["spin_setpoint_hz"], math.inf)
        except ValueError as err:
            raise StartupParameterError(f"spin_setpoint_hz: {err}") from err
        self.Ts = self.backend.Ts
        self.safe_command = np.zeros(len(AXES))
        self._sensors_wire = SensorsEncoder("amb_rotor")
        if self.fault_settings["fault.kind"] != "none":
            try:
                self._inject(self.fault_settings)
            except ValueError as err:
                raise StartupParameterError(str(err)) from err
        self.start_machinery()
        self.get_logger().info(
            f"rig '{self.rig.name}', {1.0 / self.Ts:.0f} Hz, {self.mode} mode, "
            f"waiting for {params['wait_for_subscribers']} sensor subscriber(s)")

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

    # --- parameters ---------------------------------------------------------------------------

    def apply_parameters(self, changes: dict[str, Any]) -> None:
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


    def _apply_fault_parameters(self, changes: dict[str, Any]) -> None:
        if not hasattr(self, "injected"):
            return  # start-up values, read by the constructor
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
        return {"spin_hz": float(self.backend.spin_hz), "injected_faults": "; ".join(f.describe() for f in self.injected)}


def main(argv: list[str] | None = None) -> int:
    return run_node("amb_driver", DriverNode, argv,
                    done=lambda node: node.finished and bool(node.max_samples),
                    on_exit=lambda node: node.finish())


if __name__ == "__main__":
    sys.exit(main())
