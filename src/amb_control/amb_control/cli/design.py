"""``design``: build the design model from the rig and design the LQGi controller (sec. 2.5).

Sub-commands:

``design reduce-rig --out MODEL.npz [--order 20] [--speed 0] [--bound-speeds 0:700:50] [--rig FILE]``
    Linearize the simulated rig at ``--speed``, keep the current-to-sensor block (4x4, tip
    channels dropped), reduce it by balanced truncation to ``--order`` states keeping the four
    unstable poles (sec. 2.3.4), measure the multiplicative error of eq. 2.13 of that model against
    the rig's full-order linearization at every speed of ``--bound-speeds``, fit ``W_r(z)`` (eq.
    2.14) over the largest error at each frequency, and write the model file.

``design lqgi --model MODEL.npz --out CONTROLLER.npz [--params YAML] [--no-weighting]``
    Design the frequency-weighted LQGi from the model file and write the controller file.

``design repetitive|peak|phase_comp --model MODEL.npz --controller CONTROLLER.npz --out ADDON.npz``
    Design the plug-in add-on of ch. 3 for the LQGi loop: the inversion filter F by gamma
    iteration (eq. 3.5, progress on stderr; ``--inversion FILE`` reuses the F of an earlier add-on
    file, and its internal models, per eq. 3.13) and the internal model of the chosen kind; check
    eq. 3.2/3.11 on the nominal model, robustness against the model file's W_r (eq. 3.8) and
    closed-loop stability on the rig at ``--speeds``; write the add-on design file.

With ``--json`` each prints one JSON object on stdout. Exit codes: 0 done, 1 the design or the
reduction failed, 2 bad arguments or input files.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

import control
import numpy as np

from amb_control.analysis import (
    analyze_loop,
    current_to_sensor_block,
    default_frequency_grid,
    parse_speeds,
)
from amb_control.errors import AmbControlError, ControllerFileError, DesignParamsError
from amb_ident.errors import ModelFileError
from amb_control.lqgi import LQGiDesignParams, design_lqgi, save_design
from amb_control.stabilizer import file_sha256
from amb_ident.model_file import SystemMatrices, load_model, save_model
from amb_driver.framework.arguments import CliParser, UsageError
from amb_driver.errors import AmbDriverError
from amb_ident.errors import AmbIdentError, ReductionError

DEFAULT_ORDER = 20
# W_r (eq. 2.14) bounds the reduced model's multiplicative error against the truth over the spin
# range 0-350 Hz, the speeds of the experiments in ch. 3-7 (ch. 7 runs at 350 Hz). Beyond that the
# gyroscopic change of the rigid-body response alone exceeds 100 % at 10-100 Hz, where any
# stabilizer's T is about 1, so no W_r can carry it and keep sigma_max(T W_r) < 1; speeds up to
# 700 Hz are checked directly instead, by the stability sweep against the true linearization
# (``analyze``). ``--bound-speeds`` changes the range.
DEFAULT_BOUND_SPEEDS = "0:350:50"


@dataclass(frozen=True)
class RigAccess:
    """What the tools need from the simulated rig."""

    linearize: Callable[[float], control.StateSpace]  # full-order truth at a spin speed (Hz), 6x6
    current_limit_a: float  # control-current command range: max coil current minus bias, A
    source: str


def open_rig(rig_file: str | None = None) -> RigAccess:
    """Load the rig (the built-in spindle by default) and its linearization."""
    from amb_driver.rig import load_rig
    from amb_driver.simulator import Simulator

    rig = load_rig(rig_file) if rig_file else load_rig()
    limit = min(b.max_coil_current_a - b.bias_current_a for b in (rig.bearings.front, rig.bearings.rear))
    return RigAccess(Simulator(rig).linearize, float(limit), rig.source or (rig_file or "default"))


def rig_truth(rig_file: str | None = None) -> Callable[[float], control.StateSpace]:
    """The rig's full-order linearization as a function of spin speed (Hz), 6x6 with tips."""
    return open_rig(rig_file).linearize


def jsonable(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return jsonable(x.item())
    return x


def reduce_rig(out: str | Path, order: int = DEFAULT_ORDER, speed_hz: float = 0.0,
               bound_speeds_hz: Sequence[float] | None = None, rig_file: str | None = None,
               log: Callable[[str], None] = lambda s: None) -> dict:
    """Write the design model file from the rig (see the module docstring); returns a summary."""
    from amb_ident.error_bound import fit_error_bound_details, multiplicative_error
    from amb_ident.reduction import balanced_truncation, hankel_singular_values

    rig = open_rig(rig_file)
    truth_at = rig.linearize
    speeds = list(parse_speeds(DEFAULT_BOUND_SPEEDS) if bound_speeds_hz is None else bound_speeds_hz)
    full = current_to_sensor_block(truth_at(speed_hz))
    log(f"rig linearization at {speed_hz:g} Hz: {full.nstates} states")
    hsv = hankel_singular_values(full)
    reduced = balanced_truncation(full, order)
    n_unstable = int(np.sum(np.abs(control.poles(reduced)) >= 1.0))
    log(f"balanced truncation to {order} states ({n_unstable} unstable kept)")

    Ts = float(full.dt)
    freqs = default_frequency_grid(Ts)
    errors = []
    for s in speeds:
        truth = full if s == speed_hz else current_to_sensor_block(truth_at(s))
        errors.append(multiplicative_error(truth, reduced, freqs))
        log(f"  multiplicative error at {s:g} Hz: max {errors[-1].max():.3g}")
    envelope = np.max(np.vstack(errors), axis=0)
    W_r, fit = fit_error_bound_details(freqs, envelope, Ts)
    log(f"W_r fitted: {fit.w_r.nstates} states per channel, covers the error "
        f"(min ratio {fit.min_ratio:.3f}), mean excess {fit.mean_excess_db:.2f} dB")

    provenance = {
        "source": "rig linearization reduced by balanced truncation",
        "tool": "design reduce-rig",
        "rig_file": rig.source,
        "speed_hz": speed_hz,
        "full_order": full.nstates,
        "error_bound": {
            "speeds_hz": speeds,
            "f_min_hz": float(freqs[0]),
            "f_max_hz": float(freqs[-1]),
            "n_freqs": int(freqs.size),
            "w_r_order": fit.w_r.nstates,
            "mean_excess_db": fit.mean_excess_db,
        },
    }
    path = save_model(out, reduced, error_bound=W_r, provenance=provenance,
                      extra_metadata={
                          "current_limit_a": rig.current_limit_a,
                          "hankel_singular_values": [
                              float(h) if math.isfinite(h) else None for h in hsv[:40]],
                      })
    return {
        "model_file": str(path),
        "order": reduced.nstates,
        "full_order": full.nstates,
        "unstable_poles": n_unstable,
        "speed_hz": speed_hz,
        "bound_speeds_hz": speeds,
        "max_error_per_speed": {f"{s:g}": float(e.max()) for s, e in zip(speeds, errors)},
        "w_r_states_per_channel": fit.w_r.nstates,
        "w_r_mean_excess_db": fit.mean_excess_db,
    }


def design_from_file(model_file: str | Path, out: str | Path, params: LQGiDesignParams,
                     limit_from_model: bool = True) -> dict:
    """Design the LQGi from a model file, write the controller file, return its figures.

    With ``limit_from_model`` the model file's ``current_limit_a`` (if any) replaces the
    parameter's: the command range belongs to the rig the model describes.
    """
    model = load_model(model_file)
    limit = model.metadata.get("current_limit_a")
    if limit_from_model and isinstance(limit, (int, float)) and not isinstance(limit, bool):
        params = replace(params, current_limit_a=float(limit))
    design = design_lqgi(model, params)
    loop = analyze_loop(model.plant, design.feedback_controller(), model.error_bound)
    figures = loop.summary()
    extra = {
        "provenance": {
            "tool": "design lqgi",
            "model_file": str(model_file),
            "model_sha256": file_sha256(model_file),
            "model_provenance": model.metadata.get("provenance", {}),
        },
        "design_figures": jsonable(figures),
    }
    path = save_design(out, design, extra)
    return {
        **figures,
        "controller_file": str(path),
        "controller_states": int(design.controller().nstates),
        "weighted": bool(params.weighting.enabled),
        "has_error_bound": model.error_bound is not None,
        "current_limit_a": params.current_limit_a,
    }


ADDON_DEFAULTS = {"period_samples": 100, "peaks_hz": "100,200,300,400", "peak_bandwidth_hz": 20.0,
                  "targets_hz": "60,180,200,300,400", "target_bandwidth_hz": 10.0}


def _float_list(text: str, name: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise UsageError(f"{name} {text!r}: expected comma-separated frequencies in Hz") from exc
    if not values or any(not math.isfinite(v) or v <= 0 for v in values):
        raise UsageError(f"{name} {text!r}: expected positive frequencies in Hz")
    return values


def design_addon(kind: str, model_file: str, controller_file: str, out: str, *,
                 settings=None, inversion_file: str | None = None, period_samples: int = 100,
                 peaks_hz: Sequence[float] = (100.0, 200.0, 300.0, 400.0), peak_bandwidth_hz: float = 20.0,
                 targets_hz: Sequence[float] = (60.0, 180.0, 200.0, 300.0, 400.0),
                 target_bandwidth_hz: float = 10.0, speeds_hz: Sequence[float] = (0.0, 200.0, 400.0),
                 rig_file: str | None = None, plots: str | None = None,
                 log: Callable[[str], None] = lambda s: None) -> dict:
    """Design one add-on (see the module docstring), write its file, return its figures."""
    import time

    from amb_control import repetitive as rep
    from amb_control.addon_file import AddonDesign, load_addon_design, save_addon_design
    from amb_control.analysis import closed_loop_spectral_radius
    from amb_control.errors import DesignError
    from amb_control.stabilizer import load_controller_checked

    started = time.monotonic()
    cf = load_controller_checked(controller_file)
    model = load_model(model_file, expected_Ts=cf.Ts)
    if model.plant.nstates != cf.plant.nstates or not np.allclose(model.plant.A, cf.plant.A):
        raise UsageError(f"--model {model_file}: not the model the controller {controller_file} was "
                         "designed from (its plant differs)")
    if model.error_bound is None:
        # The robust peak the file records is what the add-on node checks before the design goes
        # live; without W_r it would be T unscaled, not the condition of eq. 3.8.
        raise UsageError(f"--model {model_file}: holds no W_r (eq. 2.14), so the robustness of eq. 3.8 "
                         "cannot be checked; give the identified model file with W_r")
    cf = replace(cf, error_bound_matrices=SystemMatrices.of(model.error_bound))
    G = rep.lqgi_closed_loop(cf)
    models: dict = {}
    norms: dict[str, float] = {}  # small-gain norms known for exactly the arrays the file gets
    if inversion_file:
        previous = load_addon_design(inversion_file, expected_Ts=cf.Ts)
        if previous.G.nstates != G.nstates or not np.allclose(previous.G.A, G.A):
            raise UsageError(f"--inversion {inversion_file}: designed for another LQGi loop")
        meta = previous.metadata.get("inversion", {})
        inversion = rep.InversionFilter(previous.F, previous.preview,
                                        rep.InversionSettings.from_mapping(meta.get("settings")),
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
        inversion = rep.design_inversion(G, settings, progress=log)
        models_meta = {}
    m = inversion.preview
    if kind == "repetitive":
        model_im = rep.classical_internal_model(period_samples, m, inversion.settings.q_order, cf.Ts)
    elif kind == "peak":
        model_im = rep.peak_internal_model(period_samples, m, peaks_hz, peak_bandwidth_hz, cf.Ts)
    else:
        model_im = rep.phase_comp_internal_model(m, targets_hz, target_bandwidth_hz, cf.Ts)
    log(f"{kind} internal model: analysis against the nominal model and W_r (eq. 3.6-3.8)")
    analysis = rep.analyze_addon(cf, inversion, model_im)
    if not analysis.stability_norm < 1.0:
        raise DesignError(f"{kind}: the small-gain condition fails with the identified model "
                          f"(norm {analysis.stability_norm:.4f}, must be below 1)")
    K_rep = rep.addon_feedback_controller(cf, inversion.F, model_im)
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
    path = save_addon_design(out, AddonDesign(inversion.F, G, models, metadata), norms)
    plot = None
    if plots:
        from amb_control.addon_plots import plot_addon_analysis
        plot = str(plot_addon_analysis(analysis, Path(plots) / f"{kind}_analysis.png"))
    elapsed = time.monotonic() - started
    log(f"{kind} design written to {path} in {elapsed:.1f} s")
    return {**figures, "addon_file": str(path), "preview": m, "gamma": inversion.gamma,
            "inversion_states": inversion.F.nstates, "models": sorted(models), "design_s": elapsed,
            "plot": plot}


def _yaml_keys(path: str) -> set[str]:
    """Top-level keys of a design-parameter file (``lqgi:`` unwrapped), already validated."""
    import yaml

    data = yaml.safe_load(Path(path).read_text()) or {}
    if isinstance(data, dict) and set(data) == {"lqgi"}:
        data = data["lqgi"]
    return set(data) if isinstance(data, dict) else set()


def _build_parser() -> argparse.ArgumentParser:
    parser = CliParser(prog="design", description="Design model and LQGi controller design.")
    sub = parser.add_subparsers(dest="command", parser_class=CliParser)
    sub.required = True

    p = sub.add_parser("lqgi", help="design the frequency-weighted LQGi (sec. 2.5)")
    p.add_argument("--model", required=True, help="model file (.npz) with the design model")
    p.add_argument("--out", required=True, help="controller file to write (.npz)")
    p.add_argument("--params", help="YAML file with LQGi design parameters (defaults otherwise)")
    p.add_argument("--no-weighting", action="store_true",
                   help="disable the input weighting filter (the unweighted design of fig. 2.29)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the figures")

    for kind, text in (("repetitive", "classical plug-in repetitive control (sec. 3.1)"),
                       ("peak", "repetitive control with the peak-filter internal model (sec. 3.2)"),
                       ("phase_comp", "peak filter with phase compensation (sec. 3.3)")):
        a = sub.add_parser(kind, help=text)
        a.add_argument("--model", required=True, help="the identified model file (.npz) with W_r")
        a.add_argument("--controller", required=True, help="the LQGi controller file designed from it")
        a.add_argument("--out", required=True, help="add-on design file to write (.npz)")
        a.add_argument("--inversion", help="reuse the inversion filter (and internal models) of this add-on file")
        a.add_argument("--alpha", type=float, help="input weight of eq. 3.5 (default 1e-4)")
        a.add_argument("--preview", type=int, help="first preview m tried (default 10)")
        a.add_argument("--max-preview", type=int, help="largest preview m tried (default 30)")
        a.add_argument("--q-order", type=int, help="N_q of eq. 3.3 (default 5)")
        a.add_argument("--period-samples", type=int, default=ADDON_DEFAULTS["period_samples"],
                       help="N: samples per period of the base frequency (default 100: 100 Hz)")
        a.add_argument("--peaks-hz", default=ADDON_DEFAULTS["peaks_hz"], help="peak-filter harmonics, Hz")
        a.add_argument("--peak-bandwidth-hz", type=float, default=ADDON_DEFAULTS["peak_bandwidth_hz"])
        a.add_argument("--targets-hz", default=ADDON_DEFAULTS["targets_hz"],
                       help="phase-compensation targets, Hz (need not be harmonics)")
        a.add_argument("--target-bandwidth-hz", type=float, default=ADDON_DEFAULTS["target_bandwidth_hz"])
        a.add_argument("--speeds", default="0,200,400", help="rig speeds (Hz) to check the closed loop at")
        a.add_argument("--rig", help="rig YAML file (default: the built-in spindle)")
        a.add_argument("--plots", help="directory for the sensitivity/robustness figure")
        a.add_argument("--json", action="store_true", help="print one JSON object with the figures")

    r = sub.add_parser("reduce-rig", help="design model from the rig by balanced truncation")
    r.add_argument("--out", required=True, help="model file to write (.npz)")
    r.add_argument("--order", type=int, default=DEFAULT_ORDER, help="reduced order (default 20)")
    r.add_argument("--speed", type=float, default=0.0, help="spin speed of the linearization, Hz")
    r.add_argument("--bound-speeds", default=DEFAULT_BOUND_SPEEDS,
                   help="speeds (Hz) the error bound W_r must cover, start:stop:step or a list")
    r.add_argument("--rig", help="rig YAML file (default: the built-in spindle)")
    r.add_argument("--json", action="store_true", help="print one JSON object with a summary")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = _build_parser().parse_args(argv)
    except UsageError as exc:
        print(exc.report("design"), file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)

    try:
        if args.command == "lqgi":
            params = LQGiDesignParams.from_yaml(args.params) if args.params else LQGiDesignParams()
            limit_in_params = bool(args.params) and "current_limit_a" in _yaml_keys(args.params)
            if args.no_weighting:
                params = params.without_weighting()
            result = design_from_file(args.model, args.out, params, not limit_in_params)
            text = (f"LQGi written to {result['controller_file']}: bandwidth "
                    f"{result['bandwidth_hz']:.1f} Hz, sensitivity peak "
                    f"{result['sensitivity_peak']:.2f} (zone {result['iso_14839_zone']}), "
                    f"robust peak {result['robust_peak']:.3f}")
        elif args.command in ("repetitive", "peak", "phase_comp"):
            from amb_control.repetitive import InversionSettings
            overrides = {k: v for k, v in (("alpha", args.alpha), ("preview", args.preview),
                                           ("max_preview", args.max_preview), ("q_order", args.q_order))
                         if v is not None}
            settings = InversionSettings.from_mapping(overrides)
            try:
                speeds = parse_speeds(args.speeds)
            except ValueError as exc:
                raise UsageError(f"--speeds: {exc}") from exc
            if args.period_samples < 2:
                raise UsageError(f"--period-samples {args.period_samples}: must be an integer >= 2")
            log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731 - progress always shows
            result = design_addon(
                args.command, args.model, args.controller, args.out, settings=settings,
                inversion_file=args.inversion, period_samples=args.period_samples,
                peaks_hz=_float_list(args.peaks_hz, "--peaks-hz"), peak_bandwidth_hz=args.peak_bandwidth_hz,
                targets_hz=_float_list(args.targets_hz, "--targets-hz"),
                target_bandwidth_hz=args.target_bandwidth_hz, speeds_hz=speeds, rig_file=args.rig,
                plots=args.plots, log=log)
            text = (f"{args.command} add-on written to {result['addon_file']}: stability norm "
                    f"{result['stability_norm']:.3f} (< 1), robust peak {result['robust_peak']:.3f} "
                    f"(LQGi alone {result['lqgi_robust_peak']:.3f}), preview m = {result['preview']}, "
                    f"rig {'stable' if result['rig_stable'] else 'UNSTABLE'} at {args.speeds} Hz")
        else:
            if args.order < 1:
                raise UsageError(f"--order {args.order}: must be a positive integer")
            if not (math.isfinite(args.speed) and args.speed >= 0):
                raise UsageError(f"--speed {args.speed}: must be a finite speed >= 0 Hz")
            try:
                speeds = parse_speeds(args.bound_speeds)
            except ValueError as exc:
                raise UsageError(f"--bound-speeds: {exc}") from exc
            log = (lambda s: None) if args.json else (lambda s: print(s, file=sys.stderr))
            result = reduce_rig(args.out, args.order, args.speed, speeds, args.rig, log)
            text = (f"model written to {result['model_file']}: {result['order']} states "
                    f"({result['unstable_poles']} unstable) from {result['full_order']}")
    except (UsageError, ModelFileError, ControllerFileError, DesignParamsError, ReductionError,
            AmbDriverError) as exc:
        print(f"design: {exc}", file=sys.stderr)
        return 2
    except (AmbControlError, AmbIdentError) as exc:
        print(f"design: {exc}", file=sys.stderr)
        return 1

    if args.json:
        print(json.dumps(jsonable(result)))
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
