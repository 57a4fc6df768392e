"""The boost rectifier's circuit (fig. 8.1, table 8.1) as a frozen record, and its validating YAML loader.

Table 8.1 gives L = 10 mH, C = 6 mF, R = 75 ohm and "12 VAC"; sec. 8.5.2 adds the 15 V DC target,
the 50 Hz source and the 10 kHz PWM (= sampling) frequency. What the dissertation leaves open is
chosen here, each with its reason:

- **12 V is the source's peak amplitude, not its RMS value.** With 12 V RMS the peak is 16.97 V,
  above the 15 V target: the circuit would not boost, and the equilibrium of eq. 8.8 would need a
  duty amplitude of about 1.1 > 1 (not realizable by the sinusoidal PWM). With 12 V peak the
  equilibrium needs |D| = 0.76, and the experiment is feasible. The bench source was an OPA541
  power amplifier (sec. 8.5.1), whose output is naturally specified by its amplitude.
- **Series resistance R_esr = 1.2 ohm** = 0.2 ohm of inductor winding (a plausible DC resistance of a
  10 mH, few-ampere iron-core choke) + the 1 ohm current shunt that sec. 8.5.1 puts in series with
  the inductor. R_esr is the resistance of eq. 8.3 and sets the boost limit of eq. 8.9
  (33.5 V with these values).
- **Dead time 2 us** of a 100 us carrier period: a usual value for an IGBT module at 10 kHz (sec. 8.2.1
  asks for "proper dead time").
- **Forward drop 0.8 V per conducting device** (IGBT V_CE or anti-parallel diode V_F at the ~0.5 A of
  this experiment); two devices conduct at any time in the full bridge, so the bridge sees
  2 x 0.8 V against the current. Near the current's zero crossing the drop falls to zero over a knee
  of 10 mA (a tanh), the diode-like non-linearity of sec. 8.5.2.1.
- **An ideal current sensor by default** (``current_noise_a = 0``). The bench's shunt and its
  amplifier add noise; ``current_noise_a`` sets the standard deviation of white Gaussian noise on
  the measured i_L (seeded by ``noise_seed``, so a run repeats). The controllers see it, and the
  repetitive passes it at every harmonic (T is about 1 there, eq. 8.12-8.15), the resonator only
  at the harmonics its peaks reach (issue #9).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from amb_driver.framework import records
from amb_driver.framework.records import number
from rectifier_control.errors import CircuitConfigError

CIRCUIT_FORMAT_VERSION = 1


# ---------------------------------------------------------------------------------------------
# The circuit
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True, kw_only=True)
class RectifierRecord(records.CheckedRecord):
    """Base of the package's configuration records: checked when built, errors as CircuitConfigError."""

    record_error = CircuitConfigError


@dataclass(frozen=True, kw_only=True)
class CircuitSpec(RectifierRecord):
    """The boost rectifier of fig. 8.1 with the values of table 8.1 (see the module docstring for choices).

    The source is ``v_s(t) = source_peak_v * cos(theta)``, ``theta = 2 pi source_frequency_hz t``.
    ``carrier_hz`` is both the PWM carrier and the sampling rate (synchronized, sec. 8.2.1).
    ``substeps`` is a simulator setting: integration sub-steps per carrier period of the switched model.
    ``current_noise_a`` is the current sensor's noise (standard deviation, A; 0: ideal), drawn per
    sample from ``noise_seed``.
    """

    inductance_h: float = number(0.0, 1.0, lo_open=True, unit="H", default=10e-3)
    r_inductor_ohm: float = number(0.0, 100.0, unit="ohm", default=0.2)
    r_shunt_ohm: float = number(0.0, 100.0, unit="ohm", default=1.0)
    capacitance_f: float = number(0.0, 10.0, lo_open=True, unit="F", default=6e-3)
    load_ohm: float = number(0.0, 1e5, lo_open=True, unit="ohm", default=75.0)
    source_peak_v: float = number(0.0, 1000.0, lo_open=True, unit="V", default=12.0)
    source_frequency_hz: float = number(1.0, 1000.0, unit="Hz", default=50.0)
    v_dc_setpoint_v: float = number(0.0, 2000.0, lo_open=True, unit="V", default=15.0)
    carrier_hz: float = number(1000.0, 100_000.0, unit="Hz", default=10_000.0)
    dead_time_s: float = number(0.0, 20e-6, unit="s", default=2e-6)
    forward_drop_v: float = number(0.0, 5.0, unit="V", default=0.8)
    knee_current_a: float = number(1e-4, 1.0, unit="A", default=0.01)
    substeps: int = number(4, 200, default=20)
    current_noise_a: float = number(0.0, 1.0, unit="A", default=0.0)
    noise_seed: int = number(0, 2**31 - 1, default=0)

    def _check(self) -> None:
        if self.dead_time_s >= 0.25 / self.carrier_hz:
            raise CircuitConfigError("dead_time_s", f"{self.dead_time_s:g} s must be shorter than a "
                                     f"quarter carrier period ({0.25 / self.carrier_hz:g} s)")
        if self.source_frequency_hz > self.carrier_hz / 20.0:
            raise CircuitConfigError("source_frequency_hz", f"{self.source_frequency_hz:g} Hz must be "
                                     f"at most carrier_hz / 20 = {self.carrier_hz / 20.0:g} Hz")

    @property
    def r_esr_ohm(self) -> float:
        """R_esr of eq. 8.3: everything in series with the inductor (winding + current shunt)."""
        return self.r_inductor_ohm + self.r_shunt_ohm

    @property
    def Ts(self) -> float:
        """Sampling (= carrier) period, s."""
        return 1.0 / self.carrier_hz

    @property
    def omega(self) -> float:
        """Source angular frequency, rad/s."""
        return 2.0 * math.pi * self.source_frequency_hz

    @property
    def samples_per_period(self) -> int:
        """N of eq. 8.16: samples in one source period (200 at 50 Hz and 10 kHz)."""
        return int(round(self.carrier_hz / self.source_frequency_hz))

    @property
    def bridge_drop_v(self) -> float:
        """Forward drop of the two devices that conduct at any time in the full bridge, V."""
        return 2.0 * self.forward_drop_v

    def replace(self, **changes: Any) -> CircuitSpec:
        """A copy with some fields changed (validated like a fresh record)."""
        return dataclasses.replace(self, **changes)


def default_config_path() -> Path | None:
    """``config/rectifier.yaml`` of this package: the source tree first, then the installed share."""
    here = Path(__file__).resolve().parents[1] / "config" / "rectifier.yaml"
    if here.is_file():
        return here
    try:  # an installed (non-symlink) package; ament_index_python is plain Python, not rclpy
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory("rectifier_control")) / "config" / "rectifier.yaml"
        if share.is_file():
            return share
    except Exception:  # noqa: BLE001 - not installed, or no ament index: fall back to the defaults
        pass
    return None


def read_config(path: str | os.PathLike | None) -> tuple[dict, str]:
    """The YAML document at ``path`` (None: the package default) as a mapping, and where it came from."""
    data, source, _ = read_config_lines(path)
    return data, source


def read_config_lines(path: str | os.PathLike | None) -> tuple[dict, str, dict[str, int]]:
    """``read_config`` with the line of every field (``records.load_yaml``), for errors that name
    ``file:line``."""
    if path is None:
        path = default_config_path()
        if path is None:
            return {}, "<defaults>", {}
    data, lines = records.load_yaml(path, CircuitConfigError)
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise CircuitConfigError("<document>", "expected a mapping at the top level", f"{path}:1")
    version = data.get("format_version", CIRCUIT_FORMAT_VERSION)
    if version != CIRCUIT_FORMAT_VERSION:
        raise CircuitConfigError("format_version", f"expected {CIRCUIT_FORMAT_VERSION}, got {version!r}",
                                 records.where_in(str(path), lines, "format_version"))
    return dict(data), str(path), lines


def config_section(cls: type, path: str | os.PathLike | None, section: str):
    """The record ``cls`` from the ``section:`` of a rectifier YAML file (None: the package default),
    every error at its ``file:line``."""
    data, source, lines = read_config_lines(path)
    return records.from_mapping(cls, data.get(section), section, lines=lines, source=source)


def load_circuit(path: str | os.PathLike | None = None, *, check_setpoint: bool = True) -> CircuitSpec:
    """Read the ``circuit:`` section of a rectifier YAML file (None: ``config/rectifier.yaml``).

    Every field is range-checked (errors name ``file:line: circuit.<field>`` and the accepted range);
    with ``check_setpoint`` the DC setpoint must also satisfy the boost condition (eq. 8.8-8.9).
    """
    circuit = config_section(CircuitSpec, path, "circuit")
    if check_setpoint:
        from rectifier_control.dq import check_setpoint as _check  # late: dq imports this module

        _check(circuit, circuit.v_dc_setpoint_v)
    return circuit
