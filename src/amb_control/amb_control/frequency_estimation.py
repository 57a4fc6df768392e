"""Frequency estimation for the adaptive internal model (sec. 6.1.3-6.1.4): the disturbance
observer whose residual carries the disturbance, Regalia's normalized-lattice adaptive notch that
tracks a frequency in it, a cascade of those for several frequencies (fig. 6.5), and a peer to
measure them against, a short-time FFT peak tracker.

- ``DisturbanceObserver``: the steady-state Kalman filter on the open-loop model (eq. 6.6-6.7). Its
  residual is ``M~ d`` (eq. 6.11) whatever the controller does, so it keeps the disturbance's
  frequency when the internal model has driven y to zero there (y itself would lose it).
- ``LatticeNotch``: one adaptive notch ``H = (1 + A) / 2`` (eq. 6.12) with A the second-order
  normalized lattice all-pass of fig. 6.4 (rotations by theta_2, outside, and theta_1, inside): the
  notch sits at ``cos w = -sin theta_1``, its width is set by theta_2. theta_1 follows the
  normalized gradient law of eq. 6.13-6.14. Several channels share one theta_1 (the same
  frequency is in every axis of the rotor): the gradient and the normalization sum over them.
- ``CascadedNotches``: p notches in series (fig. 6.5), each fed with what the ones before it leave.
- ``FftPeakTracker``: the peak of a Hann-windowed FFT over a sliding window, refined by parabolic
  interpolation of the log magnitude (the standard sub-bin estimate), the p largest separated peaks.

Plain numpy and scipy; no rclpy. The estimators take one sample per ``step`` and cost a few
microseconds (``benchmarks/controller_step.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from amb_control.errors import DesignError, DesignParamsFieldError
from amb_driver.framework import records

TWO_PI = 2.0 * math.pi


def notch_sine(f_hz: float, fs: float) -> float:
    """sin theta_1 of the lattice notch at ``f_hz``: ``-cos w`` (fig. 6.4)."""
    return -math.cos(TWO_PI * f_hz / fs)


def bandwidth_sine(bandwidth_hz: float, fs: float) -> float:
    """sin theta_2 for a notch of -3 dB width ``bandwidth_hz``: ``(1 - tan(B/2)) / (1 + tan(B/2))``
    (the all-pass's pole radius squared, [Reg91])."""
    t = math.tan(0.5 * TWO_PI * bandwidth_hz / fs)
    return (1.0 - t) / (1.0 + t)


@dataclass(frozen=True, kw_only=True)
class EstimatorSettings(records.CheckedRecord):
    """Tuning of the lattice notches (sec. 6.2.1 names the trade-offs; the dissertation prints no
    values, the defaults are this rig's, justified in docs/architecture.md "Adaptive internal model").

    Attributes:
        forgetting: lambda of eq. 6.14. The memory is ``1 / (1 - lambda)`` samples: 0.999 is 0.1 s
            at 10 kHz, which holds the spin estimate to a fraction of a hertz on this rig's residual
            and still follows a 100 Hz/s ramp with a lag of about 0.1 Hz per Hz/s.
        notch_bandwidth_hz: the estimator's notch width (theta_2): narrower resolves two
            frequencies closer together, wider converges from farther away.
        band_low_hz, band_high_hz: the band the estimates are held in (the internal model's band).
    """

    record_error = DesignParamsFieldError

    forgetting: float = records.number(0.9, 0.99999, default=0.999)
    notch_bandwidth_hz: float = records.number(0.5, 500.0, unit="Hz", default=20.0)
    band_low_hz: float = records.number(1.0, 5000.0, unit="Hz", default=20.0)
    band_high_hz: float = records.number(1.0, 5000.0, unit="Hz", default=400.0)

    def _check(self) -> None:
        if not self.band_low_hz < self.band_high_hz:
            raise DesignParamsFieldError("band_high_hz", f"{self.band_high_hz!r} must exceed band_low_hz = "
                                         f"{self.band_low_hz!r}")

    @property
    def memory_samples(self) -> float:
        return 1.0 / (1.0 - self.forgetting)


class LatticeNotch:
    """One adaptive notch of Regalia's normalized lattice (eq. 6.12-6.14), shared by ``n_ch`` channels.

    ``step(u)`` takes sample k of every channel and returns the notch output e_k per channel (what
    the next notch of a cascade sees). ``frequency_hz`` is the estimate, ``variance_hz2`` its
    variance over the estimator's memory (exponentially weighted with lambda).
    """

    def __init__(self, settings: EstimatorSettings, fs: float, n_ch: int, initial_hz: float) -> None:
        if not settings.band_high_hz < 0.5 * fs:
            raise DesignError(f"band_high_hz: {settings.band_high_hz:g} Hz must lie below the Nyquist "
                              f"frequency {0.5 * fs:g} Hz")
        self.settings = settings
        self.fs = fs
        s2 = bandwidth_sine(settings.notch_bandwidth_hz, fs)
        self._s2, self._c2 = s2, math.sqrt(max(0.0, 1.0 - s2 * s2))
        # theta_1 = asin(-cos w) rises with w: the band's ends bound it
        self._lo = math.asin(notch_sine(settings.band_low_hz, fs))
        self._hi = math.asin(notch_sine(settings.band_high_hz, fs))
        self._lam = settings.forgetting
        self._warm = int(math.ceil(0.1 * settings.memory_samples))
        self._initial = min(max(float(initial_hz), settings.band_low_hz), settings.band_high_hz)
        self._x1 = [0.0] * n_ch     # the inner delay (x_1 of eq. 6.13)
        self._x2 = [0.0] * n_ch     # the outer delay
        self._e = [0.0] * n_ch
        self.reset()

    def reset(self) -> None:
        self._theta = math.asin(notch_sine(self._initial, self.fs))
        self._x1[:] = [0.0] * len(self._x1)
        self._x2[:] = [0.0] * len(self._x2)
        self._power = 0.0
        self._k = 0
        self.frequency_hz = self._initial
        self._mean = self._initial
        self.variance_hz2 = 0.0

    def step(self, u) -> list[float]:
        """Sample k of the input per channel; the notch output e_k (eq. 6.12) per channel.

        Plain floats per channel: on four channels numpy's per-call overhead would dominate (the
        whole add-on step is timed by ``benchmarks/controller_step.py``)."""
        s2, c2 = self._s2, self._c2
        s1, c1 = math.sin(self._theta), math.cos(self._theta)
        x1, x2, e = self._x1, self._x2, self._e
        h = 0.5 * (1.0 + s2)
        grad = power = 0.0
        for i, ui in enumerate(u):
            a, b = x1[i], x2[i]
            f1 = c2 * ui - s2 * b                    # outer rotation (theta_2)
            ei = h * ui + 0.5 * c2 * b               # e = (u + A u) / 2, A u = s2 u + c2 x2
            e[i] = ei
            grad += ei * a                           # eq. 6.13's gradient, x_1 before the update
            power += a * a
            x2[i] = s1 * f1 + c1 * a                 # inner rotation (theta_1)
            x1[i] = c1 * f1 - s1 * a
        self._power = self._lam * self._power + power            # eq. 6.14's sum
        self._k += 1
        if self._k > self._warm and self._power > 0.0:
            theta = self._theta - grad / self._power                     # eq. 6.13
            self._theta = min(max(theta, self._lo), self._hi)
            f = math.acos(-math.sin(self._theta)) * self.fs / TWO_PI
            lam = self._lam
            d = f - self._mean
            self._mean += (1.0 - lam) * d
            self.variance_hz2 = lam * (self.variance_hz2 + (1.0 - lam) * d * d)
            self.frequency_hz = f
        return e


class CascadedNotches:
    """p lattice notches in series (fig. 6.5): notch i sees what notches 1..i-1 left of the input.

    ``step(u)`` updates every notch; ``frequencies_hz`` and ``std_hz`` are their estimates. The
    initial frequencies spread the notches over the band unless given."""

    def __init__(self, settings: EstimatorSettings, fs: float, n_ch: int, count: int,
                 initial_hz: tuple[float, ...] | None = None) -> None:
        if count < 1:
            raise DesignError(f"frequencies: {count!r}; accepted: 1 or more")
        if initial_hz is None or len(initial_hz) != count:
            lo, hi = settings.band_low_hz, settings.band_high_hz
            initial_hz = tuple(lo + (hi - lo) * (i + 1) / (count + 1) for i in range(count))
        self.notches = [LatticeNotch(settings, fs, n_ch, f) for f in initial_hz]
        self.frequencies_hz = np.array([n.frequency_hz for n in self.notches])

    def reset(self) -> None:
        for n in self.notches:
            n.reset()
        self.frequencies_hz[:] = [n.frequency_hz for n in self.notches]

    def step(self, u) -> np.ndarray:
        if isinstance(u, np.ndarray):
            u = u.tolist()
        for i, notch in enumerate(self.notches):
            u = notch.step(u)
            self.frequencies_hz[i] = notch.frequency_hz
        return self.frequencies_hz

    @property
    def std_hz(self) -> np.ndarray:
        return np.sqrt([n.variance_hz2 for n in self.notches])


class FftPeakTracker:
    """The peer of the lattice: every ``hop`` samples, the ``count`` largest peaks of the Hann-windowed
    spectrum of the last ``window`` samples (channels' powers summed) inside the band, each refined
    by a parabola through the log magnitudes of its bin and its two neighbours. Estimates are held
    between hops; their lag is about half a window."""

    def __init__(self, fs: float, window: int, hop: int, band_hz: tuple[float, float], count: int = 1,
                 initial_hz: tuple[float, ...] | None = None) -> None:
        if window < 16 or hop < 1:
            raise DesignError(f"FFT tracker: window {window} (>= 16) and hop {hop} (>= 1) samples")
        self.fs, self.window, self.hop, self.count = fs, window, hop, count
        self._freqs = np.fft.rfftfreq(window, 1.0 / fs)
        self._in_band = np.nonzero((self._freqs >= band_hz[0]) & (self._freqs <= band_hz[1]))[0]
        if len(self._in_band) < count:
            raise DesignError(f"FFT tracker: the band {band_hz} Hz holds fewer than {count} bins of "
                              f"{fs / window:g} Hz")
        self._hann = np.hanning(window)
        self._buffer: np.ndarray | None = None
        self._k = 0
        lo, hi = band_hz
        self.frequencies_hz = np.array(initial_hz if initial_hz is not None else
                                       [lo + (hi - lo) * (i + 1) / (count + 1) for i in range(count)], float)

    def step(self, u: np.ndarray) -> np.ndarray:
        u = np.atleast_1d(np.asarray(u, float))
        if self._buffer is None:
            self._buffer = np.zeros((self.window, len(u)))
        self._buffer[self._k % self.window] = u
        self._k += 1
        if self._k >= self.window and self._k % self.hop == 0:
            self._estimate()
        return self.frequencies_hz

    def _estimate(self) -> None:
        start = self._k % self.window
        block = np.roll(self._buffer, -start, axis=0) * self._hann[:, None]
        power = np.sum(np.abs(np.fft.rfft(block, axis=0)) ** 2, axis=1)
        found = []
        candidates = self._in_band[np.argsort(power[self._in_band])[::-1]]
        for i in candidates:
            if 0 < i < len(power) - 1 and power[i] >= power[i - 1] and power[i] >= power[i + 1]:
                if all(abs(i - j) > 2 for j in found):
                    found.append(int(i))
            if len(found) == self.count:
                break
        estimates = []
        for i in found:
            a, b, c = np.log(power[i - 1:i + 2] + 1e-300)
            shift = 0.5 * (a - c) / (a - 2.0 * b + c) if a - 2.0 * b + c < 0 else 0.0
            estimates.append((i + shift) * self.fs / self.window)
        if len(estimates) == self.count:
            # keep each estimate on the track nearest its last value (the peaks' order is by power)
            old = list(self.frequencies_hz)
            for f in sorted(estimates, key=lambda f: min(abs(f - o) for o in old)):
                j = int(np.argmin([abs(f - o) if o is not None else math.inf for o in old]))
                self.frequencies_hz[j] = f
                old[j] = None


class HighPass:
    """A second-order Butterworth high-pass per channel (direct form II transposed, plain floats):
    the residual before the estimators, so that its DC and low-frequency drift, which no line of
    the band carries, do not pull a notch to the band's lower end (a lattice notch descends the
    power of what it lets through, and DC passes every notch)."""

    def __init__(self, cutoff_hz: float, fs: float, n_ch: int) -> None:
        import scipy.signal

        b, a = scipy.signal.butter(2, cutoff_hz, btype="highpass", fs=fs)
        self._b = [float(x) for x in b]
        self._a = [float(x) for x in a]
        self._z1 = [0.0] * n_ch
        self._z2 = [0.0] * n_ch
        self._y = [0.0] * n_ch

    def reset(self) -> None:
        n = len(self._z1)
        self._z1[:] = [0.0] * n
        self._z2[:] = [0.0] * n

    def step(self, u) -> list[float]:
        b0, b1, b2 = self._b
        _, a1, a2 = self._a
        z1, z2, y = self._z1, self._z2, self._y
        for i, ui in enumerate(u):
            yi = b0 * ui + z1[i]
            z1[i] = b1 * ui - a1 * yi + z2[i]
            z2[i] = b2 * ui - a2 * yi
            y[i] = yi
        return y


class DisturbanceObserver:
    """The steady-state Kalman predictor on the open-loop model (eq. 6.6-6.7)::

        x^(k+1) = (A_p - L C_p) x^(k) + B_p u(k) + L y(k),      r(k) = y(k) - C_p x^(k)

    With no model error ``r = M~ d`` (eq. 6.11): a filtered image of the disturbance, whatever the
    loop does. ``L`` comes from the discrete Riccati equation with the process noise entering
    through B_p (``process_noise``, in A^2 of current per unit measurement variance).
    """

    def __init__(self, A, B, C, L) -> None:
        A, B, C, L = (np.asarray(x, float) for x in (A, B, C, L))
        n, m, p = A.shape[0], B.shape[1], C.shape[0]
        if B.shape != (n, m) or C.shape != (p, n) or L.shape != (n, p):
            raise DesignError(f"observer: inconsistent shapes A {A.shape}, B {B.shape}, C {C.shape}, L {L.shape}")
        self.A, self.B, self.C, self.L = A, B, C, L
        self.A_obs = A - L @ C
        if np.max(np.abs(np.linalg.eigvals(self.A_obs))) >= 1.0:
            raise DesignError("observer: A - L C is not stable")
        self._M = np.ascontiguousarray(np.hstack([self.A_obs, B, L]))   # x+ = M [x; u; y]
        self._C = np.ascontiguousarray(C)
        self._z = np.zeros(n + m + p)
        self._n, self._m = n, m
        self._r = np.zeros(p)
        self._Cx = np.zeros(p)
        self._x_next = np.zeros(n)

    def fresh(self) -> DisturbanceObserver:
        """The same observer at rest (each runtime runs its own)."""
        return DisturbanceObserver(self.A, self.B, self.C, self.L)

    @classmethod
    def design(cls, A, B, C, process_noise: float = 1.0) -> DisturbanceObserver:
        """The Kalman gain for ``Q = process_noise B B'``, ``R = I`` (predictor form)."""
        import scipy.linalg

        A, B, C = (np.asarray(x, float) for x in (A, B, C))
        Q = process_noise * B @ B.T
        R = np.eye(C.shape[0])
        P = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R)
        L = A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
        return cls(A, B, C, L)

    def reset(self) -> None:
        self._z[:] = 0.0

    def step(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        """r_k = y_k - C x^_k, then x^_{k+1} from u_k and y_k."""
        n, m = self._n, self._m
        z = self._z
        np.dot(self._C, z[:n], out=self._Cx)
        np.subtract(y, self._Cx, out=self._r)
        z[n:n + m] = u
        z[n + m:] = y
        np.dot(self._M, z, out=self._x_next)
        z[:n] = self._x_next
        return self._r
