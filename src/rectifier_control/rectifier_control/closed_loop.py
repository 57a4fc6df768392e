"""The rectifier's offline closed loop and its experiments: ``run_rectifier`` steps a plant and a
controller sample for sample as the graph does in lockstep (``RectifierRun`` holds the samples),
``run_experiment`` is the experiment of fig. 8.11 / tables 8.2-8.3, and ``source_offset_run``
what losing synchronism with the source does to an add-on (``rectifier_sync``)."""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from rectifier_control.circuit import CircuitSpec
from rectifier_control.controller import OpenLoopDuty, RectifierController
from rectifier_control.controller_design import (MODES, ControllerConfig, RectifierControllerDesign, check_mode,
                                                 design_controller)
from rectifier_control.errors import ModeError
from rectifier_control.metrics import PowerQuality, power_quality
from rectifier_control.simulator import make_plant


# ---------------------------------------------------------------------------------------------
# Offline closed loop
# ---------------------------------------------------------------------------------------------

@dataclass
class RectifierRun:
    """Samples of a run: time (s), source voltage (V), input current (A, as measured), DC voltage (V),
    duty, DQ current (A, NaN when the controller does not expose it), the mode per sample and the
    true input current (A, the circuit's; differs from ``current`` by the sensor's noise)."""

    t: np.ndarray
    source_voltage: np.ndarray
    current: np.ndarray
    dc_voltage: np.ndarray
    duty: np.ndarray
    i_d: np.ndarray
    i_q: np.ndarray
    mode: list
    Ts: float
    samples_per_period: int
    true_current: np.ndarray

    def quality(self, setpoint: float, periods: int | None = None, n_harmonics: int = 40, *,
                true_current: bool = False) -> PowerQuality:
        """Tables 8.2-8.3 figures over the last ``periods`` whole source periods (all of them by default),
        of the measured current (what the graph publishes), or of the true one."""
        return power_quality(self.true_current if true_current else self.current, self.source_voltage,
                             self.dc_voltage, setpoint, self.samples_per_period, periods, n_harmonics)

    def tail(self, n: int) -> RectifierRun:
        s = slice(len(self.t) - n, None)
        return RectifierRun(self.t[s], self.source_voltage[s], self.current[s], self.dc_voltage[s],
                            self.duty[s], self.i_d[s], self.i_q[s], self.mode[s], self.Ts,
                            self.samples_per_period, self.true_current[s])

    @staticmethod
    def concatenate(runs: Sequence[RectifierRun]) -> RectifierRun:
        t, vs, i, vc, d, i_d, i_q, true_i = (
            np.concatenate([getattr(r, f) for r in runs]) for f in
            ("t", "source_voltage", "current", "dc_voltage", "duty", "i_d", "i_q", "true_current"))
        return RectifierRun(t, vs, i, vc, d, i_d, i_q, [m for r in runs for m in r.mode], runs[0].Ts,
                            runs[0].samples_per_period, true_i)


def run_rectifier(plant, controller, n_samples: int, *, observer=None) -> RectifierRun:
    """Run ``n_samples`` of the loop from the plant's present state.

    ``controller.step(measurement) -> duty`` is called once per sample; ``observer`` (optional) is an
    object whose ``observe(measurement)`` is called first each sample (a controller following an
    open-loop run).
    """
    n = int(n_samples)
    if n < 0:
        raise ValueError(f"n_samples must be >= 0, got {n_samples!r}")
    t, vs, i, vc, d, i_d, i_q, true_i = (np.empty(n) for _ in range(8))
    modes: list = [None] * n
    has_dq = hasattr(controller, "i_dq")
    obs_dq = observer is not None and hasattr(observer, "i_dq")
    mode_of = getattr(controller, "mode", None)
    for k in range(n):
        m = plant.measure()
        if observer is not None:
            observer.observe(m)
        duty = controller.step(m)
        t[k], vs[k], i[k], vc[k], d[k] = m.time, m.source_voltage, m.input_current, m.dc_voltage, duty
        true_i[k] = plant.state[0]
        if has_dq:
            i_d[k], i_q[k] = controller.i_dq
        elif obs_dq:
            i_d[k], i_q[k] = observer.i_dq
        else:
            i_d[k] = i_q[k] = math.nan
        modes[k] = controller.mode if mode_of is not None else "open_loop"
        plant.step(duty)
    spp = int(round(1.0 / (plant.Ts * plant.source[1]))) if plant.source[1] > 0 else 1
    return RectifierRun(t, vs, i, vc, d, i_d, i_q, modes, plant.Ts, spp, true_i)


# ---------------------------------------------------------------------------------------------
# The experiment of fig. 8.11 / tables 8.2-8.3
# ---------------------------------------------------------------------------------------------

@dataclass
class ModeResult:
    mode: str
    quality: PowerQuality       # of the measured current over the measurement window
    run: RectifierRun  # this mode's closed-loop segment: from its switch-on to the end of its measurement
    true_quality: PowerQuality  # the same window, of the circuit's current (equal with an ideal sensor)


@dataclass
class ExperimentResult:
    """The open-loop run and, per mode, its closed-loop segment and figures.

    ``sequence`` is ``in_turn`` (one run: open loop, then each mode switched on bumplessly after the
    previous one) or ``separate`` (each mode from the same state at the end of the open loop).
    """

    open_loop: RectifierRun
    modes: dict
    setpoint: float
    settle_s: float
    measure_periods: int
    sequence: str = "in_turn"

    def summary(self) -> dict:
        """Per mode: THD dB (table 8.2), phase deg (table 8.3), DC error %, power factor (eq. 8.1), of
        the measured current, and ``true_thd_db``, the THD of the circuit's current (the same with an
        ideal sensor)."""
        return {m: {"thd_db": r.quality.thd_db, "phase_deg": r.quality.phase_deg,
                    "vdc_error_pct": r.quality.vdc_error_pct, "power_factor": r.quality.power_factor,
                    "vdc_mean": r.quality.vdc_mean, "true_thd_db": r.true_quality.thd_db}
                for m, r in self.modes.items()}

    def series(self, mode: str) -> RectifierRun:
        """The time series up to the end of ``mode``'s measurement, from t = 0 (fig. 8.11)."""
        names = list(self.modes)
        if mode not in names:
            raise ModeError(f"mode {mode!r} was not run; run modes: {', '.join(names)}")
        if self.sequence == "separate":
            parts = [self.modes[mode].run]
        else:
            parts = [self.modes[m].run for m in names[:names.index(mode) + 1]]
        return RectifierRun.concatenate([self.open_loop, *parts])


@dataclass
class SourceOffsetRun:
    """What losing synchronism does: the loop synchronized, then with the source moved off."""

    mode: str
    frequency_hz: float
    checked: bool
    synchronized_peak_a: float  # peak |i_L| over the last synchronized second
    run: RectifierRun           # from the moment the source moved
    mode_after: str             # the controller's mode at the end
    fallback_reason: str | None

    @property
    def peak_a(self) -> float:
        return float(np.max(np.abs(self.run.current)))

    def divergence_s(self, factor: float = 2.0) -> float | None:
        """Seconds after the move until |i_L| first exceeds ``factor`` times the synchronized peak."""
        over = np.flatnonzero(np.abs(self.run.current) > factor * self.synchronized_peak_a)
        return float(over[0] * self.run.Ts) if len(over) else None


def source_offset_run(design: RectifierControllerDesign, mode: str, frequency_hz: float, seconds: float, *,
                      checked: bool = True, fidelity: str = "averaged", synchronized_s: float = 1.0) -> SourceOffsetRun:
    """The loop under ``mode`` at the design frequency for ``synchronized_s`` (after 0.2 s of ``pi`` from
    the setpoint), then with the source at ``frequency_hz`` for ``seconds``. ``checked=False`` runs
    it without the synchronism check (its tolerance raised to 1 Hz), to see what the check prevents."""
    if not checked:
        design = replace(design, config=replace(design.config, sync_tolerance_hz=1.0))
    c = design.circuit
    plant = make_plant(c, fidelity)
    plant.reset(dc_voltage=c.v_dc_setpoint_v)
    ctl = RectifierController(design, "pi")
    run_rectifier(plant, ctl, int(round(0.2 / c.Ts)))
    ctl.set_mode(mode)
    before = run_rectifier(plant, ctl, int(round(synchronized_s / c.Ts)))
    peak = float(np.max(np.abs(before.current[-int(round(1.0 / c.Ts)):])))  # the last second (or all of it)
    plant.set_source(plant.source[0], frequency_hz)
    after = run_rectifier(plant, ctl, int(round(seconds / c.Ts)))
    return SourceOffsetRun(mode, float(frequency_hz), checked, peak, after, ctl.mode, ctl.fallback_reason)


SEQUENCES = ("in_turn", "separate")


def run_experiment(circuit: CircuitSpec | None = None, config: ControllerConfig | None = None, *,
                   design: RectifierControllerDesign | None = None, fidelity: str = "switched",
                   open_loop_s: float = 1.0, settle_s: float = 1.5, measure_periods: int = 10,
                   modes: Sequence[str] = MODES, sequence: str = "in_turn") -> ExperimentResult:
    """Fig. 8.11 / tables 8.2-8.3: the open-loop sinusoidal duty for ``open_loop_s``, then each controller.

    The capacitor starts precharged through the bridge diodes (source peak minus two forward drops);
    during the open loop the controller only observes (to fill its DQ and filter buffers). Then each
    mode in ``modes`` is switched on, left to settle for ``settle_s`` and measured over the following
    ``measure_periods`` whole source periods: ``in_turn`` in one continuous run with bumpless
    switches, ``separate`` each from a copy of the state at the end of the open loop (the three curves
    of fig. 8.11).
    """
    if sequence not in SEQUENCES:
        raise ValueError(f"unknown sequence {sequence!r}; accepted: {', '.join(SEQUENCES)}")
    design = design or design_controller(circuit, config)
    circuit = design.circuit
    for m in modes:
        check_mode(m)
    plant = make_plant(circuit, fidelity)
    plant.reset(dc_voltage=max(0.0, circuit.source_peak_v - circuit.bridge_drop_v))
    ctl = RectifierController(design, mode="pi")
    spp = circuit.samples_per_period
    n_ol = int(round(open_loop_s / circuit.Ts))
    ol = run_rectifier(plant, OpenLoopDuty(circuit), n_ol, observer=ctl)
    n_settle = int(round(settle_s / circuit.Ts))
    n_meas = int(measure_periods) * spp
    out = {}
    snapshot = copy.deepcopy((plant, ctl)) if sequence == "separate" else None
    for mode in modes:
        p, c = copy.deepcopy(snapshot) if snapshot is not None else (plant, ctl)
        c.set_mode(mode)
        run = run_rectifier(p, c, n_settle + n_meas)
        window = run.tail(n_meas)
        out[mode] = ModeResult(mode, window.quality(c.v_dc_setpoint), run,
                               window.quality(c.v_dc_setpoint, true_current=True))
    return ExperimentResult(ol, out, ctl.v_dc_setpoint, settle_s, int(measure_periods), sequence)


__all__ = [
    "SEQUENCES", "ExperimentResult", "ModeResult", "RectifierRun", "SourceOffsetRun", "run_experiment",
    "run_rectifier", "source_offset_run",
]
