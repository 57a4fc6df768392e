"""The adaptive internal model of ch. 6: cascaded notches whose frequencies move every sample, on the
band-limited inversion filter F of eq. 6.5, with the frequencies from the lattice estimator on the
disturbance observer's residual (``amb_control.frequency_estimation``), from the encoder, or fixed.

The loop is the plug-in loop of ch. 3 (``amb_control.internal_model``): ``v = X (e + z^-m v)``,
``c = F v``. Its internal model ``D = X / (1 - z^-m X)`` has infinite gain where ``z^-m X = 1``; with
``z^-m X = L`` and ``L = 1 - H_L`` (eq. 6.2) that is where the notches ``H_L`` of eq. 6.1 are zero,
at the frequencies w_i, whatever they are: no period N, so they may move.

**The look-ahead.** ``X = z^m L`` must be strictly proper here (the add-on answers sample k+1 from
data up to k), so L needs relative degree m + 1. Eq. 6.3 prints L for one notch, relative degree
one, and calls it H_L; for several notches the product it prints is not ``1 - prod N_i / D_i``.
This module builds L exactly for any m: each notch ``N_i / D_i`` is replaced by
``H~_i = N_i Q_i / D_i``, with ``Q_i`` the first m + 1 terms of the series ``D_i / N_i``, so that
``H~_i = 1 + z^-(m+1) S_i``, ``S_i = (a_i + b_i z^-1) / D_i``; the zeros of N_i (the notch at w_i)
stay, and ``L = 1 - prod H~_i`` has relative degree m + 1 by construction. For m = 0 and one notch
this is eq. 6.1-6.3 exactly. With ``U_j = sin((j + 1) w) / sin w`` the series is
``q_j = U_j - 2 rho cos w U_(j-1) + rho^2 U_(j-2)`` (U_j = 0 for j < 0), and ``a = -q_(m+1)``, ``b = q_m - d_(m+2)``
(d the coefficients of D), so a frequency update costs a few sines. Off the notches Q changes |L| by
less than 10 % at this rig's m = 10 (docs/architecture.md, "Adaptive internal model").

**Moving frequencies.** Each S_i runs as a coupled-form section, ``x+ = rho R(w) x + [y; 0]``, whose
state matrix is a rotation scaled by rho for every w: a frequency change moves only the output
map, never the state, and the state's norm contracts by rho per sample along any frequency path
(no transient from the update itself). Section i's input is what notches 1..i-1 made of the
signal; its output enters m + 1 samples later, from a ring.

**Frozen-frequency stability** (eq. 6.4, with the look-ahead m of this loop):
``sup_w |L(w)| sigma_max(z^-m I - G F)(w) < 1`` for every set of frequencies the estimator may
report, checked on a grid over the band (``frozen_condition``).

Plain numpy; no rclpy, python-control only in the analysis helpers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from amb_control.addon_runtime import InversionStage, deliver, tracking_error
from amb_control.errors import DesignError, DesignParamsFieldError
from amb_control.frequency_estimation import CascadedNotches, DisturbanceObserver, EstimatorSettings, HighPass
from amb_driver.framework import records

if TYPE_CHECKING:
    import control

    from amb_control.internal_model import InternalModel

TWO_PI = 2.0 * math.pi
SOURCES = ("estimate", "encoder", "fixed")
#: The residual is high-passed at this fraction of band_low_hz before the estimators
#: (``frequency_estimation.HighPass``): its DC and drift would pull a notch to the band's end.
RESIDUAL_HIGHPASS = 0.5
MAX_FREQUENCIES = 3


def notch_radius(width_hz: float, fs: float) -> float:
    """rho of eq. 6.1 for a notch of -3 dB width ``width_hz``: its poles' distance to the unit circle
    is half the width in rad/sample (``1 - rho = pi width / fs``)."""
    return 1.0 - math.pi * width_hz / fs


def lookahead_section(w: float, rho: float, m: int) -> tuple[float, float]:
    """(a, b) of ``S = (a + b z^-1) / D`` for the notch at w rad/sample (module docstring)."""
    inv = 1.0 / math.sin(w)
    k = 2.0 * rho * math.cos(w)
    r2 = rho * rho
    # U_(m-2) .. U_(m+1), U_j = sin((j + 1) w) / sin w and 0 for j < 0 (the series of 1 / N)
    u0, u1, u2, u3 = (math.sin((j + 1) * w) * inv if j >= 0 else 0.0 for j in (m - 2, m - 1, m, m + 1))
    q_m = u2 - k * u1 + r2 * u0
    q_m1 = u3 - k * u2 + r2 * u1
    return -q_m1, q_m - (r2 if m == 0 else 0.0)   # b = q_m - d_(m+2); d_2 = rho^2


def peak_response(freqs_hz, notch_hz: Sequence[float], rho: float, m: int, fs: float) -> np.ndarray:
    """``L(e^{jw})`` (complex) of the look-ahead notches at ``notch_hz``, frozen."""
    z = np.exp(2j * math.pi * np.asarray(freqs_hz, float) / fs)
    zi = 1.0 / z
    H = np.ones_like(z)
    for f in notch_hz:
        w = TWO_PI * f / fs
        a, b = lookahead_section(w, rho, m)
        D = 1.0 - 2.0 * rho * math.cos(w) * zi + rho * rho * zi * zi
        H = H * (1.0 + zi ** (m + 1) * (a + b * zi) / D)
    return 1.0 - H


def frozen_internal_model(notch_hz: Sequence[float], rho: float, m: int, Ts: float) -> InternalModel:
    """The internal model with the frequencies held, as the ch. 3 analysis takes it: ``X = z^-1 X0``
    with ``X0 = z^(m+1) L`` biproper (so ``z^-m X = L``)."""
    import control

    from amb_control.internal_model import InternalModel

    num, den = np.array([1.0]), np.array([1.0])
    for f in notch_hz:
        w = TWO_PI * f * Ts
        a, b = lookahead_section(w, rho, m)
        D = np.array([1.0, -2.0 * rho * math.cos(w), rho * rho])
        H_num = np.concatenate([D, np.zeros(m + 1)])
        H_num[m + 1:m + 3] += (a, b)          # D + z^-(m+1) (a + b z^-1)
        num, den = np.convolve(num, H_num), np.convolve(den, D)
    L_num = np.concatenate([den, np.zeros(len(num) - len(den))]) - num   # first m+1 coefficients 0
    X0_num = L_num[m + 1:]
    size = max(len(X0_num), len(den))   # polynomials in z^-1 as tf's descending powers of z
    x0 = control.ss(control.tf(np.pad(X0_num, (0, size - len(X0_num))), np.pad(den, (0, size - len(den))), Ts))
    return InternalModel("adaptive_im", m, 1, x0, {"targets_hz": [float(f) for f in notch_hz], "rho": rho})


# ---------------------------------------------------------------------------------------------
# the frozen-frequency condition (eq. 6.4)


@dataclass(frozen=True)
class FrozenCondition:
    """Eq. 6.4 over a band: the largest ``|L| sigma_max(z^-m I - G F)`` over every frozen set of
    frequencies on the grid, and the set where it is largest."""

    norm: float
    worst_hz: tuple[float, ...]
    band_hz: tuple[float, float]

    @property
    def holds(self) -> bool:
        return self.norm < 1.0


def frozen_condition(freqs_hz: np.ndarray, sigma: np.ndarray, band_hz: tuple[float, float], width_hz: float,
                     count: int, m: int, fs: float, step_hz: float = 5.0) -> FrozenCondition:
    """Eq. 6.4 for ``count`` notches of ``width_hz`` anywhere in ``band_hz`` (on a ``step_hz`` grid,
    the band's ends included; all pairs for two notches, coinciding ones included), with
    ``sigma = sigma_max(z^-m I - G F)`` on the grid ``freqs_hz``."""
    lo, hi = band_hz
    rho = notch_radius(width_hz, fs)
    nodes = np.unique(np.r_[np.arange(lo, hi, step_hz), hi])
    if count == 1:
        sets = [(f,) for f in nodes]
    elif count == 2:
        sets = [(f1, f2) for i, f1 in enumerate(nodes) for f2 in nodes[i:]]
    else:
        coarse = np.unique(np.r_[np.arange(lo, hi, 4 * step_hz), hi])
        sets = [tuple(s) for s in np.array(np.meshgrid(*[coarse] * count)).reshape(count, -1).T
                if np.all(np.diff(s) >= 0)]
    worst, worst_set = -1.0, sets[0]
    for s in sets:
        v = float(np.max(np.abs(peak_response(freqs_hz, s, rho, m, fs)) * sigma))
        if v > worst:
            worst, worst_set = v, s
    return FrozenCondition(worst, tuple(float(f) for f in worst_set), (float(lo), float(hi)))


def covered_band(freqs_hz: np.ndarray, sigma: np.ndarray, band_hz: tuple[float, float], width_hz: float,
                 count: int, m: int, fs: float, step_hz: float = 5.0) -> tuple[float, float] | None:
    """The widest band inside ``band_hz``, shrunk from both ends by ``step_hz``, over which eq. 6.4
    holds (``frozen_condition``); None if not even a single grid point does."""
    lo, hi = band_hz
    while hi - lo >= 0:
        cond = frozen_condition(freqs_hz, sigma, (lo, hi), width_hz, count, m, fs, step_hz)
        if cond.holds:
            return (lo, hi)
        # drop the end the worst set sits nearer to
        mid = 0.5 * (lo + hi)
        if np.mean(cond.worst_hz) < mid:
            lo += step_hz
        else:
            hi -= step_hz
    return None


# ---------------------------------------------------------------------------------------------
# the settings and the runtime


def frequency_tuple(text: str | Sequence[float], name: str) -> tuple[float, ...]:
    """``"250,100"`` to (250.0, 100.0); ``DesignError`` naming ``name``."""
    try:
        values = tuple(float(v) for v in (str(text).split(",") if isinstance(text, str) else text)
                       if str(v).strip())
    except ValueError:
        values = ()
    if not values or any(not math.isfinite(v) or v <= 0 for v in values):
        raise DesignError(f"{name}: got {text!r}; accepted: positive frequencies in Hz separated by commas")
    return values


def harmonic_tuple(text: str | Sequence[int], name: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in (str(text).split(",") if isinstance(text, str) else text) if str(v).strip())
    except ValueError:
        values = ()
    if not values or any(v < 0 for v in values):
        raise DesignError(f"{name}: got {text!r}; accepted: integers >= 0 separated by commas (h times the "
                          "spin; 0: that frequency from initial_hz)")
    return values


@dataclass(frozen=True, kw_only=True)
class AdaptiveImSettings(records.CheckedRecord):
    """One setting of the adaptive internal model (the add-on node's ``adaptive_im.*``).

    Attributes:
        frequency_source: ``estimate`` (the lattice on the observer's residual; no encoder),
            ``encoder`` (h_i times the encoder's spin, the dissertation's comparison; h_i = 0 takes
            the injection's reference frequency where the rig gives one, else initial_hz[i]) or
            ``fixed`` (initial_hz).
        frequencies: p, the number of notches (and of estimators).
        initial_hz: where the estimators start, or the fixed frequencies (p values).
        encoder_harmonics: h_i per notch for ``encoder``.
        width_hz: the internal model's notch width (rho of eq. 6.1): wider tolerates more
            estimation error, narrower disturbs less of the spectrum (sec. 6.2.1).
        band_low_hz, band_high_hz: the band the frequencies are held in; eq. 6.4 must hold over it.
        forgetting, estimator_bandwidth_hz: the estimator's lambda and notch width.
    """

    record_error = DesignParamsFieldError

    frequency_source: str = records.choice(*SOURCES, default="estimate")
    frequencies: int = records.number(1, MAX_FREQUENCIES, default=1)
    initial_hz: tuple[float, ...] = records.numbers(0.0, 5000.0, min_len=1, max_len=MAX_FREQUENCIES,
                                                    unit="Hz", default=(100.0,))
    encoder_harmonics: tuple[float, ...] = records.numbers(0, 20, min_len=1, max_len=MAX_FREQUENCIES,
                                                           default=(1,))
    width_hz: float = records.number(0.5, 200.0, unit="Hz", default=10.0)
    band_low_hz: float = records.number(1.0, 5000.0, unit="Hz", default=30.0)
    band_high_hz: float = records.number(1.0, 5000.0, unit="Hz", default=300.0)
    forgetting: float = records.number(0.9, 0.99999, default=0.999)
    estimator_bandwidth_hz: float = records.number(0.5, 500.0, unit="Hz", default=20.0)

    def _check(self) -> None:
        if not self.band_low_hz < self.band_high_hz:
            raise DesignParamsFieldError("band_high_hz", f"{self.band_high_hz!r} must exceed band_low_hz = "
                                         f"{self.band_low_hz!r}")
        for name in ("initial_hz", "encoder_harmonics"):
            if len(getattr(self, name)) != self.frequencies:
                raise DesignParamsFieldError(name, f"{len(getattr(self, name))} values for frequencies = "
                                             f"{self.frequencies}; accepted: one per notch")

    def estimator(self) -> EstimatorSettings:
        return EstimatorSettings(forgetting=self.forgetting, notch_bandwidth_hz=self.estimator_bandwidth_hz,
                                 band_low_hz=self.band_low_hz, band_high_hz=self.band_high_hz)


class AdaptiveInternalModel:
    """The add-on of ch. 6 one sample per ``step`` (module docstring): runtime protocol of
    ``amb_control.addons.plugin.AddonRuntime``. With ``frequency_source = estimate`` it reads
    ``sample.currents`` (u_k, for the observer) and never the encoder.

    ``frequencies_hz`` are the notches' frequencies for the next sample; ``std_hz`` the estimates'
    standard deviations (zeros unless estimated)."""

    def __init__(self, F: control.StateSpace, preview: int, observer: DisturbanceObserver | None,
                 settings: AdaptiveImSettings, Ts: float) -> None:
        self._F = InversionStage(F)
        p = self._F.p
        if settings.frequency_source == "estimate" and observer is None:
            raise DesignError("frequency_source = estimate needs the disturbance observer")
        self.kind = "adaptive_im"
        self.settings = settings
        self.Ts = Ts
        self.fs = fs = 1.0 / Ts
        self.preview = m = preview
        self._rho = notch_radius(settings.width_hz, fs)
        n = settings.frequencies
        self._n, self._p = n, p
        self._v = np.zeros((m + 1, p))          # v_{k-m} .. v_k, ring by k mod (m+1)
        self._x = np.zeros((n, 2, p))           # coupled-form state per notch, per axis
        self._tau = np.zeros((n, m + 1, p))     # tau_i(k-m) .. tau_i(k), ring by k mod (m+1)
        self._A = np.zeros((n, 2, 2))
        self._C = np.zeros((n, 1, 2))
        self._a = np.zeros((n, 1))
        self._inputs = np.zeros((n, p))        # each section's input y_(i-1)(k)
        self._t = np.zeros((n, 1, p))
        self._xn = np.zeros((n, 2, p))
        self._y = np.zeros(p)
        self._e = np.zeros(p)
        self._observer = observer
        self._estimator = (CascadedNotches(settings.estimator(), fs, p, n, settings.initial_hz)
                           if settings.frequency_source == "estimate" else None)
        self._highpass = HighPass(RESIDUAL_HIGHPASS * settings.band_low_hz, fs, p)
        self.frequencies_hz = np.array(settings.initial_hz, float)
        self._set_hz = np.full(n, np.nan)
        self.k = 0
        self.skipped_samples = 0   # samples whose u_k was not finite: the estimates held
        self._apply_frequencies()

    @property
    def std_hz(self) -> np.ndarray:
        return self._estimator.std_hz if self._estimator is not None else np.zeros(self._n)

    def estimates(self) -> dict[str, np.ndarray]:
        """What the add-on node publishes of this model (``ESTIMATES_TOPIC``, diagnostics)."""
        return {"frequency_hz": self.frequencies_hz, "std_hz": self.std_hz}

    def reset(self) -> None:
        for a in (self._v, self._x, self._tau):
            a[:] = 0.0
        self._F.reset()
        if self._observer is not None:
            self._observer.reset()
        if self._estimator is not None:
            self._estimator.reset()
        self._highpass.reset()
        self.frequencies_hz[:] = self.settings.initial_hz
        self.k = 0
        self._apply_frequencies()

    def _apply_frequencies(self) -> None:
        """The sections' coefficients for ``frequencies_hz``, clamped to the band (state untouched)."""
        s = self.settings
        rho, m = self._rho, self.preview
        A, C, a_ = self._A, self._C, self._a
        for i, f in enumerate(self.frequencies_hz.tolist()):
            f = min(max(f, s.band_low_hz), s.band_high_hz)
            if f == self._set_hz[i]:
                continue
            self._set_hz[i] = f
            w = TWO_PI * f * self.Ts
            c, sn = math.cos(w), math.sin(w)
            a, b = lookahead_section(w, rho, m)
            # S = a + (beta1 z + beta0) / (z^2 - 2 rho c z + rho^2) on x+ = rho R(w) x + [u; 0]
            beta1, beta0 = b + 2.0 * a * rho * c, -a * rho * rho
            A[i, 0, 0] = A[i, 1, 1] = rho * c
            A[i, 0, 1] = -rho * sn
            A[i, 1, 0] = rho * sn
            C[i, 0, 0] = beta1
            C[i, 0, 1] = (beta0 + beta1 * rho * c) / (rho * sn)
            a_[i, 0] = a

    def _source_frequencies(self, y, sample) -> None:
        s = self.settings
        if s.frequency_source == "estimate":
            u = sample.currents
            if not np.all(np.isfinite(u)):
                self.skipped_samples += 1   # a bad u_k from the wire would poison the observer for good
                return
            r = self._observer.step(y, u)
            self.frequencies_hz[:] = self._estimator.step(self._highpass.step(r.tolist()))
        elif s.frequency_source == "encoder":
            spin = float(sample.spin_hz)
            reference = getattr(sample, "injection_hz", math.nan)
            for i, h in enumerate(s.encoder_harmonics):
                if h >= 1:
                    self.frequencies_hz[i] = h * spin
                elif math.isfinite(reference) and reference > 0:
                    self.frequencies_hz[i] = reference
                else:
                    self.frequencies_hz[i] = s.initial_hz[i]

    def step(self, y, r=None, out: np.ndarray | None = None, sample=None) -> np.ndarray:
        """Take ``y_k``, ``r_k`` (m) and ``sample`` (u_k for the estimator, the spin for the encoder
        source); return ``c_{k+1}`` (m)."""
        k, m = self.k, self.preview
        e = tracking_error(y, r, self._e)
        if self.settings.frequency_source != "fixed":
            self._source_frequencies(y, sample)
            self._apply_frequencies()
        ring = self._v
        w = self._y
        np.add(e, ring[(k - m) % (m + 1)], out=w)             # s_k = e_k + v_{k-m}
        # Section i's input is y_(i-1)(k) = s_k + sum_(j<i) tau_j(k-m-1), all known now: the delayed
        # terms sit in the rings' slot k mod (m+1), which tau_i(k) then takes over.
        now = k % (m + 1)
        Y = self._inputs
        Y[0] = w
        for i in range(1, self._n):
            np.add(Y[i - 1], self._tau[i - 1, now], out=Y[i])
        T = self._t
        np.matmul(self._C, self._x, out=T)                     # tau_i(k) = C_i x_i + a_i y_(i-1)
        T[:, 0] += self._a * Y
        self._tau[:, now] = T[:, 0]
        np.matmul(self._A, self._x, out=self._xn)              # x_i+ = rho R(w_i) x_i + [y_(i-1); 0]
        self._xn[:, 0] += Y
        self._x, self._xn = self._xn, self._x
        v_next = ring[(k + 1) % (m + 1)]
        np.sum(T[:, 0], axis=0, out=v_next)
        np.negative(v_next, out=v_next)                        # v_{k+1} = (L s)(k+m+1) = -sum tau_i(k)
        self.k = k + 1
        return deliver(self._F.step(v_next), out)


# ---------------------------------------------------------------------------------------------
# the band-limited inversion filter (eq. 6.5)


@dataclass(frozen=True, kw_only=True)
class BandInversionSettings(records.CheckedRecord):
    """The weights of eq. 6.5's model matching (``amb_control.inversion.model_matching_plant``).

    Attributes:
        low_hz, high_hz: the band-pass W on the matching error (second-order Butterworth): F
            inverts G there. It reaches past the band the frequencies may take, since a notch at
            the band's end still has |L| ~ 1/2 a width beyond it.
        alpha: the constant weight on F (as in eq. 3.5).
        rolloff_hz, rolloff_gain: a second-order high-pass on F from rolloff_hz, rising to
            rolloff_gain: F ~ 0 above the band (eq. 6.5) instead of inverting G to Nyquist.
        floor: the unweighted disturbance beside W (keeps SB10DD's rank condition and F small
            where W is).
        preview, max_preview, preview_step: the look-ahead m tried, as in ch. 3.
    """

    record_error = DesignParamsFieldError

    low_hz: float = records.number(0.1, 5000.0, unit="Hz", default=10.0)
    high_hz: float = records.number(0.1, 5000.0, unit="Hz", default=450.0)
    alpha: float = records.number(1e-9, 1e3, default=1e-4)
    rolloff_hz: float = records.number(1.0, 5000.0, unit="Hz", default=2000.0)
    rolloff_gain: float = records.number(0.0, 1e3, default=3e-3)
    floor: float = records.number(1e-6, 10.0, default=0.1)
    preview: int = records.number(0, 200, unit="samples", default=10)
    max_preview: int = records.number(0, 400, unit="samples", default=30)
    preview_step: int = records.number(1, 100, unit="samples", default=2)

    def _check(self) -> None:
        if not self.low_hz < self.high_hz:
            raise DesignParamsFieldError("high_hz", f"{self.high_hz!r} must exceed low_hz = {self.low_hz!r}")
        if self.max_preview < self.preview:
            raise DesignParamsFieldError("max_preview", f"{self.max_preview!r} is below preview = {self.preview}")


def band_weights(settings: BandInversionSettings, Ts: float):
    """(W, W_u): the band-pass on the matching error and the weight on F, as SISO state spaces."""
    from amb_control.inversion import butterworth_weight, rolloff_weight

    fs = 1.0 / Ts
    if not settings.high_hz < 0.5 * fs or not settings.rolloff_hz < 0.5 * fs:
        raise DesignError(f"band inversion: high_hz {settings.high_hz:g} and rolloff_hz {settings.rolloff_hz:g} "
                          f"must lie below the Nyquist frequency {0.5 * fs:g} Hz")
    W = butterworth_weight([settings.low_hz, settings.high_hz], "bandpass", Ts)
    return W, rolloff_weight(settings.alpha, settings.rolloff_hz, settings.rolloff_gain, Ts)


def matching_error_sigma(G, F, preview: int, freqs_hz) -> np.ndarray:
    """``sigma_max(z^-m I - G F)`` on ``freqs_hz``: the factor of eq. 6.4 that does not move."""
    import control

    from amb_ident.error_bound import frequency_response

    f = np.asarray(freqs_hz, float)
    GF = frequency_response(control.series(F, G), f)
    z = np.exp(-2j * math.pi * f * float(G.dt) * preview)
    E = z[:, None, None] * np.eye(GF.shape[1])[None] - GF
    return np.linalg.svd(E, compute_uv=False)[:, 0]


def analysis_frequencies(Ts: float, step_hz: float = 0.5) -> np.ndarray:
    """The grid eq. 6.4 is checked on: every ``step_hz`` to Nyquist (the notches' peaks are ~ widths
    of several hertz, so half a hertz resolves them)."""
    return np.arange(step_hz, 0.5 / Ts, step_hz)
