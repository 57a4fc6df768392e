"""Power-quality figures of the rectifier from sampled waveforms: THD (eq. 8.2), power factor (eq. 8.1),
the current's phase against the source voltage, and the DC voltage regulation.

All figures are taken over a whole number of source periods (the last ones of the record), so the
harmonics fall on exact DFT bins and no window is needed.

- **THD** (eq. 8.2): sqrt(sum of the harmonics' power / the fundamental's power) of the input
  current, harmonics 2..``n_harmonics`` (40 by default, the range of IEC 61000-3-2), in dB as
  table 8.2 reports it: ``20 log10(THD)`` (so -31 dB is 2.8 %, -51 dB 0.28 %).
- **Phase**: angle of the current's fundamental minus that of the source voltage's, degrees in
  (-180, 180], positive when the current leads.
- **Power factor** (eq. 8.1): cos(phase) / sqrt(1 + THD^2); also the measured one,
  mean(v i) / (rms(v) rms(i)), which equals eq. 8.1 for a sinusoidal source.
- **DC regulation**: 100 (mean(v_dc) - setpoint) / setpoint, percent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _whole_periods(x: np.ndarray, samples_per_period: int, periods: int | None) -> np.ndarray:
    x = np.asarray(x, dtype=float).ravel()
    spp = int(samples_per_period)
    if spp < 2:
        raise ValueError(f"samples_per_period must be at least 2, got {samples_per_period!r}")
    n_avail = len(x) // spp
    if n_avail < 1:
        raise ValueError(f"need at least one whole period ({spp} samples), got {len(x)}")
    n = n_avail if periods is None else int(periods)
    if not 1 <= n <= n_avail:
        raise ValueError(f"periods must be in [1, {n_avail}], got {periods!r}")
    return x[len(x) - n * spp:]


def harmonics(x, samples_per_period: int, n_harmonics: int = 40, periods: int | None = None) -> np.ndarray:
    """Complex peak amplitudes of harmonics 1..n_harmonics of x over its last whole periods.

    ``x = sum_k |X_k| cos(k theta + angle(X_k))`` where theta advances 2 pi per period.
    """
    seg = _whole_periods(x, samples_per_period, periods)
    n_per = len(seg) // int(samples_per_period)
    X = np.fft.rfft(seg) * (2.0 / len(seg))
    top = min(int(n_harmonics), (len(X) - 1) // n_per)
    if top < 1:
        raise ValueError("no harmonic below the Nyquist frequency")
    return X[n_per:(top + 1) * n_per:n_per]


def thd(current, samples_per_period: int, n_harmonics: int = 40, periods: int | None = None) -> float:
    """Eq. 8.2 as a ratio: sqrt(sum_{k>=2} |I_k|^2) / |I_1|."""
    h = harmonics(current, samples_per_period, n_harmonics, periods)
    return float(math.sqrt(np.sum(np.abs(h[1:]) ** 2)) / abs(h[0]))


def thd_db(current, samples_per_period: int, n_harmonics: int = 40, periods: int | None = None) -> float:
    """Eq. 8.2 in dB, 20 log10(THD), as table 8.2."""
    return 20.0 * math.log10(thd(current, samples_per_period, n_harmonics, periods))


def phase_deg(current, voltage, samples_per_period: int, periods: int | None = None) -> float:
    """Fundamental phase of the current minus that of the voltage, degrees in (-180, 180]."""
    i1 = harmonics(current, samples_per_period, 1, periods)[0]
    v1 = harmonics(voltage, samples_per_period, 1, periods)[0]
    d = math.degrees(np.angle(i1) - np.angle(v1))
    return float((d + 180.0) % 360.0 - 180.0) if d != 180.0 else 180.0


def power_factor(thd_ratio: float, phase: float) -> float:
    """Eq. 8.1: cos(phi) / sqrt(1 + THD^2), phi in degrees."""
    return math.cos(math.radians(phase)) / math.sqrt(1.0 + thd_ratio ** 2)


def measured_power_factor(current, voltage, samples_per_period: int, periods: int | None = None) -> float:
    """Real power over apparent power from the samples: mean(v i) / (rms(v) rms(i))."""
    i = _whole_periods(current, samples_per_period, periods)
    v = _whole_periods(voltage, samples_per_period, periods)
    return float(np.mean(v * i) / math.sqrt(np.mean(v * v) * np.mean(i * i)))


def dc_regulation_error_pct(v_dc, setpoint: float, samples_per_period: int, periods: int | None = None) -> float:
    """100 (mean(v_dc) - setpoint) / setpoint over the last whole periods."""
    v = _whole_periods(v_dc, samples_per_period, periods)
    return float(100.0 * (np.mean(v) - setpoint) / setpoint)


@dataclass(frozen=True)
class PowerQuality:
    """The figures of tables 8.2-8.3 and the DC regulation, over ``periods`` source periods."""

    thd: float
    thd_db: float
    phase_deg: float
    power_factor: float
    measured_power_factor: float
    vdc_mean: float
    vdc_error_pct: float
    vdc_ripple_pp: float
    current_fundamental_a: float
    harmonics_db: tuple[float, ...]
    periods: int

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def power_quality(current, source_voltage, v_dc, setpoint: float, samples_per_period: int,
                  periods: int | None = None, n_harmonics: int = 40) -> PowerQuality:
    """All the figures at once (see the module docstring)."""
    h = harmonics(current, samples_per_period, n_harmonics, periods)
    ratio = float(math.sqrt(np.sum(np.abs(h[1:]) ** 2)) / abs(h[0]))
    ph = phase_deg(current, source_voltage, samples_per_period, periods)
    v = _whole_periods(v_dc, samples_per_period, periods)
    n = len(v) // int(samples_per_period)
    return PowerQuality(
        thd=ratio, thd_db=20.0 * math.log10(ratio), phase_deg=ph, power_factor=power_factor(ratio, ph),
        measured_power_factor=measured_power_factor(current, source_voltage, samples_per_period, periods),
        vdc_mean=float(np.mean(v)), vdc_error_pct=float(100.0 * (np.mean(v) - setpoint) / setpoint),
        vdc_ripple_pp=float(np.ptp(v)), current_fundamental_a=float(abs(h[0])),
        harmonics_db=tuple(float(20.0 * math.log10(max(abs(x), 1e-300) / abs(h[0]))) for x in h),
        periods=n)
