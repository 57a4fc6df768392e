"""Rectifier controller design files: the nominal LQR + PI loops (sec. 8.4.1, 8.4.4) and both
add-ons (sec. 8.4.2-8.4.3) as designed, so the controller node loads them instead of designing at
start-up (DESIGN.md, "Files"). npz arrays plus JSON metadata with a format version, like the AMB
model, controller and add-on files; the circuit and controller configuration they were designed
from travel in the metadata and are validated again on load. The loops load as plain
``SystemMatrices`` (the runtime controllers need only their arrays), so loading a design never
imports python-control.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from amb_control.allpass import AllPass, PeakFilter
from amb_ident.model_file import (SystemMatrices, check_format, expect_sample_time, matrix_field, read_npz,
                                  sample_time_field, system_arrays, write_npz)
from amb_driver.framework import records
from rectifier_control.circuit import CircuitSpec
from rectifier_control.controller_design import RectifierControllerDesign, controller_config_from_mapping
from rectifier_control.dq import Equilibrium
from rectifier_control.errors import RectifierError
from rectifier_control.pi_control import DQControllerDesign
from rectifier_control.repetitive import RepetitiveFilters
from rectifier_control.resonator import ResonatorFilters

KIND = "rectifier_controller"
FORMAT_VERSION = 1


class RectifierDesignFileError(RectifierError, ValueError):
    """A rectifier design file is missing, malformed or inconsistent."""


def _fields(obj) -> dict:
    import dataclasses
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.init}


def save_rectifier_design(path: str | os.PathLike, design: RectifierControllerDesign, config: dict,
                          provenance: dict | None = None) -> Path:
    """Write ``design`` and the parsed configuration mapping ``config`` (``circuit:``, ``controller:``)."""
    dq, rep, res = design.dq, design.repetitive, design.resonator
    arrays = {"Ts": np.array(design.circuit.Ts), "Kx": dq.Kx, "kp": dq.kp[None, :], "ki": dq.ki[None, :],
              "rep_q": np.asarray(rep.q, float)[None, :], "res_fir": np.asarray(res.fir, float).reshape(len(res.fir), -1),
              "res_radius": res.peak_filter.radius[None, :], "res_angle": res.peak_filter.angle[None, :]}
    for prefix, sys in (("plant_", dq.plant), ("current_loop_", dq.current_loop), ("closed_loop_", dq.closed_loop),
                        ("rep_inverse_", rep.inverse)):
        arrays.update(system_arrays(sys, prefix))
    metadata = {
        "kind": KIND, "format_version": FORMAT_VERSION, "sample_time_s": design.circuit.Ts,
        "config": config, "fir_shape": list(np.asarray(res.fir).shape),
        "dq": {"kp_v": dq.kp_v, "ki_v": dq.ki_v, "ma_len": dq.ma_len, "equilibrium": _fields(dq.equilibrium)},
        "repetitive": {"relative_degree": rep.relative_degree, "N": rep.N, "N1": rep.N1, "N2": rep.N2,
                       "learning_gain": rep.learning_gain, "small_gain": rep.small_gain},
        "resonator": {"learning_gain": res.learning_gain, "delay": res.delay, "small_gain": res.small_gain,
                      "interpolation_error": res.interpolation_error, "peaks_hz": list(res.peak_filter.peaks_hz),
                      "bandwidth_hz": res.peak_filter.bandwidth_hz,
                      "condition_number": res.peak_filter.condition_number,
                      "phase_error": res.peak_filter.phase_error},
        "provenance": provenance or {},
    }
    return write_npz(path, {k: np.asarray(v, float) for k, v in arrays.items()}, metadata)


def _system(arrays, prefix, Ts, path) -> SystemMatrices:
    """The system stored under ``prefix`` (A, B, C, D), shapes checked against each other."""
    err = RectifierDesignFileError
    A = arrays.get(prefix + "A")
    if A is None or A.ndim != 2:
        raise err(f"{path}: array '{prefix}A' is missing or not 2-D")
    n = A.shape[0]
    B, C = arrays.get(prefix + "B"), arrays.get(prefix + "C")
    if B is None or C is None or B.ndim != 2 or C.ndim != 2:
        raise err(f"{path}: arrays '{prefix}B' and '{prefix}C' must be 2-D")
    m, p = B.shape[1], C.shape[0]
    return SystemMatrices(matrix_field(arrays, prefix + "A", (n, n), path, err),
                          matrix_field(arrays, prefix + "B", (n, m), path, err),
                          matrix_field(arrays, prefix + "C", (p, n), path, err),
                          matrix_field(arrays, prefix + "D", (p, m), path, err), float(Ts))


def load_rectifier_design(path: str | os.PathLike, expected_Ts: float | None = None) -> RectifierControllerDesign:
    """Read and validate a design file; the closed loops must be stable and both small-gain figures
    (eq. 8.11, 8.22) below 1."""
    err = RectifierDesignFileError
    arrays, meta = read_npz(path, err)
    check_format(meta, KIND, FORMAT_VERSION, path, err)
    Ts = sample_time_field(arrays, meta, path, err)
    expect_sample_time(Ts, expected_Ts, path, err)
    try:
        config = meta["config"]
        circuit = records.from_mapping(CircuitSpec, config.get("circuit"), "circuit")
        ctrl_config = controller_config_from_mapping(config.get("controller"))
        dq_meta, rep_meta, res_meta = meta["dq"], meta["repetitive"], meta["resonator"]
        plant, current, closed = (_system(arrays, p, Ts, path) for p in ("plant_", "current_loop_", "closed_loop_"))
        for name, sys in (("current_loop", current), ("closed_loop", closed)):
            if sys.nstates and np.max(np.abs(np.linalg.eigvals(np.asarray(sys.A)))) >= 1.0:
                raise err(f"{path}: '{name}' is not stable (a pole on or outside |z| = 1)")
        dq = DQControllerDesign(
            circuit=circuit, params=ctrl_config.dq_loops, equilibrium=Equilibrium(**dq_meta["equilibrium"]),
            Kx=matrix_field(arrays, "Kx", (2, 3), path, err), kp=matrix_field(arrays, "kp", (1, 2), path, err)[0],
            ki=matrix_field(arrays, "ki", (1, 2), path, err)[0], kp_v=float(dq_meta["kp_v"]),
            ki_v=float(dq_meta["ki_v"]), ma_len=int(dq_meta["ma_len"]), plant=plant, current_loop=current,
            closed_loop=closed)
        rep = RepetitiveFilters(
            inverse=_system(arrays, "rep_inverse_", Ts, path), relative_degree=int(rep_meta["relative_degree"]),
            q=matrix_field(arrays, "rep_q", (1, None), path, err)[0], N=int(rep_meta["N"]),
            N1=int(rep_meta["N1"]), N2=int(rep_meta["N2"]), learning_gain=float(rep_meta["learning_gain"]),
            small_gain=float(rep_meta["small_gain"]))
        n = len(res_meta["peaks_hz"])
        allpass = AllPass(matrix_field(arrays, "res_radius", (1, n), path, err)[0],
                          matrix_field(arrays, "res_angle", (1, n), path, err)[0],
                          float(res_meta["condition_number"]), float(res_meta["phase_error"]), 1.0 / Ts)
        if np.any(allpass.radius >= 1.0) or np.any(allpass.radius < 0.0):
            raise err(f"{path}: the resonator's all-pass sections must have radii in [0, 1)")
        fir = matrix_field(arrays, "res_fir", (None, None), path, err).reshape(meta["fir_shape"])
        res = ResonatorFilters(PeakFilter(allpass, tuple(float(p) for p in res_meta["peaks_hz"]),
                                          float(res_meta["bandwidth_hz"])), fir,
                               float(res_meta["learning_gain"]), int(res_meta["delay"]),
                               float(res_meta["small_gain"]), float(res_meta["interpolation_error"]))
    except (KeyError, TypeError, AttributeError) as exc:
        raise err(f"{path}: metadata incomplete or malformed ({exc!r})") from exc
    for name, value in (("repetitive", rep.small_gain), ("resonator", res.small_gain)):
        if not value < 1.0:
            raise err(f"{path}: the {name} add-on's small-gain figure is {value:.4f}; it must be below 1")
    return RectifierControllerDesign(circuit, ctrl_config, dq, rep, res)
