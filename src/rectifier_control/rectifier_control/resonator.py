"""The resonator add-on (sec. 8.4.3): a multiple-peak filter L(z) from an all-pass (eq. 8.18-8.21)
in positive feedback, with an FIR inverse of the closed loop interpolated at the peaks (eq. 8.22-8.25).

Structure (plug-in like fig. 8.6, with L in place of the delay chain), per DQ channel::

    m = L(z) (m + F(z) e),      c(k+1) = m(k)

``e`` is the DQ current error of the PI loop, ``c`` the correction added to its current reference
one sample later (so the add-on's output for sample k+1 uses data up to k). The loop m = L (m + v)
has the internal model L / (1 - L), infinite at the peaks where L = 1.

**L filter (eq. 8.19-8.21).** ``L = (1 - A) / 2`` with A an all-pass of order 2M = 2p for p peaks,
designed from phase conditions at each peak and its lower -3 dB point; the design (eq. 8.21 as a
first estimate, polished per second-order section) is ``amb_control.allpass``'s, shared with the AMB
peak-filter repetitive control of sec. 3.2, which uses the same filter (eq. 3.12).

**F filter (eq. 8.22-8.25).** The sufficient condition ||(I - F H) L||_inf < 1 (eq. 8.22) is replaced,
since L is about 1 at the peaks and about 0 elsewhere, by the interpolation F(e^{jw_i}) H(e^{jw_i})
e^{-jw_i} = I at each peak (eq. 8.23; the e^{-jw} is the one-sample output delay above), with F an FIR
F(z) = A_0 + A_1 z^-1 + ... + A_n z^-n of 2x2 matrices (eq. 8.24). Stacking real and imaginary parts
gives the least-squares problem of eq. 8.25. The interpolation points are the peaks (heavily
weighted) plus points spread up to the Nyquist frequency, with a small ridge, so that F stays close
to the inverse between and above the peaks too and eq. 8.22 holds with margin (``small_gain``).
Eq. 8.22-8.25 themselves are not legible in the reference copy of the dissertation; the forms above
are the ones its text describes (small-gain condition, interpolation at the peaks, FIR structure,
least squares).

**Where the peaks go.** In the delayed-beta DQ frame (eq. 8.5) the stationary odd harmonics h = 4m - 1
and 4m + 1 both appear at 4m f1 (at f1 = 50 Hz: the 3rd and 5th at 200 Hz, the 7th and 9th at
400 Hz), the even ones at odd multiples of f1. The default peaks, 200 to 1400 Hz, therefore reach the
odd harmonics 3 to 29. Sec. 8.5.2.3's six (50, 150, 200, 250, 300, 400 Hz;
``config/dissertation_peaks.yaml``) reach harmonics 2 to 9 only and leave the 11th and up to the PI
loops, which on the simulated bridge puts the resonator behind the repetitive (issue #9).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from amb_control.allpass import PeakFilter, design_peak_filter
from amb_driver.framework.records import number, numbers
from rectifier_control.circuit import RectifierRecord
from rectifier_control.errors import CircuitConfigError, DesignError

if TYPE_CHECKING:  # the designs take a control.StateSpace; ResonatorAddOn runs from arrays
    import control

DEFAULT_PEAKS_HZ = (200.0, 400.0, 600.0, 800.0, 1000.0, 1200.0, 1400.0)  # odd harmonics 3-29 (eq. 8.5)


@dataclass(frozen=True, kw_only=True)
class ResonatorDesign(RectifierRecord):
    """Design parameters of the resonator add-on.

    peaks_hz: the L(z) peaks in the DQ frame (default: the odd harmonics 3-29, 200-1400 Hz);
    bandwidth_hz: the -3 dB width of every peak; fir_taps: length n+1 of F (eq. 8.24);
    fit_points / peak_weight / ridge: the least-squares fit of eq. 8.25 (see :func:`fir_inverse`);
    learning_gain: scales F (1 = the interpolated inverse).
    """

    peaks_hz: tuple[float, ...] = numbers(1.0, 5000.0, min_len=1, max_len=24, unit="Hz",
                                            default=DEFAULT_PEAKS_HZ)
    bandwidth_hz: float = number(0.1, 200.0, unit="Hz", default=10.0)
    fir_taps: int = number(2, 400, default=16)
    fit_points: int = number(0, 5000, default=200)
    peak_weight: float = number(1.0, 1e6, default=300.0)
    ridge: float = number(0.0, 1e3, default=1e-3)
    learning_gain: float = number(0.0, 2.0, lo_open=True, default=1.0)

    def _check(self) -> None:
        p = list(self.peaks_hz)
        if any(b <= a for a, b in zip(p, p[1:])):
            raise CircuitConfigError("peaks_hz", f"peaks must be strictly increasing, got {p}")
        gaps = [b - a for a, b in zip([0.0] + p, p)]
        if min(gaps) <= self.bandwidth_hz:
            raise CircuitConfigError("bandwidth_hz", f"{self.bandwidth_hz:g} Hz must be smaller than the "
                                     f"closest spacing of the peaks (and the first peak), {min(gaps):g} Hz")


# ---------------------------------------------------------------------------------------------
# The FIR inverse (eq. 8.22-8.25)
# ---------------------------------------------------------------------------------------------

def fir_inverse(H: control.StateSpace, freqs_hz, n_taps: int, delay: int = 1, *, fit_points: int = 200,
                peak_weight: float = 300.0, ridge: float = 1e-3) -> np.ndarray:
    """Taps A_0..A_{n_taps-1} (array n_taps x 2 x 2) with F(e^{jw}) H(e^{jw}) e^{-j w delay} ~ I (eq. 8.23-8.25).

    Eq. 8.25: at each interpolation point sum_n A_n e^{-j n w} = e^{j w delay} H(e^{jw})^-1, real and
    imaginary parts stacked, solved by weighted least squares. The M points are the peaks (weight
    ``peak_weight``) and ``fit_points`` points spread evenly from 0 to the Nyquist frequency (weight
    1), with a ridge term ``ridge * ||taps||^2``. Interpolating only the few, closely spaced peaks
    exactly needs taps of 1e3-1e9 whose response between and above the peaks, where L is small but
    not zero, breaks eq. 8.22; the band points and the ridge keep F near the inverse everywhere, at
    the price of a small interpolation error at the peaks (reported by :func:`design_resonator`).
    The weight trades the two: with the seven default peaks, 1000 fits the peaks to 0.19 but leaves
    F at 78 near 2.4 kHz, and eq. 8.22 holds at 0.74 on the nominal loop and not with a choke 25 %
    low; 300 fits them to 0.29 and holds at 0.44, below 0.8 from 6 to 15 mH (:func:`small_gain_norm`).
    """
    fs = 1.0 / H.dt
    pts = [(float(f), peak_weight) for f in freqs_hz]
    if fit_points > 0:
        pts += [(float(f), 1.0) for f in np.linspace(0.0, 0.5 * fs, int(fit_points))]
    rows, rhs = [], []
    for f, wt in pts:
        w = 2.0 * math.pi * f / fs
        Hk = np.asarray(H(np.exp(1j * w)))
        target = np.exp(1j * w * delay) * np.linalg.inv(Hk)  # 2x2
        basis = np.exp(-1j * w * np.arange(n_taps))  # row: e^{-j n w}
        rows += [wt * basis.real, wt * basis.imag]
        rhs += [wt * target.real, wt * target.imag]
    G = np.vstack([np.array(rows), math.sqrt(ridge) * np.eye(n_taps)])
    T = np.vstack([np.stack(rhs).reshape(len(rows), 4), np.zeros((n_taps, 4))])
    # sum_n G[i, n] A_n = T_i, for each matrix entry separately
    X, *_ = np.linalg.lstsq(G, T, rcond=None)
    return X.reshape(n_taps, 2, 2)


def fir_response(taps: np.ndarray, f_hz, fs: float) -> np.ndarray:
    """F(e^{jw}) for each frequency: array (nf, 2, 2)."""
    w = 2.0 * math.pi * np.asarray(f_hz, dtype=float) / fs
    E = np.exp(-1j * np.outer(w, np.arange(len(taps))))
    return np.einsum("fn,nij->fij", E, taps)


@dataclass(frozen=True)
class ResonatorFilters:
    """A designed resonator: the L filter, the FIR F, and the figures of the design."""

    peak_filter: PeakFilter
    fir: np.ndarray
    learning_gain: float
    delay: int
    #: max over frequency of the largest singular value of (I - F H z^-delay) L (eq. 8.22), nominal model
    small_gain: float
    #: largest |F H e^{-jw} - I| at the peaks (the interpolation residual of eq. 8.23)
    interpolation_error: float


def design_resonator(H: control.StateSpace, design: ResonatorDesign | None = None) -> ResonatorFilters:
    """L from eq. 8.19-8.21 and F from eq. 8.25 for the closed current loop H (2x2, discrete)."""
    design = design or ResonatorDesign()
    if H.ninputs != 2 or H.noutputs != 2 or not H.isdtime(strict=True):
        raise DesignError("H must be a discrete-time 2x2 closed loop (current reference to DQ current)")
    fs = 1.0 / H.dt
    lf = design_peak_filter(design.peaks_hz, design.bandwidth_hz, fs)
    delay = 1
    taps = fir_inverse(H, design.peaks_hz, design.fir_taps, delay, fit_points=design.fit_points,
                       peak_weight=design.peak_weight, ridge=design.ridge)
    Fp = fir_response(taps, design.peaks_hz, fs)
    zp = np.exp(2j * math.pi * np.asarray(design.peaks_hz) / fs)
    Hp = np.moveaxis(np.asarray(H(zp)), -1, 0)
    interp = float(np.max(np.abs(Fp @ Hp * (zp ** -delay)[:, None, None] - np.eye(2)[None])))
    filters = ResonatorFilters(lf, taps, float(design.learning_gain), delay, math.nan, interp)
    return dataclasses.replace(filters, small_gain=small_gain_norm(filters, H))


def small_gain_norm(filters: ResonatorFilters, H: control.StateSpace) -> float:
    """max over frequency of the largest singular value of (I - k F H z^-delay) L (eq. 8.22) for the
    closed current loop H: the nominal one at design, or a bench's (``DQControllerDesign.current_loop_on``)
    to see how far its parts may stray before the sufficient condition is lost."""
    from amb_ident.error_bound import frequency_response

    fs = 1.0 / H.dt
    f = np.linspace(0.5, 0.5 * fs * 0.999, 6000)
    f = np.union1d(f, np.asarray(filters.peak_filter.peaks_hz))
    z = np.exp(2j * math.pi * f / fs)
    Hf = frequency_response(H, f)  # (nf, 2, 2)
    Ff = filters.learning_gain * fir_response(filters.fir, f, fs)
    Lf = filters.peak_filter.response(f)
    M = (np.eye(2)[None] - Ff @ Hf * (z ** -filters.delay)[:, None, None]) * Lf[:, None, None]
    return float(np.max(np.linalg.svd(M, compute_uv=False)))


# ---------------------------------------------------------------------------------------------
# Run time
# ---------------------------------------------------------------------------------------------

class ResonatorAddOn:
    """The resonator at run time: ``step(e_dq) -> c_dq`` (the correction for the next sample).

    Per channel the all-pass sections run in transposed direct form II; the algebraic loop
    m = (s - A s) / 2, s = m + v is solved exactly each sample (A s = g s + h, g the product of the
    sections' direct terms and h their state contribution).
    """

    def __init__(self, filters: ResonatorFilters) -> None:
        self.filters = filters
        self._sec = filters.peak_filter.sections()
        self._g = math.prod(a2 for _, a2 in self._sec)
        self._taps = np.ascontiguousarray(filters.fir * filters.learning_gain)
        self.reset()

    def reset(self) -> None:
        n = len(self._taps)
        self._ehist = np.zeros((n, 2))  # e(k), e(k-1), ... (row 0 newest)
        self._st = [[[0.0, 0.0] for _ in self._sec] for _ in range(2)]  # per channel, per section
        self._out = (0.0, 0.0)

    @property
    def output(self) -> tuple[float, float]:
        """The correction computed by the last step (for the present sample)."""
        return self._out

    def step(self, e_d: float, e_q: float) -> tuple[float, float]:
        eh = self._ehist
        eh[1:] = eh[:-1]
        eh[0, 0], eh[0, 1] = e_d, e_q
        v = np.einsum("nij,nj->i", self._taps, eh)  # F(z) e
        out = []
        g = self._g
        for ch in range(2):
            st = self._st[ch]
            # h: the cascade's output for input 0 (state contribution only)
            y = 0.0
            for (_, a2), s_ in zip(self._sec, st):
                y = a2 * y + s_[0]
            m = ((1.0 - g) * v[ch] - y) / (1.0 + g)
            x = m + v[ch]
            for (a1, a2), s_ in zip(self._sec, st):  # advance the sections with input x
                yo = a2 * x + s_[0]
                s_[0] = a1 * x - a1 * yo + s_[1]
                s_[1] = x - a2 * yo
                x = yo
            out.append(m)
        self._out = (out[0], out[1])
        return self._out
