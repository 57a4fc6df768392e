"""``experiment``: run an experiment on the ROS graph and report what a control engineer reads off it.

``experiment levitate [--spin-hz F] [--duration S] [--settle S] [--controller FILE] [--seed N] [--json]``
    Starts ``amb_driver`` (lockstep, the built-in simulator) and ``amb_stabilizer`` as separate node
    processes, records every sensor and current sample in this process, stops the nodes cleanly, and
    reports the RMS position error per axis in µm over the samples after ``--settle``. With
    ``--json`` the last line is ``{"rms_um": {...}, "samples": N, "steps_per_s": ...}``.

``experiment table3|peak|phase_comp|orbits [--controller FILE] [--addon FILE] [--settle S] [--duration S] [--out DIR] [--json]``
    The experiments of sec. 3.4 on the graph, with the add-on node and the orbit reference node
    (``amb_reference``, driven by the encoder angle when spinning) in lockstep:

    - ``table3`` (sec. 3.4.1): levitate; track a 200 Hz circle of 7.5 um on the front axes with the
      rear regulated; spin at 200 Hz; spin and track; each with the LQGi alone and with the classical
      repetitive add-on. Prints tables like 3.1 and 3.2 and writes the error spectra (figs.
      3.13-3.15). ``--json``: last line ``{"rms_um": {"lqgi": {"levitate": {V13: ..}, ...},
      "repetitive": {...}}}``.
    - ``peak`` (sec. 3.4.2): spinning at 200 and at 400 Hz and tracking a circle at the spin
      frequency, classical repetitive against the peak filter; ``phase_comp`` (sec. 3.4.3): the same
      with the peak filter against phase compensation (60 and 180 Hz hum targeted). ``--json``:
      ``{"max_rms_um": {controller: worst axis over the conditions}, "conditions": {...}}``.
    - ``orbits`` (sec. 3.4.4): circles and ovals at 200 Hz, translational (front and rear) against
      rotational (front tracks, rear regulated), with the peak-filter add-on; RMS error and control
      effort (RMS current) per axis.

    Without ``--controller`` they use the pair ``results/lqgi_addon_rig.npz`` and
    ``results/addon_rig.npz`` and, if missing, design it with amb_control's ``design`` tool: the
    rig reduced to 32 states with W_r at standstill (an add-on must be robust against W_r to go
    live, and none is against the commissioning model's), its LQGi, then repetitive, peak and
    phase_comp on one inversion filter.

``experiment swap [--controller F --addon F] [--second-controller F] [--settle S] [--dwell S] [--calibration S] [--margin M] [--record DIR] [--json]``
    The shipped ``swap`` scenario (sec. 4.4's premise): spinning at 200 Hz and tracking the 200 Hz
    circle, the add-on is swapped off -> repetitive -> peak -> phase_comp -> off and the stabilizer
    to a second LQGi (same model, stiffer position weight; designed if missing) and back, each
    through the nodes' parameter services ``--dwell`` apart, plus one unsafe request (the stabilizer
    while an add-on runs) that must be refused. ``--json``: ``lost_samples``, ``worst_transient_um``
    (the worst peak |r - y| in the 100 ms after an applied swap), ``steady_worst_um`` (the worst peak
    in the 100 ms before each swap, over the configurations involved), per-swap figures and
    ``unsafe_swap_refused``. The fault monitor runs beside it, with a threshold calibrated as for
    ``faults`` for each LQGi (the second with the add-on off), written to
    ``DIR/residual_thresholds.yaml`` with ``--record``: ``false_alarms``, ``warnings``, ``thresholds``
    (per controller file) and ``monitor`` (the controller its residual judged for at the end, how
    many stabilizer swaps it followed, samples judged late against an old S, its threshold then and
    its source).

``experiment faults [--controller F --addon F] [--mode repetitive] [--settle S] [--after S] [--clean-duration S] [--clean-conditions C,..] [--calibration S] [--margin M] [--record DIR] [--json]``
    The shipped ``faults`` scenario: calibrates the fault monitor's residual threshold on clean
    offline runs of the four table-3 conditions (seed + 1, ``--margin`` over the largest peak), then
    per fault class of the simulator (sensor gain, sensor dropout, actuator gain, amplifier
    saturation, a tip spring) injects it at ``--settle`` while spinning at 200 Hz and tracking with
    the add-on on, and finally runs the four conditions (or ``--clean-conditions``) clean for
    ``--clean-duration`` each. ``--json``: per class ``detected``, ``latency_ms``, ``addon_off``,
    ``levitating`` (no touchdown and peak |r - y| after the fault below a quarter of the backup
    clearance); ``false_alarms`` over the clean runs.

``experiment afc [--controller F [--afc F]] [--only run_up,...] [--offline] [--seed N] [--record DIR] [--json]``
    The shipped ``afc`` scenario (ch. 5, ``amb_bringup.afc_experiment``): a run-up to 500 Hz,
    500 Hz steady, 250 Hz with one and two frequencies and with e = y, and the AFC switched on at
    200 Hz, each against the LQGi alone. ``--json`` prints, last, ``runs`` keyed ``run_up``,
    ``steady_500``, ``one_freq_250``, ``two_freq_250``, ``centering_250``, ``convergence_200`` with
    the levels in dB (``sync_current_db``, ``housing_accel_db``, ``sync_position_db``, ``_2x`` for
    the second harmonic) and ``convergence_time_s`` against ``convergence_time_predicted_s``.
    ``--offline`` runs the same runs offline (``amb_bringup.offline_run``), ``--only`` some rows
    (each with its AFC run and the LQGi run it is compared with).

``experiment adaptive_im [--controller F [--design F]] [--only table6_1,...] [--offline] [--seed N] [--record DIR] [--json]``
    The shipped ``adaptive_im`` scenario (ch. 6, ``amb_bringup.adaptive_im_experiment``): four
    experiments, each with the LQGi alone, the notches at the encoder's frequencies and at the
    lattice's estimates: a spin-up to 250 Hz and back (table 6.1), the same with a 100 Hz line
    injected (6.2), a spin-up to 125 Hz with 250 Hz injected (6.3), 250 Hz with a chirp crossing it
    (6.4). ``--json`` prints, last, ``rms_um`` keyed by experiment (``table6_1`` ... ``table6_4``),
    controller (``lqgi``, ``encoder``, ``estimate``) and axis, and ``estimators``: per experiment,
    each estimate's ``bias_hz`` and ``std_hz`` in steady state. ``--offline`` runs the same runs
    offline (``amb_bringup.offline_run``: the simulator and the same controller and add-on objects
    the nodes run, no graph), ``--only`` a subset of the experiments.

``experiment cutting [--controller F --addon F] [--spins 100,150] [--seed N] [--record DIR] [--json]``
    The shipped ``cutting`` scenario (sec. 4.2-4.3, ``amb_bringup.cutting_experiment``): at 100 and
    150 Hz spin, a circle bored at 0.8 and 1.25 times the turning cutter's stability lobe and a
    20/40 um oval at 0.8, with the LQGi alone and with an add-on (repetitive at 100 Hz, a peak filter
    matched to 150 Hz, designed on first use), the fault monitor beside the loop; then a sensor
    fault injected mid-cut. Each run's feed comes from its lobe (the rig's linearization at the spin
    with the loop's controller). ``--json``: last, ``runs``, a list with per run ``name``,
    ``controller``, ``spin_hz``, ``k_cl_n_per_um``, ``k_lobe_n_per_um``, ``predicted_chatter``,
    ``chatter``, ``chatter_hz`` (null when none or not resolved), ``chatter_hz_predicted`` (the
    fastest-growing root's at K_cl; below the lobe the least damped one's), ``growing_roots``,
    ``chatter_hz_root`` (the growing root nearest the observed chatter), ``chatter_hz_lobe``,
    ``rms_um`` (worst axis), ``form_error_um`` (and ``_pv_um``), and for the fault run
    ``retract_after_ms``.

``experiment run SCENARIO [--record DIR] [--json]`` runs any scenario file (``amb_bringup.scenario``)
or a shipped one by name; the named experiments above are shortcuts for the shipped files with their
command lines' times. An identification scenario (``identification``, ``whirl``) is handed to
amb_ident's ``identify run|whirl --scenario`` with ``--record`` as its output directory.

Without ``--controller`` it uses ``results/lqgi_rig.npz`` and, if that file is missing, makes it
with amb_control's ``design`` tool (the rig's linearization reduced by balanced truncation, then the
LQGi), so that a first run needs no other step. Exit codes: 0 done, 1 the run failed, 2 bad
arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from amb_control.addons.registry import addon_kinds
from amb_driver.framework.arguments import CliParser, UsageError, run_command
from amb_driver.framework.node_processes import NodeStartError, executable_path
from amb_driver.rig import AXES, load_rig
from amb_bringup.adaptive_experiment import EXPERIMENTS as ADAPTIVE_EXPERIMENTS
from amb_bringup.adaptive_im_experiment import EXPERIMENTS as ADAPTIVE_IM_EXPERIMENTS
from amb_bringup.afc_experiment import EXPERIMENTS as AFC_EXPERIMENTS
from amb_bringup.experiment_designs import default_addon_pair
from amb_bringup.scenario_run import run_scenario, table3_conditions
from amb_bringup.run_metrics import SWITCH_WINDOW_S, amplitude_spectrum
from amb_bringup.scenario import (Run, Scenario, ScenarioError, load_scenario,
                                 resolve_scenario)


def levitate(args: argparse.Namespace) -> int:
    """The shipped ``levitate`` scenario with the command line's spin, durations and controller."""
    scenario = load_scenario(resolve_scenario("levitate"))
    run_args = {"spin_hz": args.spin_hz, "settle_s": args.settle, "duration_s": args.duration, "seed": args.seed}
    done = run_scenario(scenario, Path(args.record) if args.record else None, run_args,
                        controller=Path(args.controller) if args.controller else None)
    run, graph = done.result["runs"]["levitate"], done.graphs["levitate"]
    result = {"rms_um": run["rms_um"], "samples": run["samples"], "steps_per_s": graph.steps_per_s,
              "spin_hz": args.spin_hz, "touchdown": graph.touchdown, "controller_file": str(done.controller),
              **{k: done.result[k] for k in ("bag", "published") if k in done.result}}
    if not args.json:
        settle = run_args["settle_s"]
        print(f"levitation at {args.spin_hz:g} Hz spin, {run['samples']} samples after {settle:g} s settling "
              f"({graph.steps_per_s:.0f} steps/s on the graph)")
        for axis, v in run["rms_um"].items():
            print(f"  {axis}: {v:6.3f} um RMS")
        if graph.touchdown:
            print("  touchdown: the rotor touched a backup bearing")
    else:
        print(json.dumps(result))
    return 0


# --------------------------------------------------------------------------------------------
# scenarios: experiment run SCENARIO.yaml


def identification_experiment(scenario: Scenario, args: argparse.Namespace) -> int:
    """An identification scenario runs through amb_ident's ``identify run|whirl`` (its recorder
    node, experiment bags and offline pipeline): ``--record DIR`` is its output directory (bags in
    ``DIR/bags``), and its JSON line, printed last, names ``bag``."""
    given = [flag for flag in ("settle", "duration", "addon") if getattr(args, flag) is not None]
    if given:
        raise UsageError(f"--{given[0]}: not for an identification scenario (its records come from its plan)")
    command = "run" if scenario.identification.kind == "plan" else "whirl"
    out = args.record or str(Path("results") / scenario.name)
    cmd = [str(executable_path("amb_bringup", "identify")), command, "--scenario", str(scenario.source), "--out", out]
    if args.controller:
        cmd += ["--controller", args.controller]
    if args.seed is not None:
        cmd += ["--seed", str(args.seed)]
    if args.json:
        cmd.append("--json")
    print(f"[experiment] {scenario.name}: identification scenario, running identify {command} into {out}",
          file=sys.stderr, flush=True)
    return subprocess.run(cmd).returncode


def scenario_experiment(args: argparse.Namespace) -> int:
    scenario = load_scenario(resolve_scenario(args.scenario))
    if scenario.identification is not None:
        return identification_experiment(scenario, args)
    overrides = {"settle_s": args.settle, "duration_s": args.duration, "seed": args.seed}
    done = run_scenario(scenario, Path(args.record) if args.record else None, overrides,
                        controller=Path(args.controller) if args.controller else None,
                        addon_file=Path(args.addon) if args.addon else None)
    result = done.result
    metric_names = list(scenario.metrics)
    print(f"scenario {scenario.name}: {len(result['runs'])} run(s)" + (f", bags in {result['bag']}" if "bag" in result else ""))
    for name, metrics in result["runs"].items():
        shown = []
        for m in metric_names:
            v = metrics[m]
            if isinstance(v, list):
                v = f"{len(v)} entries (--json)"
            shown.append(f"{m} " + (", ".join(f"{a} {x:.3g}" for a, x in v.items()) if isinstance(v, dict)
                                     else f"{v:.4g}" if isinstance(v, float) else str(v)))
        print(f"  {name}: " + "; ".join(shown))
    if args.json:
        print(json.dumps(result))
    if result["unexpected_actions"]:
        print(f"experiment: {result['unexpected_actions']} timeline action(s) did not do what the scenario "
              "expects (listed above)", file=sys.stderr)
        return 1
    return 0


# --------------------------------------------------------------------------------------------
# sec. 3.4: the add-on experiments






def write_error_spectra(path: Path, errors: dict, Ts: float) -> Path:
    """Figs. 3.13-3.15: amplitude spectra of the front V error, one panel per condition."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(dict.fromkeys(k[0] for k in errors))
    fig, axes = plt.subplots(len(labels), 1, figsize=(8, 2.6 * len(labels)), sharex=True, squeeze=False)
    for ax, label in zip(axes[:, 0], labels):
        for (lab, name), e in errors.items():
            if lab != label:
                continue
            f, amp = amplitude_spectrum(e[:, 0] * 1e6, Ts)
            ax.semilogy(f, np.maximum(amp, 1e-5), label=name, lw=0.8)
        ax.set_xlim(0, 1500)
        ax.set_ylabel("|r - y| V13 [um]")
        ax.set_title(label)
        ax.grid(True, alpha=0.3)
        ax.legend()
    axes[-1, 0].set_xlabel("frequency [Hz]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# sec. 4.4: swapping controllers while spinning, and the fault monitor

def retimed_swaps(run: Run, first_s: float, dwell_s: float) -> Run:
    """The swap run with its first action at ``first_s`` and ``dwell_s`` between actions (the file's
    spacing scaled), the settling and the end moved with them."""
    import dataclasses

    t0, spacing = run.timeline[0].at_s, run.timeline[1].at_s - run.timeline[0].at_s
    scale = dwell_s / spacing

    def at(t: float) -> float:
        return first_s + (t - t0) * scale

    settle = max(0.0, at(run.settle_s))
    return dataclasses.replace(run, settle_s=settle, duration_s=at(run.settle_s + run.duration_s) - settle,
                               timeline=tuple(dataclasses.replace(a, at_s=at(a.at_s)) for a in run.timeline))


def swap(args: argparse.Namespace, controller: Path, addon_file: Path) -> dict:
    """The shipped ``swap`` scenario, its first swap at ``--settle`` and ``--dwell`` between swaps:
    the add-on off -> repetitive -> peak -> phase_comp -> off and the stabilizer A -> B -> A while
    spinning at 200 Hz tracking the 200 Hz circle, and one unsafe swap that must be refused."""
    import dataclasses

    scenario = load_scenario(resolve_scenario("swap"))
    scenario = dataclasses.replace(scenario, runs=tuple(retimed_swaps(r, args.settle, args.dwell) for r in scenario.runs),
                                   monitor_calibration=monitor_calibration(scenario, args))
    done = run_scenario(scenario, Path(args.record) if args.record else None, {"seed": args.seed},
                        controller=controller, addon_file=addon_file,
                        second_controller_file=Path(args.second_controller) if args.second_controller else None)
    (name, graph), = done.graphs.items()
    if graph.touchdown:
        raise NodeStartError("the rotor touched down during the swaps")
    m, timeline = done.result["runs"][name], done.result["timeline"][name]
    monitor = (graph.final_reports or {}).get("amb_fault_monitor", {})
    refused = [o for o in timeline if o["expect"] == "refused"]
    requested = [o for o in timeline if o["expect"] == "accepted"]
    result = {
        # stricter than the metric: the add-on's corrections and repeats count too
        "lost_samples": int(graph.lost_samples + graph.duplicated_samples),
        "swaps_applied": m["switches_applied"], "swaps_requested": len(requested),
        "worst_transient_um": m["worst_transient_um"], "steady_worst_um": m["steady_worst_um"],
        "swaps": m["switch_transients_um"], "steady_peak_um": m["steady_peak_um"],
        "unsafe_swap_refused": bool(refused) and all(o["outcome"] == "refused" for o in refused),
        "unsafe_swap_reason": refused[0]["reason"] if refused else "no unsafe swap in the scenario",
        "timeline": timeline, "second_controller_file": done.result.get("second_controller_file", ""),
        # the fault monitor beside the swaps: its alarms are false ones; what it judged for at the end
        "false_alarms": m["alarms"], "warnings": m["warnings"],
        "threshold_m": done.result["monitor_calibration"]["threshold_m"],
        "thresholds": done.result["monitor_calibration"]["thresholds"],
        "monitor": {k: monitor.get(k, "") for k in ("residual_controller", "residual_swaps", "late_swap_samples",
                                                     "residual_threshold_m", "residual_threshold_source")},
        "steps_per_s": graph.steps_per_s, **{k: done.result[k] for k in ("bag", "published") if k in done.result}}
    if result["swaps_applied"] != len(requested):
        print(f"[experiment] only {result['swaps_applied']} of {len(requested)} swaps were applied: {timeline}",
              file=sys.stderr)
    return result


def monitor_calibration(scenario: Scenario, args: argparse.Namespace):
    """The scenario's threshold calibration with the command line's ``--calibration``, ``--margin``,
    seed (+ 1: not the runs' noise) and, for ``faults``, ``--mode``."""
    import dataclasses

    return dataclasses.replace(scenario.monitor_calibration, duration_s=args.calibration, margin=args.margin,
                               seed=args.seed + 1, mode=getattr(args, "mode", scenario.monitor_calibration.mode))


def fault_cases() -> dict[str, dict]:
    """The fault classes and sizes of the shipped ``faults`` scenario: kind -> its ``fault`` block."""
    return {r.fault["kind"]: dict(r.fault) for r in load_scenario(resolve_scenario("faults")).runs if r.fault}


def faults(args: argparse.Namespace, controller: Path, addon_file: Path) -> dict:
    """The shipped ``faults`` scenario with the command line's times: calibrate the residual
    threshold offline, inject each fault class at ``--settle`` spinning and tracking with the add-on
    in ``--mode``, then run the chosen table-3 conditions clean and count false alarms."""
    import dataclasses

    scenario = load_scenario(resolve_scenario("faults"))
    runs = []
    for r in scenario.runs:
        group, label = r.name.split("/", 1)
        if group == "clean" and label not in args.clean_conditions:
            continue
        times = {"duration_s": args.clean_duration} if group == "clean" else \
            {"settle_s": args.settle, "duration_s": args.after}
        runs.append(dataclasses.replace(r, seed=args.seed, addon={**r.addon, "mode": args.mode}, **times))
    scenario = dataclasses.replace(scenario, runs=tuple(runs), monitor_calibration=monitor_calibration(scenario, args))
    done = run_scenario(scenario, Path(args.record) if args.record else None, controller=controller,
                        addon_file=addon_file)
    rig = load_rig()
    clearance = min(rig.backup_bearings.front.clearance_m, rig.backup_bearings.rear.clearance_m)
    cases, clean = {}, {}
    for r in runs:
        group, label = r.name.split("/", 1)
        m = done.result["runs"][r.name]
        if group == "clean":
            clean[label] = {"false_alarms": m["alarms"], "warnings": m["warnings"], "first_alarm": m["alarm_code"]}
            print(f"[experiment] clean {label:<11} {m['alarms']} false alarms, {m['warnings']} warnings "
                  f"({r.duration_s:g} s)", file=sys.stderr, flush=True)
            continue
        detected, off = m["fault_detected"], m["addon_off_after_ms"]
        cases[label] = {
            "detected": detected, "code": m["alarm_code"],
            "latency_ms": m["detection_latency_ms"] if detected else None,
            "addon_off": bool(detected and math.isfinite(off)),
            "addon_off_after_ms": off if detected and math.isfinite(off) else None,
            "levitating": (not m["touchdown"]) and m["peak_um"] < 0.25 * clearance * 1e6,
            "peak_error_um": m["peak_um"],
            "fault": {**r.fault, "at_sample": r.driver_parameters(rig.sampling.rate_hz)["fault.at_sample"]},
            "false_alarm_before": m["alarms_before"] > 0}
        print(f"[experiment] {label:<21} detected {detected} ({m['alarm_code']}) latency "
              f"{m['detection_latency_ms']:.1f} ms, add-on off {cases[label]['addon_off']}, peak error {m['peak_um']:.1f} um",
              file=sys.stderr, flush=True)
    c = done.result["monitor_calibration"]
    return {"faults": cases, "false_alarms": sum(v["false_alarms"] for v in clean.values()), "clean": clean,
            "threshold_m": c["threshold_m"], "calibration": {k: c[k] for k in ("peaks_m", "margin", "duration_s", "seed")},
            "backup_clearance_m": clearance, "clean_duration_s": args.clean_duration,
            **{k: done.result[k] for k in ("bag", "published") if k in done.result}}


def print_swap_faults(command: str, result: dict) -> None:
    if command == "swap":
        for sw in result["swaps"]:
            print(f"  sample {sw['sample']:>6} {sw['node']:<15} now {sw['active']}: peak error "
                  f"{sw['peak_um']:.2f} um in the next {SWITCH_WINDOW_S * 1e3:.0f} ms")
        for seg in result["steady_peak_um"]:
            print(f"  steady samples {seg['from']:>6}-{seg['to']:<6} peak error {seg['peak_um']:.2f} um "
                  f"in the last {SWITCH_WINDOW_S * 1e3:.0f} ms")
        print(f"lost samples {result['lost_samples']}; worst transient {result['worst_transient_um']:.2f} um, "
              f"steady worst {result['steady_worst_um']:.2f} um; unsafe swap refused: "
              f"{result['unsafe_swap_refused']} ({result['unsafe_swap_reason']})")
        mon = result["monitor"]
        print(f"fault monitor (threshold {result['threshold_m'] * 1e6:.3f} um): {result['false_alarms']} false alarms, "
              f"{result['warnings']} warnings; followed {mon['residual_swaps']} stabilizer swaps, judging for "
              f"{mon['residual_controller']} at the end ({mon['late_swap_samples']} samples judged late)")
    else:
        print(f"residual threshold {result['threshold_m'] * 1e6:.3f} um (margin {result['calibration']['margin']:g} "
              "over the clean calibration peaks)")
        for kind, c in result["faults"].items():
            lat = "-" if c["latency_ms"] is None else f"{c['latency_ms']:.1f} ms"
            print(f"  {kind:<21} detected {str(c['detected']):<5} ({c['code'] or '-'}) latency {lat:>8}; "
                  f"add-on off {c['addon_off']}; levitating {c['levitating']} (peak {c['peak_error_um']:.1f} um)")
        for label, c in result["clean"].items():
            print(f"  clean {label:<11} false alarms {c['false_alarms']}")


def print_addon_tables(command: str, result: dict) -> None:
    if command == "table3":
        for name, title in (("repetitive", "Table 3.1: RMS error with the repetitive add-on"),
                            ("lqgi", "Table 3.2: RMS error with the LQGi alone")):
            print(f"{title} (um): (1) levitate (2) track (3) spin (4) spin and track")
            print("  axis     (1)    (2)    (3)    (4)")
            rows = result["rms_um"][name]
            for axis in AXES:
                print(f"  {axis:<5}" + "".join(f"{rows[c][axis]:7.2f}" for c in ("levitate", "track", "spin", "spin_track")))
    elif command in ("peak", "phase_comp"):
        for label, row in result["conditions"].items():
            for mode, r in row.items():
                print(f"  {label:<16} {mode:<11} max RMS {max(r.values()):.2f} um  ("
                      + ", ".join(f"{a} {v:.2f}" for a, v in r.items()) + ")")
        print("worst-axis RMS: " + ", ".join(f"{m} {v:.2f} um" for m, v in result["max_rms_um"].items()))
    else:
        for label, c in result["orbits"].items():
            print(f"  {label:<22} error " + ", ".join(f"{a} {v:.2f}" for a, v in c["rms_um"].items())
                  + f" um; effort {c['effort_total_a']:.3f} A RMS ("
                  + ", ".join(f"{a} {v:.3f}" for a, v in c["effort_a"].items()) + ")")


def addon_experiment(args: argparse.Namespace) -> int:
    """table3, peak, phase_comp, orbits: the shipped scenario of that name, in the shape of the
    dissertation's tables; with ``--out`` the error spectra of figs. 3.13-3.15."""
    scenario = load_scenario(resolve_scenario(args.command))
    overrides = {"settle_s": args.settle, "duration_s": args.duration, "seed": args.seed}
    done = run_scenario(scenario, Path(args.record) if args.record else None, overrides,
                        controller=Path(args.controller) if args.controller else None,
                        addon_file=Path(args.addon) if args.addon else None)
    for name, graph in done.graphs.items():
        if graph.touchdown:
            raise NodeStartError(f"the rotor touched down ({name})")
    runs, nested = done.result["runs"], done.result
    if args.command == "table3":
        result = {"rms_um": nested["rms_um"]}
    elif args.command in ("peak", "phase_comp"):
        conditions = nested["rms_um"]
        modes = list(dict.fromkeys(m for c in conditions.values() for m in c))
        result = {"max_rms_um": {m: max(max(c[m].values()) for c in conditions.values()) for m in modes},
                  "conditions": conditions}
    else:
        result = {"orbits": {name: {k: r[k] for k in ("rms_um", "effort_a", "effort_total_a")}
                             for name, r in runs.items()}}
    if args.out and args.command != "orbits":
        settle = {r.name: int(round((args.settle if args.settle is not None else r.settle_s)
                                    * load_rig().sampling.rate_hz)) for r in scenario.runs}
        spectra = {tuple(name.split("/")[::-1]) if args.command == "table3" else tuple(name.split("/")):
                   graph.errors()[settle[name]:] for name, graph in done.graphs.items()}
        write_error_spectra(Path(args.out) / f"{args.command}_spectra.png", spectra,
                            1.0 / load_rig().sampling.rate_hz)
    result.update({"controller_file": str(done.controller), "addon_file": str(done.addon_file),
                   "settle_s": args.settle, "duration_s": args.duration,
                   **{k: done.result[k] for k in ("bag", "bags", "published") if k in done.result}})
    print_addon_tables(args.command, result)
    if args.json:
        print(json.dumps(result))
    return 0


def swap_faults_experiment(args: argparse.Namespace) -> int:
    if args.controller:
        controller, addon_file = Path(args.controller), Path(args.addon)
    else:
        controller, addon_file = default_addon_pair()
    result = swap(args, controller, addon_file) if args.command == "swap" else faults(args, controller, addon_file)
    result.update({"controller_file": str(controller), "addon_file": str(addon_file)})
    print_swap_faults(args.command, result)
    if args.json:
        print(json.dumps(result))
    return 0


def cutting_experiment(args: argparse.Namespace) -> int:
    """The shipped ``cutting`` scenario with its feeds from the predicted lobes."""
    from amb_bringup.cutting_experiment import cutting_table, plan_cuts, print_cutting_table

    controller, addon_file = (Path(args.controller), Path(args.addon)) if args.controller else default_addon_pair()
    import dataclasses

    shipped = load_scenario(resolve_scenario("cutting"))
    runs = tuple(dataclasses.replace(r, seed=args.seed) for r in shipped.runs if r.spin_hz in args.spins)
    scenario, predicted = plan_cuts(dataclasses.replace(shipped, runs=runs), controller, addon_file)
    done = run_scenario(scenario, Path(args.record) if args.record else None, controller=controller,
                        addon_file=addon_file)
    rows = cutting_table(scenario, predicted, done.result["runs"])
    print_cutting_table(rows)
    if args.json:
        print(json.dumps({"runs": rows, "controller_file": str(controller), "addon_file": str(addon_file),
                          **{k: done.result[k] for k in ("bag", "bags", "published", "monitor_calibration")
                             if k in done.result}}))
    return 0


def afc_experiment(args: argparse.Namespace) -> int:
    """The shipped ``afc`` scenario with the AFC designed for the add-on pair's LQGi (ch. 5)."""
    import dataclasses

    from amb_bringup.afc_experiment import afc_table, ensure_afc_design, plan_afc, print_afc_table

    controller = Path(args.controller) if args.controller else default_addon_pair()[0]
    afc_file = Path(args.afc) if args.afc else ensure_afc_design(controller)
    shipped = load_scenario(resolve_scenario("afc"))
    scenario = plan_afc(dataclasses.replace(shipped, runs=tuple(dataclasses.replace(r, seed=args.seed)
                                                                for r in shipped.runs)), afc_file, args.only)
    graphs, extra = _run_graphs_or_offline(args, scenario, controller, afc_file)
    Ts = 1.0 / load_rig().sampling.rate_hz
    rows = afc_table(scenario, graphs, afc_file, Ts)
    print_afc_table(rows)
    touchdown = {name: bool(g.touchdown) for name, g in graphs.items()}
    if args.json:
        print(json.dumps({"runs": rows, "touchdown": touchdown, "controller_file": str(controller),
                          "afc_file": str(afc_file), "offline": bool(args.offline), **extra}))
    return 1 if any(touchdown.values()) else 0


def _run_graphs_or_offline(args: argparse.Namespace, scenario, controller: Path, addon_file: Path):
    """Every run of ``scenario`` as ``RunArrays``, on the graph (recorded with ``--record``) or,
    with ``--offline``, by ``offline_run``; and what the graph runner reports of its bags."""
    rate = load_rig().sampling.rate_hz
    if args.offline:
        from amb_bringup.offline_run import offline_run

        return {r.name: offline_run(r, controller, rate) for r in scenario.runs}, {}
    done = run_scenario(scenario, Path(args.record) if args.record else None, controller=controller,
                        addon_file=addon_file)
    return ({name: g.arrays(1.0 / rate) for name, g in done.graphs.items()},
            {k: done.result[k] for k in ("bag", "bags", "published") if k in done.result})


def adaptive_im_experiment(args: argparse.Namespace) -> int:
    """The shipped ``adaptive_im`` scenario with the design for the add-on pair's LQGi (ch. 6)."""
    import dataclasses

    from amb_bringup.adaptive_im_experiment import (ensure_adaptive_im_design, estimator_table,
                                                    injection_references, plan_adaptive_im, print_tables,
                                                    rms_table)

    controller = Path(args.controller) if args.controller else default_addon_pair()[0]
    design_file = Path(args.design) if args.design else ensure_adaptive_im_design(controller)
    shipped = load_scenario(resolve_scenario("adaptive_im"))
    scenario = plan_adaptive_im(dataclasses.replace(shipped, runs=tuple(dataclasses.replace(r, seed=args.seed)
                                                                        for r in shipped.runs)), design_file,
                                args.only)
    graphs, extra = _run_graphs_or_offline(args, scenario, controller, design_file)
    rate = load_rig().sampling.rate_hz
    settle = {r.name: int(round(r.settle_s * rate)) for r in scenario.runs}
    rms = rms_table(graphs, settle)
    estimators = estimator_table(graphs, injection_references(scenario))
    print_tables(rms, estimators)
    touchdown = {name: bool(g.touchdown) for name, g in graphs.items()}
    if args.json:
        print(json.dumps({"touchdown": touchdown, "controller_file": str(controller), "design_file": str(design_file),
                          "offline": bool(args.offline), **extra,
                          "rms_um": rms, "estimators": estimators}))
    return 1 if any(touchdown.values()) else 0


def adaptive_experiment(args: argparse.Namespace) -> int:
    """The shipped ``adaptive`` scenario with RHAC and the decoupling controller designed for the
    add-on pair's LQGi (ch. 7)."""
    import dataclasses

    from amb_bringup.adaptive_experiment import adaptive_table, ensure_designs, plan_adaptive, print_adaptive_table

    controller = Path(args.controller) if args.controller else default_addon_pair()[0]
    compare = None
    if args.compare:
        compare = Path(args.addon) if args.addon else default_addon_pair()[1]
    designs = ensure_designs(controller, compare)
    designs.update({kind: Path(getattr(args, kind)) for kind in ("rhac", "decoupling") if getattr(args, kind)})
    shipped = load_scenario(resolve_scenario("adaptive"))
    scenario = plan_adaptive(dataclasses.replace(shipped, runs=tuple(dataclasses.replace(r, seed=args.seed)
                                                                     for r in shipped.runs)), designs, args.only)
    graphs, extra = _run_graphs_or_offline(args, scenario, controller, designs["rhac"])
    rows = adaptive_table(scenario, graphs)
    print_adaptive_table(rows)
    touchdown = {name: bool(g.touchdown) for name, g in graphs.items()}
    if args.json:
        print(json.dumps({"touchdown": touchdown, "controller_file": str(controller),
                          "design_files": {k: str(v) for k, v in designs.items()}, "offline": bool(args.offline),
                          **extra, "runs": rows}))
    return 1 if any(touchdown.values()) else 0


def _check_only_and_offline(args: argparse.Namespace, experiments: tuple[str, ...]) -> None:
    """``--only`` names some of ``experiments``; ``--record`` is not for ``--offline``."""
    unknown = [e for e in args.only if e not in experiments]
    if unknown or not args.only:
        raise UsageError(f"--only {','.join(args.only)}: accepted {', '.join(experiments)}")
    if args.offline and args.record:
        raise UsageError("--record: a graph run's; --offline records nothing")


def _check_design_pair(args: argparse.Namespace, flag: str, why: str) -> None:
    """``--controller`` and the add-on design ``--<flag>`` made for it: the design only with the
    controller, both existing files; ``--seed`` in range. ``UsageError`` otherwise."""
    if getattr(args, flag) and not args.controller:
        raise UsageError(f"--{flag}: goes with --controller ({why})")
    for name in ("controller", flag):
        value = getattr(args, name)
        if value and not Path(value).is_file():
            raise UsageError(f"--{name} {value}: no such file")
    if not 0 <= args.seed <= 2**31 - 1:
        raise UsageError("--seed must be in [0, 2147483647]")


def _add_only_and_offline(parser: argparse.ArgumentParser, experiments: tuple[str, ...]) -> None:
    parser.add_argument("--only", default=",".join(experiments),
                        type=lambda t: [x.strip() for x in t.split(",") if x.strip()],
                        help=f"the experiments to run, comma-separated, of {', '.join(experiments)} (default all)")
    parser.add_argument("--offline", action="store_true",
                        help="run the same runs offline (amb_bringup.offline_run: the simulator and the same "
                             "controller and add-on objects, no graph)")


def build_parser() -> argparse.ArgumentParser:
    parser = CliParser(prog="experiment", description="Experiments on the ROS graph.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=CliParser)
    lev = sub.add_parser("levitate", help="driver + stabilizer in lockstep; RMS error per axis")
    lev.add_argument("--spin-hz", type=float, default=0.0, help="spin speed, Hz (default 0)")
    lev.add_argument("--duration", type=float, default=1.0, help="measured duration, s of simulated time")
    lev.add_argument("--settle", type=float, default=0.2, help="simulated seconds before measuring")
    lev.add_argument("--controller", help="LQGi design file (default results/lqgi_rig.npz)")
    lev.add_argument("--seed", type=int, default=0)
    lev.add_argument("--record", help="record the run into this directory (a rosbag2 bag per run)")
    lev.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    run = sub.add_parser("run", help="run a scenario file (or a shipped scenario by name)")
    run.add_argument("scenario", help="SCENARIO.yaml, or the name of a shipped one: "
                     "levitate, table3, peak, phase_comp, orbits, spin_up")
    run.add_argument("--record", help="record every run into this directory (a rosbag2 bag per run)")
    run.add_argument("--controller", help="LQGi design file (default: the scenario's)")
    run.add_argument("--addon", help="add-on design file (default: the scenario's)")
    run.add_argument("--settle", type=float, help="simulated seconds before measuring, every run")
    run.add_argument("--duration", type=float, help="measured duration, s, every run")
    run.add_argument("--seed", type=int, help="seed of the rig's disturbances, every run")
    run.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    for name, text in (("table3", "sec. 3.4.1: LQGi alone and with the repetitive add-on, tables 3.1-3.2"),
                       ("peak", "sec. 3.4.2: classical repetitive against the peak filter"),
                       ("phase_comp", "sec. 3.4.3: peak filter against phase compensation"),
                       ("orbits", "sec. 3.4.4: translational against rotational circles and ovals")):
        e = sub.add_parser(name, help=text)
        e.add_argument("--controller", help="LQGi design file (default results/lqgi_rig.npz)")
        e.add_argument("--addon", help="add-on design file (default results/addon_rig.npz)")
        e.add_argument("--settle", type=float, help="simulated seconds before measuring (the scenario's: 1)")
        e.add_argument("--duration", type=float, help="measured duration, s of simulated time (the scenario's: 0.5)")
        e.add_argument("--seed", type=int, default=0)
        e.add_argument("--out", help="directory for the error-spectrum figures")
        e.add_argument("--record", help="record every run into this directory (a rosbag2 bag per run)")
        e.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    sw = sub.add_parser("swap", help="sec. 4.4: swap add-ons and stabilizers while spinning and tracking")
    fa = sub.add_parser("faults", help="sec. 4.4: inject each fault class; clean runs for false alarms")
    for e in (sw, fa):
        e.add_argument("--controller", help="LQGi design file (default results/lqgi_addon_rig.npz)")
        e.add_argument("--addon", help="add-on design file for it (default results/addon_rig.npz)")
        e.add_argument("--settle", type=float, default=1.0, help="simulated seconds before the first swap or fault")
        e.add_argument("--seed", type=int, default=0)
        e.add_argument("--record", help="record every run into DIR/<run> (rosbag2, MCAP), report with `report DIR`")
        e.add_argument("--json", action="store_true", help="print one JSON object as the last line")
        e.add_argument("--calibration", type=float, default=1.0,
                       help="simulated seconds per condition of the fault monitor's offline threshold calibration")
        e.add_argument("--margin", type=float, default=1.5, help="threshold over the largest clean calibration peak")
    cut = sub.add_parser("cutting", help="sec. 4.2-4.3: boring on both sides of the lobe, ovals, a fault mid-cut")
    cut.add_argument("--controller", help="LQGi design file (default results/lqgi_addon_rig.npz)")
    cut.add_argument("--addon", help="add-on design file for it (default results/addon_rig.npz)")
    cut.add_argument("--seed", type=int, default=0)
    cut.add_argument("--spins", default="100,150", type=lambda t: [float(x) for x in t.split(",")],
                     help="the scenario's spin speeds to run, Hz, comma-separated (default 100,150)")
    cut.add_argument("--record", help="record every run into DIR/<run> (rosbag2, MCAP), report with `report DIR`")
    cut.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    im = sub.add_parser("adaptive_im", help="ch. 6: the adaptive internal model, estimated, encoder-updated and off")
    im.add_argument("--controller", help="LQGi design file (default results/lqgi_addon_rig.npz)")
    im.add_argument("--design", help="adaptive_im design file for it (default: `design adaptive_im`, made on first use)")
    im.add_argument("--seed", type=int, default=0)
    _add_only_and_offline(im, ADAPTIVE_IM_EXPERIMENTS)
    im.add_argument("--record", help="record every run into DIR/<run> (rosbag2, MCAP), report with `report DIR`")
    im.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ad = sub.add_parser("adaptive", help="ch. 7: RHAC and the decoupling controller against the LQGi alone")
    ad.add_argument("--controller", help="LQGi design file (default results/lqgi_addon_rig.npz); the "
                    "add-ons are designed for it on first use")
    ad.add_argument("--seed", type=int, default=0)
    ad.add_argument("--compare", action="store_true",
                    help="add the AFC, the adaptive internal model and the repetitive add-on on the same spin-up")
    ad.add_argument("--addon", help="with --compare and --controller: the repetitive add-on file for it")
    ad.add_argument("--rhac", help="with --controller: an RHAC design file for it (default: `design rhac`, made on "
                    "first use)")
    ad.add_argument("--decoupling", help="with --controller: a decoupling design file for it (default: "
                    "`design decoupling`, made on first use)")
    _add_only_and_offline(ad, ADAPTIVE_EXPERIMENTS)
    ad.add_argument("--record", help="record every run into DIR/<run> (rosbag2, MCAP), report with `report DIR`")
    ad.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    af = sub.add_parser("afc", help="ch. 5: adaptive feedforward of the unbalance against the LQGi alone")
    af.add_argument("--controller", help="LQGi design file (default results/lqgi_addon_rig.npz)")
    af.add_argument("--afc", help="AFC design file for it (default: `design afc`, made on first use)")
    af.add_argument("--seed", type=int, default=0)
    _add_only_and_offline(af, AFC_EXPERIMENTS)
    af.add_argument("--record", help="record every run into DIR/<run> (rosbag2, MCAP), report with `report DIR`")
    af.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    sw.add_argument("--second-controller", help="the other LQGi (default: designed from the same model)")
    sw.add_argument("--dwell", type=float, default=1.0, help="simulated seconds between swaps")
    fa.add_argument("--mode", default="repetitive", choices=addon_kinds(),  # amb_control.addons.registry
                    help="the add-on running when the fault comes")
    fa.add_argument("--after", type=float, default=0.3, help="simulated seconds run after the fault")
    fa.add_argument("--clean-duration", type=float, default=10.0, help="simulated seconds per clean condition")
    fa.add_argument("--clean-conditions", default="levitate,track,spin,spin_track", type=lambda s: s.split(","),
                    help="the table-3 conditions run clean, comma-separated (default all four)")
    return parser


def check_durations(args: argparse.Namespace) -> None:
    if args.duration is not None and not 0.0 < args.duration <= 600.0:
        raise UsageError("--duration must be in (0, 600] s")
    if args.settle is not None and not 0.0 <= args.settle <= 60.0:
        raise UsageError("--settle must be in [0, 60] s")
    if args.seed is not None and not 0 <= args.seed <= 2**31 - 1:
        raise UsageError("--seed must be in [0, 2147483647]")


def run_command_line(argv: list[str] | None) -> int:
    """The subcommand ``argv`` names, its arguments checked first (UsageError)."""
    args = build_parser().parse_args(argv)
    if args.command == "levitate":
        max_spin = load_rig().spin.max_speed_hz
        if not 0.0 <= args.spin_hz <= max_spin:
            raise UsageError(f"--spin-hz: accepted range is [0, {max_spin:g}] Hz (the rig's rated speed)")
        if not 0.0 < args.duration <= 3600.0 or not 0.0 <= args.settle <= 60.0:
            raise UsageError("--duration must be in (0, 3600] s and --settle in [0, 60] s")
        return levitate(args)
    if args.command == "run":
        check_durations(args)
        for flag in ("controller", "addon"):
            value = getattr(args, flag)
            if value and not Path(value).is_file():
                raise UsageError(f"--{flag} {value}: no such file")
        return scenario_experiment(args)
    if args.command in ("table3", "peak", "phase_comp", "orbits"):
        check_durations(args)
        if args.controller and not args.addon:
            raise UsageError("--addon: required with --controller (the add-on is designed for one "
                             "LQGi: `design repetitive --model M --controller C --out F`)")
        for flag in ("controller", "addon"):
            value = getattr(args, flag)
            if value and not Path(value).is_file():
                raise UsageError(f"--{flag} {value}: no such file")
        return addon_experiment(args)
    if args.command == "cutting":
        if not args.spins or any(s not in (100.0, 150.0) for s in args.spins):
            raise UsageError(f"--spins: got {args.spins}; accepted: a selection of 100, 150 (the scenario's)")
        if bool(args.controller) != bool(args.addon):
            raise UsageError("--controller and --addon go together (the add-on is designed for one LQGi)")
        for flag in ("controller", "addon"):
            value = getattr(args, flag)
            if value and not Path(value).is_file():
                raise UsageError(f"--{flag} {value}: no such file")
        return cutting_experiment(args)
    if args.command == "adaptive_im":
        _check_design_pair(args, "design", "the design is made for one LQGi")
        _check_only_and_offline(args, ADAPTIVE_IM_EXPERIMENTS)
        return adaptive_im_experiment(args)
    if args.command == "adaptive":
        for flag in ("controller", "addon"):
            value = getattr(args, flag)
            if value and not Path(value).is_file():
                raise UsageError(f"--{flag} {value}: no such file")
        for kind in ("rhac", "decoupling"):
            value = getattr(args, kind)
            if value and not Path(value).is_file():
                raise UsageError(f"--{kind} {value}: no such file")
            if value and not args.controller:
                raise UsageError(f"--{kind}: goes with --controller (the design is made for one LQGi)")
        if args.addon and not (args.controller and args.compare):
            raise UsageError("--addon: goes with --controller and --compare (the repetitive add-on compared is "
                             "designed for one LQGi)")
        if not 0 <= args.seed <= 2**31 - 1:
            raise UsageError("--seed must be in [0, 2147483647]")
        _check_only_and_offline(args, ADAPTIVE_EXPERIMENTS)
        return adaptive_experiment(args)
    if args.command == "afc":
        _check_design_pair(args, "afc", "the AFC is designed for one LQGi")
        _check_only_and_offline(args, AFC_EXPERIMENTS)
        return afc_experiment(args)
    if args.command in ("swap", "faults"):
        if not 0.2 <= args.settle <= 60.0:
            raise UsageError("--settle must be in [0.2, 60] s (the add-on and the residual settle)")
        if args.command == "swap" and not 0.2 <= args.dwell <= 60.0:
            raise UsageError("--dwell must be in [0.2, 60] s (a swap's transient window is 0.1 s)")
        if args.command == "faults":
            if not 0.05 <= args.after <= 60.0 or not 0.3 <= args.clean_duration <= 3600.0:
                raise UsageError("--after must be in [0.05, 60] s and --clean-duration in [0.3, 3600] s")
            known = [c[0] for c in table3_conditions()]
            if not args.clean_conditions or any(c not in known for c in args.clean_conditions):
                raise UsageError(f"--clean-conditions: got {','.join(args.clean_conditions)}; accepted: "
                                 f"a comma-separated selection of {', '.join(known)}")
        if not 0.1 <= args.calibration <= 60.0 or not 1.0 < args.margin <= 10.0:
            raise UsageError("--calibration must be in [0.1, 60] s and --margin in (1, 10]")
        if bool(args.controller) != bool(args.addon):
            raise UsageError("--controller and --addon go together (the add-on is designed for one LQGi)")
        for flag in ("controller", "addon") + (("second_controller",) if args.command == "swap" else ()):
            value = getattr(args, flag)
            if value and not Path(value).is_file():
                raise UsageError(f"--{flag.replace('_', '-')} {value}: no such file")
        return swap_faults_experiment(args)
    return 2


def main(argv: list[str] | None = None) -> int:
    return run_command("experiment", lambda: run_command_line(argv), bad_input=(ScenarioError,),
                       failures=(NodeStartError,))


if __name__ == "__main__":
    sys.exit(main())
