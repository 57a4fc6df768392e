"""The decoupling adaptive control add-on (sec. 7.5, ``amb_control.decoupling``): the offline
delayed inverse of the LQGi's closed loop G and the lattice's d-step-ahead prediction, no encoder.

``design decoupling --model M --controller K [--inverse robust|aggressive] [--delay 10] --out F
[--json]`` designs G_delta^-1 of eq. 7.27 with the preset's weights, checks eq. 7.25 (the peak of
eq. 7.31, sigma_max(G_delta^-1 G W_r), below 1; refused otherwise, with the margin) and writes the
inverse with G, eq. 7.30 on a 10 Hz grid and the robustness peak. ``--json`` prints eq. 7.30 in dB
at 50, 150, 350, 700 and 1000 Hz (``matching_error_db``), the peak of eq. 7.31 and its margin, and
the inverse's gain there (``inverse_gain_db``): figs. 7.22-7.24 for the preset.

On the add-on node (``mode decoupling``): ``decoupling.adapt``, ``decoupling.order``,
``decoupling.forgetting``, ``decoupling.regularization`` (``amb_control.addons.adaptive_prediction``).
The node refuses a file whose recorded robustness peak is not below 1 (eq. 7.25), with the margin.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from amb_control.addons.adaptive_prediction import (LATTICE_PARAMETERS, PredictionDesignError, figure_int,
                                                    lattice_settings_of, load_prediction_design,
                                                    save_prediction_design)
from amb_control.addons.plugin import AddonPlugin, AddonRuntime, DesignOutcome, Progress, load_design_pair
from amb_control.decoupling import PRESETS, DecouplingAddon, require_robust
from amb_control.errors import DesignError
from amb_driver.framework.arguments import UsageError
from amb_ident.model_file import SystemMatrices, matrix_field

KIND = "decoupling_design"
SIGMA_STEP_HZ = 10.0
REPORTED_HZ = (50.0, 150.0, 350.0, 700.0, 1000.0)


@dataclass(frozen=True)
class DecouplingDesign:
    """What a design file holds: G, the inverse F and its delay d, eq. 7.30 on ``sigma_step_hz``
    steps, the recorded robustness peak of eq. 7.31 (sealed) and the metadata."""

    G: SystemMatrices
    F: SystemMatrices
    delay: int
    sigma: np.ndarray
    robust_peak: float
    robust_peak_hz: float
    metadata: dict[str, Any]

    @property
    def Ts(self) -> float:
        return float(self.G.dt)


def save_decoupling_design(path: str | os.PathLike, design: DecouplingDesign) -> Path:
    F = design.F
    figures = {"delay": design.delay, "robust_peak": design.robust_peak, "robust_peak_hz": design.robust_peak_hz}
    return save_prediction_design(path, KIND, design.G, {"F_A": F.A, "F_B": F.B, "F_C": F.C, "F_D": F.D,
                                                         "sigma": design.sigma[None, :]},
                                  figures, design.metadata)


def load_decoupling_design(path: str | os.PathLike, expected_Ts: float | None = None) -> DecouplingDesign:
    """Read and validate a decoupling design file (seal, sample time, shapes, stable G and F)."""
    err = PredictionDesignError
    G, arrays, figures, meta = load_prediction_design(path, KIND, ("delay", "robust_peak", "robust_peak_hz"),
                                                      expected_Ts)
    d = figure_int(figures, "delay", 1, 100, path)
    peak, at = figures["robust_peak"], figures["robust_peak_hz"]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in (peak, at)):
        raise err(f"{path}: robust_peak = {peak!r}, robust_peak_hz = {at!r}; must be finite numbers")
    A = matrix_field(arrays, "F_A", (None, None), path, err)
    n, p = A.shape[0], G.C.shape[0]
    F = SystemMatrices(A, matrix_field(arrays, "F_B", (n, p), path, err), matrix_field(arrays, "F_C", (p, n), path, err),
                       matrix_field(arrays, "F_D", (p, p), path, err), G.dt)
    if n and np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        raise err(f"{path}: the inverse G_delta^-1 is not stable")
    sigma = matrix_field(arrays, "sigma", (1, None), path, err)[0]
    return DecouplingDesign(G, F, d, sigma, float(peak), float(at), meta)


def design_decoupling(model_file: str, controller_file: str, out: str, *, inverse: str = "robust",
                      delay: int | None = None, log: Progress = lambda s: None) -> dict:
    """The delayed inverse for the LQGi loop of ``controller_file`` on ``model_file``, with the
    ``inverse`` preset's weights (``amb_control.decoupling.PRESETS``); write ``out``."""
    import control

    from amb_control.addon_analysis import lqgi_closed_loop
    from amb_control.decoupling import design_inverse, matching_error, robustness
    from amb_control.stabilizer import file_sha256
    from amb_ident.error_bound import frequency_response

    started = time.monotonic()
    weights = PRESETS[inverse] if delay is None else dataclasses.replace(PRESETS[inverse], delay=delay)
    cf, model = load_design_pair(model_file, controller_file)
    if model.error_bound is None:
        raise UsageError(f"--model {model_file}: holds no W_r (eq. 2.14), so eq. 7.25 cannot be checked")
    Gc = lqgi_closed_loop(cf)
    log(f"delayed inverse (eq. 7.27, {inverse}): d = {weights.delay}, W1 low-pass {weights.error_lowpass_hz:g} Hz, "
        f"W2 = {weights.alpha:g} + {weights.rolloff_gain:g} HP({weights.rolloff_hz:g} Hz)")
    F, gamma = design_inverse(Gc, weights, log)
    freqs = SIGMA_STEP_HZ * np.arange(1, int(0.5 / (cf.Ts * SIGMA_STEP_HZ)))
    sigma = matching_error(Gc, F, weights.delay, freqs)
    robust = robustness(Gc, F, model.error_bound, freqs)
    i = int(np.argmax(robust))
    peak, at = float(robust[i]), float(freqs[i])
    gain = np.linalg.norm(frequency_response(F, np.array(REPORTED_HZ)), ord=2, axis=(1, 2))
    figures = {"inverse": inverse, "weights": dataclasses.asdict(weights), "gamma": gamma,
               "matching_error_db": {f"{f:g}": float(20 * np.log10(np.interp(f, freqs, sigma))) for f in REPORTED_HZ},
               "inverse_gain_db": {f"{f:g}": float(20 * np.log10(g)) for f, g in zip(REPORTED_HZ, gain)},
               "robust_peak": peak, "robust_peak_hz": at, "robust_margin": 1.0 - peak}
    log("  eq. 7.30: " + ", ".join(f"{v:.1f} dB at {k} Hz" for k, v in figures["matching_error_db"].items()))
    log(f"  eq. 7.31 peaks at {peak:.3g} at {at:g} Hz (eq. 7.25: margin {1.0 - peak:+.3g})")
    require_robust(peak, at, "the design")
    metadata = {"design_figures": figures,
                "provenance": {"tool": "design decoupling", "controller_file": str(controller_file),
                               "controller_sha256": file_sha256(controller_file), "model_file": str(model_file),
                               "model_sha256": file_sha256(model_file)}}
    design = DecouplingDesign(SystemMatrices.of(Gc), SystemMatrices.of(control.ss(F.A, F.B, F.C, F.D, cf.Ts)),
                              weights.delay, sigma, peak, at, metadata)
    path = save_decoupling_design(out, design)
    elapsed = time.monotonic() - started
    log(f"decoupling design written to {path} in {elapsed:.1f} s")
    return {**figures, "delay": weights.delay, "addon_file": str(path), "design_s": elapsed}


class DecouplingPlugin(AddonPlugin):
    kind = "decoupling"
    summary = "decoupling adaptive control: delayed inverse and lattice d-step prediction, no encoder (ch. 7)"
    parameters = LATTICE_PARAMETERS

    def add_design_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--model", required=True, help="the identified model file (.npz), with W_r")
        parser.add_argument("--controller", required=True, help="the LQGi controller file designed from it")
        parser.add_argument("--inverse", default="robust", choices=tuple(PRESETS),
                            help="the weights of eq. 7.27 (figs. 7.22-7.24): robust (default) or aggressive")
        parser.add_argument("--delay", type=int, help="d of eq. 7.27, samples (default the preset's, 10)")

    def design(self, args: argparse.Namespace, log: Progress) -> DesignOutcome:
        if args.delay is not None and not 1 <= args.delay <= 100:
            raise UsageError(f"--delay {args.delay}: accepted an integer in [1, 100] samples")
        result = design_decoupling(args.model, args.controller, args.out, inverse=args.inverse, delay=args.delay,
                                   log=log)
        text = (f"decoupling design written to {result['addon_file']}: d = {result['delay']}, eq. 7.30 "
                f"{result['matching_error_db']['350']:.1f} dB at 350 Hz, eq. 7.25 margin {result['robust_margin']:+.3g}")
        return DesignOutcome(result, text)

    def save(self, path: str | os.PathLike, design: DecouplingDesign) -> Path:
        return save_decoupling_design(path, design)

    def load(self, path: str | os.PathLike, expected_Ts: float | None = None) -> DecouplingDesign:
        return load_decoupling_design(path, expected_Ts)

    def require_live(self, design: DecouplingDesign, path: str | os.PathLike) -> None:
        """Eq. 7.25 as recorded (sealed): the robustness peak of eq. 7.31 below 1, with the margin."""
        try:
            require_robust(design.robust_peak, design.robust_peak_hz, str(path))
        except DesignError as exc:
            raise PredictionDesignError(str(exc)) from None

    def runtime(self, design: DecouplingDesign, values: Mapping[str, Any]) -> AddonRuntime:
        lattice = lattice_settings_of(values, design.G.C.shape[0])
        return DecouplingAddon(design.G, design.F, design.delay, lattice, bool(values["adapt"]))


PLUGIN = DecouplingPlugin()
