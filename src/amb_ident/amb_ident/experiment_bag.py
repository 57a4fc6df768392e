"""Identification experiments as bags: what the recorder writes and what the offline pipeline reads.

An experiment bag holds, for its samples ``first..last``, every /amb/sensors, /amb/currents and
/amb/excitation message and the /amb/reference messages in force, plus the experiment's
description (signal, amplitude, band, channel, seed, sample range) as JSON under ``custom_data``
``amb_ident.experiment`` of ``metadata.yaml``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from amb_driver.framework.bags import bag_custom_data, read_samples, read_topic
from amb_driver.framework.sample_inputs import held
from amb_ident.errors import BagError

EXPERIMENT_KEY = "amb_ident.experiment"
TOPICS = {
    "/amb/sensors": "amb_msgs/msg/BearingSensors",
    "/amb/currents": "amb_msgs/msg/CoilCurrents",
    "/amb/excitation": "amb_msgs/msg/Excitation",
    "/amb/reference": "amb_msgs/msg/PositionReference",
}


@dataclass
class ExperimentData:
    """One experiment's samples as arrays, aligned by sample index (row i is sample ``first + i``).

    y: sensors (N, 4) m; u: currents (N, 4) A; x: excitation (N, 4) m; r: reference in force
    (N, 4) m; tip: tip probes (N, 2) m; tip_force: hammer load cell (N, 2) N; spin_hz (N,).
    """

    path: Path
    description: dict[str, Any]
    first: int
    y: np.ndarray
    u: np.ndarray
    x: np.ndarray
    r: np.ndarray
    tip: np.ndarray
    tip_force: np.ndarray
    spin_hz: np.ndarray
    Ts: float
    problems: list[str] = field(default_factory=list)

    @property
    def signal(self) -> str:
        return str(self.description.get("signal", "unknown"))

    @property
    def n_samples(self) -> int:
        return int(self.y.shape[0])


def read_experiment(path: Path | str) -> ExperimentData:
    """Read an experiment bag; a gap, a repeat or a lost tail of the sample range is a BagError."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    if not (path / "metadata.yaml").is_file():
        raise BagError(f"bag {path} was not finalized (no metadata.yaml): the experiment may be cut "
                       "short; its samples are readable (amb_driver.framework.bags.read_samples) and its "
                       "description is in custom_data.json, but identification needs a whole experiment")
    raw = bag_custom_data(path).get(EXPERIMENT_KEY)
    if raw is None:
        raise BagError(f"bag {path}: no '{EXPERIMENT_KEY}' entry in metadata.yaml custom_data "
                       "(not an identification bag)")
    try:
        description = json.loads(raw)
        first, last = int(description["first_sample"]), int(description["last_sample"])
        Ts = float(description["sample_time_s"])
    except (ValueError, KeyError, TypeError) as err:
        raise BagError(f"bag {path}: experiment description is malformed ({err})") from err
    expected = (first, last)
    sensors = read_samples(path, "/amb/sensors", ("positions", "tip", "tip_force", "spin_hz"),
                           expected=expected)
    currents = read_samples(path, "/amb/currents", ("currents",), expected=expected)
    excitation = read_samples(path, "/amb/excitation", ("excitation",), expected=expected)
    for topic, got in (("/amb/sensors", sensors), ("/amb/currents", currents),
                       ("/amb/excitation", excitation)):
        # Keep the experiment's range (a stopped experiment's excitation runs a few samples on).
        keep = (got["sample"] >= first) & (got["sample"] <= last)
        for key, value in list(got.items()):
            if isinstance(value, np.ndarray) and value.shape[:1] == keep.shape:
                got[key] = value[keep]
        if got["missing"] or got["duplicates"]:
            raise BagError(f"bag {path}: {topic} samples {first}-{last} are not continuous: "
                           f"missing {got['missing'][:5]}, repeated {got['duplicates'][:5]}")
    refs = read_topic(path, "/amb/reference")
    ref_samples = np.array([int(m.sample) for _, m in refs], dtype=np.int64)
    ref_values = np.array([np.asarray(m.positions, dtype=float) for _, m in refs]).reshape(-1, 4)
    return ExperimentData(
        path=path, description=description, first=first, y=sensors["positions"], u=currents["currents"],
        x=excitation["excitation"], r=held(ref_samples - first, ref_values, last - first + 1),
        tip=sensors["tip"], tip_force=sensors["tip_force"], spin_hz=sensors["spin_hz"], Ts=Ts,
        problems=list(sensors["problems"]))
