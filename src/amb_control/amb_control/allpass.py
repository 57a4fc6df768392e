"""All-pass filters designed from phase conditions, and the two filters built from them: the peak
filter L(z) = (1 - A(z)) / 2 (eq. 3.12, 8.18-8.19) and the phase compensator AP(z) that supplies the
phase of a preview z^m at chosen frequencies (eq. 3.14).

A stable all-pass of order 2M has a phase that falls monotonically from 0 at DC to -2M pi at the
Nyquist frequency (eq. 3.15 / 8.20). Given the phase at 2M frequencies, eq. 3.16 / 8.21 ([PT97]) is a
linear system for the denominator coefficients a_1..a_2M. With peaks clustered in the low few hundred
hertz of a 10 kHz rate that system is very ill-conditioned (condition numbers of 1e14 are common), so
its solution is only a first estimate: the roots are polished on the same phase conditions written
per second-order section (the phase of the pole pair r e^{+-j phi},
-2w - 2 atan(r sin(w - phi) / (1 - r cos(w - phi))) - 2 atan(r sin(w + phi) / (1 - r cos(w + phi))),
which has no branch cut for r < 1), and the filter runs as a cascade of second-order all-pass
sections, never as the ill-conditioned polynomial. Every section has r < 1, so the result is stable
by construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import optimize

from amb_control.errors import DesignError

if TYPE_CHECKING:  # the filters run from their sections; python-control only builds analysis models
    import control


def section_phase(w, r, phi):
    """Unwrapped phase of the 2nd-order all-pass with poles r e^{+-j phi} (eq. 3.15 for one pole pair)."""
    w = np.asarray(w, dtype=float)
    return (-2.0 * w - 2.0 * np.arctan(r * np.sin(w - phi) / (1.0 - r * np.cos(w - phi)))
            - 2.0 * np.arctan(r * np.sin(w + phi) / (1.0 - r * np.cos(w + phi))))


def allpass_coefficients(omega, theta) -> tuple[np.ndarray, float]:
    """Eq. 3.16 (8.21) as written: a_1..a_2M from the phase ``theta`` at 2M points ``omega`` (rad/sample).

    Returns ``([1, a_1, ..., a_2M], condition number)``. With beta_i = (theta_i + 2M w_i) / 2 (eq. 3.16
    prints beta without the half; the half follows from eq. 3.15), eq. 3.16 multiplied by cos(beta_i)
    reads sum_k a_k sin(k w_i - beta_i) = sin(beta_i), which avoids tan(beta) = inf.
    """
    om, th = np.asarray(omega, float), np.asarray(theta, float)
    m2 = len(om)
    beta = 0.5 * (th + m2 * om)
    k = np.arange(1, m2 + 1)
    G = np.sin(np.outer(om, k) - beta[:, None])
    a, *_ = np.linalg.lstsq(G, np.sin(beta), rcond=None)
    return np.concatenate([[1.0], a]), float(np.linalg.cond(G))


@dataclass(frozen=True)
class AllPass:
    """A(z) as a cascade of second-order all-pass sections with poles r_i e^{+-j phi_i}.

    ``condition_number`` is that of eq. 3.16's system; ``phase_error`` the largest residual of the
    phase conditions after polishing (rad).
    """

    radius: np.ndarray
    angle: np.ndarray
    condition_number: float
    phase_error: float
    fs: float

    @property
    def order(self) -> int:
        return 2 * len(self.radius)

    def phase(self, w) -> np.ndarray:
        """Unwrapped phase at ``w`` rad/sample."""
        return sum(section_phase(w, r, p) for r, p in zip(self.radius, self.angle))

    def sections(self) -> list[tuple[float, float]]:
        """(a1, a2) of each section: A_i(z) = (a2 + a1 z^-1 + z^-2) / (1 + a1 z^-1 + a2 z^-2)."""
        return [(-2.0 * r * math.cos(p), r * r) for r, p in zip(self.radius, self.angle)]

    def at(self, z) -> np.ndarray:
        z = np.asarray(z, dtype=complex)
        out = np.ones_like(z)
        zi = 1.0 / z
        for a1, a2 in self.sections():
            out = out * (a2 + a1 * zi + zi * zi) / (1.0 + a1 * zi + a2 * zi * zi)
        return out

    def response(self, f_hz) -> np.ndarray:
        """A(e^{j 2 pi f / fs}) (complex)."""
        return self.at(np.exp(2j * math.pi * np.asarray(f_hz, dtype=float) / self.fs))

    def state_space(self) -> control.StateSpace:
        """A(z) as a SISO state space, the sections in series (well conditioned, unlike the polynomial)."""
        import control

        out = control.ss([], [], [], [[1.0]], 1.0 / self.fs)
        for a1, a2 in self.sections():
            out = control.series(out, control.ss(control.tf([a2, a1, 1.0], [1.0, a1, a2], 1.0 / self.fs)))
        return out


def _initial_sections(omega: np.ndarray, theta: np.ndarray, n_sections: int):
    """Pole angles where the (piecewise-linear) phase passes -(2i-1) pi; radii from where it passes
    -(2i-1) pi + pi/2 below: a sharp section's phase is -pi - 2 atan((w - phi) / (1 - r)) there."""
    om = np.concatenate([[0.0], omega, [math.pi]])
    th = np.concatenate([[0.0], theta, [-2.0 * n_sections * math.pi]])
    phi, r = np.empty(n_sections), np.empty(n_sections)
    for i in range(n_sections):
        target = -(2 * i + 1) * math.pi
        phi[i] = np.interp(-target, -th, om)
        lo = np.interp(-(target + 0.5 * math.pi), -th, om)
        r[i] = min(0.999999, max(0.3, 1.0 - max(phi[i] - lo, 1e-6)))
    return r, np.clip(phi, 1e-5, math.pi - 1e-5)


def design_allpass(omega, theta, fs: float, what: str = "all-pass") -> AllPass:
    """The all-pass of order len(omega) whose unwrapped phase is ``theta`` at ``omega`` (rad/sample).

    ``theta`` must fall strictly and stay within (-len(omega) pi, 0); the result has every section
    stable. Raises ``DesignError`` naming ``what`` when the conditions cannot be met.
    """
    om, th = np.asarray(omega, float), np.asarray(theta, float)
    order = len(om)
    if order == 0 or order % 2:
        raise DesignError(f"{what}: needs an even, positive number of phase conditions, got {order}")
    if np.any(np.diff(om) <= 0) or om[0] <= 0 or om[-1] >= math.pi:
        raise DesignError(f"{what}: the frequencies must rise strictly inside (0, Nyquist)")
    if np.any(np.diff(th) >= 0) or th[0] >= 0 or th[-1] <= -order * math.pi:
        raise DesignError(f"{what}: the phase must fall strictly within (-{order} pi, 0) rad "
                          "(a stable all-pass has a monotonically decreasing phase)")
    n = order // 2
    a, cond = allpass_coefficients(om, th)
    roots = np.roots(a)
    upper = np.sort_complex(roots[roots.imag > 1e-9])
    starts = [_initial_sections(om, th, n)]  # from the geometry of the specs
    if len(upper) == n and np.all(np.abs(upper) < 1.0):
        starts.insert(0, (np.abs(upper), np.angle(upper)))  # eq. 3.16's roots, when usable

    def residual(x):
        return sum(section_phase(om, ri, pi) for ri, pi in zip(x[:n], x[n:])) - th

    lo = np.concatenate([np.full(n, 0.0), np.full(n, 1e-6)])
    hi = np.concatenate([np.full(n, 1.0 - 1e-9), np.full(n, math.pi - 1e-6)])
    best = None
    for r0, phi0 in starts:
        x0 = np.clip(np.concatenate([r0, phi0]), lo + 1e-12, hi - 1e-12)
        sol = optimize.least_squares(residual, x0, bounds=(lo, hi), xtol=1e-15, ftol=1e-15, gtol=1e-15)
        e = float(np.max(np.abs(residual(sol.x))))
        if best is None or e < best[1]:
            best = (sol, e)
        if e <= 1e-6:
            break
    sol, err = best
    if err > 1e-6:
        raise DesignError(f"{what}: no stable all-pass meets the phase conditions of eq. 3.16 "
                          f"(residual {err:.2e} rad); the frequencies are too close for the bandwidth")
    order_idx = np.argsort(sol.x[n:])
    return AllPass(radius=sol.x[:n][order_idx], angle=sol.x[n:][order_idx], condition_number=cond,
                   phase_error=err, fs=fs)


# ---------------------------------------------------------------------------------------------
# the peak filter (eq. 3.10-3.12, 8.18-8.19)


@dataclass(frozen=True)
class PeakFilter:
    """L(z) = (1 - A(z)) / 2 (eq. 3.12): exactly 1 at the peaks, about 0 away from them."""

    allpass: AllPass
    peaks_hz: tuple[float, ...]
    bandwidth_hz: float

    # The all-pass's attributes, for callers that treat the peak filter as its sections.
    @property
    def radius(self) -> np.ndarray:
        return self.allpass.radius

    @property
    def angle(self) -> np.ndarray:
        return self.allpass.angle

    @property
    def condition_number(self) -> float:
        return self.allpass.condition_number

    @property
    def phase_error(self) -> float:
        return self.allpass.phase_error

    @property
    def fs(self) -> float:
        return self.allpass.fs

    def sections(self) -> list[tuple[float, float]]:
        return self.allpass.sections()

    def allpass_phase(self, w) -> np.ndarray:
        return self.allpass.phase(w)

    def response(self, f_hz) -> np.ndarray:
        """L(e^{j 2 pi f / fs}) (complex)."""
        return 0.5 * (1.0 - self.allpass.response(f_hz))

    def at(self, z) -> np.ndarray:
        return 0.5 * (1.0 - self.allpass.at(z))

    def state_space(self) -> control.StateSpace:
        """L(z) as a SISO state space, from the all-pass's sections (for analysis)."""
        import control

        a = self.allpass.state_space()
        return control.ss(a.A, -0.5 * np.asarray(a.B), a.C, 0.5 * (1.0 - np.asarray(a.D)), a.dt)

    def transfer_function(self) -> control.TransferFunction:
        """L(z) as a python-control TransferFunction (for analysis only; ill-conditioned polynomial)."""
        import control

        num, den = np.array([1.0]), np.array([1.0])
        for a1, a2 in self.sections():
            num = np.convolve(num, [a2, a1, 1.0])
            den = np.convolve(den, [1.0, a1, a2])
        return control.tf(0.5 * (den - num), den, 1.0 / self.fs)


def peak_phase_conditions(peaks_hz, bandwidth_hz: float, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """(w_i, theta_i): the lower -3 dB point and the peak of every peak (rad/sample, rad).

    A has phase -(2i-1) pi at the i-th peak (L = 1 there) and -(2i-1) pi + pi/2 half a bandwidth
    below it (|L| = 1/sqrt 2); in between peaks it passes even multiples of pi, where L = 0.
    """
    om, th = [], []
    b = 2.0 * math.pi * bandwidth_hz / fs
    for i, f in enumerate(peaks_hz):
        w = 2.0 * math.pi * f / fs
        om += [w - 0.5 * b, w]
        th += [-(2 * i + 1) * math.pi + 0.5 * math.pi, -(2 * i + 1) * math.pi]
    return np.array(om), np.array(th)


def design_peak_filter(peaks_hz, bandwidth_hz: float, fs: float) -> PeakFilter:
    """The L filter of eq. 3.12 (8.18-8.21) with the given peaks (Hz) and -3 dB bandwidth (Hz)."""
    peaks = np.asarray(peaks_hz, dtype=float)
    if peaks.size == 0 or peaks.max() >= 0.5 * fs:
        raise DesignError(f"peak filter: peaks must lie in (0, {0.5 * fs:g}) Hz (below the Nyquist "
                          f"frequency), got {list(peaks)}")
    if np.any(np.diff(peaks) <= bandwidth_hz) or peaks[0] <= 0.5 * bandwidth_hz:
        raise DesignError(f"peak filter: bandwidth {bandwidth_hz:g} Hz must be smaller than the spacing "
                          f"of the peaks {list(peaks)} Hz")
    om, th = peak_phase_conditions(peaks, bandwidth_hz, fs)
    ap = design_allpass(om, th, fs, what="peak filter")
    return PeakFilter(ap, tuple(float(p) for p in peaks), float(bandwidth_hz))


# ---------------------------------------------------------------------------------------------
# phase compensation (eq. 3.14)


def design_phase_compensator(freqs_hz, advance_samples: int, fs: float) -> AllPass:
    """AP(z) with the phase of z^d at ``freqs_hz`` modulo 2 pi (eq. 3.14: angle z^d = d w).

    A causal all-pass can only lag, so at the n-th target (counted from 1) its phase is
    d w_n - 2 pi n: one 2 pi wrap per target, an all-pass of order 2n (one section per target). The
    other n conditions sit half-way between targets (and between DC and the first), at the mean of
    the neighbouring phases, so that the phase falls evenly instead of in steps that would need
    very sharp sections.
    """
    f = np.asarray(freqs_hz, dtype=float)
    if f.size == 0 or np.any(np.diff(f) <= 0) or f[0] <= 0 or f[-1] >= 0.5 * fs:
        raise DesignError(f"phase compensator: frequencies must rise strictly inside (0, {0.5 * fs:g}) Hz, "
                          f"got {list(f)}")
    w = 2.0 * math.pi * f / fs
    if advance_samples * w[0] >= 2.0 * math.pi:
        raise DesignError(f"phase compensator: an advance of {advance_samples} samples is more than a "
                          f"period of the lowest target {f[0]:g} Hz")
    theta = advance_samples * w - 2.0 * math.pi * np.arange(1, len(w) + 1)
    w_mid = 0.5 * (np.concatenate([[0.0], w[:-1]]) + w)
    th_mid = 0.5 * (np.concatenate([[0.0], theta[:-1]]) + theta)
    om = np.ravel(np.column_stack([w_mid, w]))
    th = np.ravel(np.column_stack([th_mid, theta]))
    return design_allpass(om, th, fs, what="phase compensator")
