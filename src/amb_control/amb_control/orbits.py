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

from amb_control.errors import OrbitError, OrbitFieldError
from amb_driver.framework import records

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


@dataclass(frozen=True, kw_only=True)
class OrbitSettings(records.CheckedRecord):
    """One orbit: shape, frequency, V semi-axis ``a`` (m), ``b / a`` for ovals, motion, sync, phase
    and amplitude ramp (see the module docstring). Each field is checked when the record is built;
    the frequency's upper limit, the Nyquist frequency, when it is used (``validate``)."""

    record_error = OrbitFieldError

    shape: str = records.choice(*SHAPES, default="circle")
    frequency_hz: float = records.number(0.0, None, lo_open=True, unit="Hz", default=100.0)
    amplitude_m: float = records.number(0.0, AMPLITUDE_MAX_M, lo_open=True, unit="m", default=5e-6)
    oval_ratio: float = records.number(0.0, OVAL_RATIO_MAX, lo_open=True, unit="(b / a)", default=0.5)
    motion: str = records.choice(*MOTIONS, default="rotational")
    sync: str = records.choice(*SYNCS, default="time")
    phase_deg: float = records.number(-360.0, 360.0, unit="deg", default=0.0)
    ramp_s: float = records.number(0.0, RAMP_MAX_S, unit="s", default=0.05)

    def validate(self, Ts: float = 1e-4) -> None:
        """Raise ``OrbitFieldError`` if the frequency is not below the Nyquist frequency of ``Ts``."""
        nyquist = 0.5 / Ts
        if self.frequency_hz >= nyquist:
            raise OrbitFieldError("frequency_hz", f"{self.frequency_hz!r} is outside the accepted range "
                                  f"(0, {nyquist:g}) Hz, below the Nyquist frequency of Ts = {Ts:g} s")

    @classmethod
    def from_mapping(cls, data: dict[str, Any], Ts: float = 1e-4) -> "OrbitSettings":
        """Validated settings from a mapping (parameters, YAML; ``records.from_mapping``): missing
        keys take the defaults; an unknown key or a value outside its range is refused, naming it."""
        settings = records.from_mapping(cls, data)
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
