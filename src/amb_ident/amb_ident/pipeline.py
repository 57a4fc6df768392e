"""The offline identification pipeline (sec. 2.3-2.4): closed-loop records in, a model file out.

``identify(records, settings)`` takes plain arrays (``ExcitationRecord``; the bag adapter and the
offline generator ``simulate_identification_experiments`` both produce them) and runs:

1. High-order ARX (eq. 2.7) on the broadband records (``prbs``/``noise``) with the one-sample
   input delay imposed, its observer-form realization (eq. 2.8) and Hankel singular values
   (fig. 2.4).
2. Balanced truncation keeping the unstable part (sec. 2.3.4), frequency weighted (below).
3. The closed-loop frequency response from the multisine records (eq. 2.10-2.11) and the open-loop
   one by point-wise inversion (eq. 2.12); the multiplicative error of the reduced model against it
   (eq. 2.13) and the bound W_r fitted over it (eq. 2.14).
4. The tip dynamics from the hammer records: B_w and C_w by the least squares of eq. 2.22-2.24
   with the identified A, B, C, in closed loop with the stabilizer that ran the test.

``IdentificationResult`` carries everything the plots need (figs. 2.4, 2.7, 2.9, 2.10,
2.21-2.24) and writes the model file. ``order_and_length_study`` gives the error against data
length, ARX order and reduced order (figs. 2.5, 2.6, 2.8).

What had to be added to the dissertation's recipe on the simulated spindle, and why (figures:
default rig and plan, seeds 0-5, scored against the rig's true linearization, which the pipeline
never sees; ``benchmarks/identification.py`` prints them):

- Slow-mode prefilter. The rig's stator housing sits on springs: a 22.8 Hz mode with 4.8 %
  damping, a lightly damped pole-zero pair in every channel. With sensor noise in the data, the
  one-step predictor that a high-order ARX estimates (eq. 2.5-2.6) keeps that mode's slow decay
  (~1500 samples); 120 lags truncate it and the fitted resonance comes out about twice as damped:
  a multiplicative error of 0.4-0.7 at 19-27 Hz however long the record or large the excitation.
  (Noise-free data give 0.005, and 100 times less sensor noise 0.03: the method is exact, the
  truncation is the cause; a housing damped at 20 % gives 0.07.) The cure keeps eq. 2.7 and filters
  its data: a first, decimated ARX (10x, 120 lags = 120 ms) finds the slow stable modes, and every
  broadband record is filtered by ``F = E(q)/D(q)``, D with roots at those poles, E with a double
  root at a 48-sample pole (so F is 1 away from the mode). One scalar filter on y and u leaves
  G = A^{-1} B unchanged, but the predictor of the filtered data loses the slow poles (D cancels
  them), so 120 lags suffice again: 0.03-0.04 at 19-27 Hz.
- Excitation to Nyquist with shaped spectra (``amb_ident.excitation``, ``default_plan``): the
  stabilizer passes the reference through its integrators, so a flat reference leaves the plant
  input empty above a few hundred hertz; and without excitation above the band the ARX polynomial
  is undetermined there and grows spurious unstable roots (21 with a flat 20 um PRBS).
- Frequency-weighted balanced truncation (Enns, output weight ``W(z) I``). Plain truncation keeps
  the high-order model's states by their Hankel singular values, which are dominated by the
  response near Nyquist, where the model is least certain, and by low frequencies, where the plant
  is largest, while the multiplicative error of eq. 2.13 asks for relative accuracy up to 1 kHz,
  where the plant is 1000 times smaller. The weight is a low-pass above the band (3 kHz) times a
  first-order rise from 100 Hz to 1.5 kHz. One-sided weighting keeps the reduced stable part
  stable; the unstable part is kept exactly, as in ``amb_ident.reduction``.
- Reduced order 32 (the issue's default is 20). Largest error 10 Hz-1 kHz against the truth, by
  reduced order (seed 0; 16/20/24/28/32/36/40/44 states):

  ======================================  =====  =====  =====  =====  =====  =====  =====  =====
  identified model, weighted truncation   1.38   1.06   0.71   0.33   0.12   0.13   0.13   0.14
  identified model, plain truncation      1.17   0.93   0.92   0.92   0.92   0.90   0.58   0.44
  true 38-state model, weighted           1.36   1.05   0.09   0.09   0.00   --     --     --
  true 38-state model, plain              0.89   0.91   0.36   0.13   0.00   --     --     --
  ======================================  =====  =====  =====  =====  =====  =====  =====  =====

  Twenty states cannot keep the 1.1 kHz bending mode (just above the band) together with the
  rigid-body, housing, amplifier and delay dynamics, whatever the model; the true model's minimal
  order is about 35. 32 is the smallest order that met 0.2 with margin on every seed (0.10-0.13).
- Spurious unstable poles. An unstable pole of the high-order model faster than
  ``unstable_limit_hz`` or growing slower than ``unstable_min_rate`` is treated as an artefact of
  the data (an AMB's unstable poles are its negative-stiffness rates, a few hundred 1/s) and
  reflected into the unit circle (same magnitude response) before the reduction; the result lists
  them. With the default plan none occur; a nearly cancelled pole pair at the housing mode was
  seen to drift to |z| = 1 + 1e-5 with other prefilter settings.
- W_r above the band. The frequency-response data end at 2.5 kHz; the bound is fitted over the
  error held flat from there to Nyquist (``bound_data``), else its sections run away (x2000 at
  5 kHz was seen) and the robustness figure of the LQGi means nothing.

With these, on seeds 0-5: exactly 4 unstable poles within 0.7-1.2 % of the truth; the first
bending mode within 0.005 %; error 0.10-0.13 (high-order model 0.10-0.14); an LQGi designed from
the model file stable with the true rig at 0-700 Hz, sensitivity peak 2.39-2.42 (zone A), robust
peak 0.18-0.23; the tip response within 0.6 dB at the two bending peaks and 4.6 dB elsewhere
(50 Hz-2.2 kHz, where the hammer data are above their noise). ``identify`` takes about 7 s.

Pure core: numpy, scipy and control; no rclpy.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import control
import numpy as np
import scipy.linalg as sla
import scipy.signal

from amb_ident.error_bound import (
    ErrorBoundFit,
    fit_error_bound_details,
    frequency_response,
    multiplicative_error,
)
from amb_ident.errors import AmbIdentError, IdentificationError, IdentificationFieldError
from amb_driver.framework import records
from amb_ident.excitation import (
    ARX_SIGNALS,
    SIGNALS,
    ExperimentPlan,
    default_plan,
    reference_block,
)
from amb_ident.frd import ClosedLoopFrd, closed_loop_frd
from amb_ident.hoarx import HoarxModel, fit_hoarx
from amb_ident.reduction import balanced_truncation, hankel_singular_values, split_stable_unstable
from amb_ident.tip import fit_tip_input_matrix, fit_tip_output_matrix, tip_responses

#: Reduced order that met the multiplicative-error target (<= 0.2 from 10 Hz to 1 kHz) with margin
#: on the default plan (0.10-0.13 on seeds 0-5); 20 states give ~1. See the module docstring.
DEFAULT_REDUCED_ORDER = 32

Progress = Callable[[str, float], None]


def _no_progress(stage: str, fraction: float) -> None:
    return None


# --------------------------------------------------------------------------------------------
# settings


_BANDS = ("frequency_band_hz", "error_band_hz", "tip_band_hz", "weight_rise_hz")


@dataclass(frozen=True)
class IdentificationSettings:
    """Tuning of ``identify`` (defaults: the values the issue's targets were met with).

    Attributes:
        hoarx_order: lags N of the high-order ARX of eq. 2.7 (sec. 2.3.3: 120).
        reduced_order: states of the reduced model (unstable ones included); 32, not the
            dissertation's 20 (module docstring: 20 states err by ~1 near 1 kHz, even from the
            true model).
        input_delay: impose ``B_0 = 0`` (the rig's one-sample computation delay; keeps the
            closed-loop estimate consistent [LM96]).
        prefilter: use the slow-mode prefilter (module docstring).
        prefilter_decimation, prefilter_order, prefilter_reduced_order: the decimated ARX that
            finds the slow modes: decimation factor, its lags, and its balanced truncation.
        prefilter_decay_factor: a stable mode is slow when its decay time exceeds this many times
            the ARX memory ``hoarx_order Ts``.
        prefilter_max_hz: only modes below this frequency are looked for.
        prefilter_fast_samples: decay time (samples) of the prefilter's fast numerator pole.
        reduction: ``weighted`` (frequency-weighted balanced truncation) or ``plain``
            (``amb_ident.reduction.balanced_truncation``).
        weight_lowpass_hz, weight_lowpass_order: the weight's Butterworth low-pass.
        weight_rise_hz: [zero, pole] of the weight's first-order rise (the relative accuracy the
            multiplicative error asks for where the plant rolls off).
        unstable_limit_hz, unstable_min_rate: an unstable pole of the high-order model faster than
            this natural frequency, or growing slower than this rate (1/s), is an artefact and is
            reflected into the unit circle (``reflect_spurious_unstable``).
        frequency_band_hz: the band of the frequency response, the error and W_r (10 Hz-2.5 kHz).
        error_band_hz: the band of the reported largest error (10 Hz-1 kHz).
        wr_n_real, wr_n_resonant, wr_underbound_penalty: the W_r fit (``fit_error_bound``).
        tip_band_hz: frequencies of the hammer response used for B_w, C_w (50 Hz-2.2 kHz, the
            usable tip sensor band of sec. 2.4.3.1).
    """

    record_error = IdentificationFieldError

    hoarx_order: int = records.number(1, 1000, default=120)
    reduced_order: int = records.number(1, 1000, default=DEFAULT_REDUCED_ORDER)
    input_delay: bool = True
    prefilter: bool = True
    prefilter_decimation: int = records.number(2, 100, default=10)
    prefilter_order: int = records.number(1, 1000, default=120)
    prefilter_reduced_order: int = records.number(1, 400, default=16)
    prefilter_decay_factor: float = records.number(0.0, 1000.0, lo_open=True, default=3.0)
    prefilter_max_hz: float = records.number(0.0, 1e6, lo_open=True, unit="Hz", default=200.0)
    prefilter_fast_samples: float = records.number(0.0, 1e4, lo_open=True, unit="samples", default=48.0)
    reduction: str = records.choice("weighted", "plain", default="weighted")
    weight_lowpass_hz: float = records.number(0.0, None, lo_open=True, unit="Hz", default=3000.0)
    weight_lowpass_order: int = records.number(1, 12, default=4)
    weight_rise_hz: tuple[float, float] = records.numbers(0.0, None, lo_open=True, unit="Hz", default=(100.0, 1500.0))
    unstable_limit_hz: float = records.number(0.0, 1e6, lo_open=True, unit="Hz", default=500.0)
    unstable_min_rate: float = records.number(0.0, 1e6, lo_open=True, unit="1/s", default=5.0)
    frequency_band_hz: tuple[float, float] = records.numbers(0.0, None, lo_open=True, unit="Hz",
                                                             default=(10.0, 2500.0))
    error_band_hz: tuple[float, float] = records.numbers(0.0, None, lo_open=True, unit="Hz", default=(10.0, 1000.0))
    wr_n_real: int = records.number(0, 10, default=3)
    wr_n_resonant: int = records.number(0, 10, default=4)
    wr_underbound_penalty: float = records.number(0.0, 1e6, lo_open=True, default=30.0)
    tip_band_hz: tuple[float, float] = records.numbers(0.0, None, lo_open=True, unit="Hz", default=(50.0, 2200.0))

    def validate(self, Ts: float | None = None) -> None:
        """Raise ``IdentificationFieldError`` naming the first field outside its accepted range.

        Frequencies must lie below the Nyquist frequency ``0.5 / Ts`` when ``Ts`` is given.
        """
        records.check_fields(self, normalize=False)
        nyq = 0.5 / Ts if Ts is not None else math.inf
        err = IdentificationFieldError
        for name in _BANDS:
            lo, hi = getattr(self, name)
            if not lo < hi < nyq:
                raise err(name, f"{[lo, hi]} Hz: must satisfy 0 < low < high < {nyq:g} Hz (Nyquist)")
        if self.weight_lowpass_hz >= nyq:
            raise err("weight_lowpass_hz", f"{self.weight_lowpass_hz:g} Hz must be below the Nyquist frequency "
                                           f"{nyq:g} Hz")
        if self.wr_n_real + self.wr_n_resonant == 0:
            raise err("wr_n_real + wr_n_resonant", "W_r needs at least one section")
        lo, hi = self.frequency_band_hz
        if not (lo <= self.error_band_hz[0] and self.error_band_hz[1] <= hi):
            raise err("error_band_hz", f"{list(self.error_band_hz)} must lie within frequency_band_hz = "
                                       f"{list(self.frequency_band_hz)}")

    @classmethod
    def from_mapping(cls, data: dict | None) -> "IdentificationSettings":
        """Build from a mapping (e.g. parsed YAML; ``records.from_mapping``) and validate; missing keys
        take the defaults."""
        settings = records.from_mapping(cls, data)
        settings.validate()
        return settings

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> "IdentificationSettings":
        """Load from a YAML file (a mapping of the fields above; ``identification:`` may wrap it);
        errors name ``file:line``."""
        return records.load_record(cls, path, section="identification", build=lambda data, **_: cls.from_mapping(data))

    def to_mapping(self) -> dict[str, Any]:
        return records.to_mapping(self)


# --------------------------------------------------------------------------------------------
# records


@dataclass(frozen=True, eq=False)
class ExcitationRecord:
    """One experiment's samples as arrays (row i is sample ``first_sample + i``).

    Attributes:
        kind: ``prbs`` / ``noise`` (broadband, for the ARX), ``multisine`` (frequency response),
            ``hammer`` (tip impulses).
        y: feedback sensors (N, 4) m; u: control currents (N, 4) A; x: the excitation added to
            the reference (N, 4) m; r: the reference in force besides it (N, 4) m, None = zero.
        tip: tip probes (N, 2) m; tip_force: the hammer's load cell (N, 2) N.
        Ts: sample time, s.
        channels: excited reference channels (multisine: the one channel), or the tip axis hit.
        period: multisine and hammer: samples per period (None: found from the data).
        discard_periods: leading periods to drop (the loop's transient).
        freqs_hz: multisine: the excited frequencies (None: found from x over one period).
        controller: hammer: the stabilizer's feedback ``K(z)`` (``u = -K y`` at r = 0,
            ``LQGiDesign.feedback_controller()``); None: the measured currents stand in for it.
        name, first_sample: label and the first sample's index.
    """

    kind: str
    y: np.ndarray
    u: np.ndarray
    x: np.ndarray
    Ts: float
    r: np.ndarray | None = None
    tip: np.ndarray | None = None
    tip_force: np.ndarray | None = None
    channels: tuple[int, ...] = ()
    period: int | None = None
    discard_periods: int = 0
    freqs_hz: np.ndarray | None = None
    controller: control.StateSpace | None = None
    name: str = ""
    first_sample: int = 0

    @property
    def n_samples(self) -> int:
        return int(np.asarray(self.y).shape[0])

    @property
    def reference(self) -> np.ndarray:
        """What the stabilizer's reference input got: r + x."""
        x = np.asarray(self.x, dtype=float)
        return x if self.r is None else x + np.asarray(self.r, dtype=float)

    def validate(self) -> None:
        """Raise ``IdentificationError`` naming the record and the offending field."""
        label = f"record {self.name or self.kind!r}"
        if self.kind not in SIGNALS:
            raise IdentificationError(f"{label}: kind = {self.kind!r}; must be one of {', '.join(SIGNALS)}")
        if not (isinstance(self.Ts, (int, float)) and math.isfinite(self.Ts) and self.Ts > 0):
            raise IdentificationError(f"{label}: Ts = {self.Ts!r}; must be a sample time > 0 s")
        n = self.n_samples
        for name, width, required in (("y", 4, True), ("u", 4, True), ("x", 4, True), ("r", 4, False),
                                      ("tip", 2, self.kind == "hammer"),
                                      ("tip_force", 2, self.kind == "hammer")):
            a = getattr(self, name)
            if a is None:
                if required:
                    raise IdentificationError(f"{label}: {name} is required for a {self.kind} record")
                continue
            a = np.asarray(a)
            if a.shape != (n, width):
                raise IdentificationError(f"{label}: {name} has shape {a.shape}; expected ({n}, {width})")
            if not np.all(np.isfinite(a)):
                raise IdentificationError(f"{label}: {name} contains NaN or infinite samples")
        if self.period is not None and (isinstance(self.period, bool) or not isinstance(self.period, (int, np.integer))
                                        or not 4 <= self.period <= n):
            raise IdentificationError(f"{label}: period = {self.period!r}; must be an integer in [4, {n}] samples")
        if isinstance(self.discard_periods, bool) or not isinstance(self.discard_periods, (int, np.integer)) \
                or self.discard_periods < 0:
            raise IdentificationError(f"{label}: discard_periods = {self.discard_periods!r}; must be >= 0")
        if self.kind == "multisine" and len(self.channels) != 1:
            raise IdentificationError(f"{label}: channels = {self.channels!r}; a multisine record excites "
                                      "exactly one reference channel (eq. 2.10-2.11)")
        if self.kind == "hammer" and (len(self.channels) != 1 or self.channels[0] not in (0, 1)):
            raise IdentificationError(f"{label}: channels = {self.channels!r}; a hammer record hits one "
                                      "tip axis, 0 (V) or 1 (W)")
        if self.controller is not None:
            c = self.controller
            if not isinstance(c, control.StateSpace) or c.ninputs != 4 or c.noutputs != 4 \
                    or c.dt in (None, True, 0) or not math.isclose(float(c.dt), self.Ts, rel_tol=1e-9):
                raise IdentificationError(f"{label}: controller must be the stabilizer's 4x4 discrete "
                                          f"feedback K(z) with dt = Ts = {self.Ts}")


def _excited_bins(x: np.ndarray, period: int) -> np.ndarray:
    """DFT bins of one period carrying power (a multisine's lines), from the excitation itself."""
    X = np.abs(np.fft.rfft(x[-period:], axis=0))
    power = X**2
    top = power.max()
    if top == 0:
        raise IdentificationError("a multisine record's excitation is zero")
    bins = np.flatnonzero(power > top * 1e-14)
    return bins[(bins >= 1) & (2 * bins < period)]


def _detect_period(force: np.ndarray) -> tuple[int, int]:
    """Hit spacing and first hit of a hammer record from its load cell (samples)."""
    mag = np.abs(force).sum(axis=1)
    on = mag > mag.max() * 1e-6 if mag.max() > 0 else np.zeros_like(mag, dtype=bool)
    starts = np.flatnonzero(on & ~np.r_[False, on[:-1]])
    if starts.size < 2:
        raise IdentificationError("a hammer record needs at least two hits to find their period "
                                  "(or give `period`)")
    return int(np.median(np.diff(starts))), int(starts[0])


# --------------------------------------------------------------------------------------------
# the slow-mode prefilter


@dataclass(frozen=True)
class Prefilter:
    """The scalar filter ``F(q) = E(q)/D(q)`` applied to every broadband record before eq. 2.7.

    ``poles`` are the slow modes (z-plane, one of each conjugate pair); ``num``/``den`` the filter
    in powers of ``q^{-1}``; ``discard`` samples of every filtered record are dropped (the
    filter's own transient, four of its slowest time constants).
    """

    poles: np.ndarray
    num: np.ndarray
    den: np.ndarray
    discard: int
    Ts: float

    @property
    def frequencies_hz(self) -> np.ndarray:
        return np.abs(np.angle(self.poles)) / (2 * np.pi * self.Ts)

    @property
    def damping_ratios(self) -> np.ndarray:
        s = np.log(self.poles.astype(complex)) / self.Ts
        return -s.real / np.abs(s)

    def apply(self, x: np.ndarray) -> np.ndarray:
        return scipy.signal.lfilter(self.num, self.den, x, axis=0)[self.discard:]


def _decimate(x: np.ndarray, factor: int, sos: np.ndarray) -> np.ndarray:
    return scipy.signal.sosfilt(sos, x, axis=0)[::factor]


def slow_mode_prefilter(ys: Sequence[np.ndarray], us: Sequence[np.ndarray], Ts: float,
                        settings: IdentificationSettings) -> Prefilter | None:
    """Find the slow lightly damped modes with a decimated ARX and build the prefilter (or None).

    The records are low-passed (8th-order Butterworth at 0.8 of the new Nyquist, the same filter
    on y and u, so the plant is unchanged below it) and decimated; eq. 2.7 with
    ``prefilter_order`` lags (fewer if the decimated records are short; below 20, no prefilter)
    then spans ``decimation`` times the memory of the full-rate fit. Its
    realization is balanced-truncated to ``prefilter_reduced_order`` states, and every stable pole
    below ``prefilter_max_hz`` whose decay time exceeds ``prefilter_decay_factor * hoarx_order *
    Ts`` is a slow mode, unless its decay time is longer than a tenth of the shortest record: such
    a pole (mains hum, ζ ~ 0.001) is a disturbance line, not a structural mode, and its filter's
    transient would eat the record.
    """
    D = settings.prefilter_decimation
    sos = scipy.signal.butter(8, 0.8 / D, output="sos")
    skip = 50  # decimated samples of the anti-alias filter's start-up
    yd = [_decimate(y, D, sos)[skip:] for y in ys]
    ud = [_decimate(u, D, sos)[skip:] for u in us]
    # The decimated problem must stay tall (twice as many rows as parameters); short records get
    # fewer lags, and without 20 of them there is no prefilter.
    n_rows = sum(y.shape[0] for y in yd)
    width = yd[0].shape[1] + ud[0].shape[1]
    order = min(settings.prefilter_order, (n_rows // (2 * width + 2 * len(yd))) if n_rows else 0)
    if order < 20:
        return None
    arx = fit_hoarx(yd, ud, Ts * D, order=order, input_delay=settings.input_delay)
    high = arx.realization()
    n_unstable = int(np.sum(np.abs(np.linalg.eigvals(np.asarray(high.A))) >= 1.0))
    red_order = min(max(settings.prefilter_reduced_order, n_unstable), high.nstates)
    try:
        low = balanced_truncation(high, red_order)
    except AmbIdentError:
        low = high
    z = np.linalg.eigvals(np.asarray(low.A))
    s = np.log(z.astype(complex)) / (Ts * D)
    tmin = settings.prefilter_decay_factor * settings.hoarx_order * Ts
    with np.errstate(divide="ignore"):
        decay = np.where(s.real < 0, -1.0 / s.real, np.inf)
    tmax = 0.1 * min(y.shape[0] for y in ys) * Ts
    slow = ((np.abs(z) < 1.0) & (s.imag > 0) & (decay > tmin) & (decay < tmax)
            & (np.abs(s) < 2 * np.pi * settings.prefilter_max_hz))
    if not np.any(slow):
        return None
    poles = np.exp(s[slow] * Ts)  # the same continuous poles at the full rate
    den = np.real(np.poly(np.r_[poles, np.conj(poles)]))
    rho = math.exp(-1.0 / settings.prefilter_fast_samples)
    num = np.real(np.poly(np.full(den.size - 1, rho)))
    discard = int(math.ceil(4.0 * float(np.max(decay[slow])) / Ts))
    return Prefilter(poles=poles, num=num, den=den, discard=discard, Ts=Ts)


# --------------------------------------------------------------------------------------------
# reduction


def reduction_weight(settings: IdentificationSettings, Ts: float) -> control.StateSpace:
    """The scalar output weight ``w(z)`` of the frequency-weighted truncation (SISO, stable).

    A Butterworth low-pass of ``weight_lowpass_order`` at ``weight_lowpass_hz`` times the lead
    ``(1 + s/w_z) / (1 + s/w_p)`` with ``weight_rise_hz = [f_z, f_p]`` (bilinear transform).
    """
    b, a = scipy.signal.butter(settings.weight_lowpass_order, settings.weight_lowpass_hz, fs=1.0 / Ts)
    lowpass = control.ss(control.tf(b, a, Ts))
    wz, wp = (2 * np.pi * f for f in settings.weight_rise_hz)
    lead = control.c2d(control.ss(control.tf([1 / wz, 1], [1 / wp, 1])), Ts, method="tustin")
    return control.ss(lowpass * lead)


def _psd_factor(W: np.ndarray) -> np.ndarray:
    """A square F with F F^T = W for a symmetric positive semidefinite Gramian W."""
    vals, vecs = np.linalg.eigh((W + W.T) / 2.0)
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


def weighted_balanced_truncation(sys: control.StateSpace, order: int, weight: control.StateSpace
                                 ) -> tuple[control.StateSpace, np.ndarray]:
    """Frequency-weighted balanced truncation (Enns, output weight ``weight * I``), unstable part kept.

    The system is split into stable and unstable parts (``amb_ident.reduction``); the stable part
    is balanced with its controllability Gramian and the observability Gramian of ``W G_s`` (the
    block of the cascade's Gramian belonging to G's states) and truncated; the unstable part is put
    back untouched. With the weight on one side only, the controllability Gramian still solves the
    Lyapunov equation of the truncated system, so the reduced stable part stays stable. Returns the
    reduced system (unstable states first) and the weighted Hankel singular values of the stable
    part.
    """
    split = split_stable_unstable(sys)
    st, un = split.stable, split.unstable
    nu = un.nstates
    if order < nu:
        raise IdentificationError(f"reduced_order = {order}: the model has {nu} unstable poles, which "
                                  f"are kept, so the order must be at least {nu}")
    if order > sys.nstates:
        raise IdentificationError(f"reduced_order = {order}: must be at most the model's order {sys.nstates}")
    A, B, C, D = (np.asarray(m, dtype=float) for m in (st.A, st.B, st.C, st.D))
    p = C.shape[0]
    W = control.append(*([weight] * p)) if p > 1 else weight
    Aw, Bw, Cw, Dw = (np.asarray(m, dtype=float) for m in (W.A, W.B, W.C, W.D))
    n, nw = A.shape[0], Aw.shape[0]
    Ac = np.block([[A, np.zeros((n, nw))], [Bw @ C, Aw]])
    Cc = np.hstack([Dw @ C, Cw])
    Q = sla.solve_discrete_lyapunov(Ac.T, Cc.T @ Cc)[:n, :n]
    P = sla.solve_discrete_lyapunov(A, B @ B.T)
    Lc, Lo = _psd_factor(P), _psd_factor(Q)
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    k = min(order - nu, n)
    if k > 0 and s[k - 1] <= s[0] * 1e-14:
        raise IdentificationError(f"reduced_order = {order}: the stable part has only "
                                  f"{int(np.sum(s > s[0] * 1e-14))} numerically nonzero weighted Hankel "
                                  "singular values; choose a smaller order")
    sh = 1.0 / np.sqrt(s[:k])
    T = Lc @ Vt[:k].T * sh
    Ti = (sh[:, None] * U[:, :k].T) @ Lo.T
    Ar = sla.block_diag(np.asarray(un.A, float), Ti @ A @ T) if order > 0 else np.zeros((0, 0))
    Br = np.vstack([np.asarray(un.B, float), Ti @ B])
    Cr = np.hstack([np.asarray(un.C, float), C @ T])
    return control.ss(Ar, Br, Cr, D, sys.dt), s


def reflect_spurious_unstable(sys: control.StateSpace, limit_hz: float, min_rate: float
                              ) -> tuple[control.StateSpace, np.ndarray]:
    """Reflect the spurious unstable poles into the unit circle; returns the system and them.

    An unstable pole is spurious when its natural frequency exceeds ``limit_hz`` (the ARX
    polynomial is poorly determined where the data carry little information) or its growth rate
    ``ln|z| / Ts`` is below ``min_rate`` 1/s (a nearly cancelled pole-zero pair that drifted across
    the unit circle); an AMB's own unstable poles are its negative-stiffness rates, hundreds of 1/s
    at a few tens of hertz. The unstable part of the stable/unstable split is split once more
    (ordered real Schur form, Sylvester decoupling) into the kept and the spurious poles; each
    spurious mode ``R/(z - p)`` becomes ``R/(|p| (z - 1/conj(p)))``, which has the same magnitude on
    the unit circle (the reflection of ``polystab``), and joins the stable part.
    """
    split = split_stable_unstable(sys)
    un = split.unstable
    if un.nstates == 0:
        return sys, np.zeros(0, dtype=complex)
    Ts = float(sys.dt)
    Au = np.asarray(un.A, float)

    def physical(re, im):
        s = np.log(complex(re, im)) / Ts
        return abs(s) <= 2 * np.pi * limit_hz and s.real >= min_rate

    z = np.linalg.eigvals(Au)
    bad = np.array([not physical(v.real, v.imag) for v in z])
    if not np.any(bad):
        return sys, np.zeros(0, dtype=complex)
    T, Z, nk = sla.schur(Au, output="real", sort=physical)
    Bz, Cz = Z.T @ np.asarray(un.B, float), np.asarray(un.C, float) @ Z
    if 0 < nk < Au.shape[0]:
        X = sla.solve_sylvester(T[:nk, :nk], -T[nk:, nk:], -T[:nk, nk:])
        Bk, Cs = Bz[:nk] - X @ Bz[nk:], Cz[:, nk:] + Cz[:, :nk] @ X
    else:
        Bk, Cs = Bz[:nk], Cz[:, nk:]
    As, Bs = T[nk:, nk:], Bz[nk:]
    lam, V = np.linalg.eig(As)
    Vi = np.linalg.inv(V)
    A_ref = np.real(V @ np.diag(lam / np.abs(lam) ** 2) @ Vi)  # eigenvalues 1/conj(p)
    B_ref = np.real(V @ np.diag(1.0 / np.abs(lam)) @ Vi) @ Bs
    st = split.stable
    A = sla.block_diag(T[:nk, :nk], A_ref, np.asarray(st.A, float))
    B = np.vstack([Bk, B_ref, np.asarray(st.B, float)])
    C = np.hstack([Cz[:, :nk], Cs, np.asarray(st.C, float)])
    return control.ss(A, B, C, np.asarray(st.D, float), Ts), z[bad]


# --------------------------------------------------------------------------------------------
# tip dynamics


@dataclass(frozen=True, eq=False)
class TipResult:
    """Hammer responses and the fitted tip matrices (sec. 2.4.3, figs. 2.21-2.24).

    ``H_yw`` (nf, 4, 2), ``H_zw`` (nf, 2, 2) and ``H_uw`` (nf, 4, 2) are the measured closed-loop
    responses from tip force to sensors, tip and currents (column = tip axis hit);
    ``model_H_yw``/``model_H_zw`` the augmented model's in the same loop. ``method`` is
    ``closed_loop`` (eq. 2.22-2.24 with the stabilizer's K) or ``measured_input`` (the measured
    currents in place of K). ``H_zw_rel_se`` is the relative standard error of ``H_zw`` from the
    scatter between the periods (hits).
    """

    freqs_hz: np.ndarray
    H_yw: np.ndarray
    H_zw: np.ndarray
    H_uw: np.ndarray
    Bw: np.ndarray
    Cw: np.ndarray
    model_H_yw: np.ndarray
    model_H_zw: np.ndarray
    method: str
    periods: tuple[int, ...]
    H_zw_rel_se: np.ndarray

    def comparison(self, mode_freqs_hz: Sequence[float], peak_window: float = 0.05,
                   max_rel_se: float = 0.25) -> dict[str, Any]:
        """Model against measurement, tip force to tip displacement (the diagonal V-V, W-W), dB.

        For each bending mode frequency the measured peak within +-``peak_window`` (relative) is
        found on each diagonal entry; ``peak_error_db`` lists the model's error there.
        ``max_error_db`` is the largest error over the tip band where the measurement itself is
        meaningful: its relative standard error (scatter between hits) below ``max_rel_se``
        (about +-2 dB). At the response's deep anti-resonances (300-4000 times below its peak)
        the measurement is sensor noise; those lines are counted in ``excluded`` and listed by
        frequency range in ``excluded_hz``.
        """
        f = self.freqs_hz
        meas = np.stack([self.H_zw[:, 0, 0], self.H_zw[:, 1, 1]], axis=1)
        model = np.stack([self.model_H_zw[:, 0, 0], self.model_H_zw[:, 1, 1]], axis=1)
        se = np.stack([self.H_zw_rel_se[:, 0, 0], self.H_zw_rel_se[:, 1, 1]], axis=1)
        err_db = 20 * np.log10(np.abs(model) / np.abs(meas))
        ok = se < max_rel_se
        peaks = []
        for fm in mode_freqs_hz:
            sel = np.flatnonzero(np.abs(f - fm) <= peak_window * fm)
            if sel.size == 0:
                continue
            for ax in range(2):
                k = sel[int(np.argmax(np.abs(meas[sel, ax])))]
                peaks.append({"mode_hz": float(fm), "axis": "VW"[ax], "peak_hz": float(f[k]),
                              "error_db": float(err_db[k, ax])})
        bad = np.flatnonzero(~ok.all(axis=1))
        ranges: list[list[float]] = []
        for b in bad:
            if ranges and b - ranges[-1][2] <= 3:
                ranges[-1][1], ranges[-1][2] = float(f[b]), b
            else:
                ranges.append([float(f[b]), float(f[b]), b])
        return {"peak_error_db": peaks,
                "max_peak_error_db": max((abs(p["error_db"]) for p in peaks), default=float("nan")),
                "max_error_db": float(np.max(np.abs(err_db[ok]))) if np.any(ok) else float("nan"),
                "max_error_db_all_lines": float(np.max(np.abs(err_db))),
                "excluded": int(np.sum(~ok)), "lines": int(ok.size),
                "excluded_hz": [r[:2] for r in ranges], "max_rel_se": max_rel_se,
                "band_hz": [float(f[0]), float(f[-1])]}


def hammer_responses(records: Sequence[ExcitationRecord], band_hz) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                             np.ndarray, tuple[int, ...]]:
    """Closed-loop responses from tip force to sensors, tip probes and currents (H1, periodic hits).

    One record per tip axis; the hits repeat every ``period`` samples, so after the discarded
    periods the loop is in periodic steady state and the cross-spectra at the period's bins
    (``amb_ident.frd.closed_loop_frd`` with the load cell as the reference) carry no leakage.
    Returns ``freqs, H_yw (nf, 4, 2), H_zw (nf, 2, 2), H_uw (nf, 4, 2), periods used, relative
    standard error of H_zw (nf, 2, 2)`` (scatter of the per-hit responses / sqrt(hits)).
    """
    by_axis = {}
    for rec in records:
        by_axis.setdefault(rec.channels[0], rec)
    if sorted(by_axis) != [0, 1]:
        raise IdentificationError(f"hammer records hit tip axes {sorted(by_axis)}; B_w and C_w need one "
                                  "record per axis, V (0) and W (1)")
    recs = [by_axis[0], by_axis[1]]
    periods = []
    for rec in recs:
        per = rec.period
        if per is None:
            per, _ = _detect_period(np.asarray(rec.tip_force))
        periods.append(per)
    if periods[0] != periods[1]:
        raise IdentificationError(f"hammer records have periods {periods}; they must share one grid")
    P = periods[0]
    Ts = recs[0].Ts
    df = 1.0 / (P * Ts)
    lo, hi = band_hz
    bins = np.arange(max(1, int(math.ceil(lo / df))), int(math.floor(hi / df)) + 1)
    bins = bins[2 * bins < P]
    if bins.size < 4:
        raise IdentificationError(f"the hammer period of {P} samples gives fewer than 4 lines in "
                                  f"{list(band_hz)} Hz")
    freqs = bins * df
    r = [np.asarray(rec.tip_force, float)[:, rec.channels[0]] for rec in recs]
    outs = [np.hstack([np.asarray(rec.y, float), np.asarray(rec.u, float)]) for rec in recs]
    tips = [np.asarray(rec.tip, float) for rec in recs]
    # Trim each record to whole periods from its first hit (the generator starts with a hit).
    def trim(a, rec, per):
        start = 0
        if rec.period is None:
            _, start = _detect_period(np.asarray(rec.tip_force))
        n = (a.shape[0] - start) // per * per
        return a[start:start + n]
    r = [trim(x[:, None], rec, P)[:, 0] for x, rec in zip(r, recs)]
    outs = [trim(x, rec, P) for x, rec in zip(outs, recs)]
    tips = [trim(x, rec, P) for x, rec in zip(tips, recs)]
    discard = min(rec.discard_periods for rec in recs)
    frd = closed_loop_frd(r, outs, tips, Ts, freqs, period=P, discard_periods=discard)
    H_yuw = frd.H_ur  # (nf, 8, 2): sensors then currents
    rel_se = np.empty((bins.size, 2, 2))
    for m in range(2):
        n_per = r[m].size // P - discard
        seg = slice(discard * P, (discard + n_per) * P)
        W = np.fft.rfft(r[m][seg].reshape(n_per, P), axis=1)[:, bins]
        Z = np.fft.rfft(tips[m][seg].reshape(n_per, P, 2), axis=1)[:, bins, :]
        Hi = Z / W[:, :, None]
        spread = np.std(Hi, axis=0, ddof=1) / math.sqrt(n_per) if n_per > 1 else np.full(Hi.shape[1:], np.inf)
        rel_se[:, :, m] = spread / np.maximum(np.abs(frd.H_yr[:, :, m]), 1e-300)
    return freqs, H_yuw[:, :4, :], frd.H_yr, H_yuw[:, 4:, :], frd.periods, rel_se


def _real_lstsq(M: np.ndarray, G: np.ndarray) -> np.ndarray:
    Mr = np.vstack([M.real, M.imag])
    Gr = np.vstack([G.real, G.imag])
    scale = np.linalg.norm(Mr, axis=0)
    scale[scale == 0] = 1.0
    X, *_ = np.linalg.lstsq(Mr / scale, Gr, rcond=None)
    return X / scale[:, None]


def _fit_tip_measured_input(A, B, C, freqs, H_yw, H_zw, H_uw, Ts):
    """B_w and C_w with the measured currents in place of the controller (eq. 2.20 with u measured).

    y = P_22 u + C (zI - A)^{-1} B_w w gives the open-loop ``P_21 = H_yw - P_22 H_uw``, fitted like
    eq. 2.22 without a loop; z = C_w (zI - A)^{-1} (B H_uw + B_w) is linear in C_w (eq. 2.24).
    """
    n = A.shape[0]
    z = np.exp(2j * np.pi * freqs * Ts)
    eye = np.eye(n)
    R = np.linalg.solve(z[:, None, None] * eye - A, np.broadcast_to(np.hstack([B]), (z.size,) + B.shape))
    P22 = C @ R
    P21 = H_yw - P22 @ H_uw
    Bw = fit_tip_input_matrix(A, B, C, freqs, P21, Ts)
    X = np.linalg.solve(z[:, None, None] * eye - A, B @ H_uw + Bw)  # (nf, n, 2)
    Xt = np.swapaxes(X, 1, 2).reshape(-1, n)
    Gt = np.swapaxes(H_zw, 1, 2).reshape(-1, H_zw.shape[1])
    Cw = _real_lstsq(Xt, Gt).T
    Hy = P22 @ H_uw + C @ np.linalg.solve(z[:, None, None] * eye - A, np.broadcast_to(Bw, (z.size,) + Bw.shape))
    Hz = Cw @ X
    return Bw, Cw, Hy, Hz


def fit_tip(model: control.StateSpace, records: Sequence[ExcitationRecord], band_hz) -> TipResult:
    """B_w, C_w of eq. 2.18 from the hammer records with the identified A, B, C (eq. 2.22-2.24)."""
    freqs, H_yw, H_zw, H_uw, periods, rel_se = hammer_responses(records, band_hz)
    A, B, C = (np.asarray(m, float) for m in (model.A, model.B, model.C))
    Ts = float(model.dt)
    K = records[0].controller
    if K is not None:
        Bw = fit_tip_input_matrix(A, B, C, freqs, H_yw, Ts, controller=K)
        Cw = fit_tip_output_matrix(A, B, C, Bw, freqs, H_zw, Ts, controller=K)
        Hy, Hz = tip_responses(A, B, C, Bw, Cw, freqs, Ts, controller=K)
        method = "closed_loop"
    else:
        Bw, Cw, Hy, Hz = _fit_tip_measured_input(A, B, C, freqs, H_yw, H_zw, H_uw, Ts)
        method = "measured_input"
    return TipResult(freqs, H_yw, H_zw, H_uw, Bw, Cw, Hy, Hz, method, periods, rel_se)


def arx_frequency_response(arx: HoarxModel, freqs_hz) -> np.ndarray:
    """``A(z)^{-1} B(z)`` of eq. 2.7 at ``z = exp(j 2 pi f Ts)``, shape (nf, p, m).

    The same response as the observer-form realization (eq. 2.8), from the polynomial sums in
    O(N p^2) per frequency instead of a solve with the N p states.
    """
    f = np.asarray(freqs_hz, dtype=float).ravel()
    zinv = np.exp(-2j * np.pi * f * arx.Ts)
    k = np.arange(1, arx.order + 1)
    powers = zinv[:, None] ** k[None, :]  # (nf, N)
    Az = np.eye(arx.n_outputs)[None] + np.einsum("fk,kij->fij", powers, arx.A)
    Bz = arx.B[0][None] + np.einsum("fk,kij->fij", powers, arx.B[1:])
    return np.linalg.solve(Az, Bz)


# --------------------------------------------------------------------------------------------
# the frequency response from the multisine records


def multisine_frd(records: Sequence[ExcitationRecord], band_hz) -> tuple[ClosedLoopFrd, np.ndarray]:
    """Closed-loop (eq. 2.10-2.11) and open-loop (eq. 2.12) responses from one multisine record per
    reference channel, on their common lines within ``band_hz``."""
    by_channel: dict[int, ExcitationRecord] = {}
    for rec in records:
        by_channel.setdefault(rec.channels[0], rec)
    if sorted(by_channel) != [0, 1, 2, 3]:
        raise IdentificationError(f"multisine records excite channels {sorted(by_channel)}; eq. 2.12 needs "
                                  "one per reference channel 0-3")
    recs = [by_channel[c] for c in range(4)]
    periods = {rec.period for rec in recs}
    if None in periods or len(periods) != 1:
        raise IdentificationError(f"multisine records have periods {sorted(map(str, periods))}; they must "
                                  "share one period")
    P = recs[0].period
    Ts = recs[0].Ts
    freq_sets = []
    for rec in recs:
        if rec.freqs_hz is not None:
            freq_sets.append(np.asarray(rec.freqs_hz, float))
        else:
            x = rec.reference[:, rec.channels[0]]
            freq_sets.append(_excited_bins(x[:, None], P) / (P * Ts))
    common = freq_sets[0]
    for fs in freq_sets[1:]:
        common = common[np.isclose(common[:, None], fs[None, :], rtol=1e-9, atol=1e-9).any(axis=1)]
    lo, hi = band_hz
    common = common[(common >= lo * (1 - 1e-9)) & (common <= hi * (1 + 1e-9))]
    if common.size < 4:
        raise IdentificationError("the multisine records share fewer than 4 lines within "
                                  f"{list(band_hz)} Hz")
    r = [rec.reference[:, rec.channels[0]] for rec in recs]
    cl = closed_loop_frd(r, [np.asarray(rec.u, float) for rec in recs],
                         [np.asarray(rec.y, float) for rec in recs], Ts, common, period=P,
                         discard_periods=min(rec.discard_periods for rec in recs))
    return cl, cl.open_loop()


def bound_data(freqs: np.ndarray, err: np.ndarray, Ts: float, n_extra: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """The points ``W_r`` is fitted over: the error on the FRD lines, held flat up to Nyquist.

    The frequency-response data end at the multisine band (2.5 kHz); a fitted ``w_r`` is free
    beyond its grid and its rising sections would carry on to Nyquist (x2000 at 5 kHz was seen),
    which makes any robustness figure meaningless there. Above the band the bound is held at the
    largest error of the band's top octave: the data say nothing more about those frequencies.
    """
    f = np.asarray(freqs, float)
    e = np.maximum(np.asarray(err, float), 1e-6)
    nyq = 0.5 / Ts
    top = f[-1]
    if top >= 0.9 * nyq:
        return f, e
    level = float(np.max(e[f >= top / 2]))
    extra = np.geomspace(top * 1.02, 0.98 * nyq, n_extra)
    return np.r_[f, extra], np.r_[e, np.full(n_extra, level)]


# --------------------------------------------------------------------------------------------
# the result


def unstable_rates(sys: control.StateSpace) -> np.ndarray:
    """Unstable poles as continuous rates ``ln|z| / Ts`` (1/s) with their frequency, sorted."""
    z = np.linalg.eigvals(np.asarray(sys.A, float))
    s = np.log(z[np.abs(z) >= 1.0].astype(complex)) / float(sys.dt)
    return np.sort_complex(s)


def bending_modes_hz(sys: control.StateSpace, band_hz=(500.0, 2500.0), max_damping: float = 0.05) -> np.ndarray:
    """Frequencies (Hz) of the lightly damped poles of a model in a band, one per conjugate pair,
    sorted (the V and W planes of a symmetric rotor give each bending mode twice)."""
    z = np.linalg.eigvals(np.asarray(sys.A, float))
    s = np.log(z.astype(complex)) / float(sys.dt)
    f = np.abs(s) / (2 * np.pi)
    zeta = -s.real / np.maximum(np.abs(s), 1e-300)
    sel = (s.imag > 0) & (f >= band_hz[0]) & (f <= band_hz[1]) & (zeta < max_damping) & (zeta > -max_damping)
    return np.sort(f[sel])


@dataclass(eq=False)
class IdentificationResult:
    """Everything ``identify`` found, for the model file and the plots.

    Attributes:
        settings: the settings used.
        arx: the high-order ARX model (eq. 2.7).
        prefilter: the slow-mode prefilter (None if not used or no slow mode was found).
        high_order: its observer-form realization (eq. 2.8), spurious unstable poles reflected.
        hsv: Hankel singular values of the realization, unstable ones as inf first (fig. 2.4).
        weighted_hsv: the weighted Hankel singular values of its stable part (weighted reduction).
        removed_unstable: unstable poles reflected as artefacts (z-plane).
        reduced: the reduced model (currents A -> sensors m), unstable states first.
        frd: closed-loop responses (eq. 2.10-2.11); H_yu: the open-loop FRD (eq. 2.12).
        frd_freqs_hz: the FRD's lines.
        error_frd: largest singular value of eq. 2.13, reduced model against the FRD.
        error_frd_high: the same for the high-order model (fig. 2.7).
        W_r, wr_fit: the bound of eq. 2.14 (4x4) and its scalar fit's figures (fig. 2.9), fitted
            over ``error_frd`` held flat above the band up to Nyquist (``bound_data``).
        tip: the tip fit (None without hammer records).
        arx_samples: regression rows of the ARX fit; record_samples: samples per record name.
        timings_s: seconds per stage.
    """

    settings: IdentificationSettings
    arx: HoarxModel
    prefilter: Prefilter | None
    high_order: control.StateSpace
    hsv: np.ndarray
    weighted_hsv: np.ndarray | None
    removed_unstable: np.ndarray
    reduced: control.StateSpace
    frd: ClosedLoopFrd | None
    H_yu: np.ndarray | None
    frd_freqs_hz: np.ndarray | None
    error_frd: np.ndarray | None
    error_frd_high: np.ndarray | None
    W_r: control.StateSpace | None
    wr_fit: ErrorBoundFit | None
    tip: TipResult | None
    arx_samples: int
    record_samples: dict[str, int]
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def Ts(self) -> float:
        return float(self.reduced.dt)

    @property
    def unstable_poles(self) -> np.ndarray:
        """Unstable poles of the reduced model as continuous rates (1/s, complex), sorted."""
        return unstable_rates(self.reduced)

    def bending_modes_hz(self, band_hz=(500.0, 2500.0)) -> np.ndarray:
        return bending_modes_hz(self.reduced, band_hz)

    def max_error(self, band_hz=None) -> float:
        """Largest multiplicative error against the FRD over ``band_hz`` (default ``error_band_hz``)."""
        if self.error_frd is None:
            return float("nan")
        lo, hi = self.settings.error_band_hz if band_hz is None else band_hz
        sel = (self.frd_freqs_hz >= lo) & (self.frd_freqs_hz <= hi)
        return float(np.max(self.error_frd[sel])) if np.any(sel) else float("nan")

    def summary(self) -> dict[str, Any]:
        """The figures of the identification as plain JSON-able values."""
        un = self.unstable_poles
        out: dict[str, Any] = {
            "hoarx_order": self.arx.order,
            "high_order_states": int(self.high_order.nstates),
            "reduced_order": int(self.reduced.nstates),
            "arx_samples": self.arx_samples,
            "record_samples": dict(self.record_samples),
            "total_samples": int(sum(self.record_samples.values())),
            "unstable_poles_per_s": [float(v.real) for v in un],
            "removed_unstable_poles": int(self.removed_unstable.size),
            "bending_modes_hz": [float(f) for f in self.bending_modes_hz()],
            "prefilter_modes_hz": [] if self.prefilter is None else [float(f) for f in self.prefilter.frequencies_hz],
            "prefilter_damping": [] if self.prefilter is None else [float(z) for z in self.prefilter.damping_ratios],
            "max_error_vs_frd": self.max_error(),
            "max_error_vs_frd_band_hz": list(self.settings.error_band_hz),
            "timings_s": {k: round(v, 3) for k, v in self.timings_s.items()},
        }
        if self.wr_fit is not None:
            out["w_r_states_per_channel"] = int(self.wr_fit.w_r.nstates)
            out["w_r_mean_excess_db"] = float(self.wr_fit.mean_excess_db)
        if self.tip is not None:
            out["tip_method"] = self.tip.method
            modes = self.bending_modes_hz((500.0, float(self.tip.freqs_hz[-1])))
            out["tip_comparison"] = self.tip.comparison(_distinct(modes)[:2])
        return out

    def save(self, path: str | os.PathLike, *, provenance: dict[str, Any] | None = None,
             extra_metadata: dict[str, Any] | None = None) -> Path:
        """Write the model file (``amb_ident.model_file``): plant, B_w, C_w, W_r and metadata."""
        from amb_ident.model_file import save_model

        hsv = [float(h) if math.isfinite(h) else None for h in self.hsv[:40]]
        prov = {
            "source": "closed-loop identification: high-order ARX (eq. 2.7-2.8), balanced truncation, "
                      "FRD (eq. 2.10-2.12), W_r (eq. 2.13-2.14), tip fit (eq. 2.22-2.24)",
            "tool": "amb_ident.pipeline.identify",
            "settings": self.settings.to_mapping(),
            "records": dict(self.record_samples),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        prov.update(provenance or {})
        meta = {
            "hoarx_order": self.arx.order,
            "reduced_order": int(self.reduced.nstates),
            "samples": int(sum(self.record_samples.values())),
            "arx_samples": self.arx_samples,
            "unstable_poles_per_s": [float(v.real) for v in self.unstable_poles],
            "hankel_singular_values": hsv,
            "max_error_vs_frd": _finite_or_none(self.max_error()),
            "tip_method": None if self.tip is None else self.tip.method,
        }
        meta.update(extra_metadata or {})
        return save_model(path, self.reduced,
                          tip_input=None if self.tip is None else self.tip.Bw,
                          tip_output=None if self.tip is None else self.tip.Cw,
                          error_bound=self.W_r, provenance=prov, extra_metadata=meta)


def _finite_or_none(v: float):
    return float(v) if math.isfinite(v) else None


def _distinct(freqs: np.ndarray, rel: float = 0.02) -> list[float]:
    """One frequency per cluster (the V and W copies of a mode), in order."""
    out: list[float] = []
    for f in sorted(freqs):
        if not out or f > out[-1] * (1 + rel):
            out.append(float(f))
    return out


# --------------------------------------------------------------------------------------------
# identify


def _high_order_error(reference, arx: HoarxModel, high: control.StateSpace, removed: np.ndarray,
                      freqs: np.ndarray) -> np.ndarray:
    """Eq. 2.13 of the high-order model (polynomial evaluation unless poles were reflected)."""
    if removed.size:
        return multiplicative_error(reference, high, freqs)
    H = reference if isinstance(reference, np.ndarray) else frequency_response(reference, freqs)
    return _mult_err_arrays(np.asarray(H, dtype=complex), arx_frequency_response(arx, freqs))


def _mult_err_arrays(H: np.ndarray, Pm: np.ndarray) -> np.ndarray:
    """Largest singular value of ``Pm^{-1} (H - Pm)`` per frequency (eq. 2.13 on arrays)."""
    return np.linalg.svd(np.linalg.solve(Pm, H - Pm), compute_uv=False)[:, 0]


def _check_records(records: Sequence[ExcitationRecord]) -> float:
    if not isinstance(records, (list, tuple)) or not records:
        raise IdentificationError("records: need a non-empty list of ExcitationRecord")
    Ts = None
    for rec in records:
        if not isinstance(rec, ExcitationRecord):
            raise IdentificationError(f"records: expected ExcitationRecord entries, got {type(rec).__name__}")
        rec.validate()
        if Ts is None:
            Ts = float(rec.Ts)
        elif not math.isclose(rec.Ts, Ts, rel_tol=1e-9):
            raise IdentificationError(f"record {rec.name!r}: Ts = {rec.Ts} differs from {Ts}")
    if not any(rec.kind in ARX_SIGNALS for rec in records):
        raise IdentificationError("records: at least one broadband record (prbs or noise) is needed for "
                                  "the high-order ARX of eq. 2.7")
    return float(Ts)


def fit_high_order(records: Sequence[ExcitationRecord], settings: IdentificationSettings,
                   order: int | None = None, n_samples: int | None = None,
                   progress: Progress = _no_progress) -> tuple[HoarxModel, Prefilter | None, control.StateSpace,
                                                               np.ndarray]:
    """Step 1 of ``identify``: prefilter, high-order ARX, realization, spurious unstable poles reflected.

    ``order`` overrides ``hoarx_order``; ``n_samples`` keeps only the first samples of each
    broadband record (the data-length study). Returns ``(arx, prefilter, realization, reflected
    poles)``.
    """
    arx_recs = [r for r in records if r.kind in ARX_SIGNALS]
    Ts = float(arx_recs[0].Ts)
    ys = [np.asarray(r.y, float)[:n_samples] for r in arx_recs]
    us = [np.asarray(r.u, float)[:n_samples] for r in arx_recs]
    pre = None
    if settings.prefilter:
        progress("prefilter", 0.0)
        pre = slow_mode_prefilter(ys, us, Ts, settings)
        if pre is not None:
            if min(y.shape[0] for y in ys) - pre.discard <= 2 * (order or settings.hoarx_order):
                pre = None
            else:
                ys = [pre.apply(y) for y in ys]
                us = [pre.apply(u) for u in us]
        progress("prefilter", 1.0)
    progress("hoarx", 0.0)
    try:
        arx = fit_hoarx(ys, us, Ts, order=order or settings.hoarx_order, input_delay=settings.input_delay)
    except AmbIdentError as exc:
        raise IdentificationError(f"high-order ARX (eq. 2.7): {exc}") from exc
    progress("hoarx", 1.0)
    high, removed = reflect_spurious_unstable(arx.realization(), settings.unstable_limit_hz,
                                              settings.unstable_min_rate)
    return arx, pre, high, removed


def reduce_model(high: control.StateSpace, settings: IdentificationSettings, order: int | None = None
                 ) -> tuple[control.StateSpace, np.ndarray | None]:
    """Step 2 of ``identify``: the reduced model (and the weighted Hankel singular values)."""
    order = settings.reduced_order if order is None else order
    if settings.reduction == "plain":
        try:
            return balanced_truncation(high, order), None
        except AmbIdentError as exc:
            raise IdentificationError(f"balanced truncation: {exc}") from exc
    return weighted_balanced_truncation(high, order, reduction_weight(settings, float(high.dt)))


def identify(records: Sequence[ExcitationRecord], settings: IdentificationSettings | None = None,
             progress: Progress | None = None) -> IdentificationResult:
    """The identification pipeline of sec. 2.3-2.4 (see the module docstring) on closed-loop records.

    ``progress(stage, fraction)`` is called as each stage starts (0.0) and ends (1.0); stages:
    prefilter, hoarx, hankel, reduction, frd, error_bound, tip.
    """
    settings = IdentificationSettings() if settings is None else settings
    progress = progress or _no_progress
    Ts = _check_records(records)
    settings.validate(Ts)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()

    arx, pre, high, removed = fit_high_order(records, settings, progress=progress)
    timings["hoarx"] = time.perf_counter() - t0

    t = time.perf_counter()
    progress("hankel", 0.0)
    hsv = hankel_singular_values(high)
    progress("hankel", 1.0)
    progress("reduction", 0.0)
    reduced, whsv = reduce_model(high, settings)
    progress("reduction", 1.0)
    timings["reduction"] = time.perf_counter() - t

    frd = H_yu = freqs = err = err_high = W_r = wr_fit = None
    ms = [r for r in records if r.kind == "multisine"]
    if ms:
        t = time.perf_counter()
        progress("frd", 0.0)
        try:
            frd, H_yu = multisine_frd(ms, settings.frequency_band_hz)
        except AmbIdentError as exc:
            raise IdentificationError(f"frequency response (eq. 2.10-2.12): {exc}") from exc
        freqs = frd.freqs_hz
        err = multiplicative_error(H_yu, reduced, freqs)
        err_high = _high_order_error(H_yu, arx, high, removed, freqs)
        progress("frd", 1.0)
        progress("error_bound", 0.0)
        f_fit, e_fit = bound_data(freqs, err, Ts)
        try:
            W_r, wr_fit = fit_error_bound_details(f_fit, e_fit, Ts, n_real=settings.wr_n_real,
                                                  n_resonant=settings.wr_n_resonant,
                                                  underbound_penalty=settings.wr_underbound_penalty)
        except AmbIdentError as exc:
            raise IdentificationError(f"W_r fit (eq. 2.14): {exc}") from exc
        progress("error_bound", 1.0)
        timings["frd_and_error_bound"] = time.perf_counter() - t

    tip = None
    hammers = [r for r in records if r.kind == "hammer"]
    if hammers:
        t = time.perf_counter()
        progress("tip", 0.0)
        try:
            tip = fit_tip(reduced, hammers, settings.tip_band_hz)
        except AmbIdentError as exc:
            raise IdentificationError(f"tip dynamics (eq. 2.22-2.24): {exc}") from exc
        progress("tip", 1.0)
        timings["tip"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    return IdentificationResult(
        settings=settings, arx=arx, prefilter=pre, high_order=high, hsv=hsv, weighted_hsv=whsv,
        removed_unstable=removed, reduced=reduced, frd=frd, H_yu=H_yu, frd_freqs_hz=freqs,
        error_frd=err, error_frd_high=err_high, W_r=W_r, wr_fit=wr_fit, tip=tip,
        arx_samples=arx.n_samples,
        record_samples={(r.name or f"{r.kind}_{i}"): r.n_samples for i, r in enumerate(records)},
        timings_s=timings)


# --------------------------------------------------------------------------------------------
# studies (figs. 2.5, 2.6, 2.8)


@dataclass(frozen=True, eq=False)
class OrderLengthStudy:
    """Largest multiplicative error (eq. 2.13) over ``band_hz`` against ``reference``.

    ``lengths``/``length_error``: broadband samples per record and the high-order model's error
    (fig. 2.5); ``orders``/``order_error``: ARX orders (fig. 2.6); ``reduced_orders``/
    ``reduced_error``: reduced orders of the full-data model (fig. 2.8). ``curves`` holds the
    error over ``freqs_hz`` for each point, keyed ``("length", n)``, ``("order", N)``,
    ``("reduced", r)``.
    """

    freqs_hz: np.ndarray
    band_hz: tuple[float, float]
    lengths: tuple[int, ...]
    length_error: tuple[float, ...]
    orders: tuple[int, ...]
    order_error: tuple[float, ...]
    reduced_orders: tuple[int, ...]
    reduced_error: tuple[float, ...]
    curves: dict[tuple[str, int], np.ndarray]

    def to_mapping(self) -> dict[str, Any]:
        return {"band_hz": list(self.band_hz),
                "length": dict(zip(map(str, self.lengths), self.length_error)),
                "order": dict(zip(map(str, self.orders), self.order_error)),
                "reduced_order": dict(zip(map(str, self.reduced_orders), self.reduced_error))}


def order_and_length_study(records: Sequence[ExcitationRecord], settings: IdentificationSettings | None = None,
                           *, lengths: Sequence[int] | None = None, orders: Sequence[int] | None = None,
                           reduced_orders: Sequence[int] | None = None, reference=None,
                           freqs_hz=None, progress: Progress | None = None) -> OrderLengthStudy:
    """Error against data length, ARX order and reduced order (figs. 2.5, 2.6, 2.8); costly.

    ``reference`` is what the models are compared with: by default the open-loop FRD of the
    multisine records (as in the dissertation); a response array (nf, 4, 4) on ``freqs_hz`` (e.g.
    ``IdentificationResult.H_yu``); or any discrete LTI system (e.g. the rig's true linearization
    in a benchmark) evaluated on ``freqs_hz`` (default: a grid over ``error_band_hz``). Each point
    is a full refit (prefilter included).
    """
    settings = IdentificationSettings() if settings is None else settings
    progress = progress or _no_progress
    Ts = _check_records(records)
    settings.validate(Ts)
    band = settings.error_band_hz
    if reference is None:
        ms = [r for r in records if r.kind == "multisine"]
        if not ms:
            raise IdentificationError("order_and_length_study: without multisine records pass a reference system")
        frd, H = multisine_frd(ms, settings.frequency_band_hz)
        freqs = frd.freqs_hz
        ref = H
    elif isinstance(reference, np.ndarray):
        if freqs_hz is None:
            raise IdentificationError("order_and_length_study: a reference response array needs its freqs_hz")
        freqs = np.asarray(freqs_hz, float).ravel()
        ref = np.asarray(reference, dtype=complex)
        if ref.ndim != 3 or ref.shape[0] != freqs.size:
            raise IdentificationError(f"order_and_length_study: reference has shape {ref.shape}; expected "
                                      f"({freqs.size}, 4, 4) on freqs_hz")
    else:
        freqs = (np.asarray(freqs_hz, float) if freqs_hz is not None
                 else np.unique(np.r_[np.geomspace(band[0], band[1], 300), np.arange(300.0, band[1], 2.0)]))
        ref = frequency_response(reference, freqs)
    sel = (freqs >= band[0]) & (freqs <= band[1])
    n_arx = min(r.n_samples for r in records if r.kind in ARX_SIGNALS)
    lengths = tuple(int(n) for n in (lengths or [n_arx // 4, n_arx // 2, 3 * n_arx // 4, n_arx]))
    orders = tuple(int(o) for o in (orders or [20, 40, 80, 120]))
    reduced_orders = tuple(int(o) for o in (reduced_orders or [16, 20, 24, 28, 32, 36, 40]))
    curves: dict[tuple[str, int], np.ndarray] = {}
    total = len(lengths) + len(orders) + 1
    done = 0

    def err_of(sys):
        e = multiplicative_error(ref, sys, freqs)
        return e, float(np.max(e[sel]))

    def err_high(arx, high, removed):
        e = _high_order_error(ref, arx, high, removed, freqs)
        return e, float(np.max(e[sel]))

    length_error = []
    for n in lengths:
        arx, _, high, removed = fit_high_order(records, settings, n_samples=n)
        e, m = err_high(arx, high, removed)
        curves[("length", n)] = e
        length_error.append(m)
        done += 1
        progress("study", done / total)
    order_error = []
    full_high = None
    for o in orders:
        arx, _, high, removed = fit_high_order(records, settings, order=o)
        if o == settings.hoarx_order:
            full_high = high
        e, m = err_high(arx, high, removed)
        curves[("order", o)] = e
        order_error.append(m)
        done += 1
        progress("study", done / total)
    if full_high is None:
        _, _, full_high, _ = fit_high_order(records, settings)
    reduced_error = []
    for ro in reduced_orders:
        red, _ = reduce_model(full_high, settings, ro)
        e, m = err_of(red)
        curves[("reduced", ro)] = e
        reduced_error.append(m)
    progress("study", 1.0)
    return OrderLengthStudy(freqs, tuple(band), lengths, tuple(length_error), orders, tuple(order_error),
                            reduced_orders, tuple(reduced_error), curves)


# --------------------------------------------------------------------------------------------
# offline experiments


def simulate_identification_experiments(rig, controller, seed: int = 0, plan: ExperimentPlan | None = None,
                                        *, feedback: control.StateSpace | None = None,
                                        progress: Progress | None = None) -> list[ExcitationRecord]:
    """Run a plan's experiments on the simulated rig in closed loop and return its records.

    ``rig`` is an ``amb_driver.rig.Rig``; ``controller`` the stabilizer object the node runs (e.g.
    ``LQGiController``), stepped by ``amb_driver.closed_loop.simulate_closed_loop`` on one
    ``Simulator(rig, seed)``: it levitates for ``plan.settle_s``, then takes the plan's records in
    order with ``plan.gap_s`` between them. The excitation of each record is the plan's generator
    read from the record's first sample (what the recorder node publishes); a hammer record's hits
    are applied with ``Simulator.set_tip_force`` sample by sample. ``feedback`` is the
    stabilizer's ``K(z)`` (``LQGiDesign.feedback_controller()``), stored in the hammer records for
    the closed-loop tip fit. Raises ``IdentificationError`` if the rotor touches down.
    """
    from amb_driver.closed_loop import simulate_closed_loop
    from amb_driver.simulator import Simulator

    plan = default_plan() if plan is None else plan
    progress = progress or _no_progress
    planned = plan.expanded(seed)
    sim = Simulator(rig, seed=seed)
    Ts = float(sim.Ts)
    if not math.isclose(Ts, plan.Ts, rel_tol=1e-9):
        raise IdentificationError(f"plan.Ts = {plan.Ts} differs from the rig's sample time {Ts}")
    if hasattr(controller, "reset"):
        controller.reset()
    settle = int(round(plan.settle_s / Ts))
    gap = int(round(plan.gap_s / Ts))
    if settle:
        simulate_closed_loop(sim, controller, settle)
    records: list[ExcitationRecord] = []
    total = sum(p.n_samples for p in planned)
    done = 0
    for i, p in enumerate(planned):
        if i and gap:
            simulate_closed_loop(sim, controller, gap)
        progress(f"experiment {p.name}", done / total)
        n = p.n_samples
        x = reference_block(p.excitation(), n)
        k0 = sim.k
        if p.signal != "hammer":
            run = simulate_closed_loop(sim, controller, n, reference=lambda k: x[k - k0])
            parts = [run]
            w = np.zeros((n, 2))
        else:
            hammer = p.hammer()
            w = hammer.block(n)
            parts = []
            j = 0
            for s in hammer.hit_samples(n):
                if s > j:
                    parts.append(simulate_closed_loop(sim, controller, s - j))
                for m in range(min(hammer.pulse.size, n - s)):
                    sim.set_tip_force(w[s + m])
                    parts.append(simulate_closed_loop(sim, controller, 1))
                sim.set_tip_force(np.zeros(2))
                j = s + min(hammer.pulse.size, n - s)
            if j < n:
                parts.append(simulate_closed_loop(sim, controller, n - j))
        y = np.vstack([r.positions for r in parts])
        u = np.vstack([r.currents for r in parts])
        tip = np.vstack([r.tip for r in parts])
        if any(r.touchdown for r in parts) or sim.touchdown:
            raise IdentificationError(f"experiment {p.name}: the rotor touched down (max |y| "
                                      f"{np.max(np.abs(y)) * 1e6:.0f} um); lower its amplitude")
        records.append(ExcitationRecord(
            kind=p.signal, y=y, u=u, x=x, Ts=Ts, r=np.zeros((n, 4)), tip=tip, tip_force=w,
            channels=p.channels, period=p.period, discard_periods=p.discard_periods,
            freqs_hz=p.frequencies_hz, controller=feedback if p.signal == "hammer" else None,
            name=p.name, first_sample=k0))
        done += n
    progress("experiments", 1.0)
    return records
