"""``demo``: the main job on the built-in simulator, end to end (what ``make demo`` runs).

1. Commissioning: a first LQGi from the rig's physical model (its linearization reduced by
   balanced truncation, ``design reduce-rig``), needed to levitate the open-loop unstable rotor.
2. Closed-loop identification on the ROS graph (sec. 2.3-2.4, ``identify run``): driver,
   stabilizer and recorder in lockstep, one recorded bag per experiment (broadband noise, a
   multisine per reference channel, hammer hits on both tip axes), then the high-order ARX,
   balanced truncation, frequency response, W_r and tip fit: the identified model file.
3. The frequency-weighted LQGi (sec. 2.5) from the identified model and, for fig. 2.29, the same
   design without weighting; their bandwidth, sensitivity peak and ISO 14839-3 zone, robust peak,
   and closed-loop stability against the rig's true linearization at every speed from 0 to 700 Hz
   in 50 Hz steps.
4. The add-ons of ch. 3 from the identified model and the LQGi (``design repetitive``, then
   ``peak`` and ``phase_comp`` on the same inversion filter): the small-gain norms of eq. 3.2/3.11,
   robust peaks, and stability on the rig at 0, 200 and 400 Hz.
5. Table 3 on the ROS graph (``experiment table3``: driver, stabilizer, add-on and orbit reference
   as separate processes in lockstep): levitating, tracking a 200 Hz circle, spinning at 200 Hz,
   both; LQGi alone and with the repetitive add-on, printed beside tables 3.1 and 3.2; and a
   20 µm step on V13 against the model's prediction G(z) of eq. 2.34 (fig. 2.30).
6. The boost rectifier of ch. 8 on its own graph (``rectifier_experiment``): open loop, then the
   PI, repetitive and resonator controllers, tables 8.2-8.3.
6a. Every graph run of steps 5-6 and the run-up scenario (``spin_up``: 50 to 300 Hz under the
   commissioning LQGi) recorded by the bag recorder into ``--out``/``--run`` (one rosbag2 bag per
   run), and ``report``'s Markdown report of them, computed from the bags alone, in
   ``--out``/``--run``/report.md.
7. Plots in ``--out``: the identification's (``--out``/identification), sensitivity (fig. 2.28),
   robustness (fig. 2.29), step response (fig. 2.30), the add-ons' analyses (figs. 3.4-3.5, 3.8-3.9,
   3.11-3.12) and table 3's error spectra (figs. 3.13-3.15) in ``--out``/addon; and ``demo.json``
   with every figure printed.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
import shutil
import subprocess
import sys
import time
from pathlib import Path

import control
import numpy as np

# The dissertation's tables 3.1 (repetitive add-on) and 3.2 (LQGi alone), µm RMS, per axis:
# (1) levitating, (2) tracking, (3) spinning, (4) spinning and tracking.
TABLE_3_1 = {"V13": (0.41, 0.76, 0.55, 0.66), "W13": (0.46, 0.82, 0.60, 0.77),
             "V24": (0.48, 0.60, 0.70, 0.67), "W24": (0.45, 0.65, 0.62, 0.63)}
TABLE_3_2 = {"V13": (0.41, 7.06, 4.95, 7.37), "W13": (0.46, 7.53, 3.96, 9.5),
             "V24": (0.48, 0.53, 5.56, 4.9), "W24": (0.45, 0.62, 5.84, 5.5)}
CONDITIONS = ("levitate", "track", "spin", "spin_track")
STEP_M = 20e-6
#: Topics published at wall-clock rates (their message counts differ between runs); /rosout too, which
#: rcl publishes and the nodes' final reports do not count.
WALL_CLOCK_TOPICS = ("/diagnostics", "/rosout")
STEP_SAMPLE = 2000


def log(msg: str) -> None:
    print(f"[demo {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _pyplot():
    """matplotlib's pyplot on the file-only Agg backend (the demo runs without a display)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _singular_value_plot(path: Path, freqs_hz, weighted_sv, unweighted_sv, bound_db: float,
                         bound_label: str, ylabel: str, title: str, guides_db=()) -> Path:
    """Largest singular values of the weighted and unweighted loops against a bound, in dB."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogx(freqs_hz, 20 * np.log10(weighted_sv), label="weighted LQGi")
    ax.semilogx(freqs_hz, 20 * np.log10(unweighted_sv), "--", label="unweighted LQGi")
    ax.axhline(bound_db, color="k", lw=0.8, ls=":", label=bound_label)
    for level in guides_db:
        ax.axhline(level, color="grey", lw=0.8, ls=":")
    ax.set(xlabel="frequency (Hz)", ylabel=ylabel, title=title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_loops(out: Path, weighted, unweighted) -> list[Path]:
    """Fig. 2.28 (sensitivity) and fig. 2.29 (robust stability against W_r); both analyses share
    one frequency grid."""
    return [
        _singular_value_plot(out / "sensitivity.png", weighted.freqs_hz, weighted.sensitivity_sv,
                             unweighted.sensitivity_sv, 20 * np.log10(3.0),
                             "ISO 14839-3 zone A limit (9.5 dB)", "largest singular value of S (dB)",
                             "Sensitivity of the LQGi loop (fig. 2.28)", guides_db=(-3.0,)),
        _singular_value_plot(out / "robustness.png", weighted.freqs_hz, weighted.robust_sv,
                             unweighted.robust_sv, 0.0, "robust-stability bound (0 dB)",
                             "largest singular value of T with W_r (dB)",
                             "Robust stability against W_r (fig. 2.29)"),
    ]


def plot_step(out: Path, t: np.ndarray, graph: np.ndarray, model: np.ndarray) -> Path:
    plt = _pyplot()

    from amb_driver.rig import AXES
    fig, axes = plt.subplots(2, 2, figsize=(8, 5), sharex=True)
    for i, ax in enumerate(axes.flat):
        ax.plot(t * 1e3, graph[:, i] * 1e6, label="ROS graph (nonlinear rig)")
        ax.plot(t * 1e3, model[:, i] * 1e6, "--", label="model G(z), eq. 2.34")
        ax.set(title=AXES[i], ylabel="position (µm)")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time after the step (ms)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{STEP_M * 1e6:g} µm reference step on V13 (fig. 2.30)")
    fig.tight_layout()
    path = out / "step_response.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def run(out: Path, duration_s: float, seed: int, run_name: str = "demo") -> dict:
    from amb_control.analysis import analyze_loop, parse_speeds, stability_over_speeds
    from amb_control.analysis import rig_truth
    from amb_control.cli.design import reduce_rig
    from amb_control.lqgi import LQGiDesignParams, design_lqgi, save_design
    from amb_bringup.graph_run import run_on_graph
    from amb_driver.framework.node_processes import executable_path
    from amb_bringup.cli.identify import identification_scenario, identify_on_graph, scenario_plan
    from amb_ident.model_file import load_model

    out.mkdir(parents=True, exist_ok=True)
    # The demo regenerates its own outputs: the bags of a previous run would be refused.
    run_dir = out / run_name
    for owned in ("identification", "rectifier", run_name):
        shutil.rmtree(out / owned, ignore_errors=True)
    rig_model_file = out / "model_rig.npz"
    commissioning_file = out / "lqgi_rig.npz"
    log("commissioning LQGi from the rig's physical model (balanced truncation of its linearization)")
    reduction = reduce_rig(rig_model_file, log=log)
    save_design(commissioning_file, design_lqgi(load_model(rig_model_file), LQGiDesignParams()),
                {"provenance": {"tool": "demo", "model_file": str(rig_model_file)}})
    log("closed-loop identification on the ROS graph (identify run, the shipped identification scenario)")
    ident = identify_on_graph(out / "identification", commissioning_file, seed=seed,
                              plan=scenario_plan(identification_scenario("identification", "plan")))
    model_file = Path(ident["model_file"])
    controller_file = out / "lqgi_identified.npz"
    model = load_model(model_file)
    log("LQGi design from the identified model, weighted and unweighted")
    params = LQGiDesignParams()
    weighted = design_lqgi(model, params)
    unweighted = design_lqgi(model, params.without_weighting())
    save_design(controller_file, weighted, {"provenance": {"tool": "demo", "model_file": str(model_file)}})
    a_w = analyze_loop(model.plant, weighted.feedback_controller(), model.error_bound)
    a_u = analyze_loop(model.plant, unweighted.feedback_controller(), model.error_bound)
    speeds = parse_speeds("0:700:50")
    stability = stability_over_speeds(weighted.feedback_controller(), rig_truth(), speeds)
    above_mode2 = a_u.freqs_hz > 2000.0
    plots = plot_loops(out, a_w, a_u)

    log("add-ons of ch. 3 from the identified model: repetitive, then peak and phase_comp on its F")
    from amb_control.addons.plug_in_repetitive import design_addon
    addon_dir = out / "addon"
    addons, previous = {}, None
    for kind in ("repetitive", "peak", "phase_comp"):
        addons[kind] = design_addon(kind, str(model_file), str(controller_file),
                                    str(addon_dir / f"addon_{kind}.npz"), inversion_file=previous,
                                    plots=str(addon_dir), log=log)
        previous = addons[kind]["addon_file"]
    addon_file = Path(previous)  # holds all three internal models

    log("table 3 on the ROS graph (experiment table3: LQGi alone and with the repetitive add-on)")
    experiment = str(executable_path("amb_bringup", "experiment"))
    done = subprocess.run([experiment, "table3", "--controller", str(controller_file), "--addon", str(addon_file),
                           "--duration", str(duration_s), "--seed", str(seed), "--out", str(addon_dir),
                           "--record", str(run_dir / "table3"), "--json"],
                          stdout=subprocess.PIPE, text=True)  # its progress goes to stderr as it runs
    if done.returncode != 0:
        raise RuntimeError(f"experiment table3 failed:\n{done.stdout}")
    table3 = json.loads(done.stdout.strip().splitlines()[-1])

    log(f"ROS graph: {STEP_M * 1e6:g} um step on V13 at sample {STEP_SAMPLE}")
    step = np.zeros(4)
    step[0] = STEP_M
    n_step = STEP_SAMPLE + 1500
    g = run_on_graph(controller_file, n_step, spin_hz=0.0, seed=seed, reference={STEP_SAMPLE: step},
                     record=run_dir / "step", description={
                         "scenario": "demo", "run": "step", "sample_time_s": model.Ts, "n_samples": n_step,
                         "settle_samples": STEP_SAMPLE, "metrics": ["rms_um", "peak_um", "effort_a"], "spin_hz": 0.0,
                         "labels": {"step_um_V13": f"{STEP_M * 1e6:g}"}, "controller_file": str(controller_file)})
    G = weighted.closed_loop()
    r = np.zeros((4, n_step - STEP_SAMPLE))
    r[0] = STEP_M
    predicted = control.forced_response(G, U=r).outputs.T
    measured = g.positions[STEP_SAMPLE:] - g.positions[STEP_SAMPLE - 200:STEP_SAMPLE].mean(axis=0)
    t = np.arange(n_step - STEP_SAMPLE) * model.Ts
    plots.append(plot_step(out, t, measured, predicted))
    plots += [a["plot"] for a in addons.values() if a.get("plot")]
    plots.append(addon_dir / "table3_spectra.png")
    step_error = float(np.sqrt(np.mean((measured[:, 0] - predicted[:, 0]) ** 2)))

    log("run-up from 50 to 300 Hz under the commissioning LQGi (experiment run spin_up), recorded")
    done = subprocess.run([experiment, "run", "spin_up", "--controller", str(commissioning_file), "--seed", str(seed),
                           "--record", str(run_dir / "spin_up"), "--json"], stdout=subprocess.PIPE, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"experiment run spin_up failed:\n{done.stdout}")
    spin_up = json.loads(done.stdout.strip().splitlines()[-1])

    log(f"report of the recorded runs from their bags alone (report {run_dir})")
    from amb_bringup.run_report import report_run
    report = report_run(run_dir)

    log("boost rectifier on the ROS graph (rectifier_experiment, fig. 8.11)")
    done = subprocess.run([str(executable_path("rectifier_control", "rectifier_experiment")),
                           "--out", str(out / "rectifier"), "--json"], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"rectifier_experiment failed:\n{done.stdout}\n{done.stderr}")
    rectifier = json.loads(done.stdout.strip().splitlines()[-1])

    return {
        "commissioning_model": reduction,
        "identification": {k: ident[k] for k in ("model_file", "samples", "order_high", "order_reduced",
                                                 "unstable_poles", "summary", "plots", "bags")},
        "lqgi": {**a_w.summary(), "controller_file": str(controller_file)},
        "lqgi_unweighted": a_u.summary(),
        "unweighted_robust_peak_above_2khz": float(a_u.robust_sv[above_mode2].max()),
        "weighted_robust_peak_above_2khz": float(a_w.robust_sv[above_mode2].max()),
        "stable_with_true_rig": {f"{s.speed_hz:g}": s.stable for s in stability},
        "addons": {k: {f: v[f] for f in ("stability_norm", "robust_peak", "lqgi_robust_peak", "rig_stable",
                                          "preview", "design_s")} for k, v in addons.items()},
        "addon_file": str(addon_file),
        "table3_rms_um": table3["rms_um"],
        "step": {"amplitude_um": STEP_M * 1e6, "rms_difference_um": step_error * 1e6},
        "spin_up": spin_up["runs"]["spin_up"],
        "recorded": {"run_dir": str(run_dir), "report": str(report.report_path), "bags": len(report.runs),
                     "published": dict(sum((Counter(c) for c in (table3["published"], spin_up["published"],
                                                                 g.published)), Counter())),
                     "problems": report.problems},
        "rectifier": {k: rectifier[k] for k in ("thd_db", "phase_deg", "vdc_error_pct", "bag", "plots")},
        "plots": [str(p) for p in plots],
    }


def print_report(result: dict) -> None:
    from amb_driver.rig import AXES
    i = result["identification"]
    si = i["summary"]
    tip = si.get("tip_comparison", {})
    print("Closed-loop identification on the ROS graph (sec. 2.3-2.4)")
    print(f"  {i['samples']} samples in {len(i['bags'])} recorded bags; ARX order {si['hoarx_order']} "
          f"({i['order_high']} states) reduced to {i['order_reduced']} states")
    print(f"  unstable poles {', '.join(f'{p:.0f}' for p in si['unstable_poles_per_s'])} 1/s; bending modes "
          f"{', '.join(f'{f:.0f}' for f in si['bending_modes_hz'][::2])} Hz")
    print(f"  multiplicative error against the frequency response, 10 Hz-1 kHz: {si['max_error_vs_frd']:.3f}")
    if tip:
        print(f"  tip fit against the hammer test: {tip['max_peak_error_db']:.2f} dB at the bending peaks, "
              f"{tip['max_error_db']:.2f} dB elsewhere 50 Hz-2.2 kHz")
    print()
    d = result["lqgi"]
    print("LQGi from the identified model (sec. 2.5)")
    print(f"  bandwidth {d['bandwidth_hz']:.1f} Hz, sensitivity peak {d['sensitivity_peak']:.2f} "
          f"({d['sensitivity_peak_db']:.1f} dB, ISO 14839-3 zone {d['iso_14839_zone']}), "
          f"robust peak {d['robust_peak']:.2f}")
    print(f"  unweighted: robust peak {result['lqgi_unweighted']['robust_peak']:.2f} "
          f"(above 2 kHz {result['unweighted_robust_peak_above_2khz']:.2f})")
    stable = result["stable_with_true_rig"]
    print(f"  stable with the true rig at {sum(stable.values())} of {len(stable)} speeds 0-700 Hz")
    print()
    print("Add-ons of ch. 3 from the identified model (design repetitive|peak|phase_comp)")
    for kind, a in result["addons"].items():
        print(f"  {kind:<11} small-gain norm {a['stability_norm']:.3f} (< 1), robust peak "
              f"{a['robust_peak']:.2f} (LQGi alone {a['lqgi_robust_peak']:.2f}), preview m = {a['preview']}, "
              f"rig {'stable' if a['rig_stable'] else 'UNSTABLE'} at 0/200/400 Hz")
    print()
    rms = result["table3_rms_um"]
    for name, table, title in (("repetitive", TABLE_3_1, "Table 3.1: LQGi + repetitive add-on"),
                               ("lqgi", TABLE_3_2, "Table 3.2: LQGi alone")):
        print(f"{title}, RMS error on the ROS graph in um (dissertation in brackets):")
        print("  axis   (1) levitate    (2) track    (3) spin 200 Hz  (4) spin + track")
        for a in AXES:
            print(f"  {a:5}" + "".join(f"  {rms[name][c][a]:6.2f} [{table[a][i]:5.2f}]"
                                        for i, c in enumerate(CONDITIONS)))
    print()
    s = result["step"]
    print(f"Step of {s['amplitude_um']:g} um on V13: graph vs model G(z), RMS difference "
          f"{s['rms_difference_um']:.3f} um")
    print()
    r = result["rectifier"]
    print("Boost rectifier on the ROS graph (tables 8.2-8.3; rectifier_experiment)")
    print(f"  {'controller':<12}{'THD dB':>8}{'table 8.2':>11}{'phase deg':>11}{'V_dc err %':>12}")
    for mode, table in (("pi", -31), ("repetitive", -51), ("resonator", -56)):
        print(f"  {mode:<12}{r['thd_db'][mode]:8.1f}{table:11d}{r['phase_deg'][mode]:11.2f}"
              f"{r['vdc_error_pct'][mode]:12.3f}")
    su = result["spin_up"]
    print(f"Run-up 50-300 Hz, commissioning LQGi: worst-axis RMS {su['max_rms_um']:.2f} um, peak {su['peak_um']:.2f} um")
    print()
    rec = result["recorded"]
    # /diagnostics (about once a second per node) follows wall time, so its count changes from run to
    # run; every other topic is published per sample or per event, the same in every run.
    per_sample = sum(n for topic, n in rec["published"].items() if topic not in WALL_CLOCK_TOPICS)
    print(f"Recorded: {rec['bags']} bags in {rec['run_dir']} ({per_sample} messages on the loop's topics, and "
          f"the nodes' diagnostics); report {rec['report']}" + (f"; problems: {rec['problems']}" if rec["problems"] else ""))
    print("Plots: " + ", ".join(result["plots"] + result["rectifier"]["plots"]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results", help="directory for files and plots")
    parser.add_argument("--duration", type=float, default=1.0, help="simulated seconds per graph run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--run", default="demo", help="name of the recorded run's directory in --out")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    args = parser.parse_args(argv)
    if not 0.05 <= args.duration <= 60.0:
        print("demo: --duration must be in [0.05, 60] s", file=sys.stderr)
        return 2
    out = Path(args.out)
    if not args.run or "/" in args.run or args.run in ("identification", "rectifier", "addon"):
        print("demo: --run must be a plain directory name other than identification, rectifier, addon",
              file=sys.stderr)
        return 2
    result = run(out, args.duration, args.seed, args.run)
    (out / "demo.json").write_text(json.dumps(result, indent=2))
    if args.json:
        print(json.dumps(result))
    else:
        print_report(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
