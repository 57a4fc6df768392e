"""Driver backends: what the driver node reads sensors from and writes currents to.

The simulator and bag replay (``amb_driver.replay.ReplayBackend``) are backends; real hardware
comes later behind the same interface, so the node cannot tell them apart."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from amb_driver.fault_injection import InjectedFault
from amb_driver.rig import Rig
from amb_driver.simulator import SensorSample, Simulator


class DriverBackend(Protocol):
    """Reads one sample of sensors and applies the current command that answers it."""

    Ts: float
    spin_hz: float

    def measure(self) -> SensorSample:
        """The sensors at the present sample."""

    def apply(self, currents: np.ndarray) -> None:
        """Apply the command answering the present sample and advance to the next one."""

    def set_spin(self, setpoint_hz: float, ramp_hz_per_s: float | None = None) -> None:
        """Ask the spin drive for a new speed."""

    def set_disturbance(self, name: str, **settings) -> None:
        """Change one disturbance's settings; raises ValueError naming the field when invalid."""

    def inject_fault(self, fault: InjectedFault) -> None:
        """Inject a fault (a simulator's; hardware refuses with ValueError)."""

    def clear_faults(self) -> None:
        """Remove every injected fault."""


class SimulatorBackend:
    """The built-in nonlinear spindle simulator as a driver backend."""

    def __init__(self, rig: Rig, seed: int = 0) -> None:
        self.rig = rig
        self.sim = Simulator(rig, seed=seed)
        self.Ts = self.sim.Ts

    @property
    def spin_hz(self) -> float:
        return self.sim.spin_hz

    def measure(self) -> SensorSample:
        return self.sim.measure()

    def apply(self, currents: np.ndarray) -> None:
        self.sim.step(currents)

    def set_spin(self, setpoint_hz: float, ramp_hz_per_s: float | None = None) -> None:
        self.sim.set_spin(setpoint_hz, ramp_hz_per_s)

    def set_disturbance(self, name: str, **settings) -> None:
        self.sim.set_disturbance(name, **settings)

    def inject_fault(self, fault: InjectedFault) -> None:
        self.sim.inject_fault(fault)

    def clear_faults(self) -> None:
        self.sim.clear_faults()
