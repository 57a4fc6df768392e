"""The receding-horizon adaptive control add-on (sec. 7.1-7.4, ``amb_control.rhac``): the
finite-horizon gains on the LQGi's closed loop G and the lattice's prediction of their non-causal
part, no encoder.

``design rhac --model M --controller K [--horizon 30] [--input-weight 1e-9] [--terminal-weight 0]
--out F [--json]`` computes K_x and K_w of eq. 7.4 from G, refuses a design whose state feedback
A - B K_x is not stable, and writes them with G and sigma_max of eq. 7.24 on a 10 Hz grid.
``--json`` prints the horizon, the weights, the feedback's spectral radius and eq. 7.24 in dB at
50, 150, 350, 700 and 1000 Hz (``delayed_inverse_db``).

**The defaults** (the dissertation prints none). On the add-on pair's loop: h = 30 and r = 1e-9
give eq. 7.24 53 dB down at 350 Hz and within 0.1 dB of 0 dB from 1 kHz on, so the add-on
inverts the spin band and leaves alone the band where the model of a spinning rotor is not known
(the standstill model's G is 10-20 dB off at 50-300 Hz at 350 Hz spin and 0 dB off at 2 kHz).
On the spin-up of ``experiment adaptive`` h = 30 gives 37.3 dB at 350 Hz against 33.9 at h = 20
(38 dB down in eq. 7.24) and 37.9 at h = 40: the prediction, h + 1 samples ahead, takes over.
Smaller r inverts further up (h = 10, r = 1e-11: 60 dB down at 350 Hz, 4 dB at 1 kHz) and
diverges on the rig at 350 Hz spin; at h = 5, or at h = 10 with r = 1e-7, A - B K_x is unstable.
q = 0: ``amb_control.rhac`` says why.

On the add-on node (``mode rhac``): ``rhac.adapt``, ``rhac.order``, ``rhac.forgetting``,
``rhac.regularization`` (``amb_control.addons.adaptive_prediction``).
"""

from __future__ import annotations

import argparse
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
from amb_control.errors import DesignError
from amb_control.rhac import RecedingHorizonAddon, RhacGains, RhacSettings
from amb_driver.framework.arguments import UsageError
from amb_ident.model_file import SystemMatrices, matrix_field

KIND = "rhac_design"
DEFAULTS = RhacSettings(horizon=30, input_weight=1e-9, terminal_weight=0.0)
SIGMA_STEP_HZ = 10.0
REPORTED_HZ = (50.0, 150.0, 350.0, 700.0, 1000.0)


@dataclass(frozen=True)
class RhacDesign:
    """What a design file holds: G, the gains, eq. 7.24 on ``sigma_step_hz`` steps, the metadata."""

    G: SystemMatrices
    gains: RhacGains
    sigma: np.ndarray
    metadata: dict[str, Any]

    @property
    def Ts(self) -> float:
        return float(self.G.dt)


def save_rhac_design(path: str | os.PathLike, design: RhacDesign) -> Path:
    figures = {"horizon": design.gains.horizon}
    return save_prediction_design(path, KIND, design.G, {"K_x": design.gains.K_x, "K_w": design.gains.K_w,
                                                         "sigma": design.sigma[None, :]},
                                  figures, design.metadata)


def load_rhac_design(path: str | os.PathLike, expected_Ts: float | None = None) -> RhacDesign:
    """Read and validate an RHAC design file (seal, sample time, shapes, stable G and A - B K_x)."""
    err = PredictionDesignError
    G, arrays, figures, meta = load_prediction_design(path, KIND, ("horizon",), expected_Ts)
    h = figure_int(figures, "horizon", 1, 100, path)
    n, m, p = G.A.shape[0], G.B.shape[1], G.C.shape[0]
    K_x = matrix_field(arrays, "K_x", (m, n), path, err)
    K_w = matrix_field(arrays, "K_w", (m, h * p), path, err)
    if n and np.max(np.abs(np.linalg.eigvals(G.A - G.B @ K_x))) >= 1.0:
        raise err(f"{path}: the state feedback A - B K_x is not stable")
    sigma = matrix_field(arrays, "sigma", (1, None), path, err)[0]
    return RhacDesign(G, RhacGains(K_x, K_w, h), sigma, meta)


def design_rhac(model_file: str, controller_file: str, out: str, *, settings: RhacSettings = DEFAULTS,
                log: Progress = lambda s: None) -> dict:
    """The RHAC gains for the LQGi loop of ``controller_file`` on ``model_file``; write ``out``."""
    from amb_control.addon_analysis import lqgi_closed_loop
    from amb_control.rhac import delayed_inverse_sensitivity, rhac_gains
    from amb_control.stabilizer import file_sha256

    started = time.monotonic()
    cf, _ = load_design_pair(model_file, controller_file)
    G = SystemMatrices.of(lqgi_closed_loop(cf))
    log(f"receding horizon h = {settings.horizon}, R = {settings.input_weight:g} I, Q_f = "
        f"{settings.terminal_weight:g} P on G ({G.A.shape[0]} states)")
    gains = rhac_gains(G.A, G.B, G.C, settings)
    radius = float(np.max(np.abs(np.linalg.eigvals(G.A - G.B @ gains.K_x))))
    if not radius < 1.0:
        raise DesignError(f"RHAC: A - B K_x has spectral radius {radius:.5f} (must be below 1) at h = "
                          f"{settings.horizon}, R = {settings.input_weight:g}: lengthen the horizon or change R")
    freqs = SIGMA_STEP_HZ * np.arange(1, int(0.5 / (cf.Ts * SIGMA_STEP_HZ)))
    sigma = delayed_inverse_sensitivity(G.A, G.B, G.C, gains, freqs, cf.Ts)
    reported = {f"{f:g}": float(20 * np.log10(np.interp(f, freqs, sigma))) for f in REPORTED_HZ}
    log("  eq. 7.24: " + ", ".join(f"{v:.1f} dB at {k} Hz" for k, v in reported.items()))
    figures = {"horizon": settings.horizon, "input_weight": settings.input_weight,
               "terminal_weight": settings.terminal_weight, "feedback_spectral_radius": radius,
               "delayed_inverse_db": reported, "K_w_max": float(np.max(np.abs(gains.K_w)))}
    metadata = {"design_figures": figures,
                "provenance": {"tool": "design rhac", "controller_file": str(controller_file),
                               "controller_sha256": file_sha256(controller_file), "model_file": str(model_file),
                               "model_sha256": file_sha256(model_file)}}
    path = save_rhac_design(out, RhacDesign(G, gains, sigma, metadata))
    elapsed = time.monotonic() - started
    log(f"rhac design written to {path} in {elapsed:.1f} s")
    return {**figures, "addon_file": str(path), "design_s": elapsed}


class RhacPlugin(AddonPlugin):
    kind = "rhac"
    summary = "receding-horizon adaptive control, lattice-predicted disturbance, no encoder (ch. 7)"
    parameters = LATTICE_PARAMETERS

    def add_design_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--model", required=True, help="the identified model file (.npz)")
        parser.add_argument("--controller", required=True, help="the LQGi controller file designed from it")
        parser.add_argument("--horizon", type=int, default=DEFAULTS.horizon, help="h of eq. 7.3, samples")
        parser.add_argument("--input-weight", type=float, default=DEFAULTS.input_weight,
                            help="R = r I of eq. 7.3 on the correction")
        parser.add_argument("--terminal-weight", type=float, default=DEFAULTS.terminal_weight,
                            help="Q_f = q P, P the free response's cost (0: none)")

    def design(self, args: argparse.Namespace, log: Progress) -> DesignOutcome:
        try:
            settings = RhacSettings(args.horizon, args.input_weight, args.terminal_weight)
        except DesignError as exc:
            raise UsageError(str(exc).replace("RhacSettings.", "--").replace("_", "-")) from None
        result = design_rhac(args.model, args.controller, args.out, settings=settings, log=log)
        text = (f"rhac design written to {result['addon_file']}: h = {settings.horizon}, eq. 7.24 "
                f"{result['delayed_inverse_db']['350']:.1f} dB at 350 Hz, A - B K_x radius "
                f"{result['feedback_spectral_radius']:.5f}")
        return DesignOutcome(result, text)

    def save(self, path: str | os.PathLike, design: RhacDesign) -> Path:
        return save_rhac_design(path, design)

    def load(self, path: str | os.PathLike, expected_Ts: float | None = None) -> RhacDesign:
        return load_rhac_design(path, expected_Ts)

    def require_live(self, design: RhacDesign, path: str | os.PathLike) -> None:
        """The file's checks (A - B K_x stable) are its loading's."""

    def runtime(self, design: RhacDesign, values: Mapping[str, Any]) -> AddonRuntime:
        lattice = lattice_settings_of(values, design.G.C.shape[0])
        return RecedingHorizonAddon(design.G, design.gains, lattice, bool(values["adapt"]))


PLUGIN = RhacPlugin()
