"""Sensors of the rig: eddy-current displacement probes, the encoder, and the housing accelerometer.

The feedback probes sit beside, not on, the actuators (sec. 2.3): their output matrix picks the
rotor displacement at the sensor stations, which is why a bending mode with a node between a sensor
and its actuator (sec. 2.3.5, fig. 2.12) couples the axes so strongly. Every displacement probe is
mounted on the housing, so it reads the rotor relative to the housing. Each probe is a first-order
low-pass (its bandwidth) followed by white noise and a mid-tread ADC over +/- range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from amb_driver.rig import AccelerometerSpec, EncoderSpec, SensorSpec

TWO_PI = 2.0 * math.pi
# np.clip's Python wrapper costs microseconds on an 8-element array; its ufunc does the same in a
# fraction of that (the simulator converts every sample).
_clip = getattr(getattr(np, "_core", None), "umath", None)
_clip = getattr(_clip, "clip", None) or np.clip


def sensor_pole_rad_s(bandwidth_hz: float) -> float:
    """Pole of a first-order sensor front end, dy/dt = w_s (x - y)."""
    return TWO_PI * bandwidth_hz


def first_order_response(frequency_hz: float, bandwidth_hz: float) -> complex:
    """Frequency response 1 / (1 + j f / f_c) of a first-order sensor or amplifier."""
    return 1.0 / complex(1.0, frequency_hz / bandwidth_hz)


@dataclass(frozen=True)
class Digitizer:
    """Noise and mid-tread quantization of a bank of channels sharing one vectorized conversion.

    Readings beyond the ADC span saturate at its end codes, as a real converter does; the true state
    is never touched.
    """

    lsb: np.ndarray  # (n,) step per channel, m (or m/s^2)
    lower: np.ndarray  # (n,) lowest code value
    upper: np.ndarray  # (n,) highest code value
    noise_rms: np.ndarray  # (n,) white noise per channel

    @property
    def inv_lsb(self) -> np.ndarray:
        return self._inv_lsb

    def __post_init__(self) -> None:
        object.__setattr__(self, "_inv_lsb", 1.0 / self.lsb)

    @classmethod
    def for_channels(cls, probes: list[SensorSpec], accelerometer: AccelerometerSpec | None = None) -> Digitizer:
        """Channels of the displacement probes, then (if given) the accelerometer's V and W."""
        lsb = [s.lsb_m for s in probes]
        bits = [s.adc_bits for s in probes]
        noise = [s.noise_rms_m for s in probes]
        if accelerometer is not None:
            lsb += [accelerometer.lsb_m_s2] * 2
            bits += [accelerometer.adc_bits] * 2
            noise += [accelerometer.noise_rms_m_s2] * 2
        lsb_a = np.array(lsb)
        half = np.array([2.0 ** (b - 1) for b in bits])
        return cls(lsb=lsb_a, lower=-half * lsb_a, upper=(half - 1.0) * lsb_a, noise_rms=np.array(noise))

    def convert(self, analog: np.ndarray) -> np.ndarray:
        """ADC codes (as physical values) of already-noisy analog readings."""
        q = analog * self.inv_lsb
        np.rint(q, out=q)
        q *= self.lsb
        _clip(q, self.lower, self.upper, out=q)
        return q


def quantize(value: float, lsb: float, bits: int) -> float:
    """One mid-tread ADC conversion of a scalar reading (codes -2^(bits-1) .. 2^(bits-1) - 1)."""
    code = math.floor(value / lsb + 0.5)
    half = 1 << (bits - 1)
    code = -half if code < -half else (half - 1 if code > half - 1 else code)
    return code * lsb


def encoder_angle(angle_rad: float, spec: EncoderSpec) -> float:
    """The encoder's reading of the rotor angle: quantized to its counts and wrapped into [0, 2 pi)."""
    counts = spec.counts_per_rev
    turns = angle_rad / TWO_PI
    code = math.floor((turns - math.floor(turns)) * counts)
    if code >= counts:  # round-off right below a full turn
        code = 0
    return code * (TWO_PI / counts)


def accelerometer_pole_rad_s(spec: AccelerometerSpec) -> float:
    """Pole of the accelerometer's first-order bandwidth."""
    return TWO_PI * spec.bandwidth_hz
