"""The residual threshold of the fault monitor (sec. 4.4), calibrated on clean offline runs.

The threshold is the one number of fig. 4.14 that no model gives: it must sit above what the
detection signal does when nothing is wrong, in every operating condition the monitor will see,
and below what a fault does. Like a commissioning engineer on the real rig, we run the loop (the
same LQGi and add-on objects as the graph, on the simulator) in each condition without faults,
take the detection signal's peak once armed, and put the threshold ``margin`` above the largest.
The calibration seed differs from the experiments', so a clean experiment is not judged on the
noise it was calibrated on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from amb_control.addon_file import AddonDesign
from amb_control.addons.registry import addon_plugin
from amb_driver.closed_loop import simulate_closed_loop
from amb_control.fault_detection import (ResidualDesign, ResidualSettings, calibrated_threshold,
                                         detection_signal)
from amb_control.stabilizer import BumplessTransfer, LQGiController
from amb_control.orbits import OrbitReference, OrbitSettings
from amb_driver.rig import Rig
from amb_driver.simulator import Simulator


@dataclass(frozen=True)
class Condition:
    """One operating condition: a spin speed and an optional orbit reference (``amb_reference`` parameters)."""

    label: str
    spin_hz: float
    orbit: dict | None = None


@dataclass(frozen=True)
class Calibration:
    threshold_m: float
    margin: float
    peaks_m: dict[str, float]
    duration_s: float
    seed: int


def clean_peak(rig: Rig, controller_file: str, design: ResidualDesign, settings: ResidualSettings,
               condition: Condition, n_samples: int, seed: int, addon: AddonDesign | None = None,
               mode: str | None = None) -> float:
    """Peak of the armed detection signal over one clean offline run (m), with the add-on of kind
    ``mode`` (its plug-in's runtime object, the one the add-on node runs) when ``addon`` is given."""
    sim = Simulator(rig, seed=seed)
    sim.set_spin(condition.spin_hz, math.inf)
    controller = LQGiController.from_file(controller_file, expected_Ts=sim.Ts)
    plugin = addon_plugin(mode) if addon is not None and mode else None
    runtime = plugin.runtime(addon, plugin.default_values()) if plugin is not None else None
    source = OrbitReference(OrbitSettings.from_mapping(condition.orbit), sim.Ts) if condition.orbit else None
    run = simulate_closed_loop(sim, controller, n_samples, addon=runtime, reference_source=source)
    signal = detection_signal(design, settings, sim.Ts, run.positions, run.currents, run.spin_hz)
    return float(np.max(signal))


def calibrate_threshold(rig: Rig, controller_file: str, design: ResidualDesign, settings: ResidualSettings,
                        conditions: list[Condition], duration_s: float = 1.0, seed: int = 1,
                        margin: float = 1.5, addon: AddonDesign | None = None,
                        mode: str | None = None) -> Calibration:
    """Run every condition clean for ``duration_s`` (after the detector arms) and set the threshold."""
    n = int(round(duration_s / rig.Ts))
    peaks = {c.label: clean_peak(rig, controller_file, design, settings, c, n + settings.arm_samples, seed,
                                 addon, mode) for c in conditions}
    return Calibration(calibrated_threshold(peaks, margin), margin, peaks, duration_s, seed)


@dataclass
class MonitoredRun:
    """An offline run with the residual detector beside the loop (what the monitor node does)."""

    positions: np.ndarray
    errors: np.ndarray        # r - y, m
    currents: np.ndarray
    signal: np.ndarray        # detection signal per sample (0 before arming), m
    detected_sample: int | None
    touchdown: bool
    switch_sample: int | None = None  # with a swap: the first sample the new controller answered


@dataclass(frozen=True)
class StabilizerSwap:
    """A controller swap in an offline monitored run, as the stabilizer makes it on the graph: the
    request lands before sample ``request_sample``, ``controller`` shadows the live one for
    ``shadow_samples`` and then answers; the detector judges against ``design`` from that sample on,
    and against ``threshold_m`` if given (the new controller's, as the monitor takes it from its
    thresholds file)."""

    request_sample: int
    controller: LQGiController
    shadow_samples: int
    design: ResidualDesign
    threshold_m: float | None = None


def monitored_run(sim: Simulator, controller: LQGiController | BumplessTransfer, n_samples: int, detector,
                  threshold_m: float, handover=None, reference_source=None,
                  swap: StabilizerSwap | None = None) -> MonitoredRun:
    """Step ``simulate_closed_loop`` one sample at a time with ``detector`` (a ``ResidualDetector``)
    fed y_k and u_k; at the first armed sample above ``threshold_m`` the add-on ``handover``
    (``AddonHandover``) switches off from the next sample on, as the monitor's parameter call does
    on the graph (there it lands a few samples later, when the call arrives). With ``swap`` the
    controller is a ``BumplessTransfer`` and the detector follows the swap as the monitor node does;
    ``switch_sample`` is then the first sample the new controller answered."""
    if swap is not None and not isinstance(controller, BumplessTransfer):
        controller = BumplessTransfer(controller)
    positions, errors, currents = (np.empty((n_samples, 4)) for _ in range(3))
    signal = np.zeros(n_samples)
    detected, touchdown, switch_sample = None, False, None
    for k in range(n_samples):
        if swap is not None and k == swap.request_sample:
            controller.request(swap.controller, swap.shadow_samples)
        run = simulate_closed_loop(sim, controller, 1, addon=handover, reference_source=reference_source)
        positions[k], errors[k], currents[k] = run.positions[0], run.errors()[0], run.currents[0]
        touchdown |= run.touchdown
        value = detector.step(run.positions[0], run.currents[0], float(run.spin_hz[0]))
        if detector.armed:
            signal[k] = value
            if detected is None and value > threshold_m:
                detected = k
                if handover is not None:
                    handover.switch(None)
        if swap is not None and controller.switched:  # judged from the next sample on against the new S
            detector.change_design(swap.design)
            switch_sample = k + 1
            if swap.threshold_m is not None:
                threshold_m = swap.threshold_m
    return MonitoredRun(positions, errors, currents, signal, detected, touchdown, switch_sample)
