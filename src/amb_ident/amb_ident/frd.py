"""Non-parametric closed-loop frequency response from multisine experiments (eq. 2.9-2.12).

The open-loop plant is unstable, so its frequency response is measured inside the stabilized loop:
one experiment per reference channel ``m`` excites only ``r_m`` with a multisine (eq. 2.9), the
closed-loop responses from ``r_m`` to every plant input ``u_l`` and sensor ``y_l`` are estimated
from cross-spectra (eq. 2.10-2.11), and the open-loop response is the point-wise matrix quotient
``H_yu = H_yr H_ur^{-1}`` (eq. 2.12), which holds wherever the reference enters the loop as long
as it reaches the outputs only through ``u``.

The multisine frequencies lie on the DFT grid of one period (``f_k = b_k / (P Ts)``, integer bins
``b_k``), and the spectra are taken over whole periods only, so the excited bins carry no leakage;
noise uncorrelated with the reference averages out over the periods. ``multisine_frd`` takes
an identification run's multisine records (``ExcitationRecord``) and finds their lines from the
excitation itself (``excited_bins``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from amb_ident.errors import FrdError, IdentificationError

if TYPE_CHECKING:  # the excitation's generators import this module; a record type is only named here
    from amb_ident.excitation_record import ExcitationRecord

#: How far (in bins) a frequency may lie from the DFT grid and still count as on it.
GRID_TOL_BINS = 1e-6


@dataclass(frozen=True, eq=False)
class Multisine:
    """One period of the multisine of eq. 2.9 and the frequencies it actually excites.

    ``signal`` has ``n_samples`` entries ``r(t) = sum_k a_k sin(2 pi f_k t Ts + phi_k)``;
    ``freqs_hz`` are the requested frequencies snapped to the DFT grid ``b_k / (n_samples Ts)``,
    ``bins`` the integer bins ``b_k``. Repeat it (``np.tile``) for several periods.
    """

    signal: np.ndarray
    freqs_hz: np.ndarray
    bins: np.ndarray
    amplitudes: np.ndarray
    phases: np.ndarray
    Ts: float

    @property
    def n_samples(self) -> int:
        return int(self.signal.size)

    def periods(self, count: int) -> np.ndarray:
        """The signal repeated ``count`` whole periods (a steady-state excitation, no leakage)."""
        if not isinstance(count, (int, np.integer)) or count < 1:
            raise FrdError(f"count = {count!r}: must be a positive integer")
        return np.tile(self.signal, int(count))


def schroeder_phases(amplitudes: np.ndarray) -> np.ndarray:
    """Schroeder's low-crest-factor phases ``phi_k = -2 pi sum_{l<k} (k - l) a_l^2 / sum a^2``.

    For equal amplitudes this is the familiar ``phi_k = -pi k (k - 1) / K``; it keeps the peak
    of the multisine of eq. 2.9 low, so the loop stays in its linear range for a given power.
    """
    a = np.asarray(amplitudes, dtype=float).ravel()
    if a.size == 0:
        return a.copy()
    power = a**2 / np.sum(a**2)
    k = np.arange(1, a.size + 1)
    # sum_{l<k} (k - l) p_l for every k, by a cumulative sum of cumulative sums.
    c1 = np.concatenate([[0.0], np.cumsum(power)[:-1]])  # sum_{l<k} p_l
    c2 = np.concatenate([[0.0], np.cumsum(power * k)[:-1]])  # sum_{l<k} l p_l
    return -2.0 * np.pi * (k * c1 - c2)


def _check_ts(Ts: float) -> float:
    if not (isinstance(Ts, (int, float, np.floating)) and np.isfinite(Ts) and Ts > 0):
        raise FrdError(f"Ts = {Ts!r}: must be a finite sample time > 0 s")
    return float(Ts)


def multisine(
    freqs_hz,
    amplitudes,
    n_samples: int,
    Ts: float,
    phases=None,
) -> Multisine:
    """One period of the multisine reference of eq. 2.9, free of leakage on its own DFT grid.

    Every requested frequency is snapped to the nearest bin ``b = round(f n_samples Ts)`` of the
    period; the bins must be distinct and lie strictly between DC and Nyquist (where a sine is
    zero or undefined). ``amplitudes`` is a scalar or one value per frequency; ``phases`` default
    to Schroeder's (``schroeder_phases``).
    """
    Ts = _check_ts(Ts)
    if not isinstance(n_samples, (int, np.integer)) or isinstance(n_samples, bool) or n_samples < 4:
        raise FrdError(f"n_samples = {n_samples!r}: must be an integer >= 4")
    f = np.asarray(freqs_hz, dtype=float).ravel()
    if f.size == 0 or not np.all(np.isfinite(f)):
        raise FrdError("freqs_hz must be a non-empty array of finite frequencies")
    a = np.broadcast_to(np.asarray(amplitudes, dtype=float), f.shape).astype(float)
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise FrdError("amplitudes must be finite and > 0")
    bins = np.rint(f * n_samples * Ts).astype(int)
    if np.any(bins < 1) or np.any(2 * bins >= n_samples):
        df = 1.0 / (n_samples * Ts)
        raise FrdError(
            f"frequencies must snap to bins 1 .. {(n_samples - 1) // 2} of a {n_samples}-sample "
            f"period (from {df:g} Hz to below Nyquist {0.5 / Ts:g} Hz)"
        )
    if np.unique(bins).size != bins.size:
        raise FrdError(
            f"two frequencies snap to the same bin of width {1.0 / (n_samples * Ts):g} Hz; "
            "lengthen the period or space the frequencies further apart"
        )
    if phases is None:
        ph = schroeder_phases(a)
    else:
        ph = np.broadcast_to(np.asarray(phases, dtype=float), f.shape).astype(float)
        if not np.all(np.isfinite(ph)):
            raise FrdError("phases must be finite")
    t = np.arange(n_samples)
    signal = np.sum(a[:, None] * np.sin(2 * np.pi * bins[:, None] * t[None, :] / n_samples
                                        + ph[:, None]), axis=0)
    return Multisine(signal=signal, freqs_hz=bins / (n_samples * Ts), bins=bins, amplitudes=a,
                     phases=ph, Ts=Ts)


@dataclass(frozen=True, eq=False)
class ClosedLoopFrd:
    """Closed-loop frequency responses per excited reference channel (eq. 2.10-2.11).

    ``H_ur`` has shape ``(nf, n_u, n_exp)`` and ``H_yr`` shape ``(nf, n_y, n_exp)``: column ``m``
    is the response to reference channel ``m`` from experiment ``m``. ``periods`` is the number of
    whole periods averaged in each experiment.
    """

    freqs_hz: np.ndarray
    H_ur: np.ndarray
    H_yr: np.ndarray
    periods: tuple[int, ...]

    def open_loop(self) -> np.ndarray:
        """The open-loop response ``H_yr H_ur^{-1}`` of eq. 2.12, shape ``(nf, n_y, n_u)``."""
        return open_loop_frd(self.H_yr, self.H_ur)


def _as_channels(x, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    arr = arr[:, None] if arr.ndim == 1 else arr
    if arr.ndim != 2:
        raise FrdError(f"{name} must be 1-D or 2-D (samples x channels); got {arr.ndim}-D")
    if not np.all(np.isfinite(arr)):
        raise FrdError(f"{name} must be finite (no NaN or inf samples)")
    return arr


def _period_spectra(x: np.ndarray, period: int, n_periods: int, discard: int,
                    bins: np.ndarray) -> np.ndarray:
    """DFT of each whole period at the given bins, shape ``(n_periods, len(bins), channels)``."""
    seg = x[discard * period : (discard + n_periods) * period]
    seg = seg.reshape(n_periods, period, x.shape[1])
    return np.fft.rfft(seg, axis=1)[:, bins, :]


def closed_loop_frd(
    r: Sequence | np.ndarray,
    u: Sequence | np.ndarray,
    y: Sequence | np.ndarray,
    Ts: float,
    freqs_hz,
    *,
    period: int | None = None,
    discard_periods: int = 0,
) -> ClosedLoopFrd:
    """Closed-loop ``H_ur`` and ``H_yr`` from one multisine experiment per reference channel.

    ``r``, ``u``, ``y`` hold one record per experiment (sequences, or arrays with the experiment
    first). In experiment ``m`` only reference channel ``m`` is excited; its ``r`` is that channel's
    signal (1-D) or the whole reference vector (samples x n_exp, column ``m`` used). ``u`` is
    samples x n_u (the plant inputs), ``y`` samples x n_y (the sensors).

    Each record is cut into whole periods of ``period`` samples (default: the record is one
    period), the first ``discard_periods`` are dropped (the loop's transient), and at the excited
    bins the cross-spectra are averaged over the periods::

        h^ur_{l,m} = Psi_{u_l r_m} / Psi_{r_m r_m},   h^yr_{l,m} = Psi_{y_l r_m} / Psi_{r_m r_m}

    (eq. 2.10-2.11; the dissertation's denominator is the reference's auto-spectrum). ``freqs_hz``
    must lie on the DFT grid of the period (use ``Multisine.freqs_hz``) or leakage would bias them.
    """
    Ts = _check_ts(Ts)
    rs, us, ys = list(r), list(u), list(y)
    n_exp = len(rs)
    if n_exp == 0 or len(us) != n_exp or len(ys) != n_exp:
        raise FrdError(
            f"got {len(rs)} reference, {len(us)} input and {len(ys)} output records; "
            "need one of each per experiment"
        )
    if not isinstance(discard_periods, (int, np.integer)) or discard_periods < 0:
        raise FrdError(f"discard_periods = {discard_periods!r}: must be a non-negative integer")
    f = np.asarray(freqs_hz, dtype=float).ravel()
    if f.size == 0 or not np.all(np.isfinite(f)):
        raise FrdError("freqs_hz must be a non-empty array of finite frequencies")

    H_ur = H_yr = None
    n_periods_used = []
    for m in range(n_exp):
        rm = _as_channels(rs[m], f"r[{m}]")
        um = _as_channels(us[m], f"u[{m}]")
        ym = _as_channels(ys[m], f"y[{m}]")
        if rm.shape[1] not in (1, n_exp):
            raise FrdError(f"r[{m}] has {rm.shape[1]} channels; expected 1 or {n_exp}")
        rm = rm[:, [0 if rm.shape[1] == 1 else m]]
        n = rm.shape[0]
        if um.shape[0] != n or ym.shape[0] != n:
            raise FrdError(
                f"experiment {m}: r, u, y have {n}, {um.shape[0]}, {ym.shape[0]} samples"
            )
        if H_ur is None:
            n_u, n_y = um.shape[1], ym.shape[1]
            H_ur = np.empty((f.size, n_u, n_exp), dtype=complex)
            H_yr = np.empty((f.size, n_y, n_exp), dtype=complex)
        elif um.shape[1] != H_ur.shape[1] or ym.shape[1] != H_yr.shape[1]:
            raise FrdError(f"experiment {m}: channel counts differ from experiment 0")
        P = n if period is None else period
        if not isinstance(P, (int, np.integer)) or P < 4:
            raise FrdError(f"period = {period!r}: must be an integer >= 4 samples")
        n_periods = n // P - discard_periods
        if n_periods < 1:
            raise FrdError(
                f"experiment {m}: {n} samples hold {n // P} whole periods of {P}; "
                f"none left after discarding {discard_periods}"
            )
        exact = f * P * Ts
        bins = np.rint(exact).astype(int)
        if np.any(np.abs(exact - bins) > GRID_TOL_BINS) or np.any(bins < 1) or np.any(2 * bins > P):
            raise FrdError(
                f"freqs_hz are not on the DFT grid of a {P}-sample period (spacing "
                f"{1.0 / (P * Ts):g} Hz, below Nyquist); use the Multisine's snapped frequencies"
            )
        R = _period_spectra(rm, P, n_periods, discard_periods, bins)[:, :, 0]
        U = _period_spectra(um, P, n_periods, discard_periods, bins)
        Y = _period_spectra(ym, P, n_periods, discard_periods, bins)
        s_rr = np.mean(np.abs(R) ** 2, axis=0)
        if np.any(s_rr <= 0) or np.any(s_rr < np.max(s_rr) * 1e-20):
            raise FrdError(f"experiment {m}: reference {m} carries no power at some of freqs_hz")
        H_ur[:, :, m] = np.mean(U * np.conj(R)[:, :, None], axis=0) / s_rr[:, None]
        H_yr[:, :, m] = np.mean(Y * np.conj(R)[:, :, None], axis=0) / s_rr[:, None]
        n_periods_used.append(int(n_periods))
    return ClosedLoopFrd(freqs_hz=f.copy(), H_ur=H_ur, H_yr=H_yr, periods=tuple(n_periods_used))


def open_loop_frd(H_yr: np.ndarray, H_ur: np.ndarray) -> np.ndarray:
    """Open-loop frequency response ``H_yu = H_yr H_ur^{-1}`` at each frequency (eq. 2.12).

    ``H_yr`` is ``(nf, p, m)`` and ``H_ur`` ``(nf, m, m)``; returns ``(nf, p, m)``, the format
    ``error_bound.multiplicative_error`` takes as truth. ``H_ur`` is the closed loop's input
    sensitivity, invertible wherever the loop is stable and every reference channel was excited.
    """
    Hy = np.asarray(H_yr, dtype=complex)
    Hu = np.asarray(H_ur, dtype=complex)
    if Hy.ndim != 3 or Hu.ndim != 3:
        raise FrdError(
            f"H_yr and H_ur must be 3-D (nf, rows, cols); got {Hy.ndim}-D and {Hu.ndim}-D"
        )
    if Hu.shape[1] != Hu.shape[2]:
        raise FrdError(
            f"H_ur is {Hu.shape[1]}x{Hu.shape[2]} per frequency; eq. 2.12 needs it square "
            "(one experiment per plant input)"
        )
    if Hy.shape[0] != Hu.shape[0] or Hy.shape[2] != Hu.shape[1]:
        raise FrdError(
            f"H_yr {Hy.shape} and H_ur {Hu.shape} do not match (nf, p, m) and (nf, m, m)"
        )
    cond = np.linalg.cond(Hu)
    if not np.all(np.isfinite(cond)) or np.any(cond > 1e12):
        raise FrdError(
            "H_ur is singular at some frequency: a reference channel was not excited there"
        )
    # X Hu = Hy  <=>  Hu^T X^T = Hy^T
    return np.swapaxes(np.linalg.solve(np.swapaxes(Hu, 1, 2), np.swapaxes(Hy, 1, 2)), 1, 2)


def excited_bins(x: np.ndarray, period: int) -> np.ndarray:
    """DFT bins of one period carrying power (a multisine's lines), from the excitation itself."""
    X = np.abs(np.fft.rfft(x[-period:], axis=0))
    power = X**2
    top = power.max()
    if top == 0:
        raise IdentificationError("a multisine record's excitation is zero")
    bins = np.flatnonzero(power > top * 1e-14)
    return bins[(bins >= 1) & (2 * bins < period)]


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
            freq_sets.append(excited_bins(x[:, None], P) / (P * Ts))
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
