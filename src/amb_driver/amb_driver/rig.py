"""The rig description: typed, frozen records for every part of the spindle and a validating YAML loader.

Every number in a rig file is checked against the range written next to its field here, and an error
names the YAML path (for example ``bearings.front.bias_current_a``) and the accepted range. Positions
along the rotor are axial coordinates in metres measured from the tool tip (s = 0) towards the rear.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from amb_driver.errors import RigConfigError
from amb_driver.framework import records

RIG_FORMAT_VERSION = 1
AXES = ("V13", "W13", "V24", "W24")
TIP_AXES = ("V", "W")
RUNOUT_HARMONICS = 6


# ---------------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True, kw_only=True)
class SamplingSpec:
    """The real-time target's loop rate (10 kHz in the dissertation, sec. 2.1)."""

    rate_hz: float = records.number(100.0, 100_000.0, unit="Hz")

    @property
    def Ts(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True, kw_only=True)
class Material:
    """Isotropic shaft material."""

    youngs_modulus_pa: float = records.number(1e9, 1e12, unit="Pa")
    density_kg_m3: float = records.number(500.0, 25_000.0, unit="kg/m^3")
    poisson_ratio: float = records.number(0.0, 0.5, hi_open=True)

    @property
    def shear_modulus_pa(self) -> float:
        return self.youngs_modulus_pa / (2.0 * (1.0 + self.poisson_ratio))


@dataclass(frozen=True, kw_only=True)
class ShaftSegment:
    """A uniform (possibly hollow) cylindrical piece of shaft; segments follow each other from the tip."""

    length_m: float = records.number(0.0, 2.0, lo_open=True, unit="m")
    outer_diameter_m: float = records.number(0.0, 0.5, lo_open=True, unit="m")
    inner_diameter_m: float = records.number(0.0, 0.5, unit="m", default=0.0)


@dataclass(frozen=True, kw_only=True)
class Disk:
    """A rigid disk (motor rotor, tool holder, lamination stack) lumped at one axial position."""

    name: str
    position_m: float = records.number(0.0, 2.0, unit="m")
    mass_kg: float = records.number(0.0, 100.0, unit="kg")
    polar_inertia_kg_m2: float = records.number(0.0, 1.0, unit="kg m^2")
    diametral_inertia_kg_m2: float = records.number(0.0, 1.0, unit="kg m^2")


@dataclass(frozen=True, kw_only=True)
class RotorSpec:
    """The flexible rotor: shaft segments, rigid disks and the finite-element and modal settings."""

    material: Material
    segments: tuple[ShaftSegment, ...]
    disks: tuple[Disk, ...] = records.keyed()
    beam_theory: str = records.choice("timoshenko", "rayleigh", "euler_bernoulli", default="timoshenko")
    max_element_length_m: float = records.number(0.001, 0.5, unit="m", default=0.02)
    modal_damping_ratio: float = records.number(0.0, 0.2, unit="", default=0.005)
    mode_cutoff_hz: float = records.number(100.0, 100_000.0, unit="Hz", default=5000.0)

    @property
    def length_m(self) -> float:
        return math.fsum(s.length_m for s in self.segments)


@dataclass(frozen=True, kw_only=True)
class BearingSpec:
    """One radial magnetic bearing: opposing coil pairs on V and W with a software bias current (eq. 2.1).

    ``force_constant_n_m2_per_a2`` is k of eq. 2.1, so one coil at current I across the nominal gap g
    pulls k I^2 / g^2; the load capacity is k I_max^2 / g^2.
    """

    position_m: float = records.number(0.0, 2.0, unit="m")
    nominal_gap_m: float = records.number(1e-5, 5e-3, unit="m")
    force_constant_n_m2_per_a2: float = records.number(0.0, 1e-2, lo_open=True, unit="N m^2/A^2")
    bias_current_a: float = records.number(0.0, 50.0, lo_open=True, unit="A")
    max_coil_current_a: float = records.number(0.0, 100.0, lo_open=True, unit="A")

    @property
    def load_capacity_n(self) -> float:
        return self.force_constant_n_m2_per_a2 * self.max_coil_current_a ** 2 / self.nominal_gap_m ** 2


@dataclass(frozen=True, kw_only=True)
class BearingsSpec:
    front: BearingSpec
    rear: BearingSpec


@dataclass(frozen=True, kw_only=True)
class AmplifierSpec:
    """PWM current amplifiers, modelled as a first-order current loop per coil."""

    bandwidth_hz: float = records.number(10.0, 100_000.0, unit="Hz")


@dataclass(frozen=True, kw_only=True)
class SensorSpec:
    """An eddy-current displacement sensor pair (V and W) with its bandwidth, noise and ADC."""

    position_m: float = records.number(0.0, 2.0, unit="m")
    bandwidth_hz: float = records.number(10.0, 1_000_000.0, unit="Hz")
    noise_rms_m: float = records.number(0.0, 1e-5, unit="m")
    adc_bits: int = records.number(4, 32)
    range_m: float = records.number(0.0, 0.1, lo_open=True, unit="m")

    @property
    def lsb_m(self) -> float:
        """ADC step over the full span (-range, +range)."""
        return 2.0 * self.range_m / 2 ** self.adc_bits


@dataclass(frozen=True, kw_only=True)
class SensorsSpec:
    """Feedback sensors (front pair V13/W13, rear pair V24/W24, not collocated, sec. 2.3) and tip sensors."""

    front: SensorSpec
    rear: SensorSpec
    tip: SensorSpec


@dataclass(frozen=True, kw_only=True)
class BackupBearingSpec:
    position_m: float = records.number(0.0, 2.0, unit="m")
    clearance_m: float = records.number(1e-6, 5e-3, unit="m")


@dataclass(frozen=True, kw_only=True)
class BackupBearingsSpec:
    """Touchdown bearings: a stiff, damped circular contact beyond the radial clearance."""

    front: BackupBearingSpec
    rear: BackupBearingSpec
    contact_stiffness_n_m: float = records.number(1e5, 1e10, unit="N/m")
    contact_damping_n_s_m: float = records.number(0.0, 1e7, unit="N s/m")


@dataclass(frozen=True, kw_only=True)
class HousingSpec:
    """The stator housing as a rigid mass on isolating springs (V and W), carrying the sensors."""

    mass_kg: float = records.number(0.1, 10_000.0, unit="kg")
    natural_frequency_hz: float = records.number(0.1, 5000.0, unit="Hz")
    damping_ratio: float = records.number(0.0, 2.0, unit="")


@dataclass(frozen=True, kw_only=True)
class AccelerometerSpec:
    """Housing accelerometer (ch. 5) with a first-order bandwidth, white noise and an ADC over +/- range."""

    bandwidth_hz: float = records.number(1.0, 1_000_000.0, unit="Hz")
    noise_rms_m_s2: float = records.number(0.0, 100.0, unit="m/s^2")
    adc_bits: int = records.number(4, 32)
    range_m_s2: float = records.number(0.0, 1e5, lo_open=True, unit="m/s^2")

    @property
    def lsb_m_s2(self) -> float:
        return 2.0 * self.range_m_s2 / 2 ** self.adc_bits


@dataclass(frozen=True, kw_only=True)
class EncoderSpec:
    counts_per_rev: int = records.number(4, 1 << 24)


@dataclass(frozen=True, kw_only=True)
class SpinDriveSpec:
    """Induction-motor spin drive: follows a setpoint at a ramp rate (spin-up to 500 Hz and back, ch. 5-7)."""

    max_speed_hz: float = records.number(0.0, 5000.0, lo_open=True, unit="Hz")
    default_ramp_hz_per_s: float = records.number(0.0, 1e6, lo_open=True, unit="Hz/s")


@dataclass(frozen=True, kw_only=True)
class UnbalanceMass:
    """Mass unbalance U = m e at a disk, at an angle from the encoder zero in the spin direction."""

    disk: str
    kg_m: float = records.number(0.0, 1e-2, unit="kg m")
    phase_deg: float = records.number(-360.0, 360.0, unit="deg")


@dataclass(frozen=True, kw_only=True)
class UnbalanceSpec:
    """Synchronous unbalance forces U Omega^2 at the named disks, scaled as a whole."""

    enabled: bool
    scale: float = records.number(0.0, 100.0)
    masses: tuple[UnbalanceMass, ...] = ()


@dataclass(frozen=True, kw_only=True)
class RunoutProfile:
    """Sensor-target out-of-roundness at one sensor pair: amplitude and phase of harmonics 1x..6x."""

    amplitude_m: tuple[float, ...] = records.numbers(0.0, 1e-4, length=RUNOUT_HARMONICS, unit="m")
    phase_deg: tuple[float, ...] = records.numbers(-360.0, 360.0, length=RUNOUT_HARMONICS, unit="deg")


@dataclass(frozen=True, kw_only=True)
class RunoutSpec:
    enabled: bool
    scale: float = records.number(0.0, 100.0)
    front: RunoutProfile
    rear: RunoutProfile


@dataclass(frozen=True, kw_only=True)
class HumSpec:
    """Mains hum at 60 and 180 Hz picked up by the four feedback sensors (sec. 3.3).

    ``phase_deg`` is the 60 Hz phase per probe; the 180 Hz component, a harmonic of the same mains
    waveform, has three times that phase.
    """

    enabled: bool
    scale: float = records.number(0.0, 100.0)
    amplitude_60hz_m: float = records.number(0.0, 1e-4, unit="m")
    amplitude_180hz_m: float = records.number(0.0, 1e-4, unit="m")
    phase_deg: tuple[float, ...] = records.numbers(-360.0, 360.0, length=4, unit="deg")


@dataclass(frozen=True, kw_only=True)
class BroadbandSpec:
    """White noise through a 4th-order Butterworth low-pass added at the sensor outputs (sec. 7.3.4)."""

    enabled: bool
    rms_m: float = records.number(0.0, 1e-4, unit="m")
    cutoff_hz: float = records.number(1.0, 4900.0, unit="Hz")


@dataclass(frozen=True, kw_only=True)
class CurrentNoiseSpec:
    """White noise on each amplifier's coil current (a physical force disturbance on the rotor)."""

    enabled: bool
    rms_a: float = records.number(0.0, 1.0, unit="A")


@dataclass(frozen=True, kw_only=True)
class SineSpec:
    """A sine injected on the control currents (A) or on the sensor outputs (m).

    ``axes`` weights the amplitude per axis (V13, W13, V24, W24), each in [-1, 1].
    """

    enabled: bool
    target: str = records.choice("current", "output")
    amplitude: float = records.number(0.0, 10.0, unit="A or m")
    frequency_hz: float = records.number(0.0, 5000.0, unit="Hz")
    axes: tuple[float, ...] = records.numbers(-1.0, 1.0, length=4, unit="")


@dataclass(frozen=True, kw_only=True)
class ChirpSpec:
    """A linear chirp from start_hz to stop_hz over duration_s, repeated, injected like the sine."""

    enabled: bool
    target: str = records.choice("current", "output")
    amplitude: float = records.number(0.0, 10.0, unit="A or m")
    start_hz: float = records.number(0.0, 5000.0, unit="Hz")
    stop_hz: float = records.number(0.0, 5000.0, unit="Hz")
    duration_s: float = records.number(0.0, 3600.0, lo_open=True, unit="s")
    axes: tuple[float, ...] = records.numbers(-1.0, 1.0, length=4, unit="")


@dataclass(frozen=True, kw_only=True)
class ImpulseSpec:
    """A hammer hit on the tip force input: a half-sine pulse, fired when enabled (sec. 2.4.3), at
    ``start_sample`` when one is given with the enabling change (-1: the next sample), so that a hit
    asked for ahead lands exactly there however late the request arrives before it."""

    enabled: bool
    peak_force_n: float = records.number(0.0, 5000.0, unit="N")
    duration_s: float = records.number(0.0, 0.1, lo_open=True, unit="s")
    direction_deg: float = records.number(-360.0, 360.0, unit="deg")
    period_s: float = records.number(0.0, 3600.0, unit="s")
    start_sample: int = records.number(-1, 2**62, default=-1)


@dataclass(frozen=True, kw_only=True)
class DisturbancesSpec:
    unbalance: UnbalanceSpec
    runout: RunoutSpec
    hum: HumSpec
    broadband: BroadbandSpec
    current_noise: CurrentNoiseSpec
    sine: SineSpec
    chirp: ChirpSpec
    impulse: ImpulseSpec


@dataclass(frozen=True, kw_only=True)
class Rig:
    """The whole spindle rig as read from one YAML file."""

    name: str
    format_version: int = records.number(1, 1)
    sampling: SamplingSpec
    rotor: RotorSpec
    bearings: BearingsSpec
    amplifier: AmplifierSpec
    sensors: SensorsSpec
    backup_bearings: BackupBearingsSpec
    housing: HousingSpec
    accelerometer: AccelerometerSpec
    encoder: EncoderSpec
    spin: SpinDriveSpec
    disturbances: DisturbancesSpec
    source: str = field(default="", metadata={"internal": True})  # the file it was read from; not a YAML key

    @property
    def Ts(self) -> float:
        return self.sampling.Ts

    def tip_from_sensors(self) -> tuple[float, float]:
        """Weights (front, rear) that put a rigid rotor's tip where its front and rear sensor
        positions extrapolate to along the axis: tip = w_f front + w_r rear (w_f + w_r = 1)."""
        s_tip, s_f, s_r = self.sensors.tip.position_m, self.sensors.front.position_m, self.sensors.rear.position_m
        w_r = (s_tip - s_f) / (s_r - s_f)
        return 1.0 - w_r, w_r

    def stations(self) -> dict[str, float]:
        """Axial positions of every named point the models need (sensors, actuators, backups, tip, disks)."""
        out = {
            "tip": self.sensors.tip.position_m,
            "front_sensor": self.sensors.front.position_m,
            "rear_sensor": self.sensors.rear.position_m,
            "front_actuator": self.bearings.front.position_m,
            "rear_actuator": self.bearings.rear.position_m,
            "front_backup": self.backup_bearings.front.position_m,
            "rear_backup": self.backup_bearings.rear.position_m,
        }
        for disk in self.rotor.disks:
            out[f"disk:{disk.name}"] = disk.position_m
        return out


# ---------------------------------------------------------------------------------------------
# Validation helpers
# ---------------------------------------------------------------------------------------------

def replace_checked(record: Any, path: str, **changes: Any) -> Any:
    """A copy of a record with some fields changed, each checked against the field's range like the loader."""
    return records.replace_checked(record, path, RigConfigError, **changes)


def _validate_rig(rig: Rig) -> None:
    """Checks that involve several fields: positions on the rotor, currents, clearances, disk names."""
    length = rig.rotor.length_m
    if not 0.05 <= length <= 5.0:
        raise RigConfigError("rotor.segments", f"total length {length:g} m is outside [0.05, 5] m")
    for i, seg in enumerate(rig.rotor.segments):
        if seg.inner_diameter_m >= seg.outer_diameter_m:
            raise RigConfigError(f"rotor.segments[{i}].inner_diameter_m",
                                 f"must be smaller than outer_diameter_m ({seg.outer_diameter_m:g} m)")
    positions = {
        **{f"rotor.disks.{d.name}.position_m": d.position_m for d in rig.rotor.disks},
        "bearings.front.position_m": rig.bearings.front.position_m,
        "bearings.rear.position_m": rig.bearings.rear.position_m,
        "sensors.front.position_m": rig.sensors.front.position_m,
        "sensors.rear.position_m": rig.sensors.rear.position_m,
        "sensors.tip.position_m": rig.sensors.tip.position_m,
        "backup_bearings.front.position_m": rig.backup_bearings.front.position_m,
        "backup_bearings.rear.position_m": rig.backup_bearings.rear.position_m,
    }
    for path, s in positions.items():
        if s > length:
            raise RigConfigError(path, f"{s:g} m is outside the rotor, accepted range [0, {length:g}] m")
    if not rig.bearings.front.position_m < rig.bearings.rear.position_m:
        raise RigConfigError("bearings.rear.position_m",
                             f"must lie behind the front bearing, in ({rig.bearings.front.position_m:g}, "
                             f"{length:g}] m")
    for side in ("front", "rear"):
        b: BearingSpec = getattr(rig.bearings, side)
        if b.bias_current_a > b.max_coil_current_a:
            raise RigConfigError(f"bearings.{side}.bias_current_a",
                                 f"{b.bias_current_a:g} A is outside the accepted range "
                                 f"(0, max_coil_current_a = {b.max_coil_current_a:g}] A")
        bb: BackupBearingSpec = getattr(rig.backup_bearings, side)
        if bb.clearance_m >= b.nominal_gap_m:
            raise RigConfigError(f"backup_bearings.{side}.clearance_m",
                                 f"{bb.clearance_m:g} m must be smaller than the air gap, accepted range "
                                 f"[1e-06, {b.nominal_gap_m:g}) m")
    disks = {d.name for d in rig.rotor.disks}
    for i, m in enumerate(rig.disturbances.unbalance.masses):
        if m.disk not in disks:
            raise RigConfigError(f"disturbances.unbalance.masses[{i}].disk",
                                 f"{m.disk!r} is not a disk of the rotor; accepted: {', '.join(sorted(disks))}")
    nyquist = 0.5 * rig.sampling.rate_hz
    if rig.disturbances.broadband.cutoff_hz >= nyquist:
        raise RigConfigError("disturbances.broadband.cutoff_hz",
                             f"accepted range [1, {nyquist:g}) Hz (below the Nyquist frequency)")
    for name in ("sine", "chirp"):
        spec = getattr(rig.disturbances, name)
        for key in ("frequency_hz", "start_hz", "stop_hz"):
            if hasattr(spec, key) and getattr(spec, key) >= nyquist:
                raise RigConfigError(f"disturbances.{name}.{key}",
                                     f"accepted range [0, {nyquist:g}) Hz (below the Nyquist frequency)")
    if rig.spin.max_speed_hz >= nyquist:
        raise RigConfigError("spin.max_speed_hz", f"accepted range (0, {nyquist:g}) Hz")


def rig_from_mapping(data: Any, source: str = "", lines: dict[str, int] | None = None) -> Rig:
    """Build and validate a Rig from an already-parsed YAML document; with ``lines`` (from
    ``records.load_yaml``) every error starts with ``source:line``."""
    try:
        if not isinstance(data, dict):
            raise RigConfigError("<rig>", f"expected a mapping, got {data!r}")
        rig = records.from_mapping(Rig, data, error=RigConfigError)
        if rig.format_version != RIG_FORMAT_VERSION:
            raise RigConfigError("format_version", f"accepted range [{RIG_FORMAT_VERSION}, {RIG_FORMAT_VERSION}]")
        _validate_rig(rig)
    except RigConfigError as exc:
        if lines is None or exc.where:
            raise
        raise exc.located(records.where_in(source, lines, exc.field)) from None
    return dataclasses.replace(rig, source=source)


class RigYamlLoader(yaml.SafeLoader):
    """Safe YAML loader that also reads exponents without a sign or dot (2.1e11, 5e-7) as floats, as YAML 1.2 does."""


RigYamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                 |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                 |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                 |[-+]?\.(?:inf|Inf|INF)
                 |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def default_rig_path() -> Path:
    """The dissertation's spindle (``config/spindle.yaml``) in the source tree or in an installed prefix."""
    here = Path(__file__).resolve().parent
    candidates = [here.parent / "config" / "spindle.yaml"]
    # Installed as an ament_python package: <prefix>/lib/pythonX.Y/site-packages/amb_driver.
    if len(here.parents) > 3:
        candidates.append(here.parents[3] / "share" / "amb_driver" / "config" / "spindle.yaml")
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / "amb_driver" / "config" / "spindle.yaml")
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError("the default rig file spindle.yaml was not found; looked in: "
                            + ", ".join(str(p) for p in candidates))


def load_rig(path: str | os.PathLike[str] | None = None) -> Rig:
    """Read and validate a rig YAML file (the default spindle when path is None); errors name
    ``file:line: field``."""
    file = Path(path) if path is not None else default_rig_path()
    data, lines = records.load_yaml(file, RigConfigError, loader=RigYamlLoader)
    return rig_from_mapping(data, source=str(file), lines=lines)
