"""The rectifier's controller as one object, the offline closed loop, and the experiment of fig. 8.11.

:class:`RectifierController` is what a node hosts: ``step(measurement) -> duty`` once per sample,
``mode`` in ``pi``, ``repetitive``, ``resonator`` (:meth:`set_mode`, applied at the next sample
boundary, bumplessly), and a validated ``v_dc_setpoint``. The nominal LQR + PI loops
(:mod:`rectifier_control.pi_control`) always run; an add-on (:mod:`~rectifier_control.repetitive`,
:mod:`~rectifier_control.resonator`) corrects their current reference (fig. 8.6).

Order per sample k (the same on the graph in lockstep): measure y_k; duty_k =
controller.step(y_k) (which uses the add-on's correction computed at k-1 and computes the one for
k+1); plant.step(duty_k) to k+1.

**Synchronism.** Both add-ons assume that one source period is exactly the N samples they were
designed for (:class:`SourceSynchronism`); an add-on is refused while the measured source frequency is
off the design's by more than ``sync_tolerance_hz``, and one that is running is faded out to ``pi``
as soon as it is (``fallback_reason`` says why).

**Bumpless switching.** A new add-on starts from zero output, so turning one on changes nothing at
the switching sample. An add-on that is switched off is not cut: it keeps replaying what it has
learnt (its error input is set to zero, so the repetitive memory and the resonator's oscillators run
on) while its output is faded out linearly over ``handover_periods`` source periods.
"""

from __future__ import annotations

import copy
import math
import os
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from amb_driver.framework import records
from amb_driver.framework.records import choice, number
from rectifier_control.circuit import CircuitSpec, RectifierRecord, config_section
from rectifier_control.dq import check_setpoint
from rectifier_control.errors import ModeError, SetpointError
from rectifier_control.metrics import PowerQuality, power_quality
from rectifier_control.pi_control import DQControllerDesign, DQLoopDesign, DQPIController, design_dq_controller
from rectifier_control.repetitive import RepetitiveAddOn, RepetitiveDesign, RepetitiveFilters, design_repetitive
from rectifier_control.repetitive import small_gain_norm as repetitive_small_gain
from rectifier_control.resonator import ResonatorAddOn, ResonatorDesign, ResonatorFilters, design_resonator
from rectifier_control.resonator import small_gain_norm as resonator_small_gain
from rectifier_control.simulator import make_plant

MODES = ("pi", "repetitive", "resonator")


def check_mode(mode: object) -> str:
    """``mode`` if it is one of MODES, else ModeError naming the accepted values."""
    if not isinstance(mode, str) or mode not in MODES:
        raise ModeError(f"unknown controller mode {mode!r}; accepted modes: {', '.join(MODES)}")
    return mode


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True, kw_only=True)
class ControllerConfig(RectifierRecord):
    """Everything the controller design reads: the ``controller:`` section of rectifier.yaml."""

    dq_loops: DQLoopDesign = field(default_factory=DQLoopDesign)
    repetitive: RepetitiveDesign = field(default_factory=RepetitiveDesign)
    resonator: ResonatorDesign = field(default_factory=ResonatorDesign)
    mode: str = choice(*MODES, default="pi")
    handover_periods: float = number(0.0, 100.0, unit="periods", default=1.0)
    sync_tolerance_hz: float = number(0.0, 1.0, unit="Hz", default=1e-6)


def load_controller_config(path: str | os.PathLike | None = None) -> ControllerConfig:
    """Read the ``controller:`` section of a rectifier YAML file (None: the package's rectifier.yaml)."""
    return config_section(ControllerConfig, path, "controller")


def controller_config_from_mapping(sec: Mapping | None) -> ControllerConfig:
    """The ``controller:`` section (a parsed YAML mapping) as a validated ControllerConfig."""
    return records.from_mapping(ControllerConfig, sec, "controller")


# ---------------------------------------------------------------------------------------------
# Design and the composite controller
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RectifierControllerDesign:
    """The nominal loops and both add-ons, designed for one circuit and setpoint."""

    circuit: CircuitSpec
    config: ControllerConfig
    dq: DQControllerDesign
    repetitive: RepetitiveFilters
    resonator: ResonatorFilters


def design_controller(circuit: CircuitSpec | None = None, config: ControllerConfig | None = None) -> RectifierControllerDesign:
    """Design the LQR + PI loops (sec. 8.4.1, 8.4.4) and both add-ons (sec. 8.4.2-8.4.3) on their closed loop H."""
    circuit = circuit or CircuitSpec()
    config = config or ControllerConfig()
    dq = design_dq_controller(circuit, config.dq_loops)
    rep = design_repetitive(dq.current_loop, circuit.samples_per_period, config.repetitive)
    res = design_resonator(dq.current_loop, config.resonator)
    return RectifierControllerDesign(circuit, config, dq, rep, res)


@dataclass(frozen=True)
class ChokeTolerance:
    """The input inductances for which each add-on's sufficient stability condition (eq. 8.11 for the
    repetitive, eq. 8.22 for the resonator) still holds with the design made for ``nominal_h``.

    Each range is (lowest, highest) in H, to 0.1 %; a bound of None lies beyond the scan (``limits``
    times the nominal), a range of None means the condition fails at the nominal value itself.
    """

    nominal_h: float
    limits: tuple[float, float]
    repetitive_h: tuple[float | None, float | None] | None
    resonator_h: tuple[float | None, float | None] | None


def choke_tolerance(design: RectifierControllerDesign, limits: tuple[float, float] = (0.2, 5.0),
                    step: float = 1.1) -> ChokeTolerance:
    """How far the choke may stray before eq. 8.11 / 8.22 no longer guarantee the add-on's loop.

    The inductance is the circuit value the add-ons depend on: the load, the capacitor and the
    winding's resistance move the norms by less than 0.004 from half to twice theirs (0 to 0.4 ohm
    for the winding), where a 5 mH choke moves the resonator's from 0.44 to 0.94. The loop's H on
    another choke is the nominal gains' (``DQControllerDesign.current_loop_on``). From the nominal
    value the scan steps outward by ``step`` until the norm reaches 1 (or the setpoint leaves the
    boost condition, eq. 8.9), then bisects that step. A scan, not a proof: a band narrower than
    one step could be missed.
    """
    nominal = design.circuit.inductance_h

    def norm(norm_of, inductance: float) -> float:
        try:
            H = design.dq.current_loop_on(replace(design.circuit, inductance_h=inductance))
        except SetpointError:
            return math.inf
        return norm_of(H)

    def bound(norm_of, direction: int) -> float | None:
        good, edge = nominal, nominal * (limits[1] if direction > 0 else limits[0])
        while True:
            trial = good * step ** direction
            if (trial - edge) * direction > 0:
                return None if norm(norm_of, edge) < 1.0 else bisect(norm_of, good, edge)
            if norm(norm_of, trial) >= 1.0:
                return bisect(norm_of, good, trial)
            good = trial

    def bisect(norm_of, good: float, bad: float) -> float:
        while abs(math.log(bad / good)) > 1e-3:
            mid = math.sqrt(good * bad)
            good, bad = (mid, bad) if norm(norm_of, mid) < 1.0 else (good, mid)
        return good

    def tolerance(norm_of):
        if norm(norm_of, nominal) >= 1.0:
            return None
        return bound(norm_of, -1), bound(norm_of, +1)

    return ChokeTolerance(
        nominal_h=nominal, limits=(float(limits[0]), float(limits[1])),
        repetitive_h=tolerance(lambda H: repetitive_small_gain(design.repetitive, H)),
        resonator_h=tolerance(lambda H: resonator_small_gain(design.resonator, H)))


class SourceSynchronism:
    """Whether one source period is the N samples the add-ons were designed for.

    The repetitive add-on's period delay (eq. 8.16), the resonator's peaks at multiples of the design
    frequency (eq. 8.19) and the quarter-period delay of the beta signal (eq. 8.5) all assume it; the
    bench of sec. 8.5.1 made it so, its FPGA synchronizing the PWM and the sampling with the source.
    Off synchronism the add-ons lose stability, not only accuracy: on the averaged plant the current
    passes twice its synchronized peak 2.6 s after the source moves by +0.05 Hz under the resonator,
    7.5 s under the repetitive (``rectifier_sync``), while the PI loops do not care. The frequency is
    measured from the source angle's advance over the last N samples.
    """

    def __init__(self, design_frequency_hz: float, Ts: float, samples: int, tolerance_hz: float) -> None:
        self.design_frequency_hz = float(design_frequency_hz)
        self.tolerance_hz = float(tolerance_hz)
        self._Ts = float(Ts)
        self._n = int(samples)
        self.reset()

    def reset(self) -> None:
        self._phase: deque[float] = deque(maxlen=self._n + 1)  # unwrapped source angle, newest last
        self._theta: float | None = None

    def update(self, theta: float) -> None:
        """Take the source angle of the present sample (rad, any branch)."""
        if self._theta is None:
            self._phase.append(0.0)
        else:
            step = (theta - self._theta + math.pi) % (2.0 * math.pi) - math.pi
            self._phase.append(self._phase[-1] + step)
        self._theta = theta

    @property
    def frequency_hz(self) -> float | None:
        """The source frequency over the last N samples; None before N + 1 angles were seen."""
        if len(self._phase) <= self._n:
            return None
        return (self._phase[-1] - self._phase[0]) / (2.0 * math.pi * self._n * self._Ts)

    def mismatch(self) -> str | None:
        """None while synchronized (or not measured yet), else why the add-ons may not run."""
        f = self.frequency_hz
        if f is None or abs(f - self.design_frequency_hz) <= self.tolerance_hz:
            return None
        return (f"the source is at {f:.6f} Hz, {f - self.design_frequency_hz:+.3g} Hz off the "
                f"{self.design_frequency_hz:g} Hz the add-ons were designed for; they need the sampling "
                f"synchronized with the source within {self.tolerance_hz:g} Hz (sec. 8.5.1)")


class RectifierController:
    """The composite controller: nominal DQ loops plus the add-on selected by ``mode``.

    Accepts any measurement with ``source_angle``, ``input_current`` and ``dc_voltage``.
    """

    def __init__(self, design: RectifierControllerDesign, mode: str | None = None) -> None:
        self.design = design
        self.nominal = DQPIController(design.dq)
        self._addons = {"repetitive": RepetitiveAddOn(design.repetitive),
                        "resonator": ResonatorAddOn(design.resonator)}
        self._handover = max(1, int(round(design.config.handover_periods * design.circuit.samples_per_period)))
        c = design.circuit
        self.sync = SourceSynchronism(c.source_frequency_hz, c.Ts, c.samples_per_period,
                                      design.config.sync_tolerance_hz)
        self._initial_mode = check_mode(mode if mode is not None else design.config.mode)
        self.reset()

    # -- mode and setpoint ----------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self._mode

    def set_mode(self, mode: str) -> None:
        """Switch the add-on at the next sample boundary (bumpless; see the module docstring).

        An add-on is refused with a ModeError while the source is out of synchronism."""
        mode = check_mode(mode)
        if mode == self._mode:
            return
        if mode != "pi":
            reason = self.sync.mismatch()
            if reason is not None:
                raise ModeError(f"mode {mode!r} refused: {reason}")
        if self._mode != "pi":
            old = self._addons[self._mode]
            self._fading = [f for f in self._fading if f[0] is not old]
            self._fading.append([old, self._handover])
        if mode != "pi":
            new = self._addons[mode]
            self._fading = [f for f in self._fading if f[0] is not new]  # a fading one taken back starts afresh
            new.reset()
            # its present output (for the next sample) is zero: only the fading ones contribute
            self._next = self._fading_sum_now()
        self._mode = mode

    def _fading_sum_now(self) -> tuple[float, float]:
        a = b = 0.0
        for addon, left in self._fading:
            w = left / self._handover
            a += w * addon.output[0]
            b += w * addon.output[1]
        return a, b

    @property
    def v_dc_setpoint(self) -> float:
        return self.nominal.v_dc_setpoint

    @v_dc_setpoint.setter
    def v_dc_setpoint(self, value: float) -> None:
        """Validated by the boost condition (eq. 8.8-8.9): SetpointError quoting the limit."""
        self.nominal.v_dc_setpoint = value

    @staticmethod
    def check_setpoint(circuit: CircuitSpec, value: float) -> float:
        """Validate a setpoint without applying it (for a parameter callback)."""
        return check_setpoint(circuit, value).v_c

    # -- run time -------------------------------------------------------------------------------
    def reset(self) -> None:
        """Nominal loops to their start, every add-on emptied, the configured mode."""
        self.nominal.reset()
        for addon in self._addons.values():
            addon.reset()
        self._fading: list[list] = []
        self._next = (0.0, 0.0)
        self._mode = self._initial_mode
        self.sync.reset()
        #: why the last running add-on was faded out to ``pi`` on its own (None: never)
        self.fallback_reason: str | None = None

    @property
    def correction(self) -> tuple[float, float]:
        """The add-on correction of the current reference that the next step will use."""
        return self._next

    @property
    def i_dq(self) -> tuple[float, float]:
        return self.nominal.i_dq

    @property
    def error(self) -> tuple[float, float]:
        return self.nominal.error

    def observe(self, measurement) -> None:
        """Follow the plant without controlling it (open loop): fills the DQ and ripple-filter buffers."""
        self.sync.update(measurement.source_angle)
        self.nominal.observe(measurement)

    def step(self, measurement) -> float:
        """The duty for this sample, in [-1, 1]; a running add-on is faded out if synchronism is lost."""
        self.sync.update(measurement.source_angle)
        if self._mode != "pi":
            reason = self.sync.mismatch()
            if reason is not None:
                self.fallback_reason = f"add-on {self._mode} faded out to pi: {reason}"
                self.set_mode("pi")
        duty = self.nominal.step(measurement, self._next)
        e_d, e_q = self.nominal.error
        if self._mode == "pi":
            a = b = 0.0
        else:
            a, b = self._addons[self._mode].step(e_d, e_q)
        if self._fading:
            keep = []
            for item in self._fading:
                addon, left = item
                left -= 1
                if left > 0:
                    oa, ob = addon.step(0.0, 0.0)  # replay what it learnt
                    w = left / self._handover
                    a += w * oa
                    b += w * ob
                    item[1] = left
                    keep.append(item)
            self._fading = keep
        self._next = (a, b)
        return duty


class OpenLoopDuty:
    """The open-loop sinusoidal duty of fig. 8.11: the design equilibrium D_d cos - D_q sin (eq. 8.8)."""

    def __init__(self, circuit: CircuitSpec, v_dc: float | None = None) -> None:
        self.equilibrium = check_setpoint(circuit, circuit.v_dc_setpoint_v if v_dc is None else v_dc)
        self._advance = 0.5 * circuit.omega * circuit.Ts

    def reset(self) -> None:
        pass

    def step(self, measurement) -> float:
        th = measurement.source_angle + self._advance
        eq = self.equilibrium
        return max(-1.0, min(1.0, math.cos(th) * eq.d_d - math.sin(th) * eq.d_q))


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
    "MODES", "SEQUENCES", "ControllerConfig", "ExperimentResult", "ModeResult", "OpenLoopDuty", "RectifierController",
    "RectifierControllerDesign", "RectifierRun", "SourceOffsetRun", "SourceSynchronism", "check_mode",
    "design_controller", "load_controller_config", "make_plant", "run_experiment", "run_rectifier", "source_offset_run",
]
