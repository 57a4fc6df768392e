"""Add-on design files: the inversion filter F, the closed loop G it was designed for, and one or
more internal models (npz arrays plus JSON metadata, like the model and controller files).

The small-gain condition (eq. 3.2, 3.11) of every internal model is computed from the arrays when the
file is written; the designer (``design <kind>``: ``addons.plug_in_repetitive.design_addon``)
records each model's robust peak against W_r (eq. 3.8, ``robust_peak`` and ``robust_peak_hz``). One SHA-256 (``seal_sha256``) seals the
arrays together with those figures and each model's preview and delay (format 2; format 1 sealed the
arrays only and is refused). Loading checks the format, that F and every internal model are stable,
the seal (a file whose arrays or recorded figures were edited or damaged after writing is refused)
and that every recorded norm is below 1, so a node can load a design in milliseconds while the rotor
spins (recomputing the H-infinity norms takes seconds; ``recompute=True`` does; the robust peak cannot
be recomputed from the file alone, which holds neither the plant nor W_r, so it stays as recorded).

Before a model goes live, ``require_robust_model`` checks its recorded robust peak is below 1 and
``require_controller_pairing`` that the file was designed for the LQGi the stabilizer runs.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from amb_control.errors import ControllerFileError
from amb_control.addons.registry import addon_kinds
from amb_control.internal_model import InternalModel
from amb_control.inversion import stability_norm
from amb_ident.model_file import (SystemMatrices, arrays_sha256, check_format, expect_sample_time, finite_or_none,
                                  matrix_field, read_npz, sample_time_field, seal_holds, system_arrays,
                                  write_npz)

if TYPE_CHECKING:
    import control

ADDON_FORMAT_VERSION = 2
KIND = "addon"
#: What the seal covers of each model's metadata besides the arrays.
SEALED_MODEL_FIELDS = ("preview", "delay", "stability_norm", "robust_peak", "robust_peak_hz")


class AddonFileError(ControllerFileError):
    """An add-on design file is missing, malformed, inconsistent, or fails its stability condition."""


@dataclass(frozen=True)
class AddonDesign:
    """What an add-on design file holds. ``metadata['models'][kind]`` has each model's figures."""

    F: control.StateSpace  # SystemMatrices when loaded with matrices_only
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


def sealed_figures(models_meta: dict) -> dict[str, dict]:
    """The part of ``metadata['models']`` the seal covers (``SEALED_MODEL_FIELDS`` per model)."""
    return {kind: {k: info.get(k) if isinstance(info, dict) else None for k in SEALED_MODEL_FIELDS}
            for kind, info in models_meta.items()}


def save_addon_design(path: str | os.PathLike, design: AddonDesign,
                      norms: Mapping[str, float] | None = None) -> Path:
    """Write the design file the add-on node reads, with each model's small-gain norm (eq. 3.2/3.11)
    computed here from the arrays it writes.

    ``norms`` are norms already computed from exactly these F, G and model arrays (the designer's
    analysis of its new model, the sealed figures of the file the other models come from): they
    are written as given instead of being computed a second time (seconds of AB13DD each).
    """
    norms = norms or {}
    if not design.models:
        raise AddonFileError("an add-on design needs at least one internal model")
    meta = dict(design.metadata)
    models_meta = dict(meta.get("models", {}))
    arrays = {"Ts": np.array(design.Ts)}
    arrays.update(system_arrays(design.F, "F_"))
    arrays.update(system_arrays(design.G, "G_"))
    for kind, model in design.models.items():
        arrays.update(system_arrays(model.x0, f"{kind}_"))
        info = {**models_meta.get(kind, {}), "preview": model.preview, "delay": model.delay,
                "parameters": model.parameters,
                "stability_norm": float(norms[kind]) if kind in norms
                else stability_norm(design.G, design.F, model.preview, model.x0)}
        for name in ("robust_peak", "robust_peak_hz"):  # recorded by the designer (eq. 3.8)
            info[name] = finite_or_none(info.get(name))
        models_meta[kind] = info
    arrays = {k: np.asarray(v, float) for k, v in arrays.items()}
    meta.pop("arrays_sha256", None)  # format 1's seal of the arrays alone
    meta.update({"kind": KIND, "format_version": ADDON_FORMAT_VERSION, "sample_time_s": design.Ts,
                 "models": models_meta, "seal_sha256": arrays_sha256(arrays, sealed_figures(models_meta))})
    return write_npz(path, arrays, meta)


def _system(arrays: dict, prefix: str, Ts: float, path, shape_io: tuple[int, int]) -> SystemMatrices:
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
    return SystemMatrices(A, B, C, D, float(Ts))


def load_addon_design(path: str | os.PathLike, expected_Ts: float | None = None,
                      check_stability: bool = True, recompute: bool = False,
                      matrices_only: bool = False) -> AddonDesign:
    """Read and validate an add-on design file (see the module docstring).

    ``matrices_only``: F, G and each model's X0 stay ``SystemMatrices`` instead of becoming
    ``control.StateSpace``; enough to run the design (``RepetitiveAddon``), and python-control is
    not imported (the add-on node loads this way; its import is a second of the node's start)."""
    err = AddonFileError
    arrays, meta = read_npz(path, err)
    check_format(meta, KIND, ADDON_FORMAT_VERSION, path, err)
    if meta["format_version"] < ADDON_FORMAT_VERSION:
        raise err(f"{path}: format_version {meta['format_version']} seals the arrays but not the recorded "
                  "figures a node relies on (small-gain norm, robust peak); write it again with "
                  "`design <kind>`")
    models_meta = meta.get("models")
    kinds = addon_kinds()  # the registered add-on kinds (amb_control.addons.registry)
    if not isinstance(models_meta, dict) or not models_meta:
        raise err(f"{path}: metadata 'models' must map internal-model kinds ({', '.join(kinds)}) to their data")
    if not seal_holds(meta.get("seal_sha256"), arrays, sealed_figures(models_meta)):
        raise err(f"{path}: the arrays and recorded figures do not match the checksum written with them "
                  "(file edited or damaged)")
    Ts = sample_time_field(arrays, meta, path, err)
    expect_sample_time(Ts, expected_Ts, path, err)
    # the systems as the design runs them: plain matrices, or StateSpace objects built once here
    system = (lambda m: m) if matrices_only else SystemMatrices.ss
    F = system(_system(arrays, "F_", Ts, path, (4, 4)))
    G = system(_system(arrays, "G_", Ts, path, (4, 4)))
    models = {}
    for kind, info in models_meta.items():
        if kind not in kinds:
            raise err(f"{path}: unknown internal model {kind!r}; accepted (the registered add-on kinds): "
                      f"{', '.join(kinds)}")
        if not isinstance(info, dict):
            raise err(f"{path}: models.{kind} must be a mapping")
        preview, delay = info.get("preview"), info.get("delay")
        for name, value in (("preview", preview), ("delay", delay)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise err(f"{path}: models.{kind}.{name} = {value!r}; must be an integer >= 1")
        x0 = system(_system(arrays, f"{kind}_", Ts, path, (1, 1)))
        model = InternalModel(kind, preview, delay, x0, dict(info.get("parameters", {})))
        if check_stability:
            if recompute:
                G_ss, F_ss, x0_ss = (SystemMatrices.ss(s) if matrices_only else s for s in (G, F, x0))
                norm = stability_norm(G_ss, F_ss, preview, x0_ss)
            else:
                norm = info.get("stability_norm")
            if not isinstance(norm, (int, float)) or isinstance(norm, bool) or not norm < 1.0:
                raise err(f"{path}: the {kind} design fails its small-gain condition (eq. 3.2/3.11): "
                          f"norm {norm if not isinstance(norm, float) else round(norm, 4)}, must be below 1")
            info = {**info, "stability_norm": float(norm)}
        models[kind] = model
        models_meta[kind] = info
    return AddonDesign(F, G, models, meta)


def require_robust_model(design: AddonDesign, kind: str, path) -> None:
    """Refuse (``AddonFileError``) a model whose recorded robust peak against W_r (eq. 3.8), written
    by the designer and sealed with the file, is not finite and below 1."""
    info = design.metadata.get("models", {}).get(kind, {})
    peak, hz = finite_or_none(info.get("robust_peak")), finite_or_none(info.get("robust_peak_hz"))
    if peak is None:
        raise AddonFileError(f"{path}: the {kind} design records no finite robust peak against W_r "
                             f"(eq. 3.8), so its robustness cannot be checked; design it with "
                             f"`design {kind}` from a model file with W_r")
    if not peak < 1.0:
        at = f" at {hz:.4g} Hz" if hz is not None else ""
        raise AddonFileError(f"{path}: the {kind} design is not robust against W_r (eq. 3.8): robust peak "
                             f"{peak:.3g}{at}, must be below 1")


def require_controller_pairing(design: AddonDesign, path, controller_sha256: str, controller: str) -> None:
    """Refuse (``AddonFileError``) a design whose provenance names another LQGi than the one running.

    The inversion filter F inverts the closed loop G of the LQGi it was designed for (eq. 2.34,
    3.5); the small-gain and robustness figures (eq. 3.2/3.11, 3.8) hold for that loop only.
    ``controller_sha256`` is the SHA-256 of the file the stabilizer runs, ``controller`` its path.
    """
    designed_for = design.metadata.get("provenance", {}).get("controller_sha256")
    if not isinstance(designed_for, str) or not designed_for:
        raise AddonFileError(f"{path}: records no controller_sha256 in its provenance, so it cannot be "
                             f"paired with the stabilizer's controller {controller_sha256[:12]} ({controller})")
    if designed_for != controller_sha256:
        raise AddonFileError(f"{path}: designed for controller {designed_for[:12]}, the stabilizer runs "
                             f"{controller_sha256[:12]} ({controller})")
