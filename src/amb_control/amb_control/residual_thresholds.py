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
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from amb_control.errors import ThresholdFileError
from amb_driver.framework.config_file import load_yaml_section
from amb_driver.framework.records import check_number

THRESHOLDS_FORMAT_VERSION = 1
#: The accepted range of a threshold, the same as the monitor's ``residual_threshold_m`` parameter.
THRESHOLD_RANGE = {"lo": 1e-9, "hi": 1e-3, "unit": "m"}
_MARGIN_RANGE = {"lo": 1.0, "hi": 10.0, "lo_open": True}
_PEAK_RANGE = {"lo": 0.0, "hi": 1.0, "unit": "m"}
_SHA256 = re.compile(r"[0-9a-f]{64}")
_ENTRY_KEYS = ("controller_sha256", "threshold_m", "controller_file", "margin", "peaks_m")


@dataclass(frozen=True)
class ControllerThreshold:
    """The calibrated threshold of one controller file, keyed by its SHA-256."""

    controller_sha256: str
    threshold_m: float
    controller_file: str = ""          # where it was calibrated; the SHA-256 decides
    margin: float | None = None        # threshold / largest clean peak
    peaks_m: Mapping[str, float] = field(default_factory=dict)   # clean peak per condition, m

    def to_mapping(self) -> dict[str, Any]:
        out: dict[str, Any] = {"controller_sha256": self.controller_sha256, "threshold_m": float(self.threshold_m)}
        if self.controller_file:
            out["controller_file"] = self.controller_file
        if self.margin is not None:
            out["margin"] = float(self.margin)
        if self.peaks_m:
            out["peaks_m"] = {str(k): float(v) for k, v in self.peaks_m.items()}
        return out

    @classmethod
    def from_mapping(cls, data: Any, path: str) -> ControllerThreshold:
        """One entry of the file; errors name ``path.<field>`` and the accepted range."""
        if not isinstance(data, Mapping):
            raise ThresholdFileError(path, f"expected a mapping with controller_sha256 and threshold_m, "
                                           f"got {type(data).__name__}")
        unknown = sorted(set(map(str, data)) - set(_ENTRY_KEYS))
        if unknown:
            raise ThresholdFileError(f"{path}.{unknown[0]}", f"unknown field; accepted fields: {', '.join(_ENTRY_KEYS)}")
        for key in ("controller_sha256", "threshold_m"):
            if key not in data:
                raise ThresholdFileError(f"{path}.{key}", "required")
        sha = data["controller_sha256"]
        if not isinstance(sha, str) or not _SHA256.fullmatch(sha.lower()):
            raise ThresholdFileError(f"{path}.controller_sha256", f"expected 64 hexadecimal digits (the SHA-256 "
                                     f"of the controller file), got {sha!r}")
        threshold = check_number(data["threshold_m"], f"{path}.threshold_m", THRESHOLD_RANGE, error=ThresholdFileError)
        name = data.get("controller_file", "")
        if not isinstance(name, str):
            raise ThresholdFileError(f"{path}.controller_file", f"expected a path, got {name!r}")
        margin = data.get("margin")
        if margin is not None:
            margin = check_number(margin, f"{path}.margin", _MARGIN_RANGE, error=ThresholdFileError)
        peaks = data.get("peaks_m") or {}
        if not isinstance(peaks, Mapping):
            raise ThresholdFileError(f"{path}.peaks_m", f"expected a mapping of condition to peak, got {peaks!r}")
        peaks = {str(k): check_number(v, f"{path}.peaks_m.{k}", _PEAK_RANGE, error=ThresholdFileError)
                 for k, v in peaks.items()}
        return cls(sha.lower(), threshold, name, margin, peaks)


@dataclass(frozen=True)
class ResidualThresholds:
    """The thresholds file: at most one entry per controller (SHA-256)."""

    entries: tuple[ControllerThreshold, ...] = ()

    def __post_init__(self) -> None:
        seen: dict[str, int] = {}
        for i, e in enumerate(self.entries):
            if e.controller_sha256 in seen:
                raise ThresholdFileError(f"thresholds[{i}].controller_sha256", f"{e.controller_sha256[:12]}... is "
                                         f"listed twice (also thresholds[{seen[e.controller_sha256]}])")
            seen[e.controller_sha256] = i

    def for_controller(self, sha256: str) -> ControllerThreshold | None:
        """The entry of the controller file with this SHA-256, or None."""
        return next((e for e in self.entries if e.controller_sha256 == sha256.lower()), None)

    def with_entry(self, entry: ControllerThreshold) -> ResidualThresholds:
        """A copy with ``entry`` replacing the one of the same controller (or added)."""
        rest = tuple(e for e in self.entries if e.controller_sha256 != entry.controller_sha256)
        return ResidualThresholds((*rest, entry))

    def to_mapping(self) -> dict[str, Any]:
        return {"format_version": THRESHOLDS_FORMAT_VERSION, "thresholds": [e.to_mapping() for e in self.entries]}

    @classmethod
    def from_mapping(cls, data: Any) -> ResidualThresholds:
        if not isinstance(data, Mapping):
            raise ThresholdFileError("thresholds", f"expected a mapping with format_version and thresholds, "
                                                   f"got {type(data).__name__}")
        unknown = sorted(set(map(str, data)) - {"format_version", "thresholds"})
        if unknown:
            raise ThresholdFileError(unknown[0], "unknown field; accepted fields: format_version, thresholds")
        version = data.get("format_version")
        if version != THRESHOLDS_FORMAT_VERSION:
            raise ThresholdFileError("format_version", f"expected {THRESHOLDS_FORMAT_VERSION}, got {version!r}")
        items = data.get("thresholds")
        if not isinstance(items, list):
            raise ThresholdFileError("thresholds", f"expected a list of entries, got {items!r}")
        return cls(tuple(ControllerThreshold.from_mapping(e, f"thresholds[{i}]") for i, e in enumerate(items)))


def load_residual_thresholds(path: str | os.PathLike) -> ResidualThresholds:
    """Read and check a thresholds file; ThresholdFileError names the file, the field and the range."""
    return load_yaml_section(path, "residual_thresholds", ResidualThresholds.from_mapping, ThresholdFileError)


def save_residual_thresholds(path: str | os.PathLike, table: ResidualThresholds) -> Path:
    """Write ``table`` as YAML (read back by :func:`load_residual_thresholds`)."""
    import yaml

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(table.to_mapping(), sort_keys=False))
    return path
