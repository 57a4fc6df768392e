"""Add-on design files: the inversion filter F, the closed loop G it was designed for, and one or
more internal models (npz arrays plus JSON metadata, like the model and controller files).

The small-gain condition (eq. 3.2, 3.11) of every internal model is computed from the arrays when the
file is written and recorded with a SHA-256 of those arrays. Loading checks the format, that F and
every internal model are stable, the checksum (a file edited or damaged after it was written is
refused) and that every recorded norm is below 1, so a node can load a design in milliseconds while
the rotor spins (recomputing the H-infinity norms takes seconds; ``recompute=True`` does).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import control
import numpy as np

from amb_control.errors import ControllerFileError
from amb_control.repetitive import MODES, InternalModel, stability_norm
from amb_ident.model_file import (check_format, expect_sample_time, matrix_field, read_npz,
                                  sample_time_field, system_arrays, write_npz)

ADDON_FORMAT_VERSION = 1
KIND = "addon"


class AddonFileError(ControllerFileError):
    """An add-on design file is missing, malformed, inconsistent, or fails its stability condition."""


@dataclass(frozen=True)
class AddonDesign:
    """What an add-on design file holds. ``metadata['models'][kind]`` has each model's figures."""

    F: control.StateSpace
    G: control.StateSpace
    models: dict[str, InternalModel]
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def Ts(self) -> float:
        return float(self.F.dt)

    @property
    def preview(self) -> int:
        return next(iter(self.models.values())).preview

    def stability_norms(self) -> dict[str, float]:
        return {k: float(v["stability_norm"]) for k, v in self.metadata.get("models", {}).items()}


def arrays_sha256(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over the arrays' names, shapes and float64 bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name], dtype=np.float64)
        h.update(name.encode())
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_addon_design(path: str | os.PathLike, design: AddonDesign) -> Path:
    """Write the design file the add-on node reads, with each model's small-gain norm computed here."""
    if not design.models:
        raise AddonFileError("an add-on design needs at least one internal model")
    meta = dict(design.metadata)
    models_meta = dict(meta.get("models", {}))
    arrays = {"Ts": np.array(design.Ts)}
    arrays.update(system_arrays(design.F, "F_"))
    arrays.update(system_arrays(design.G, "G_"))
    for kind, model in design.models.items():
        arrays.update(system_arrays(model.x0, f"{kind}_"))
        models_meta[kind] = {**models_meta.get(kind, {}), "preview": model.preview, "delay": model.delay,
                             "parameters": model.parameters,
                             "stability_norm": stability_norm(design.G, design.F, model.preview, model.x0)}
    arrays = {k: np.asarray(v, float) for k, v in arrays.items()}
    meta.update({"kind": KIND, "format_version": ADDON_FORMAT_VERSION, "sample_time_s": design.Ts,
                 "models": models_meta, "arrays_sha256": arrays_sha256(arrays)})
    return write_npz(path, arrays, meta)


def _system(arrays: dict, prefix: str, Ts: float, path, shape_io: tuple[int, int]) -> control.StateSpace:
    err = AddonFileError
    A = arrays.get(prefix + "A")
    n = A.shape[0] if A is not None and A.ndim == 2 else None
    if n is None:
        raise err(f"{path}: array '{prefix}A' is missing or not 2-D")
    p, m = shape_io
    A = matrix_field(arrays, prefix + "A", (n, n), path, err)
    B = matrix_field(arrays, prefix + "B", (n, m), path, err)
    C = matrix_field(arrays, prefix + "C", (p, n), path, err)
    D = matrix_field(arrays, prefix + "D", (p, m), path, err)
    if n and np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        raise err(f"{path}: '{prefix[:-1]}' must be stable (a pole on or outside |z| = 1)")
    return control.ss(A, B, C, D, Ts)


def load_addon_design(path: str | os.PathLike, expected_Ts: float | None = None,
                      check_stability: bool = True, recompute: bool = False) -> AddonDesign:
    """Read and validate an add-on design file (see the module docstring)."""
    err = AddonFileError
    arrays, meta = read_npz(path, err)
    check_format(meta, KIND, ADDON_FORMAT_VERSION, path, err)
    if meta.get("arrays_sha256") != arrays_sha256(arrays):
        raise err(f"{path}: the arrays do not match the checksum written with them (file edited or damaged)")
    Ts = sample_time_field(arrays, meta, path, err)
    expect_sample_time(Ts, expected_Ts, path, err)
    F = _system(arrays, "F_", Ts, path, (4, 4))
    G = _system(arrays, "G_", Ts, path, (4, 4))
    models_meta = meta.get("models")
    if not isinstance(models_meta, dict) or not models_meta:
        raise err(f"{path}: metadata 'models' must map internal-model kinds ({', '.join(MODES)}) to their data")
    models = {}
    for kind, info in models_meta.items():
        if kind not in MODES:
            raise err(f"{path}: unknown internal model {kind!r}; accepted: {', '.join(MODES)}")
        if not isinstance(info, dict):
            raise err(f"{path}: models.{kind} must be a mapping")
        preview, delay = info.get("preview"), info.get("delay")
        for name, value in (("preview", preview), ("delay", delay)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise err(f"{path}: models.{kind}.{name} = {value!r}; must be an integer >= 1")
        x0 = _system(arrays, f"{kind}_", Ts, path, (1, 1))
        model = InternalModel(kind, preview, delay, x0, dict(info.get("parameters", {})))
        if check_stability:
            norm = stability_norm(G, F, preview, x0) if recompute else info.get("stability_norm")
            if not isinstance(norm, (int, float)) or isinstance(norm, bool) or not norm < 1.0:
                raise err(f"{path}: the {kind} design fails its small-gain condition (eq. 3.2/3.11): "
                          f"norm {norm if not isinstance(norm, float) else round(norm, 4)}, must be below 1")
            info = {**info, "stability_norm": float(norm)}
        models[kind] = model
        models_meta[kind] = info
    return AddonDesign(F, G, models, meta)
