"""The `amb_driver` node: the rig's sensors out on /amb/sensors, current commands in from
/amb/currents, in lockstep with the controller (the default) or in real time.

The lockstep and real-time machinery (time ownership, start-up, watchdog and safe state, command
checks and counters) is ``PlantDriverNode``'s, shared with the rectifier driver. In the safe state the
control currents are zero: the coils carry their bias only.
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
        self.backend: DriverBackend = SimulatorBackend(self.rig, seed=params["seed"])
        try:
            # The rig starts at the setpoint speed; later setpoint changes ramp.
            self.backend.set_spin(params["spin_setpoint_hz"], math.inf)
        except ValueError as err:
            raise StartupParameterError(f"spin_setpoint_hz: {err}") from err
        self.Ts = self.backend.Ts
        self.safe_command = np.zeros(len(AXES))
        self._sensors_wire = SensorsEncoder("amb_rotor")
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


def main(argv: list[str] | None = None) -> int:
    return run_node("amb_driver", DriverNode, argv,
                    done=lambda node: node.finished and bool(node.max_samples),
                    on_exit=lambda node: node.finish())


if __name__ == "__main__":
    sys.exit(main())
