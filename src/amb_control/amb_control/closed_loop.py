"""The offline closed-loop simulation: the same simulator and the same controller object as the node
graph, stepped in the same order, in one process.

Order per sample k, as in lockstep on the graph: measure y_k, form r_k, u_k = controller.step(y_k,
r_k), apply u_k and step the rig to k+1. With the same seed the graph reproduces this run sample for
sample; the tests hold the two to 1e-9 m.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from amb_driver.simulator import Simulator


@dataclass
class ClosedLoopRun:
    """Samples 0..n-1 of a closed-loop run: sensor positions (m), tip (m), currents (A), spin (Hz)."""

    positions: np.ndarray
    tip: np.ndarray
    currents: np.ndarray
    spin_hz: np.ndarray
    touchdown: bool
    Ts: float

    def rms_um(self, start: int = 0) -> np.ndarray:
        """RMS position error per axis in µm about zero (the levitation reference), from ``start``."""
        return np.sqrt(np.mean(self.positions[start:] ** 2, axis=0)) * 1e6


class SteppableController(Protocol):
    """What the closed loop needs of a controller: one ``step(y, r) -> u`` per sample."""

    def step(self, y: np.ndarray, r: np.ndarray | None = None) -> np.ndarray: ...


def simulate_closed_loop(sim: Simulator, controller: SteppableController, n_samples: int,
                         reference: Callable[[int], np.ndarray] | None = None) -> ClosedLoopRun:
    """Run ``n_samples`` of the loop from the simulator's present state."""
    positions = np.empty((n_samples, 4))
    tip = np.empty((n_samples, 2))
    currents = np.empty((n_samples, 4))
    spin = np.empty(n_samples)
    zero = np.zeros(4)
    touchdown = False
    for i in range(n_samples):
        s = sim.measure()
        positions[i] = s.positions
        tip[i] = s.tip
        spin[i] = s.spin_hz
        touchdown |= bool(s.touchdown)
        r = reference(s.k) if reference is not None else zero
        u = controller.step(s.positions, r)
        currents[i] = u
        sim.step(u)
    return ClosedLoopRun(positions, tip, currents, spin, touchdown, sim.Ts)
