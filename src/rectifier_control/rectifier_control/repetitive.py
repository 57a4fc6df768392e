"""The plug-in repetitive add-on (sec. 8.4.2, fig. 8.6): look-ahead inverse of the closed current loop
(eq. 8.12-8.14), the zero-phase Q filter (eq. 8.15) and the delays of eq. 8.16-8.17.

The add-on corrects the reference of the PI-stabilized current loop H(z) (2x2, from the DQ current
reference to the DQ current). Its transfer from the error e to the correction c is

    c = z^-N Q(z) F(z) / (1 - z^-N Q(z)) e,

stable when ||(I - F H) Q||_inf < 1 (eq. 8.11). F = H^-1 is built from the state-space model of H
(eq. 8.12): with d the relative degree, the d-step look-ahead (eq. 8.13) has C~ = C A^d and
D~ = C A^(d-1) B, and its inverse (eq. 8.14) is

    x(k+1) = (A - B D~^-1 C~) x(k) + B D~^-1 y(k+d),     u(k) = -D~^-1 C~ x(k) + D~^-1 y(k+d)

(the printed eq. 8.14 has D~ for B D~^-1 and a + sign on D~^-1 C~; the form above is the one that
inverts eq. 8.13; its poles are the zeros of H, so H must be minimum phase). Q is the non-causal
q(z) = (0.25 z + 0.5 + 0.25 z^-1)^Nq on each channel (eq. 8.15). Both non-causal parts are paid
for from the period delay: with the causal F_c(z) = z^-d F(z) and q_c(z) = z^-Nq q(z),

    m(k) = [q_c * (z^-N2 m + F_c e)](k - N1),    N1 = N - d - Nq (eq. 8.16),  N2 = d (eq. 8.17)

and c = m. ``step(e)`` at sample k returns m(k+1), the correction for the next sample (N1 >= 1), so
the add-on's output for k+1 comes from data up to k.

Note on the single-phase DQ frame. Because beta is alpha delayed by a quarter period (eq. 8.5,
fig. 8.5), the true loop from the current reference to the measured DQ current is periodically
time-varying: it equals the LTI model H only at DQ frequencies that are multiples of 200 Hz (where
the odd harmonics of the input current land), is zero at 100, 300, ... Hz, and mixes the odd
multiples of 50 Hz (where the even harmonics land) in pairs. With N = one source period (200
samples) and learning gain 1 the add-on is stable on both simulators, the even-harmonic modes
merely converging slowly; periods of N/4 or 3N/4 samples are not (their internal model puts gain at
50 Hz with a phase the mismatched loop cannot take).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from amb_driver.framework.records import number
from rectifier_control.circuit import RectifierRecord
from rectifier_control.errors import DesignError

if TYPE_CHECKING:  # the design and the norm import it; RepetitiveAddOn and a loaded design need none
    import control

    from amb_ident.model_file import SystemMatrices


@dataclass(frozen=True, kw_only=True)
class RepetitiveDesign(RectifierRecord):
    """q_order: N_q of eq. 8.15 (2, sec. 8.5.2.1); learning_gain scales F; period_samples: N of eq. 8.16
    (0: one source period, 200 samples at 50 Hz and 10 kHz)."""

    q_order: int = number(0, 50, default=2)
    learning_gain: float = number(0.0, 2.0, lo_open=True, default=1.0)
    period_samples: int = number(0, 100_000, default=0)


def relative_degree(A: np.ndarray, B: np.ndarray, C: np.ndarray, max_d: int = 20) -> int:
    """Smallest d >= 1 with C A^(d-1) B nonsingular (the same relative degree on every channel)."""
    M = B.copy()
    for d in range(1, max_d + 1):
        Dt = C @ M
        if np.linalg.matrix_rank(Dt, tol=1e-9 * max(1.0, np.abs(Dt).max(initial=0.0))) == C.shape[0]:
            return d
        M = A @ M
    raise DesignError(f"no relative degree up to {max_d}: C A^(d-1) B stays singular (eq. 8.13)")


def lookahead_inverse(H: control.StateSpace) -> tuple[control.StateSpace, int]:
    """F_c(z) = z^-d H^-1(z) from eq. 8.14 and the relative degree d."""
    import control

    A, B, C = (np.asarray(M, dtype=float) for M in (H.A, H.B, H.C))
    if np.any(np.asarray(H.D) != 0.0):
        raise DesignError("H must be strictly proper (the closed loop has a one-sample delay at least)")
    d = relative_degree(A, B, C)
    Ct = C @ np.linalg.matrix_power(A, d)
    Dt = C @ np.linalg.matrix_power(A, d - 1) @ B
    Dti = np.linalg.inv(Dt)
    Af = A - B @ Dti @ Ct
    zeros = np.linalg.eigvals(Af)
    if np.max(np.abs(zeros)) >= 1.0:
        raise DesignError(f"H is not minimum phase (largest zero |z| = {np.max(np.abs(zeros)):.4f}); "
                          "eq. 8.14 would be unstable")
    return control.ss(Af, B @ Dti, -Dti @ Ct, Dti, H.dt), d


def q_taps(order: int) -> np.ndarray:
    """Coefficients of q_c(z) = z^-Nq (0.25 z + 0.5 + 0.25 z^-1)^Nq, oldest last (length 2 Nq + 1)."""
    taps = np.array([1.0])
    for _ in range(order):
        taps = np.convolve(taps, [0.25, 0.5, 0.25])
    return taps


def q_response(order: int, f_hz, fs: float) -> np.ndarray:
    """q(e^{jw}) of eq. 8.15 (real, zero phase): cos(w/2)^(2 Nq)."""
    w = 2.0 * math.pi * np.asarray(f_hz, dtype=float) / fs
    return np.cos(0.5 * w) ** (2 * order)


@dataclass(frozen=True)
class RepetitiveFilters:
    """A designed repetitive add-on: F_c, q taps, the delays, and the nominal small-gain figure.

    ``inverse`` is a ``control.StateSpace`` as designed, ``SystemMatrices`` as loaded from a file."""

    inverse: control.StateSpace | SystemMatrices
    relative_degree: int
    q: np.ndarray
    N: int
    N1: int
    N2: int
    learning_gain: float
    #: ||(I - k F H) Q||_inf over frequency (eq. 8.11) for the nominal H
    small_gain: float


def design_repetitive(H: control.StateSpace, period_samples: int,
                      design: RepetitiveDesign | None = None) -> RepetitiveFilters:
    """F from eq. 8.14, Q from eq. 8.15, N1/N2 from eq. 8.16-8.17 for the closed loop H (2x2, discrete)."""
    design = design or RepetitiveDesign()
    if H.ninputs != 2 or H.noutputs != 2 or not H.isdtime(strict=True):
        raise DesignError("H must be a discrete-time 2x2 closed loop (current reference to DQ current)")
    N = design.period_samples or int(period_samples)
    Fc, d = lookahead_inverse(H)
    nq = design.q_order
    N1, N2 = N - d - nq, d
    if N1 < 1:
        raise DesignError(f"the period N = {N} is too short for d = {d} and Nq = {nq}: N1 = N - d - Nq = {N1} < 1 "
                          "(eq. 8.16)")
    filters = RepetitiveFilters(inverse=Fc, relative_degree=d, q=q_taps(nq), N=N, N1=N1, N2=N2,
                                learning_gain=float(design.learning_gain), small_gain=math.nan)
    return dataclasses.replace(filters, small_gain=small_gain_norm(filters, H))


def small_gain_norm(filters: RepetitiveFilters, H: control.StateSpace) -> float:
    """max over frequency of the largest singular value of (I - k z^d F_c H) q (eq. 8.11) for the closed
    current loop H: the nominal one at design (about 0, F_c inverts it), or a bench's
    (``DQControllerDesign.current_loop_on``)."""
    from amb_ident.error_bound import frequency_response

    fs = 1.0 / H.dt
    f = np.linspace(0.0, 0.5 * fs, 4001)
    z = np.exp(2j * math.pi * f / fs)
    d = filters.relative_degree
    Hf = frequency_response(H, f)
    Ff = frequency_response(filters.inverse, f) * (z ** d)[:, None, None] * filters.learning_gain
    Qf = q_response((len(filters.q) - 1) // 2, f, fs)  # q_taps(Nq) has 2 Nq + 1 taps
    M = (np.eye(2)[None] - Ff @ Hf) * Qf[:, None, None]
    return float(np.max(np.linalg.svd(M, compute_uv=False)))


class RepetitiveAddOn:
    """The repetitive add-on at run time: ``step(e_d, e_q) -> (c_d, c_q)`` for the next sample."""

    def __init__(self, filters: RepetitiveFilters) -> None:
        self.filters = filters
        Fc = filters.inverse
        g = filters.learning_gain
        self._Af = np.asarray(Fc.A, dtype=float)
        self._Bf = np.asarray(Fc.B, dtype=float) * g
        self._Cf = np.asarray(Fc.C, dtype=float)
        self._Df = np.asarray(Fc.D, dtype=float) * g
        self._q = [float(v) for v in filters.q]
        self._N1, self._N2 = filters.N1, filters.N2
        self._len_s = filters.N1 + len(self._q)
        self.reset()

    def reset(self) -> None:
        self._xf = np.zeros(self._Af.shape[0])
        self._s = [(0.0, 0.0)] * self._len_s  # s(k) ring
        self._m = [(0.0, 0.0)] * (self._N2 + 1)  # m(k-N2) .. m(k) ring
        self._k = 0
        self._out = (0.0, 0.0)

    @property
    def output(self) -> tuple[float, float]:
        """The correction computed by the last step (for the present sample)."""
        return self._out

    def step(self, e_d: float, e_q: float) -> tuple[float, float]:
        k = self._k
        e = np.array([e_d, e_q])
        p = self._Cf @ self._xf + self._Df @ e  # F_c e
        self._xf = self._Af @ self._xf + self._Bf @ e
        n2 = self._N2 + 1
        m_old = self._m[(k - self._N2) % n2]  # m(k - N2)
        ls = self._len_s
        self._s[k % ls] = (m_old[0] + float(p[0]), m_old[1] + float(p[1]))
        # m(k+1) = sum_j q_j s(k + 1 - N1 - j)
        base = k + 1 - self._N1
        a = b = 0.0
        s = self._s
        for j, qj in enumerate(self._q):
            sj = s[(base - j) % ls]
            a += qj * sj[0]
            b += qj * sj[1]
        self._m[(k + 1) % n2] = (a, b)
        self._k = k + 1
        self._out = (a, b)
        return self._out
