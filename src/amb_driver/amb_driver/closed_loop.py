"""The offline closed-loop simulation: the same simulator and the same controller object as the node
graph, stepped in the same order, in one process.

Order per sample k, as in lockstep on the graph: measure y_k, form r_k, u_k = controller.step(y_k,
r_k + c_k), let the add-on (if any) compute c_{k+1} = addon.step(y_k, r_k, sample=) (``sample``: the
encoder angle, spin and u_k of sample k, as the add-on node hears them) and the reference source
(if any) r_{k+1} from sample k's encoder angle, apply u_k and step the rig to k+1. With the same seed
the graph reproduces this run sample for sample; the tests hold the two to 1e-9 m.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple, Protocol

import numpy as np

if TYPE_CHECKING:  # the add-on node imports LoopSample from here: not the simulator's scipy.signal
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
    references: np.ndarray | None = None   # r_k, m (zero without a reference)
    corrections: np.ndarray | None = None  # c_k the add-on supplied, m (zero without one)
    tip_force: np.ndarray | None = None    # the load cell's tip force over [t_k, t_k+1], N (V, W)
    encoder_angle: np.ndarray | None = None  # rad
    housing_accel: np.ndarray | None = None  # m/s^2 (V, W)

    def errors(self) -> np.ndarray:
        """Tracking error r - y per sample and axis, m."""
        return (self.references if self.references is not None else 0.0) - self.positions

    def rms_um(self, start: int = 0) -> np.ndarray:
        """RMS tracking error r - y per axis in µm (about zero without a reference), from ``start``."""
        return np.sqrt(np.mean(self.errors()[start:] ** 2, axis=0)) * 1e6


class LoopSample(NamedTuple):
    """What an add-on may read of sample k beyond y_k and r_k: the encoder angle (rad), the spin
    (Hz) and the stabilizer's current command u_k answering the sample (A)."""

    k: int
    encoder_angle: float
    spin_hz: float
    currents: np.ndarray
    injection_hz: float = math.nan   # the output injection's reference frequency (Hz), NaN: none


class SteppableController(Protocol):
    """What the closed loop needs of a controller (or an add-on): one ``step(y, r)`` per sample."""

    def step(self, y: np.ndarray, r: np.ndarray | None = None) -> np.ndarray: ...


class ReferenceSource(Protocol):
    """A reference computed from the sensors, like ``amb_control.orbits.OrbitReference``."""

    def next_reference(self, k: int, t_s: float, encoder_angle: float, spin_hz: float,
                       Ts: float) -> np.ndarray: ...


def simulate_closed_loop(sim: Simulator, controller: SteppableController, n_samples: int,
                         reference: Callable[[int], np.ndarray] | None = None,
                         addon: SteppableController | None = None,
                         reference_source: ReferenceSource | None = None) -> ClosedLoopRun:
    """Run ``n_samples`` of the loop from the simulator's present state.

    ``reference(k)`` gives r_k directly; a ``reference_source`` instead gives r_{k+1} from sample
    k (the reference node's rule: nothing for the first sample); the two add up. The add-on's
    state carries over between calls, so a run can be continued.
    """
    positions = np.empty((n_samples, 4))
    tip = np.empty((n_samples, 2))
    tip_force = np.empty((n_samples, 2))
    angle = np.empty(n_samples)
    housing = np.empty((n_samples, 2))
    currents = np.empty((n_samples, 4))
    refs = np.zeros((n_samples, 4))
    corr = np.zeros((n_samples, 4))
    spin = np.empty(n_samples)
    touchdown = False
    c = getattr(addon, "pending_correction", None)
    c = np.zeros(4) if c is None else c
    r_next = getattr(reference_source, "pending_reference", None)
    r_next = np.zeros(4) if r_next is None else r_next
    for i in range(n_samples):
        s = sim.measure()
        positions[i] = s.positions
        tip[i] = s.tip
        tip_force[i] = s.tip_force
        angle[i] = s.encoder_angle
        housing[i] = s.housing_accel
        spin[i] = s.spin_hz
        touchdown |= bool(s.touchdown)
        r = refs[i]
        if reference is not None:
            r += reference(s.k)
        if reference_source is not None:
            r += r_next
            r_next = np.asarray(reference_source.next_reference(s.k, s.k * sim.Ts, s.encoder_angle,
                                                                s.spin_hz, sim.Ts), float)
        corr[i] = c
        u = controller.step(s.positions, r + c)
        if addon is not None:
            sample = LoopSample(s.k, s.encoder_angle, s.spin_hz, u, getattr(s, "injection_hz", math.nan))
            c = np.array(addon.step(s.positions, r, sample=sample), dtype=float)
        currents[i] = u
        sim.step(u)
    if addon is not None:
        addon.pending_correction = c
    if reference_source is not None:
        reference_source.pending_reference = r_next
    return ClosedLoopRun(positions, tip, currents, spin, touchdown, sim.Ts, refs, corr, tip_force, angle, housing)
