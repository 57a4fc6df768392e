"""The plug-in repetitive family of ch. 3: an internal model on the inversion filter F, in one
add-on file (``amb_control.addon_file``) per LQGi loop.

Structure (fig. 3.1). The add-on sees the tracking error ``e = r - y`` and adds a correction ``c``
to the reference of the LQGi loop, whose reference-to-output map is ``G(z)`` of eq. 2.34. Every
kind of this family is one loop::

    v = X(z) (e + z^-m v),      c = F(z) v

with a SISO ``X`` applied to each axis alike (``amb_control.internal_model``), F the inversion
filter of eq. 3.5 (``amb_control.inversion``), shared by every kind designed for that loop (eq.
3.13). The kinds differ only in ``X``: classical (``addons/repetitive.py``, eq. 3.3-3.4), peak
filter (``addons/peak.py``, eq. 3.9-3.12) and phase compensation (``addons/phase_comp.py``, eq.
3.14, 3.17). ``InternalModelPlugin`` is what they share: the design (F by gamma iteration or reused
from an earlier file, the kind's internal model, eq. 3.2/3.11 on the nominal model, S and T of eq.
3.6-3.8, stability on the rig), the add-on file, the checks before going live (the small-gain
condition as recorded, checked when the file loads; the robust peak against W_r of eq. 3.8,
``require_robust_model``) and the runtime ``RepetitiveAddon``.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from abc import abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from amb_control.addon_analysis import addon_feedback_controller, analyze_addon, lqgi_closed_loop
from amb_control.addon_file import (AddonDesign, AddonFileError, load_addon_design, require_robust_model,
                                    save_addon_design)
from amb_control.addon_runtime import RepetitiveAddon
from amb_control.addons.plugin import AddonPlugin, AddonRuntime, DesignOutcome, Progress, load_design_pair
from amb_control.addons.registry import addon_plugin
from amb_control.internal_model import InternalModel
from amb_control.inversion import InversionFilter, InversionSettings, design_inversion
from amb_driver.framework.arguments import UsageError
from amb_ident.model_file import SystemMatrices


def frequency_list(text: str, name: str) -> list[float]:
    """``"100,200,300"`` to positive frequencies in Hz; ``UsageError`` naming the argument."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise UsageError(f"{name} {text!r}: expected comma-separated frequencies in Hz") from exc
    if not values or any(not math.isfinite(v) or v <= 0 for v in values):
        raise UsageError(f"{name} {text!r}: expected positive frequencies in Hz")
    return values


def design_addon(kind: str, model_file: str, controller_file: str, out: str, *,
                 settings: InversionSettings | None = None, inversion_file: str | None = None,
                 speeds_hz: Sequence[float] = (0.0, 200.0, 400.0), rig_file: str | None = None,
                 plots: str | None = None, log: Callable[[str], None] = lambda s: None,
                 **model_options: Any) -> dict:
    """Design one add-on of this family (module docstring), write its file, return its figures.

    ``model_options`` go to the kind's ``internal_model`` (``period_samples``, ``peaks_hz``, ...;
    each kind's defaults otherwise). With ``inversion_file`` the F (and internal models) of that
    add-on file are reused, provided it was designed for the same LQGi loop."""
    from amb_control.analysis import closed_loop_spectral_radius, current_to_sensor_block, rig_truth
    from amb_control.errors import DesignError
    from amb_control.stabilizer import file_sha256

    plugin = addon_plugin(kind)
    if not isinstance(plugin, InternalModelPlugin):
        raise UsageError(f"{kind}: not an add-on of the plug-in repetitive family (no internal model on F)")

    started = time.monotonic()
    cf, model = load_design_pair(model_file, controller_file)
    if model.error_bound is None:
        # The robust peak the file records is what the add-on node checks before the design goes
        # live; without W_r it would be T unscaled, not the condition of eq. 3.8.
        raise UsageError(f"--model {model_file}: holds no W_r (eq. 2.14), so the robustness of eq. 3.8 "
                         "cannot be checked; give the identified model file with W_r")
    cf = replace(cf, error_bound_matrices=SystemMatrices.of(model.error_bound))
    G = lqgi_closed_loop(cf)
    models: dict = {}
    norms: dict[str, float] = {}  # small-gain norms known for exactly the arrays the file gets
    if inversion_file:
        previous = load_addon_design(inversion_file, expected_Ts=cf.Ts)
        if previous.G.nstates != G.nstates or not np.allclose(previous.G.A, G.A):
            raise UsageError(f"--inversion {inversion_file}: designed for another LQGi loop")
        meta = previous.metadata.get("inversion", {})
        inversion = InversionFilter(previous.F, previous.preview,
                                    InversionSettings.from_mapping(meta.get("settings")),
                                    float(meta.get("gamma", math.nan)), float(meta.get("stability_norm", math.nan)),
                                    tuple(tuple(h) for h in meta.get("history", ())))
        models.update(previous.models)
        models_meta = dict(previous.metadata.get("models", {}))
        if all(np.array_equal(getattr(previous.G, x), getattr(G, x)) for x in "ABCD"):
            # the same loop to the last bit: the norms sealed with those arrays are theirs
            norms.update({k: info["stability_norm"] for k, info in models_meta.items()})
        log(f"inversion filter from {inversion_file}: preview m = {inversion.preview}, {inversion.F.nstates} states")
    else:
        log("inversion filter F (eq. 3.5) by gamma iteration:")
        inversion = design_inversion(G, settings, progress=log)
        models_meta = {}
    m = inversion.preview
    model_im = plugin.internal_model(m, inversion.settings.q_order, cf.Ts, **model_options)
    log(f"{kind} internal model: analysis against the nominal model and W_r (eq. 3.6-3.8)")
    analysis = analyze_addon(cf, inversion, model_im)
    if not analysis.stability_norm < 1.0:
        raise DesignError(f"{kind}: the small-gain condition fails with the identified model "
                          f"(norm {analysis.stability_norm:.4f}, must be below 1)")
    K_rep = addon_feedback_controller(cf, inversion.F, model_im)
    truth_at = rig_truth(rig_file)
    rig_checks = []
    for speed in speeds_hz:
        rho = closed_loop_spectral_radius(current_to_sensor_block(truth_at(float(speed)), 4), K_rep)
        rig_checks.append({"speed_hz": float(speed), "spectral_radius": rho, "stable": rho < 1.0})
        log(f"  on the rig at {speed:g} Hz: spectral radius {rho:.6f}")
    peak_hz = float(analysis.freqs_hz[int(np.argmax(analysis.robustness))])  # where eq. 3.8 is closest to 1
    figures = {**analysis.summary(), "robust_peak_hz": peak_hz, "rig": rig_checks,
               "rig_stable": all(c["stable"] for c in rig_checks)}
    models[kind] = model_im
    models_meta[kind] = figures
    metadata = {
        "inversion": {"settings": inversion.settings.to_mapping(), "preview": m, "gamma": inversion.gamma,
                      "stability_norm": inversion.stability_norm, "history": [list(h) for h in inversion.history],
                      "states": inversion.F.nstates},
        "models": models_meta,
        "provenance": {"tool": f"design {kind}", "controller_file": str(controller_file),
                       "controller_sha256": file_sha256(controller_file), "model_file": str(model_file),
                       "model_sha256": file_sha256(model_file)},
    }
    norms[kind] = analysis.stability_norm  # eq. 3.2/3.11 of these very arrays (analyze_addon)
    path = plugin.save(out, AddonDesign(inversion.F, G, models, metadata), norms)
    plot = None
    if plots:
        from amb_control.addon_plots import plot_addon_analysis
        plot = str(plot_addon_analysis(analysis, Path(plots) / f"{kind}_analysis.png"))
    elapsed = time.monotonic() - started
    log(f"{kind} design written to {path} in {elapsed:.1f} s")
    return {**figures, "addon_file": str(path), "preview": m, "gamma": inversion.gamma,
            "inversion_states": inversion.F.nstates, "models": sorted(models), "design_s": elapsed,
            "plot": plot}




def add_period_argument(parser: argparse.ArgumentParser) -> None:
    """``--period-samples``: N, the samples per period of the base frequency (eq. 3.4, 3.9)."""
    parser.add_argument("--period-samples", type=int, default=100,
                        help="N: samples per period of the base frequency (default 100: 100 Hz)")


def period_option(args: argparse.Namespace) -> int:
    """``--period-samples`` checked: an integer >= 2 (``UsageError`` otherwise)."""
    if args.period_samples < 2:
        raise UsageError(f"--period-samples {args.period_samples}: must be an integer >= 2")
    return args.period_samples


class InternalModelPlugin(AddonPlugin):
    """A kind of the plug-in repetitive family (module docstring). A subclass brings its internal
    model (``internal_model``) and the command-line arguments that shape it."""

    @abstractmethod
    def internal_model(self, preview: int, q_order: int, Ts: float, **options: Any) -> InternalModel:
        """The kind's internal model for the preview m of F and q's order N_q (eq. 3.3)."""

    @abstractmethod
    def add_model_arguments(self, parser: argparse.ArgumentParser) -> None:
        """The arguments of ``design <kind>`` that shape the internal model."""

    @abstractmethod
    def model_options(self, args: argparse.Namespace) -> dict[str, Any]:
        """``internal_model``'s options from the parsed arguments; ``UsageError`` if unusable."""

    def add_design_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--model", required=True, help="the identified model file (.npz) with W_r")
        parser.add_argument("--controller", required=True, help="the LQGi controller file designed from it")
        parser.add_argument("--inversion", help="reuse the inversion filter (and internal models) of this add-on file")
        parser.add_argument("--alpha", type=float, help="input weight of eq. 3.5 (default 1e-4)")
        parser.add_argument("--preview", type=int, help="first preview m tried (default 10)")
        parser.add_argument("--max-preview", type=int, help="largest preview m tried (default 30)")
        parser.add_argument("--q-order", type=int, help="N_q of eq. 3.3 (default 5)")
        self.add_model_arguments(parser)
        parser.add_argument("--speeds", default="0,200,400", help="rig speeds (Hz) to check the closed loop at")
        parser.add_argument("--rig", help="rig YAML file (default: the built-in spindle)")
        parser.add_argument("--plots", help="directory for the sensitivity/robustness figure")

    def design(self, args: argparse.Namespace, log: Progress) -> DesignOutcome:
        from amb_control.analysis import parse_speeds

        overrides = {k: v for k, v in (("alpha", args.alpha), ("preview", args.preview),
                                       ("max_preview", args.max_preview), ("q_order", args.q_order))
                     if v is not None}
        settings = InversionSettings.from_mapping(overrides)
        try:
            speeds = parse_speeds(args.speeds)
        except ValueError as exc:
            raise UsageError(f"--speeds: {exc}") from exc
        result = design_addon(self.kind, args.model, args.controller, args.out, settings=settings,
                              inversion_file=args.inversion, speeds_hz=speeds, rig_file=args.rig,
                              plots=args.plots, log=log, **self.model_options(args))
        text = (f"{self.kind} add-on written to {result['addon_file']}: stability norm "
                f"{result['stability_norm']:.3f} (< 1), robust peak {result['robust_peak']:.3f} "
                f"(LQGi alone {result['lqgi_robust_peak']:.3f}), preview m = {result['preview']}, "
                f"rig {'stable' if result['rig_stable'] else 'UNSTABLE'} at {args.speeds} Hz")
        return DesignOutcome(result, text)

    def save(self, path: str | os.PathLike, design: AddonDesign, norms: Mapping[str, float] | None = None) -> Path:
        """The add-on file (``save_addon_design``: the small-gain norms computed from the arrays, or
        ``norms`` known for exactly these arrays, sealed with the recorded figures)."""
        return save_addon_design(path, design, norms)

    def load(self, path: str | os.PathLike, expected_Ts: float | None = None) -> AddonDesign:
        """The add-on file as plain matrices (no python-control), checked as ``load_addon_design``
        checks it (format, seal, stable systems, the recorded small-gain norms below 1), holding
        this kind's internal model."""
        design = load_addon_design(path, expected_Ts=expected_Ts, matrices_only=True)
        if self.kind not in design.models:
            raise AddonFileError(f"{path} holds no {self.kind} design; it holds {', '.join(sorted(design.models))}")
        return design

    def require_live(self, design: AddonDesign, path: str | os.PathLike) -> None:
        require_robust_model(design, self.kind, path)

    def runtime(self, design: AddonDesign, values: Mapping[str, Any]) -> AddonRuntime:
        return RepetitiveAddon(design.F, design.models[self.kind])
