"""Model files (``.npz`` arrays plus JSON metadata) and the archive helpers every design file shares.

Model and controller files (``amb_control.controller_file``) are NumPy ``.npz`` archives read with
``allow_pickle=False``. Next to the arrays, the entry ``metadata`` holds one JSON document (a 0-d
unicode array) with at least ``format_version``, ``kind``, ``sample_time_s``, the axis names and
``provenance``.

Model file (``kind = "amb_model"``), the discrete-time design model of sec. 2.3:

- ``A (n x n)``, ``B (n x 4)``, ``C (4 x n)``, ``D (4 x 4)``, ``Ts`` (scalar, s): the plant from the
  four control currents (A) to the four sensors (m), axis order V13, W13, V24, W24;
- optional ``Bw (n x 2)``, ``Cw (2 x n)``: the tip force input (N) and tip displacement output (m)
  of eq. 2.18;
- optional ``Wr_A, Wr_B, Wr_C, Wr_D``: the multiplicative error bound ``W_r(z)`` of eq. 2.14, a stable
  4 x 4 system with the same sample time.

Controller design files build on the helpers here (``amb_control.controller_file``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from amb_ident.errors import ModelFileError

if TYPE_CHECKING:  # python-control is imported where a StateSpace is built: a node loading a file needs none
    import control

MODEL_FORMAT_VERSION = 1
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


class SystemMatrices(NamedTuple):
    """A discrete-time state-space model as a file holds it: A, B, C, D and the sample time.

    What a node checks at start-up (poles, closed-loop matrices) without importing python-control,
    whose import costs a node about a second; :meth:`ss` builds the ``control.StateSpace``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float

    @classmethod
    def of(cls, sys) -> SystemMatrices:
        """The matrices of any state-space object (``control.StateSpace`` or another SystemMatrices)."""
        return cls(*(np.asarray(getattr(sys, k), dtype=float) for k in ("A", "B", "C", "D")), float(sys.dt))

    @property
    def nstates(self) -> int:
        return self.A.shape[0]

    @property
    def ninputs(self) -> int:
        return self.B.shape[1]

    @property
    def noutputs(self) -> int:
        return self.C.shape[0]

    def ss(self) -> control.StateSpace:
        import control

        return control.ss(self.A, self.B, self.C, self.D, self.dt)


# --------------------------------------------------------------------------------------------
# shared helpers


def arrays_sha256(arrays: dict[str, np.ndarray], figures: dict[str, Any] | None = None) -> str:
    """SHA-256 over the arrays' names, shapes and float64 bytes, in name order.

    With ``figures`` (JSON-ready values: numbers, strings, None, nested mappings) the checksum also
    seals them, as canonical JSON after the arrays: design files record figures a node relies on
    instead of recomputing them (the add-on's small-gain norm and robust peak, the LQGi's robust
    peak), and a figure edited after writing must be detected like an edited array.
    """
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name], dtype=np.float64)
        h.update(name.encode())
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    if figures is not None:
        h.update(b"figures")
        h.update(json.dumps(figures, sort_keys=True, allow_nan=False).encode())
    return h.hexdigest()


def seal_holds(seal: Any, arrays: dict[str, np.ndarray], figures: dict[str, Any]) -> bool:
    """Whether ``seal`` (as read from a file's metadata) is ``arrays_sha256(arrays, figures)``; False for
    a missing seal or figures JSON cannot carry (not what a writer wrote)."""
    try:
        return isinstance(seal, str) and seal == arrays_sha256(arrays, figures)
    except (TypeError, ValueError):
        return False


def finite_or_none(x: Any) -> float | None:
    """A figure as JSON can carry it: a finite float, or None for a missing or non-finite one."""
    if isinstance(x, bool) or not isinstance(x, (int, float, np.floating, np.integer)):
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], metadata: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(metadata, sort_keys=True, allow_nan=False)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, metadata=np.array(text), **arrays)
    os.replace(tmp, path)  # a reader never sees a half-written file
    return path


def read_npz(path: str | os.PathLike, error: type[Exception]) -> tuple[dict[str, np.ndarray], dict]:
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


def matrix_field(arrays: dict, name: str, shape: tuple[int | None, int | None], path, error) -> np.ndarray:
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


def sample_time_field(arrays: dict, metadata: dict, path, error) -> float:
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


def check_format(metadata: dict, kind: str, version: int, path, error) -> None:
    got_kind = metadata.get("kind")
    if got_kind != kind:
        raise error(f"{path}: metadata 'kind' = {got_kind!r}; expected {kind!r}")
    v = metadata.get("format_version")
    if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= version:
        raise error(
            f"{path}: metadata 'format_version' = {v!r}; this reader accepts 1..{version}"
        )


def expect_sample_time(Ts: float, expected_Ts: float | None, path, error) -> None:
    if expected_Ts is not None and not math.isclose(Ts, expected_Ts, rel_tol=TS_RTOL):
        raise error(f"{path}: sample time {Ts} s does not match the expected {expected_Ts} s")


def system_arrays(sys: control.StateSpace, prefix: str = "") -> dict[str, np.ndarray]:
    return {prefix + k: np.asarray(getattr(sys, k), dtype=float) for k in ("A", "B", "C", "D")}


def read_error_bound(arrays, n_ch: int, Ts: float, path, error) -> control.StateSpace | None:
    """W_r of eq. 2.14 from a file's ``Wr_*`` arrays (validated: shapes, stable), or None."""
    Wr = error_bound_matrices(arrays, n_ch, Ts, path, error)
    return None if Wr is None else Wr.ss()


def error_bound_matrices(arrays, n_ch: int, Ts: float, path, error) -> SystemMatrices | None:
    """``read_error_bound`` without building the StateSpace."""
    present = [k for k in ("Wr_A", "Wr_B", "Wr_C", "Wr_D") if k in arrays]
    if not present:
        return None
    if len(present) != 4:
        raise error(f"{path}: W_r needs all of Wr_A, Wr_B, Wr_C, Wr_D; only {present} present")
    nr = arrays["Wr_A"].shape[0] if arrays["Wr_A"].ndim == 2 else -1
    if nr < 0:
        raise error(f"{path}: 'Wr_A' must be a square 2-D array")
    Ar = matrix_field(arrays, "Wr_A", (nr, nr), path, error)
    Br = matrix_field(arrays, "Wr_B", (nr, n_ch), path, error)
    Cr = matrix_field(arrays, "Wr_C", (n_ch, nr), path, error)
    Dr = matrix_field(arrays, "Wr_D", (n_ch, n_ch), path, error)
    if nr and np.max(np.abs(np.linalg.eigvals(Ar))) >= 1.0:
        raise error(f"{path}: W_r (eq. 2.14) must be stable; Wr_A has a pole on or outside |z| = 1")
    return SystemMatrices(Ar, Br, Cr, Dr, float(Ts))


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
    arrays = system_arrays(plant)
    arrays["Ts"] = np.array(Ts)
    if model.tip_input is not None:
        arrays["Bw"] = model.tip_input
    if model.tip_output is not None:
        arrays["Cw"] = model.tip_output
    if error_bound is not None:
        arrays.update(system_arrays(error_bound, "Wr_"))
        if error_bound.dt != plant.dt:
            raise ModelFileError(f"W_r sample time {error_bound.dt} differs from the plant's {Ts}")
    _validate_model_arrays(arrays, metadata, "<model to save>")
    return write_npz(path, arrays, metadata)


def _validate_model_arrays(arrays: dict, metadata: dict, path) -> DesignModel:
    check_format(metadata, MODEL_KIND, MODEL_FORMAT_VERSION, path, ModelFileError)
    Ts = sample_time_field(arrays, metadata, path, ModelFileError)
    A = arrays.get("A")
    if A is None or A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ModelFileError(f"{path}: 'A' must be a square 2-D array (n x n)")
    n = A.shape[0]
    nu, ny = len(CURRENT_INPUTS), len(SENSOR_OUTPUTS)
    A = matrix_field(arrays, "A", (n, n), path, ModelFileError)
    B = matrix_field(arrays, "B", (n, nu), path, ModelFileError)
    C = matrix_field(arrays, "C", (ny, n), path, ModelFileError)
    D = matrix_field(arrays, "D", (ny, nu), path, ModelFileError)
    Bw = matrix_field(arrays, "Bw", (n, len(TIP_INPUTS)), path, ModelFileError) if "Bw" in arrays else None
    Cw = matrix_field(arrays, "Cw", (len(TIP_OUTPUTS), n), path, ModelFileError) if "Cw" in arrays else None
    Wr = read_error_bound(arrays, nu, Ts, path, ModelFileError)
    for key, want in (("inputs", CURRENT_INPUTS), ("outputs", SENSOR_OUTPUTS)):
        got = metadata.get(key)
        if got is not None and list(got) != list(want):
            raise ModelFileError(f"{path}: metadata '{key}' = {got}; expected {list(want)}")
    return DesignModel(SystemMatrices(A, B, C, D, float(Ts)).ss(), Bw, Cw, Wr, metadata)


def load_model(path: str | os.PathLike, expected_Ts: float | None = None) -> DesignModel:
    """Read and validate a model file; ``ModelFileError`` names the offending field."""
    arrays, metadata = read_npz(path, ModelFileError)
    model = _validate_model_arrays(arrays, metadata, path)
    expect_sample_time(model.Ts, expected_Ts, path, ModelFileError)
    return model
