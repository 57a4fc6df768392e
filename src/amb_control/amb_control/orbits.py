"""Circle and oval position references for non-circular machining (eq. 4.1-4.2, sec. 3.4.4).

The cutter carves a circle or an ellipse when the rotor's centre follows ``r_V = a cos(theta)``,
``r_W = b sin(theta)`` (eq. 4.2, b = a for a circle), theta being the cutter angle of eq. 4.1. While
the spindle spins theta comes from the encoder (``sync="encoder"``: a whole harmonic of the spin,
so the orbit is locked to the cutter); at rest from time (``sync="time"``). Sec. 3.4.4 gives two
ways to move the tip: ``rotational`` tracks the orbit at the front bearing (V13, W13) and regulates
the rear (V24, W24) to zero, which amplifies the motion at the tip for less control effort;
``translational`` moves front and rear together. Positions in m, axis order V13, W13, V24, W24.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from amb_control.errors import OrbitError
from amb_driver.framework.config_file import fields_mapping

SHAPES = ("circle", "oval")
MOTIONS = ("rotational", "translational")
SYNCS = ("encoder", "time")
AMPLITUDE_MAX_M = 1e-4
OVAL_RATIO_MAX = 10.0
RAMP_MAX_S = 3600.0
HARMONIC_TOLERANCE = 1e-6
TWO_PI = 2.0 * math.pi


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _num(value: Any) -> float:
    """``value`` as a float, NaN when it is not a finite number (so every range check fails)."""
    return float(value) if _finite(value) else math.nan


@dataclass(frozen=True)
class OrbitSettings:
    """One orbit: shape, frequency, V semi-axis ``a`` (m), ``b / a`` for ovals, motion, sync, phase
    and amplitude ramp (see the module docstring)."""

    shape: str = "circle"
    frequency_hz: float = 100.0
    amplitude_m: float = 5e-6
    oval_ratio: float = 0.5
    motion: str = "rotational"
    sync: str = "time"
    phase_deg: float = 0.0
    ramp_s: float = 0.05

    def validate(self, Ts: float = 1e-4) -> None:
        """Raise ``OrbitError`` naming the first field outside its accepted range (the frequency
        must lie below the Nyquist frequency of the sample time ``Ts``)."""
        for name, choices in (("shape", SHAPES), ("motion", MOTIONS), ("sync", SYNCS)):
            if getattr(self, name) not in choices:
                raise OrbitError(f"{name}: got {getattr(self, name)!r}; accepted: one of "
                                 + ", ".join(repr(c) for c in choices))
        nyquist = 0.5 / Ts
        checks = (
            ("frequency_hz", 0.0 < _num(self.frequency_hz) < nyquist,
             f"(0, {nyquist:g}) Hz, below the Nyquist frequency of Ts = {Ts:g} s"),
            ("amplitude_m", 0.0 < _num(self.amplitude_m) <= AMPLITUDE_MAX_M, f"(0, {AMPLITUDE_MAX_M:g}] m"),
            ("oval_ratio", 0.0 < _num(self.oval_ratio) <= OVAL_RATIO_MAX, f"(0, {OVAL_RATIO_MAX:g}] (b / a)"),
            ("phase_deg", -360.0 <= _num(self.phase_deg) <= 360.0, "[-360, 360] deg"),
            ("ramp_s", 0.0 <= _num(self.ramp_s) <= RAMP_MAX_S, f"[0, {RAMP_MAX_S:g}] s"),
        )
        for name, ok, accepted in checks:
            if not ok:
                raise OrbitError(f"{name}: got {getattr(self, name)!r}; accepted: a number in {accepted}")

    @classmethod
    def from_mapping(cls, data: dict[str, Any], Ts: float = 1e-4) -> "OrbitSettings":
        """Validated settings from a mapping (parameters, YAML); missing keys take the defaults."""
        data = fields_mapping(data, cls, "orbit setting", OrbitError, optional=False)
        settings = cls(**{k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                          for k, v in data.items()})
        settings.validate(Ts)
        return settings


class OrbitReference:
    """The orbit reference of each sample (eq. 4.2), ramped in from ``start_s`` over ``ramp_s``."""

    def __init__(self, settings: OrbitSettings, Ts: float = 1e-4, start_s: float = 0.0) -> None:
        settings.validate(Ts)
        self.settings, self.Ts, self.start_s = settings, Ts, start_s
        self.a = settings.amplitude_m
        self.b = self.a * settings.oval_ratio if settings.shape == "oval" else self.a
        self.phase = math.radians(settings.phase_deg)

    def harmonic(self, spin_hz: float) -> int:
        """``frequency_hz / spin_hz`` as the whole harmonic it must be for an encoder-synced orbit."""
        f = self.settings.frequency_hz
        h = f / spin_hz if _finite(spin_hz) and spin_hz > 0 else math.nan
        n = round(h) if math.isfinite(h) else 0
        if n < 1 or abs(h - n) > HARMONIC_TOLERANCE:
            raise OrbitError(f"sync='encoder': frequency_hz = {f:g} Hz is not a whole multiple of the "
                             f"spin ({spin_hz!r} Hz, ratio {h:.6g}); spin at {f:g} Hz / n or use sync='time'")
        return n

    def angle(self, t_s: float, encoder_angle: float, spin_hz: float) -> float:
        """The cutter angle theta of eq. 4.1-4.2, rad (not wrapped)."""
        if self.settings.sync == "encoder":
            return self.harmonic(spin_hz) * encoder_angle + self.phase
        return TWO_PI * math.fmod(self.settings.frequency_hz * t_s, 1.0) + self.phase

    def reference(self, k: int, t_s: float, encoder_angle: float, spin_hz: float) -> np.ndarray:
        """Positions (V13, W13, V24, W24), m, for sample ``k`` at time ``t_s``: eq. 4.2 on the front
        axes, the rear at zero (rotational) or the same orbit (translational), sec. 3.4.4."""
        theta = self.angle(t_s, encoder_angle, spin_hz)
        ramp = self.settings.ramp_s
        gain = 1.0 if ramp == 0.0 else min(1.0, max(0.0, (t_s - self.start_s) / ramp))
        v, w = gain * self.a * math.cos(theta), gain * self.b * math.sin(theta)
        rear = (v, w) if self.settings.motion == "translational" else (0.0, 0.0)
        return np.array([v, w, *rear])

    def next_reference(self, sensor_sample_k: int, t_k: float, angle_k: float, spin_hz: float,
                       Ts: float | None = None) -> np.ndarray:
        """The reference for sample k + 1 from the data of sample k: the encoder angle one sample on
        at the present spin, ``angle_k + 2 pi spin Ts`` wrapped to [0, 2 pi), and ``t_k + Ts``."""
        Ts = self.Ts if Ts is None else Ts
        angle = (angle_k + TWO_PI * spin_hz * Ts) % TWO_PI
        return self.reference(sensor_sample_k + 1, t_k + Ts, angle, spin_hz)
