"""Controller design files (``kind = "lqgi"``): the two-degree-of-freedom controller of eq. 2.33.

An ``.npz`` archive like a model file (``amb_ident.model_file``): ``Ac, Bc, Cc, Dc`` (inputs
``[y; r - y]``, output the four currents), its ingredients ``K`` (eq. 2.31), ``L`` (eq. 2.32), the
input weighting ``Aw, Bw, Cw, Dw`` (eq. 2.27), the nominal design model ``A, B, C, D`` (so a node can
check closed-loop stability before switching the controller in), the optional ``Wr_*``, and the
limits ``current_limit_a`` (per channel, A). The state partition ``[x_hat; z; w]`` sizes are in the
metadata.

The writer computes the robust peak of the loop against the file's W_r (``max sigma_max(T)``, eq.
2.36) from the arrays it writes and records it in ``design_figures`` (``robust_peak``,
``robust_peak_hz``; None without W_r), sealed with the arrays by ``seal_sha256``. A node about to
switch a controller in relies on that figure instead of recomputing it
(``amb_control.stabilizer.load_controller_robust``); a file whose arrays or sealed figures changed after
writing, or that carries no seal, is flagged in ``ControllerFile.seal_error``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from amb_control.analysis import controller_from_2dof, robust_peak
from amb_control.errors import ControllerFileError
from amb_ident.model_file import (
    AXES, CURRENT_INPUTS, SENSOR_OUTPUTS, SystemMatrices, arrays_sha256, check_format, error_bound_matrices,
    expect_sample_time, finite_or_none, matrix_field, read_npz, sample_time_field, seal_holds, system_arrays,
    write_npz,
)

if TYPE_CHECKING:
    import control

CONTROLLER_FORMAT_VERSION = 1
#: The recorded figures the seal covers, in ``metadata['design_figures']``.
SEALED_FIGURES = ("robust_peak", "robust_peak_hz")


@dataclass(frozen=True)
class ControllerFile:
    """The content of a controller design file (LQGi, eq. 2.33).

    Attributes:
        Ac, Bc, Cc, Dc: the controller of eq. 2.33, inputs ``[y; r - y]`` (2p), outputs u (m).
        K: the state-feedback gain ``[K_x K_i K_w]`` of eq. 2.31 (m x n).
        L: the observer gain of eq. 2.32 (n_plant x p).
        weighting_matrices: the input weighting ``(A_w, B_w, C_w, D_w)`` of eq. 2.27.
        plant_matrices: the nominal design model (eq. 2.25).
        error_bound_matrices: W_r of eq. 2.14 or None.
        (``weighting``, ``plant`` and ``error_bound`` are the same as ``control.StateSpace``, built on
        first use: a node that only loads and checks the file never imports python-control.)
        current_limit_a: per-channel limit of the control current, A (m,).
        n_plant, n_integrator, n_weight: sizes of the state partition ``[x_hat; z; w]``.
        metadata: the JSON metadata.
        seal_error: None when the file's ``seal_sha256`` matches its arrays and recorded robust
            figures (or the content was not read from a file), else why it does not.
        tip_input: the nominal model's tip-force input ``B_w`` (eq. 2.18, n_plant x 2) when the
            model had one: the fault monitor's observer takes the load cell's force in through it.
    """

    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray
    K: np.ndarray
    L: np.ndarray
    weighting_matrices: SystemMatrices
    plant_matrices: SystemMatrices
    error_bound_matrices: SystemMatrices | None
    current_limit_a: np.ndarray
    n_plant: int
    n_integrator: int
    n_weight: int
    metadata: dict[str, Any]
    seal_error: str | None = None
    tip_input: np.ndarray | None = None

    @property
    def Ts(self) -> float:
        return float(self.plant_matrices.dt)

    @cached_property
    def weighting(self) -> control.StateSpace:
        return self.weighting_matrices.ss()

    @cached_property
    def plant(self) -> control.StateSpace:
        return self.plant_matrices.ss()

    @cached_property
    def error_bound(self) -> control.StateSpace | None:
        return None if self.error_bound_matrices is None else self.error_bound_matrices.ss()

    def recorded_robust_peak(self) -> tuple[float | None, float | None]:
        """``(robust_peak, robust_peak_hz)`` as the writer recorded them (None where missing)."""
        figures = self.metadata.get("design_figures")
        figures = figures if isinstance(figures, dict) else {}
        return finite_or_none(figures.get("robust_peak")), finite_or_none(figures.get("robust_peak_hz"))


def robust_figures(cf: ControllerFile) -> dict[str, float | None]:
    """The robust peak of ``cf``'s loop against its W_r (eq. 2.36) and its frequency, from the arrays;
    both None without W_r (or for a loop whose response is not finite)."""
    if cf.error_bound_matrices is None:
        return {"robust_peak": None, "robust_peak_hz": None}
    K_lq = controller_from_2dof(SystemMatrices(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts))
    peak, hz, _ = robust_peak(cf.plant, K_lq, cf.error_bound)
    peak = finite_or_none(peak)
    return {"robust_peak": peak, "robust_peak_hz": finite_or_none(hz) if peak is not None else None}


def save_controller(
    path: str | os.PathLike,
    cf: ControllerFile,
) -> Path:
    """Write a controller design file (validated first) and return its path.

    The robust figures (module docstring) are computed here from the arrays written, whatever
    ``cf.metadata['design_figures']`` said, and sealed with them."""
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
        "Ts": np.array(cf.Ts),
        "current_limit_a": np.asarray(cf.current_limit_a, dtype=float),
    }
    W = cf.weighting_matrices
    arrays.update({"Aw": W.A, "Bw": W.B, "Cw": W.C, "Dw": W.D})
    arrays.update(system_arrays(cf.plant_matrices))
    if cf.error_bound_matrices is not None:
        arrays.update(system_arrays(cf.error_bound_matrices, "Wr_"))
    if cf.tip_input is not None:
        arrays["tip_input"] = cf.tip_input
    arrays = {k: np.asarray(v, dtype=float) for k, v in arrays.items()}
    figures = robust_figures(_validate_controller_arrays(arrays, metadata, "<controller to save>"))
    metadata["design_figures"] = {**metadata.get("design_figures", {}), **figures}
    metadata["seal_sha256"] = arrays_sha256(arrays, figures)
    return write_npz(path, arrays, metadata)


def _seal_error(arrays: dict, metadata: dict, path) -> str | None:
    seal = metadata.get("seal_sha256")
    if not isinstance(seal, str):
        return (f"{path}: carries no checksum sealing its arrays and recorded robust peak (not written "
                "by `design lqgi` of this version, or edited); write it again with `design lqgi`")
    recorded = metadata.get("design_figures")
    recorded = recorded if isinstance(recorded, dict) else {}
    if not seal_holds(seal, arrays, {k: recorded.get(k) for k in SEALED_FIGURES}):
        return (f"{path}: the arrays and the recorded robust peak do not match the checksum written "
                "with them (file edited or damaged)")
    return None


def _validate_controller_arrays(arrays: dict, metadata: dict, path) -> ControllerFile:
    err = ControllerFileError
    check_format(metadata, "lqgi", CONTROLLER_FORMAT_VERSION, path, err)
    Ts = sample_time_field(arrays, metadata, path, err)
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
    Ac = matrix_field(arrays, "Ac", (n, n), path, err)
    Bc = matrix_field(arrays, "Bc", (n, 2 * ny), path, err)
    Cc = matrix_field(arrays, "Cc", (nu, n), path, err)
    Dc = matrix_field(arrays, "Dc", (nu, 2 * ny), path, err)
    if np.any(Dc != 0):
        raise err(f"{path}: 'Dc' must be zero: u_k of eq. 2.33 depends on the state only")
    K = matrix_field(arrays, "K", (nu, n), path, err)
    L = matrix_field(arrays, "L", (n_p, ny), path, err)
    A = matrix_field(arrays, "A", (n_p, n_p), path, err)
    B = matrix_field(arrays, "B", (n_p, nu), path, err)
    C = matrix_field(arrays, "C", (ny, n_p), path, err)
    D = matrix_field(arrays, "D", (ny, nu), path, err)
    Aw = matrix_field(arrays, "Aw", (n_w, n_w), path, err)
    Bw = matrix_field(arrays, "Bw", (n_w, nu), path, err)
    Cw = matrix_field(arrays, "Cw", (nu, n_w), path, err)
    Dw = matrix_field(arrays, "Dw", (nu, nu), path, err)
    Wr = error_bound_matrices(arrays, nu, Ts, path, err)
    lim = arrays.get("current_limit_a")
    if lim is None or lim.shape != (nu,) or not np.all(np.isfinite(lim)) or np.any(lim <= 0):
        raise err(f"{path}: 'current_limit_a' must be {nu} finite limits > 0 A")
    if not np.allclose(Cc, -K, rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(K)))):
        raise err(f"{path}: 'Cc' must equal -K (eq. 2.33)")
    tip = matrix_field(arrays, "tip_input", (n_p, 2), path, err) if "tip_input" in arrays else None
    return ControllerFile(
        Ac, Bc, Cc, Dc, K, L, SystemMatrices(Aw, Bw, Cw, Dw, Ts), SystemMatrices(A, B, C, D, Ts), Wr,
        lim.astype(float), n_p, n_i, n_w, metadata, tip_input=tip,
    )


def load_controller(path: str | os.PathLike, expected_Ts: float | None = None) -> ControllerFile:
    """Read and structurally validate a controller file (format, dimensions, sample time, values).

    Closed-loop stability against the stored nominal model is checked by
    ``amb_control.stabilizer.load_controller_checked``, which builds on this, and robustness against W_r
    with the seal by ``amb_control.stabilizer.load_controller_robust``; ``seal_error`` says whether the
    seal holds.
    """
    arrays, metadata = read_npz(path, ControllerFileError)
    cf = _validate_controller_arrays(arrays, metadata, path)
    expect_sample_time(cf.Ts, expected_Ts, path, ControllerFileError)
    return replace(cf, seal_error=_seal_error(arrays, metadata, path))
