"""Faults the simulator can inject at a chosen sample, for the fault detection of sec. 4.4.

Five classes, each what goes wrong on a real spindle:

- ``sensor_gain``: one feedback probe reads ``gain`` times the true displacement (a drifting
  probe driver, a loose target ring);
- ``sensor_dropout``: one probe reads exactly zero (a lost signal) for ``duration_s``;
- ``actuator_gain``: one axis' amplifiers deliver ``gain`` times the commanded control current (a
  failing power stage, shorted turns);
- ``amplifier_saturation``: one axis' control current is clipped to ``limit_a`` (a supply sagging
  under load);
- ``plant_change``: a spring of ``tip_stiffness_n_per_m`` between the tool tip and the ground (a
  rub, a crash); it acts through the tip-force input, evaluated at each sample like the cutting
  force, but not through the tool's dynamometer, which does not read it (the fault monitor takes
  what the dynamometer reads as a known input, and must see this as the plant change it is).

A fault starts at sample ``at_sample`` and lasts ``duration_s`` of simulated time (``inf``: until
cleared). Settings are checked on construction with the field and accepted range in the error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from amb_driver.errors import SettingError
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.rig import AXES

FAULT_KINDS = ("sensor_gain", "sensor_dropout", "actuator_gain", "amplifier_saturation", "plant_change")
AXIS_FAULTS = ("sensor_gain", "sensor_dropout", "actuator_gain", "amplifier_saturation")
SENSOR_FAULTS = ("sensor_gain", "sensor_dropout")
ACTUATOR_FAULTS = ("actuator_gain", "amplifier_saturation")

GAIN_RANGE = (0.0, 2.0)
LIMIT_RANGE_A = (0.0, 100.0)
STIFFNESS_RANGE_N_PER_M = (0.0, 1e9)

#: The driver's fault.* parameters (also what a scenario's run `fault:` block may set).
FAULT_PARAMETERS = [
    ParameterSpec("fault.kind", str, "none", "inject a fault of this class with the fault.* values; "
                  "none clears every injected fault", choices=("none",) + FAULT_KINDS),
    ParameterSpec("fault.at_sample", int, -1, "first sample of the fault; -1: the next sample", lo=-1, hi=2**62),
    ParameterSpec("fault.axis", str, "V13", "axis of a sensor or actuator fault", choices=AXES),
    ParameterSpec("fault.gain", float, 0.5, "sensor_gain, actuator_gain: the factor", lo=GAIN_RANGE[0],
                  hi=GAIN_RANGE[1]),
    ParameterSpec("fault.limit_a", float, 0.5, "amplifier_saturation: the control-current limit, A",
                  lo=LIMIT_RANGE_A[0], hi=LIMIT_RANGE_A[1]),
    ParameterSpec("fault.tip_stiffness_n_per_m", float, 1e6, "plant_change: spring from tip to ground, N/m",
                  lo=STIFFNESS_RANGE_N_PER_M[0], hi=STIFFNESS_RANGE_N_PER_M[1]),
    ParameterSpec("fault.duration_s", float, 0.0, "how long the fault lasts, s of simulated time; 0: until cleared",
                  lo=0.0, hi=1e6),
]


@dataclass(frozen=True)
class InjectedFault:
    """One fault: its class, when it starts (sample index) and for how long, and its size."""

    kind: str
    at_sample: int
    axis: str = "V13"
    gain: float = 1.0
    limit_a: float = 0.0
    tip_stiffness_n_per_m: float = 0.0
    duration_s: float = math.inf

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise SettingError("fault.kind", f"{self.kind!r} is not a fault class; accepted: {', '.join(FAULT_KINDS)}")
        if isinstance(self.at_sample, bool) or not isinstance(self.at_sample, int) or self.at_sample < 0:
            raise SettingError("fault.at_sample", f"must be a sample index >= 0, got {self.at_sample!r}")
        if self.axis not in AXES:
            raise SettingError("fault.axis", f"{self.axis!r} is not an axis; accepted: {', '.join(AXES)}")
        _check_range("fault.gain", self.gain, GAIN_RANGE, "")
        _check_range("fault.limit_a", self.limit_a, LIMIT_RANGE_A, " A")
        _check_range("fault.tip_stiffness_n_per_m", self.tip_stiffness_n_per_m, STIFFNESS_RANGE_N_PER_M, " N/m")
        d = self.duration_s
        if not isinstance(d, (int, float)) or isinstance(d, bool) or math.isnan(d) or d <= 0:
            raise SettingError("fault.duration_s", f"must be a time > 0 s (inf: until cleared), got {d!r}")

    @property
    def axis_index(self) -> int:
        return AXES.index(self.axis)

    def end_sample(self, Ts: float) -> float:
        """First sample after the fault (``inf`` for a lasting one)."""
        return math.inf if math.isinf(self.duration_s) else self.at_sample + round(self.duration_s / Ts)

    def active(self, k: int, Ts: float) -> bool:
        return self.at_sample <= k < self.end_sample(Ts)

    def describe(self) -> str:
        size = {"sensor_gain": f"gain {self.gain:g}", "sensor_dropout": "reads zero",
                "actuator_gain": f"gain {self.gain:g}", "amplifier_saturation": f"limit {self.limit_a:g} A",
                "plant_change": f"tip stiffness {self.tip_stiffness_n_per_m:g} N/m"}[self.kind]
        where = f" on {self.axis}" if self.kind in AXIS_FAULTS else ""
        lasting = "" if math.isinf(self.duration_s) else f" for {self.duration_s:g} s"
        return f"{self.kind}{where}, {size}, from sample {self.at_sample}{lasting}"


def _check_range(name: str, value, bounds: tuple[float, float], unit: str) -> None:
    lo, hi = bounds
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not lo <= value <= hi:
        raise SettingError(name, f"{value!r} is outside the accepted range [{lo:g}, {hi:g}]{unit}")


class FaultSet:
    """The faults injected into one simulator, applied per sample (module docstring)."""

    def __init__(self, Ts: float) -> None:
        self.Ts = Ts
        self.faults: list[InjectedFault] = []

    def __bool__(self) -> bool:
        return bool(self.faults)

    def add(self, fault: InjectedFault) -> None:
        self.faults.append(fault)

    def remove(self, faults: tuple[InjectedFault, ...]) -> None:
        """Remove these faults (the same objects; a fault added since stays)."""
        self.faults = [f for f in self.faults if all(f is not g for g in faults)]

    def _active(self, k: int, kinds: tuple[str, ...]):
        return [f for f in self.faults if f.kind in kinds and f.active(k, self.Ts)]

    def measurement(self, k: int, analog) -> None:
        """Sensor faults on the analog feedback readings of sample k (in place, channels 0-3)."""
        for f in self._active(k, SENSOR_FAULTS):
            a = f.axis_index
            analog[a] = analog[a] * f.gain if f.kind == "sensor_gain" else 0.0

    def currents(self, k: int, u: list[float]) -> list[float]:
        """Actuator faults on the control currents commanded at sample k."""
        for f in self._active(k, ACTUATOR_FAULTS):
            a = f.axis_index
            if f.kind == "actuator_gain":
                u[a] *= f.gain
            else:
                u[a] = max(-f.limit_a, min(f.limit_a, u[a]))
        return u

    def tip_stiffness(self, k: int) -> float:
        """Total added tip stiffness at sample k, N/m."""
        return sum(f.tip_stiffness_n_per_m for f in self._active(k, ("plant_change",)))
