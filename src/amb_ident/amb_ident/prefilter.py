"""The slow-mode prefilter of the high-order ARX: a decimated first ARX finds the slow stable modes
(the housing's), and every broadband record is filtered by ``F = E(q)/D(q)`` with D's roots at
them, so that the 120 lags of eq. 2.7 suffice again. One scalar filter on y and u leaves
G = A^{-1} B unchanged while the predictor of the filtered data loses the slow poles. Why it is
needed, with the figures, is in docs/architecture.md ("Identification: what the recipe needed")."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.signal

from amb_ident.errors import AmbIdentError
from amb_ident.hoarx import fit_hoarx
from amb_ident.reduction import balanced_truncation

if TYPE_CHECKING:
    from amb_ident.identification_settings import IdentificationSettings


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
