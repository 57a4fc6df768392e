"""What the two add-ons of ch. 7 share (``rhac`` and ``decoupling``): the lattice's node
parameters, the in-place switch of adaptation, and their design files, which hold the closed loop
G the disturbance estimate runs on beside each kind's own arrays.

Both kinds predict the disturbance with the multichannel lattice (``amb_control.lattice_rls``), so
both take ``<kind>.adapt`` (adaptation on or off), ``<kind>.order``, ``<kind>.forgetting`` and
``<kind>.regularization``. ``adapt`` and ``forgetting`` change in place at a sample boundary
(``DisturbancePrediction.retune``: the filter the lattice has goes on predicting, so nothing
jumps); ``order`` and
``regularization`` make a new lattice, so the add-on node hands over to a fresh runtime (the old one
fades out).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from amb_control.errors import ControllerFileError
from amb_control.lattice_rls import LatticeSettings
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_ident.model_file import (SystemMatrices, arrays_sha256, check_format, expect_sample_time, matrix_field,
                                  read_npz, sample_time_field, seal_holds, write_npz)

FORMAT_VERSION = 1
#: The lattice's defaults: order 3 (the dissertation's 4x4 filter of order 3); lambda 0.999, a
#: memory of 0.1 s, in which a 50 Hz/s run-up moves the spin 5 Hz; delta 1e-4 on disturbances of
#: micrometres, a prior of 1e-8 m^2 that keeps the first samples' weights (from an
#: underdetermined fit of a few samples) from driving the inverse, forgotten in about 0.3 s.
DEFAULT_LATTICE = LatticeSettings(order=3, forgetting=0.999, regularization=1e-4)


class PredictionDesignError(ControllerFileError):
    """A ch. 7 design file is missing, malformed, edited or for another sample time."""


LATTICE_PARAMETERS = (
    ParameterSpec("adapt", bool, True, "adapt the prediction filter (off: it goes on predicting with the filter "
                  "it has; switched in place, without a bump)"),
    ParameterSpec("order", int, DEFAULT_LATTICE.order, "taps of the multichannel lattice per channel (eq. 7.19)",
                  lo=1, hi=8),
    ParameterSpec("forgetting", float, DEFAULT_LATTICE.forgetting, "lambda of eq. 7.21 (changed in place)",
                  lo=0.9, hi=0.999999),
    ParameterSpec("regularization", float, DEFAULT_LATTICE.regularization,
                  "delta: the lattice's initial factors delta I (m), forgotten like the data", lo=1e-9, hi=1e-1),
)


def lattice_settings_of(values: Mapping[str, Any], channels: int) -> LatticeSettings:
    """The lattice of a kind's parameter values (by spec name), ``channels`` in and out."""
    return LatticeSettings(channels=channels, outputs=channels, order=int(values["order"]),
                           forgetting=float(values["forgetting"]), regularization=float(values["regularization"]))


def save_prediction_design(path: str | os.PathLike, kind: str, G: SystemMatrices, arrays: dict[str, np.ndarray],
                           figures: dict[str, Any], metadata: dict[str, Any]) -> Path:
    """Write G (``G_*``) and the kind's ``arrays``, sealed with the ``figures`` the node checks."""
    arrays = {"Ts": np.array(G.dt), "G_A": G.A, "G_B": G.B, "G_C": G.C, **arrays}
    arrays = {k: np.asarray(v, float) for k, v in arrays.items()}
    meta = {**metadata, **figures, "kind": kind, "format_version": FORMAT_VERSION, "sample_time_s": float(G.dt)}
    meta.pop("seal_sha256", None)
    meta["seal_sha256"] = arrays_sha256(arrays, figures)
    return write_npz(path, arrays, meta)


def load_prediction_design(path: str | os.PathLike, kind: str, figure_names: tuple[str, ...],
                           expected_Ts: float | None):
    """Read a ch. 7 design file: (G, the arrays, the sealed figures, the metadata), checked for its
    kind, seal, sample time, G's shapes and stability (``PredictionDesignError``)."""
    err = PredictionDesignError
    arrays, meta = read_npz(path, err)
    check_format(meta, kind, FORMAT_VERSION, path, err)
    figures = {name: meta.get(name) for name in figure_names}
    if not seal_holds(meta.get("seal_sha256"), arrays, figures):
        raise err(f"{path}: the arrays do not match the checksum written with them (file edited or damaged)")
    Ts = sample_time_field(arrays, meta, path, err)
    expect_sample_time(Ts, expected_Ts, path, err)
    A = matrix_field(arrays, "G_A", (None, None), path, err)
    n = A.shape[0]
    B = matrix_field(arrays, "G_B", (n, None), path, err)
    C = matrix_field(arrays, "G_C", (B.shape[1], n), path, err)
    if n and np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        raise err(f"{path}: the closed loop G is not stable")
    G = SystemMatrices(A, B, C, np.zeros((C.shape[0], B.shape[1])), Ts)
    return G, arrays, figures, meta


def figure_int(figures: Mapping[str, Any], name: str, lo: int, hi: int, path) -> int:
    value = figures.get(name)
    if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
        raise PredictionDesignError(f"{path}: {name} = {value!r}; must be an integer in [{lo}, {hi}]")
    return value
