"""Calibrated residual thresholds, one per controller file (sec. 4.4): what the fault monitor reads.

The residual's threshold belongs to the controller that closes the loop: S of eq. 2.35 changes with
it, and so do the clean peaks the threshold is calibrated on (``amb_control.fault_calibration``).
A monitor that follows the stabilizer's swaps therefore needs one threshold per controller. This
YAML file holds them, keyed by the SHA-256 of the controller file (what the stabilizer reports on
/amb/switch), so a copy under another name keeps its threshold and an edited file loses it::

    format_version: 1
    thresholds:
      - controller_sha256: 3f2a...                   # 64 hexadecimal digits
        threshold_m: 2.9e-06                         # in [1e-09, 0.001] m
        controller_file: results/lqgi_identified.npz # where it was calibrated (for people)
        margin: 1.5                                  # optional: how it was calibrated
        peaks_m: {levitate: 1.2e-06, spin: 1.9e-06}  # optional: the clean peaks, m

``experiment swap|faults --record DIR`` write one (``DIR/residual_thresholds.yaml``); the monitor
takes it as ``residual_thresholds_file``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from amb_control.errors import ThresholdFileError
from amb_driver.framework import records

THRESHOLDS_FORMAT_VERSION = 1
#: The accepted range of a threshold, the same as the monitor's ``residual_threshold_m`` parameter.
THRESHOLD_RANGE = {"lo": 1e-9, "hi": 1e-3, "unit": "m"}


@dataclass(frozen=True)
class ControllerThreshold:
    """The calibrated threshold of one controller file, keyed by its SHA-256 (any case; kept lower)."""

    record_error = ThresholdFileError

    controller_sha256: str = records.text(pattern="[0-9a-fA-F]{64}",
                                          describe="64 hexadecimal digits (the SHA-256 of the controller file)")
    threshold_m: float = records.number(**THRESHOLD_RANGE)
    controller_file: str = records.text(default="")    # where it was calibrated; the SHA-256 decides
    margin: float | None = records.number(1.0, 10.0, lo_open=True, default=None)  # threshold / largest clean peak
    peaks_m: dict[str, float] = field(default_factory=dict, metadata={"lo": 0.0, "hi": 1.0, "unit": "m"})
    # the clean peak per condition, m

    def __post_init__(self) -> None:
        records.check_fields(self)
        object.__setattr__(self, "controller_sha256", self.controller_sha256.lower())

    def to_mapping(self) -> dict[str, Any]:
        return records.to_mapping(self)


@dataclass(frozen=True)
class ResidualThresholds:
    """The thresholds file: at most one entry per controller (SHA-256)."""

    record_error = ThresholdFileError

    thresholds: tuple[ControllerThreshold, ...] = ()
    format_version: int = records.number(THRESHOLDS_FORMAT_VERSION, THRESHOLDS_FORMAT_VERSION,
                                         default=THRESHOLDS_FORMAT_VERSION)

    def __post_init__(self) -> None:
        records.check_fields(self)
        seen: dict[str, int] = {}
        for i, e in enumerate(self.thresholds):
            if e.controller_sha256 in seen:
                raise ThresholdFileError(f"thresholds[{i}].controller_sha256", f"{e.controller_sha256[:12]}... is "
                                         f"listed twice (also thresholds[{seen[e.controller_sha256]}])")
            seen[e.controller_sha256] = i

    def for_controller(self, sha256: str) -> ControllerThreshold | None:
        """The entry of the controller file with this SHA-256, or None."""
        return next((e for e in self.thresholds if e.controller_sha256 == sha256.lower()), None)

    def with_entry(self, entry: ControllerThreshold) -> ResidualThresholds:
        """A copy with ``entry`` replacing the one of the same controller (or added)."""
        rest = tuple(e for e in self.thresholds if e.controller_sha256 != entry.controller_sha256)
        return ResidualThresholds((*rest, entry))

    def to_mapping(self) -> dict[str, Any]:
        plain = records.to_mapping(self)
        return {"format_version": plain.pop("format_version"), **plain}  # the version first in the file

    @classmethod
    def from_mapping(cls, data: Any) -> ResidualThresholds:
        """The table from parsed YAML (``records.from_mapping``): errors name the field and its range."""
        return records.from_mapping(cls, data)


def load_residual_thresholds(path: str | os.PathLike) -> ResidualThresholds:
    """Read and check a thresholds file (a ``residual_thresholds:`` key may wrap it);
    ThresholdFileError names the file and line, the field and the accepted range."""
    return records.load_record(ResidualThresholds, path, section="residual_thresholds")


def save_residual_thresholds(path: str | os.PathLike, table: ResidualThresholds) -> Path:
    """Write ``table`` as YAML (read back by :func:`load_residual_thresholds`)."""
    import yaml

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(table.to_mapping(), sort_keys=False))
    return path
