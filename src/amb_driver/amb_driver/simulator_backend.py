"""The built-in nonlinear spindle simulator (``amb_driver.simulator``) as the ``simulator`` driver
backend: the rig file's plant, its disturbances and its fault injection.

It has no parameters of its own: the rig file (``rig_file``), the seed and the spin, disturbance
fault and cutting parameters are the driver's, since they describe the machine whatever runs it. Its
safe state is zero control currents, the coils at their bias. This module does not import rclpy.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from amb_driver.backends import BackendContext, BackendType
from amb_driver.cutting import CuttingProcess, CuttingSettings
from amb_driver.rig import AXES, Rig
from amb_driver.simulator import SensorSample, Simulator


class SimulatorBackend:
    """The simulator behind the driver-backend interface (``amb_driver.backends.DriverBackend``);
    its disturbances and faults are the simulator's own (``disturbances``, ``faults``)."""

    safe_state_text = "control currents zero, bias only"
    notes: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    samples_available = None
    refusal_reason = None
    side_topics = None

    def __init__(self, rig: Rig, seed: int = 0) -> None:
        self.rig = rig
        self.sim = Simulator(rig, seed=seed)
        self.Ts = self.sim.Ts
        self.description = f"rig '{rig.name}'"
        self.disturbances = self.sim   # set_disturbance
        self.faults = self.sim         # inject_fault, clear_faults
        self.cutting = self            # start_cut, retract_cut
        self._safe = np.zeros(len(AXES))

    @property
    def spin_hz(self) -> float:
        return self.sim.spin_hz

    def read(self) -> SensorSample:
        return self.sim.measure()

    def write(self, currents: np.ndarray) -> None:
        self.sim.step(currents)

    def write_safe(self) -> None:
        self.sim.step(self._safe)

    def set_spin(self, setpoint_hz: float, ramp_hz_per_s: float) -> None:
        self.sim.set_spin(setpoint_hz, ramp_hz_per_s)

    @property
    def cut(self) -> CuttingProcess | None:
        return self.sim.cut

    def start_cut(self, settings: CuttingSettings) -> None:
        self.sim.set_cut(CuttingProcess(settings))

    def retract_cut(self) -> None:
        if self.sim.cut is not None:
            self.sim.cut.retract()

    def health(self) -> dict[str, Any]:
        cut = self.sim.cut
        if cut is None:
            return {"cut": "none"}
        return {"cut": cut.state, "cut_force_n": cut.last_force, "cut_chip_um": cut.last_depth * 1e6,
                "cut_depth_um": cut.depth_m() * 1e6}


def open_simulator(context: BackendContext, values: Mapping[str, Any]) -> SimulatorBackend:
    """The simulator of the context's rig, seeded with its seed (it has no parameters of its own)."""
    return SimulatorBackend(context.rig, seed=context.seed)


#: The registry's entry (``amb_driver.backends``, ``setup.py``).
SIMULATOR = BackendType("simulator", "the built-in nonlinear spindle simulator of the rig file",
                        (), open_simulator)
