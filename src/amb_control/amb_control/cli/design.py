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

``design KIND ... --out ADDON.npz``
    Design an add-on of a registered kind (``amb_control.addons.registry``: the plug-ins of the
    ``amb_control.addons`` entry points); each kind brings its arguments and its design. Those of
    this package, ``design repetitive|peak|phase_comp --model MODEL.npz --controller CONTROLLER.npz``,
    design the plug-in add-on of ch. 3 for the LQGi loop: the inversion filter F by gamma
    iteration (eq. 3.5, progress on stderr; ``--inversion FILE`` reuses the F of an earlier add-on
    file, and its internal models, per eq. 3.13) and the internal model of the chosen kind; check
    eq. 3.2/3.11 on the nominal model, robustness against the model file's W_r (eq. 3.8) and
    closed-loop stability on the rig at ``--speeds``; write the add-on design file.

``design lobes --model MODEL.npz --controller CONTROLLER.npz [--addon ADDON.npz [--mode KIND]] [--speeds 50:700:5] [--plot FIG.png] --out LOBES.npz``
    Predict chatter (sec. 4.2, ``amb_control.lobes_design``): the tip compliance of the identified
    model (it must carry the hammer test's B_w, C_w) with the LQGi, or with the LQGi and the add-on,
    the stability lobes at ``--speeds`` for the turning cutter and as eq. 4.13 prints them, and the
    critical stiffness of eq. 4.14, each also from the rig's true linearization at standstill.
    ``--json``: ``k_crit_n_per_um``, ``k_crit_true_n_per_um``, ``chatter_hz`` per speed (as the
    probes see it), the lobes per speed and the coupling of the model's two tip axes.

With ``--json`` each prints one JSON object on stdout. Exit codes: 0 done, 1 the design or the
reduction failed, 2 bad arguments or input files.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Callable, Sequence

import control
import numpy as np

from amb_control.analysis import (
    analyze_loop,
    current_to_sensor_block,
    default_frequency_grid,
    open_rig,
    parse_speeds,
)
from amb_control.addons.registry import addon_plugin, addon_plugins
from amb_control.errors import AddonPluginError, AmbControlError, AnalysisError, ControllerFileError, DesignParamsError
from amb_ident.errors import ModelFileError
from amb_control.lqgi import LQGiDesignParams, design_lqgi, save_design
from amb_control.stabilizer import file_sha256
from amb_ident.model_file import load_model, save_model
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


def tip_matrices(reduced: control.StateSpace, truth: control.StateSpace, freqs_hz: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """B_w and C_w of ``reduced`` (currents to sensors) fitted to the tip responses of the rig's
    linearization ``truth`` (its inputs and outputs 4-5 the tip's), eq. 2.22-2.24 in open loop.

    C_w is fitted to the tip's response to the coil currents as well as to the tip force (P_12 and
    P_11 of eq. 2.18, stacked, the currents' columns scaled to the force's peak): a closed loop's
    tip compliance is P_11 - P_12 K S P_21, a small difference of two large terms on the unstable
    rotor, so a C_w fitted to P_11 alone gave a closed-loop tip 15 times the rig's at 75 Hz and
    a critical stiffness of 0.008 against 0.45 N/um. (A hammer test in closed loop, eq. 2.24 as
    the identification fits it, holds P_12 implicitly.)"""
    from amb_ident.error_bound import frequency_response
    from amb_ident.tip import fit_tip_input_matrix, fit_tip_output_matrix

    H = frequency_response(truth, freqs_hz)
    A, B, C = (np.asarray(m, dtype=float) for m in (reduced.A, reduced.B, reduced.C))
    Bw = fit_tip_input_matrix(A, B, C, freqs_hz, H[:, :4, 4:6], float(reduced.dt))
    H_zw, H_zu = H[:, 4:6, 4:6], H[:, 4:6, :4]
    scale = float(np.abs(H_zw).max() / np.abs(H_zu).max())
    Cw = fit_tip_output_matrix(A, B, C, np.hstack([Bw, scale * B]), freqs_hz,
                               np.concatenate([H_zw, scale * H_zu], axis=2), float(reduced.dt))
    return Bw, Cw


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

    # The tip (eq. 2.18): B_w and C_w of the reduced states fitted to the rig's own tip-force
    # responses by eq. 2.22-2.24 (open loop: the data are exact), as the hammer test fits them to an
    # identified model; the fault monitor takes the load cell's force in through B_w, and the
    # stability lobes need both.
    tip_input, tip_output = tip_matrices(reduced, truth_at(speed_hz), freqs)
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
    path = save_model(out, reduced, tip_input=tip_input, tip_output=tip_output, error_bound=W_r,
                      provenance=provenance,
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

    for plugin in addon_plugins():  # the registered add-on kinds (amb_control.addons.registry)
        a = sub.add_parser(plugin.kind, help=plugin.summary)
        plugin.add_design_arguments(a)
        a.add_argument("--out", required=True, help="add-on design file to write (.npz)")
        a.add_argument("--json", action="store_true", help="print one JSON object with the figures")

    lb = sub.add_parser("lobes", help="stability lobes and critical cutting stiffness (sec. 4.2)")
    lb.add_argument("--model", required=True, help="identified model file (.npz) with the tip matrices")
    lb.add_argument("--controller", required=True, help="LQGi controller file (.npz) designed on it")
    lb.add_argument("--addon", help="add-on design file (.npz) for that LQGi: the lobes of LQGi plus add-on")
    lb.add_argument("--mode", help="the add-on's internal model (default: its first)")
    lb.add_argument("--speeds", default="50:700:5", help="spin speeds, Hz, start:stop:step or a list (default 50:700:5)")
    lb.add_argument("--rig", help="rig YAML file of the true linearization (default: the built-in spindle)")
    lb.add_argument("--plot", help="write figs. 4.4-4.5 to this image file")
    lb.add_argument("--out", required=True, help="lobes file to write (.npz)")
    lb.add_argument("--json", action="store_true", help="print one JSON object with the figures")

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
    except AddonPluginError as exc:  # a registered add-on plug-in that does not load
        print(f"design: {exc}", file=sys.stderr)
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
        elif args.command == "lobes":
            from amb_control.lobes_design import design_lobes, plot_lobes, save_lobes

            try:
                speeds = parse_speeds(args.speeds)
            except ValueError as exc:
                raise UsageError(f"--speeds: {exc}") from exc
            if args.mode and not args.addon:
                raise UsageError("--mode: only with --addon (the add-on's internal model)")
            for flag in ("model", "controller", "addon"):
                value = getattr(args, flag)
                if value and not Path(value).is_file():
                    raise UsageError(f"--{flag} {value}: no such file")
            try:
                lobes = design_lobes(args.model, args.controller, speeds, args.addon, args.mode, args.rig)
            except AnalysisError as exc:  # a model without a tip, an add-on mode it lacks: the input
                raise UsageError(str(exc)) from exc
            save_lobes(args.out, lobes)
            if args.plot:
                plot_lobes(lobes, args.plot)
            result = {**lobes.summary(), "lobes_file": str(args.out)}
            worst = int(np.nanargmin(lobes.k_lobe))
            text = (f"lobes written to {args.out}: K_crit {lobes.k_crit * 1e-6:.3f} N/um (rig "
                    f"{lobes.k_crit_true * 1e-6:.3f}) at {lobes.k_crit_chatter_hz:.0f} Hz; lowest turning-cutter "
                    f"lobe {lobes.k_lobe[worst] * 1e-6:.3f} N/um at {lobes.speeds_hz[worst]:g} Hz spin, chatter at "
                    f"{lobes.chatter_hz[worst]:.0f} Hz")
        elif args.command != "reduce-rig":  # an add-on kind: its plug-in designs it
            log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731 - progress always shows
            outcome = addon_plugin(args.command).design(args, log)
            result, text = outcome.figures, outcome.text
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
            AmbDriverError, AddonPluginError) as exc:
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
