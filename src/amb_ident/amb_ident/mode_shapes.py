"""Mode shapes and whirl frequencies picked from measured frequency responses (sec. 2.3.5-2.3.6).

The quadrature peak picking of eq. 2.16-2.17 reads a bending mode's shape from the imaginary parts
of the responses at the mode's frequency; the forward and backward whirl frequencies of a mode are
the two peaks its gyroscopic split makes in responses measured at several spin speeds (figs.
2.13-2.15, ``whirl.py`` runs that experiment).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.signal import find_peaks

from amb_ident.errors import TipError


# -- mode shapes by quadrature peak picking (eq. 2.16-2.17) ---------------------------------------------


def _band(freqs_hz, H, mode_hz: float, band_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    f = np.asarray(freqs_hz, dtype=float).ravel()
    Hc = np.asarray(H, dtype=complex)
    if Hc.shape[0] != f.size:
        raise TipError(f"H has {Hc.shape[0]} frequencies; freqs_hz has {f.size}")
    if band_hz <= 0:
        raise TipError(f"band_hz = {band_hz}: the search half-width must be positive")
    if f.size > 1 and np.any(np.diff(f) <= 0):
        raise TipError("freqs_hz must be strictly increasing")
    idx = np.flatnonzero(np.abs(f - mode_hz) <= band_hz)
    if idx.size < 3:
        raise TipError(f"fewer than three grid points within {mode_hz} +- {band_hz} Hz")
    return f, Hc.reshape(f.size, -1), idx


def mode_shape_by_quadrature_peak(
    freqs_hz,
    H,
    mode_hz: float,
    band_hz: float,
    method: Literal["real_zero", "imag_peak"] = "real_zero",
    chain=None,
) -> tuple[float, np.ndarray]:
    """Natural frequency and mode shape by quadrature peak picking (eq. 2.16-2.17).

    For a lightly damped mode the response at resonance is in quadrature: ``Re G(w_r) = 0``
    (eq. 2.16), and the imaginary parts across the measured points are the mode shape
    ``e = peak(Im G(w_r))`` (eq. 2.17) times the (common) modal participation of the input.

    ``H`` is (nf, ...) complex, every trailing entry a channel (e.g. one input column to several
    sensors, as in fig. 2.11). The search runs over ``mode_hz +- band_hz``. ``method="real_zero"``
    (eq. 2.16) takes the zero crossing of the real part of the strongest channel nearest to its
    magnitude peak, interpolating linearly between grid points; ``method="imag_peak"`` takes the
    grid point where the norm of ``Im H`` across channels peaks.

    Eq. 2.16 holds for the rotor's mechanical response; the electronics around it (computation
    delay, zero-order hold, amplifier and sensor bandwidths) add phase lag, about 100 degrees at
    1.1 kHz for a current input of this rig, which would turn the imaginary part into the real one.
    ``chain``, a complex array broadcastable to ``H`` (e.g. (nf,) or (nf, channels)), is the known
    response of those electronics; ``H`` is divided by it before picking. Returns ``(freq_hz, shape)``,
    ``shape`` with ``H``'s trailing shape, divided by its largest absolute value (sign kept).
    """
    H = np.asarray(H, dtype=complex)
    if chain is not None:
        try:
            H = H / np.broadcast_to(np.asarray(chain, dtype=complex), H.shape)
        except ValueError:
            raise TipError(f"chain of shape {np.shape(chain)} does not broadcast to H {H.shape}") from None
    f, Hf, idx = _band(freqs_hz, H, mode_hz, band_hz)
    Hb, fb = Hf[idx], f[idx]
    if method == "imag_peak":
        k = int(np.argmax(np.linalg.norm(Hb.imag, axis=1)))
        f_r, e = float(fb[k]), Hb[k].imag
    elif method == "real_zero":
        ref = int(np.argmax(np.max(np.abs(Hb), axis=0)))
        re = Hb[:, ref].real
        peak = int(np.argmax(np.abs(Hb[:, ref])))
        crossings = np.flatnonzero(np.sign(re[:-1]) * np.sign(re[1:]) <= 0)
        if crossings.size == 0:
            raise TipError(
                f"the real part of the strongest channel does not cross zero within {mode_hz} +- "
                f"{band_hz} Hz (eq. 2.16); widen the band or use method='imag_peak'"
            )
        k = int(crossings[np.argmin(np.abs(crossings + 0.5 - peak))])
        r0, r1 = re[k], re[k + 1]
        t = 0.0 if r0 == r1 else r0 / (r0 - r1)
        f_r = float(fb[k] + t * (fb[k + 1] - fb[k]))
        e = ((1 - t) * Hb[k] + t * Hb[k + 1]).imag
    else:
        raise TipError(f"method = {method!r}; expected 'real_zero' or 'imag_peak'")
    scale = np.max(np.abs(e))
    if scale == 0:
        raise TipError(f"the imaginary part vanishes at {f_r:.6g} Hz; no mode shape to pick")
    return f_r, (e / scale).reshape(H.shape[1:])


# -- forward and backward whirl (figs. 2.13-2.15) -------------------------------------------------------


@dataclass(frozen=True)
class WhirlPair:
    """The two peaks a bending mode splits into at one spin speed (gyroscopic effect, sec. 2.3.6)."""

    spin_hz: float
    backward_hz: float  # gyroscopic weakening: the lower peak
    forward_hz: float  # gyroscopic stiffening: the higher peak

    @property
    def split_hz(self) -> float:
        return self.forward_hz - self.backward_hz


def whirl_frequencies(
    freqs_hz,
    responses_by_speed: Mapping[float, np.ndarray],
    mode_hz: float,
    band_hz: float,
    min_prominence_db: float = 3.0,
) -> list[WhirlPair]:
    """Backward and forward whirl frequencies of one mode at each spin speed (figs. 2.13-2.15).

    Each response is (nf, p, m) complex on ``freqs_hz`` (the open-loop FRD at that speed). Within
    ``mode_hz +- band_hz`` the largest singular value is searched for its two most prominent peaks
    (fig. 2.13-2.14): the lower is the backward whirl, the higher the forward whirl. A second peak
    counts only with a prominence of at least ``min_prominence_db``; without one (standstill, or a
    split below the grid's resolution) both equal the single peak. Returns one
    ``WhirlPair`` per speed, sorted by speed (fig. 2.15).
    """
    pairs = []
    for spin in sorted(responses_by_speed):
        H = np.asarray(responses_by_speed[spin], dtype=complex)
        if H.ndim == 2:
            H = H[:, :, None]
        f, _, idx = _band(freqs_hz, H.reshape(H.shape[0], -1), mode_hz, band_hz)
        sv = np.linalg.svd(H[idx], compute_uv=False)[:, 0]
        db = 20 * np.log10(sv)
        floor = db.min() - 1.0  # pads the ends so a peak at the band's edge still counts
        peaks, props = find_peaks(np.r_[floor, db, floor], prominence=0.0)
        peaks = peaks - 1
        if peaks.size == 0:
            raise TipError(f"spin {spin} Hz: no peak of the response within {mode_hz} +- {band_hz} Hz")
        order = np.argsort(props["prominences"])[::-1]
        top = peaks[order[:1]]
        if order.size > 1 and props["prominences"][order[1]] >= min_prominence_db:
            top = peaks[order[:2]]
        lo, hi = float(f[idx][top.min()]), float(f[idx][top.max()])
        pairs.append(WhirlPair(spin_hz=float(spin), backward_hz=lo, forward_hz=hi))
    return pairs
