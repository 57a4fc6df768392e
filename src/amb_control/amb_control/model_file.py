"""Model files and controller design files: ``.npz`` arrays plus a JSON metadata string.

Both files are NumPy ``.npz`` archives read with ``allow_pickle=False``. Next to the arrays, the
entry ``metadata`` holds one JSON document (a 0-d unicode array) with at least
``format_version``, ``kind``, ``sample_time_s``, the axis names and ``provenance``.

Model file (``kind = "amb_model"``), the discrete-time design model of sec. 2.3:

- ``A (n x n)``, ``B (n x 4)``, ``C (4 x n)``, ``D (4 x 4)``, ``Ts`` (scalar, s): the plant from the
  four control currents (A) to the four sensors (m), axis order V13, W13, V24, W24;
- optional ``Bw (n x 2)``, ``Cw (2 x n)``: the tip force input (N) and tip displacement output (m)
  of eq. 2.18;
- optional ``Wr_A, Wr_B, Wr_C, Wr_D``: the multiplicative error bound ``W_r(z)`` of eq. 2.14, a stable
  4 x 4 system with the same sample time.

Controller file (``kind = "lqgi"``): the two-degree-of-freedom controller of eq. 2.33 as
``Ac, Bc, Cc, Dc`` (inputs ``[y; r - y]``, output the four currents), its ingredients ``K`` (eq.
2.31), ``L`` (eq. 2.32), the input weighting ``Aw, Bw, Cw, Dw`` (eq. 2.27), the nominal design
model ``A, B, C, D`` (so a node can check closed-loop stability before switching the controller
in), the optional ``Wr_*``, and the limits ``current_limit_a`` (per channel, A). The state
partition ``[x_hat; z; w]`` sizes are in the metadata.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import control
import numpy as np

from amb_control.errors import ControllerFileError, ModelFileError

MODEL_FORMAT_VERSION = 1
CONTROLLER_FORMAT_VERSION = 1
MODEL_KIND = "amb_model"

AXES = ("V13", "W13", "V24", "W24")
TIP_AXES = ("V", "W")
CURRENT_INPUTS = tuple(f"i_{a}" for a in AXES)
SENSOR_OUTPUTS = tuple(f"y_{a}" for a in AXES)
TIP_INPUTS = tuple(f"f_tip{a}" for a in TIP_AXES)
TIP_OUTPUTS = tuple(f"z_tip{a}" for a in TIP_AXES)

#: Relative tolerance when the sample time in the arrays is compared with the metadata or a node.
TS_RTOL = 1e-9


@dataclass(frozen=True)
class DesignModel:
    """The content of a model file.

    Attributes:
        plant: discrete-time 4x4 ``control.StateSpace`` from currents (A) to sensors (m).
        tip_input: ``Bw`` of eq. 2.18 (n x 2) or None.
        tip_output: ``Cw`` of eq. 2.18 (2 x n) or None.
        error_bound: ``W_r(z)`` of eq. 2.14 (4x4, stable, same Ts) or None.
        metadata: the JSON metadata (format_version, kind, sample_time_s, inputs, outputs,
            provenance, ...).
    """

    plant: control.StateSpace
    tip_input: np.ndarray | None = None
    tip_output: np.ndarray | None = None
    error_bound: control.StateSpace | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def Ts(self) -> float:
        return float(self.plant.dt)


# --------------------------------------------------------------------------------------------
# shared helpers


def _write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], metadata: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(metadata, sort_keys=True, allow_nan=False)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, metadata=np.array(text), **arrays)
    os.replace(tmp, path)  # a reader never sees a half-written file
    return path


def _read_npz(path: str | os.PathLike, error: type[Exception]) -> tuple[dict[str, np.ndarray], dict]:
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: np.asarray(npz[k]) for k in npz.files}
    except Exception as exc:  # zipfile, pickle refusal, truncated file ...
        raise error(f"{path}: not a readable .npz archive ({exc})") from exc
    if "metadata" not in arrays:
        raise error(f"{path}: entry 'metadata' (a JSON string) is missing")
    meta_arr = arrays.pop("metadata")
    if meta_arr.shape != () or meta_arr.dtype.kind != "U":
        raise error(f"{path}: entry 'metadata' must be a 0-d unicode string holding JSON")
    try:
        metadata = json.loads(str(meta_arr))
    except json.JSONDecodeError as exc:
        raise error(f"{path}: entry 'metadata' is not valid JSON ({exc})") from exc
    if not isinstance(metadata, dict):
        raise error(f"{path}: entry 'metadata' must be a JSON object")
    return arrays, metadata


def _matrix(arrays: dict, name: str, shape: tuple[int | None, int | None], path, error) -> np.ndarray:
    """Fetch a real, finite 2-D array and check its shape (None: any size)."""
    if name not in arrays:
        raise error(f"{path}: array '{name}' is missing")
    a = arrays[name]
    if a.dtype.kind not in "fiu" or a.ndim != 2:
        raise error(f"{path}: '{name}' must be a real 2-D array, got dtype {a.dtype}, shape {a.shape}")
    for axis, want in enumerate(shape):
        if want is not None and a.shape[axis] != want:
            raise error(f"{path}: '{name}' has shape {a.shape}; expected {_shape_text(shape)}")
    if not np.all(np.isfinite(a)):
        raise error(f"{path}: '{name}' contains NaN or infinite values")
    return a.astype(float)


def _shape_text(shape) -> str:
    return "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"


def _sample_time(arrays: dict, metadata: dict, path, error) -> float:
    if "Ts" not in arrays:
        raise error(f"{path}: array 'Ts' (sample time, s) is missing")
    ts = arrays["Ts"]
    if ts.size != 1 or ts.dtype.kind not in "fiu":
        raise error(f"{path}: 'Ts' must be one real number (s), got shape {ts.shape}")
    Ts = float(ts.reshape(()))
    if not (math.isfinite(Ts) and Ts > 0):
        raise error(f"{path}: 'Ts' = {Ts}: must be a finite sample time > 0 s")
    meta_ts = metadata.get("sample_time_s")
    if not isinstance(meta_ts, (int, float)) or isinstance(meta_ts, bool):
        raise error(f"{path}: metadata 'sample_time_s' must be a number (s), got {meta_ts!r}")
    if not math.isclose(Ts, float(meta_ts), rel_tol=TS_RTOL):
        raise error(f"{path}: 'Ts' = {Ts} s differs from metadata 'sample_time_s' = {meta_ts} s")
    return Ts


def _check_version(metadata: dict, kind: str, version: int, path, error) -> None:
    got_kind = metadata.get("kind")
    if got_kind != kind:
        raise error(f"{path}: metadata 'kind' = {got_kind!r}; expected {kind!r}")
    v = metadata.get("format_version")
    if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= version:
        raise error(
            f"{path}: metadata 'format_version' = {v!r}; this reader accepts 1..{version}"
        )


def _expect_ts(Ts: float, expected_Ts: float | None, path, error) -> None:
    if expected_Ts is not None and not math.isclose(Ts, expected_Ts, rel_tol=TS_RTOL):
        raise error(f"{path}: sample time {Ts} s does not match the expected {expected_Ts} s")


def _system_arrays(sys: control.StateSpace, prefix: str = "") -> dict[str, np.ndarray]:
    return {prefix + k: np.asarray(getattr(sys, k), dtype=float) for k in ("A", "B", "C", "D")}


def _read_error_bound(arrays, n_ch: int, Ts: float, path, error) -> control.StateSpace | None:
    present = [k for k in ("Wr_A", "Wr_B", "Wr_C", "Wr_D") if k in arrays]
    if not present:
        return None
    if len(present) != 4:
        raise error(f"{path}: W_r needs all of Wr_A, Wr_B, Wr_C, Wr_D; only {present} present")
    nr = arrays["Wr_A"].shape[0] if arrays["Wr_A"].ndim == 2 else -1
    if nr < 0:
        raise error(f"{path}: 'Wr_A' must be a square 2-D array")
    Ar = _matrix(arrays, "Wr_A", (nr, nr), path, error)
    Br = _matrix(arrays, "Wr_B", (nr, n_ch), path, error)
    Cr = _matrix(arrays, "Wr_C", (n_ch, nr), path, error)
    Dr = _matrix(arrays, "Wr_D", (n_ch, n_ch), path, error)
    if nr and np.max(np.abs(np.linalg.eigvals(Ar))) >= 1.0:
        raise error(f"{path}: W_r (eq. 2.14) must be stable; Wr_A has a pole on or outside |z| = 1")
    return control.ss(Ar, Br, Cr, Dr, Ts)


# --------------------------------------------------------------------------------------------
# model files


def save_model(
    path: str | os.PathLike,
    plant: control.StateSpace,
    *,
    tip_input: np.ndarray | None = None,
    tip_output: np.ndarray | None = None,
    error_bound: control.StateSpace | None = None,
    provenance: dict[str, Any] | None = None,
    extra_metadata: dict[str, Any] | None = None,
) -> Path:
    """Write a model file and return its path; the content is validated as ``load_model`` would."""
    model = DesignModel(
        plant=plant,
        tip_input=None if tip_input is None else np.asarray(tip_input, dtype=float),
        tip_output=None if tip_output is None else np.asarray(tip_output, dtype=float),
        error_bound=error_bound,
    )
    Ts = float(plant.dt) if plant.dt not in (None, True) else float("nan")
    metadata = {
        "format_version": MODEL_FORMAT_VERSION,
        "kind": MODEL_KIND,
        "sample_time_s": Ts,
        "inputs": list(CURRENT_INPUTS),
        "outputs": list(SENSOR_OUTPUTS),
        "tip_inputs": list(TIP_INPUTS) if tip_input is not None else [],
        "tip_outputs": list(TIP_OUTPUTS) if tip_output is not None else [],
        "order": int(plant.nstates),
        "provenance": dict(provenance or {}),
    }
    metadata.update(extra_metadata or {})
    arrays = _system_arrays(plant)
    arrays["Ts"] = np.array(Ts)
    if model.tip_input is not None:
        arrays["Bw"] = model.tip_input
    if model.tip_output is not None:
        arrays["Cw"] = model.tip_output
    if error_bound is not None:
        arrays.update(_system_arrays(error_bound, "Wr_"))
        if error_bound.dt != plant.dt:
            raise ModelFileError(f"W_r sample time {error_bound.dt} differs from the plant's {Ts}")
    _validate_model_arrays(arrays, metadata, "<model to save>")
    return _write_npz(path, arrays, metadata)


def _validate_model_arrays(arrays: dict, metadata: dict, path) -> DesignModel:
    _check_version(metadata, MODEL_KIND, MODEL_FORMAT_VERSION, path, ModelFileError)
    Ts = _sample_time(arrays, metadata, path, ModelFileError)
    A = arrays.get("A")
    if A is None or A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ModelFileError(f"{path}: 'A' must be a square 2-D array (n x n)")
    n = A.shape[0]
    nu, ny = len(CURRENT_INPUTS), len(SENSOR_OUTPUTS)
    A = _matrix(arrays, "A", (n, n), path, ModelFileError)
    B = _matrix(arrays, "B", (n, nu), path, ModelFileError)
    C = _matrix(arrays, "C", (ny, n), path, ModelFileError)
    D = _matrix(arrays, "D", (ny, nu), path, ModelFileError)
    Bw = _matrix(arrays, "Bw", (n, len(TIP_INPUTS)), path, ModelFileError) if "Bw" in arrays else None
    Cw = _matrix(arrays, "Cw", (len(TIP_OUTPUTS), n), path, ModelFileError) if "Cw" in arrays else None
    Wr = _read_error_bound(arrays, nu, Ts, path, ModelFileError)
    for key, want in (("inputs", CURRENT_INPUTS), ("outputs", SENSOR_OUTPUTS)):
        got = metadata.get(key)
        if got is not None and list(got) != list(want):
            raise ModelFileError(f"{path}: metadata '{key}' = {got}; expected {list(want)}")
    return DesignModel(control.ss(A, B, C, D, Ts), Bw, Cw, Wr, metadata)


def load_model(path: str | os.PathLike, expected_Ts: float | None = None) -> DesignModel:
    """Read and validate a model file; ``ModelFileError`` names the offending field."""
    arrays, metadata = _read_npz(path, ModelFileError)
    model = _validate_model_arrays(arrays, metadata, path)
    _expect_ts(model.Ts, expected_Ts, path, ModelFileError)
    return model


# --------------------------------------------------------------------------------------------
# controller design files


@dataclass(frozen=True)
class ControllerFile:
    """The content of a controller design file (LQGi, eq. 2.33).

    Attributes:
        Ac, Bc, Cc, Dc: the controller of eq. 2.33, inputs ``[y; r - y]`` (2p), outputs u (m).
        K: the state-feedback gain ``[K_x K_i K_w]`` of eq. 2.31 (m x n).
        L: the observer gain of eq. 2.32 (n_plant x p).
        weighting: the input weighting ``(A_w, B_w, C_w, D_w)`` of eq. 2.27.
        plant: the nominal design model (eq. 2.25).
        error_bound: W_r of eq. 2.14 or None.
        current_limit_a: per-channel limit of the control current, A (m,).
        n_plant, n_integrator, n_weight: sizes of the state partition ``[x_hat; z; w]``.
        metadata: the JSON metadata.
    """

    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray
    K: np.ndarray
    L: np.ndarray
    weighting: control.StateSpace
    plant: control.StateSpace
    error_bound: control.StateSpace | None
    current_limit_a: np.ndarray
    n_plant: int
    n_integrator: int
    n_weight: int
    metadata: dict[str, Any]

    @property
    def Ts(self) -> float:
        return float(self.plant.dt)


def save_controller(
    path: str | os.PathLike,
    cf: ControllerFile,
) -> Path:
    """Write a controller design file (validated first) and return its path."""
    metadata = dict(cf.metadata)
    metadata.update(
        {
            "format_version": CONTROLLER_FORMAT_VERSION,
            "kind": metadata.get("kind", "lqgi"),
            "sample_time_s": cf.Ts,
            "inputs": list(SENSOR_OUTPUTS) + [f"e_{a}" for a in AXES],
            "outputs": list(CURRENT_INPUTS),
            "state_partition": {
                "plant": cf.n_plant,
                "integrator": cf.n_integrator,
                "weighting": cf.n_weight,
            },
        }
    )
    metadata.setdefault("provenance", {})
    arrays = {
        "Ac": cf.Ac, "Bc": cf.Bc, "Cc": cf.Cc, "Dc": cf.Dc, "K": cf.K, "L": cf.L,
        "Aw": np.asarray(cf.weighting.A, float), "Bw": np.asarray(cf.weighting.B, float),
        "Cw": np.asarray(cf.weighting.C, float), "Dw": np.asarray(cf.weighting.D, float),
        "Ts": np.array(cf.Ts),
        "current_limit_a": np.asarray(cf.current_limit_a, dtype=float),
    }
    arrays.update(_system_arrays(cf.plant))
    if cf.error_bound is not None:
        arrays.update(_system_arrays(cf.error_bound, "Wr_"))
    arrays = {k: np.asarray(v, dtype=float) for k, v in arrays.items()}
    _validate_controller_arrays(arrays, metadata, "<controller to save>")
    return _write_npz(path, arrays, metadata)


def _validate_controller_arrays(arrays: dict, metadata: dict, path) -> ControllerFile:
    err = ControllerFileError
    _check_version(metadata, "lqgi", CONTROLLER_FORMAT_VERSION, path, err)
    Ts = _sample_time(arrays, metadata, path, err)
    part = metadata.get("state_partition")
    if not isinstance(part, dict) or not all(
        isinstance(part.get(k), int) and not isinstance(part.get(k), bool) and part.get(k) >= 0
        for k in ("plant", "integrator", "weighting")
    ):
        raise err(
            f"{path}: metadata 'state_partition' must map 'plant', 'integrator', 'weighting' to "
            "non-negative integers"
        )
    n_p, n_i, n_w = part["plant"], part["integrator"], part["weighting"]
    n = n_p + n_i + n_w
    nu, ny = len(CURRENT_INPUTS), len(SENSOR_OUTPUTS)
    if n_i != ny:
        raise err(f"{path}: state_partition.integrator = {n_i}; expected one per sensor, {ny}")
    Ac = _matrix(arrays, "Ac", (n, n), path, err)
    Bc = _matrix(arrays, "Bc", (n, 2 * ny), path, err)
    Cc = _matrix(arrays, "Cc", (nu, n), path, err)
    Dc = _matrix(arrays, "Dc", (nu, 2 * ny), path, err)
    if np.any(Dc != 0):
        raise err(f"{path}: 'Dc' must be zero: u_k of eq. 2.33 depends on the state only")
    K = _matrix(arrays, "K", (nu, n), path, err)
    L = _matrix(arrays, "L", (n_p, ny), path, err)
    A = _matrix(arrays, "A", (n_p, n_p), path, err)
    B = _matrix(arrays, "B", (n_p, nu), path, err)
    C = _matrix(arrays, "C", (ny, n_p), path, err)
    D = _matrix(arrays, "D", (ny, nu), path, err)
    Aw = _matrix(arrays, "Aw", (n_w, n_w), path, err)
    Bw = _matrix(arrays, "Bw", (n_w, nu), path, err)
    Cw = _matrix(arrays, "Cw", (nu, n_w), path, err)
    Dw = _matrix(arrays, "Dw", (nu, nu), path, err)
    Wr = _read_error_bound(arrays, nu, Ts, path, err)
    lim = arrays.get("current_limit_a")
    if lim is None or lim.shape != (nu,) or not np.all(np.isfinite(lim)) or np.any(lim <= 0):
        raise err(f"{path}: 'current_limit_a' must be {nu} finite limits > 0 A")
    if not np.allclose(Cc, -K, rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(K)))):
        raise err(f"{path}: 'Cc' must equal -K (eq. 2.33)")
    return ControllerFile(
        Ac, Bc, Cc, Dc, K, L, control.ss(Aw, Bw, Cw, Dw, Ts), control.ss(A, B, C, D, Ts), Wr,
        lim.astype(float), n_p, n_i, n_w, metadata,
    )


def load_controller(path: str | os.PathLike, expected_Ts: float | None = None) -> ControllerFile:
    """Read and structurally validate a controller file (format, dimensions, sample time, values).

    Closed-loop stability against the stored nominal model is checked by
    ``amb_control.lqgi.load_controller_checked``, which builds on this.
    """
    arrays, metadata = _read_npz(path, ControllerFileError)
    cf = _validate_controller_arrays(arrays, metadata, path)
    _expect_ts(cf.Ts, expected_Ts, path, ControllerFileError)
    return cf
