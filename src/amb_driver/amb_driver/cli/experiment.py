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

    Without ``--addon`` it uses ``results/addon_rig.npz`` and, if missing, designs it from the
    default controller and model with amb_control's ``design`` tool (repetitive, then peak and
    phase_comp on the same inversion filter).

Without ``--controller`` it uses ``results/lqgi_rig.npz`` and, if that file is missing, makes it
with amb_control's ``design`` tool (the rig's linearization reduced by balanced truncation, then the
LQGi), so that a first run needs no other step. Exit codes: 0 done, 1 the run failed, 2 bad
arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from amb_driver.cli.arguments import CliParser, UsageError
from amb_driver.node_processes import NodeGraph, NodeProcess, NodeStartError, executable_path
from amb_driver.rig import AXES, load_rig


@dataclass
class GraphRun:
    """Every sample the experiment saw on the graph, ordered by sample index."""

    samples: np.ndarray      # sample indices
    positions: np.ndarray    # m, (n, 4)
    currents: np.ndarray     # A, (n, 4)
    tip: np.ndarray          # m, (n, 2)
    spin_hz: np.ndarray
    touchdown: bool
    steps_per_s: float
    references: np.ndarray | None = None   # m, (n, 4): r_k as the stabilizer used it (zero if none)
    corrections: np.ndarray | None = None  # m, (n, 4): the add-on's c_k (zero if none)

    def errors(self) -> np.ndarray:
        """Tracking error r - y, m."""
        return (0.0 if self.references is None else self.references) - self.positions


def default_controller_file() -> Path:
    root = Path(os.environ.get("AMB_WORKSPACE", Path.cwd()))
    return root / "results" / "lqgi_rig.npz"


def ensure_controller(path: Path, log=sys.stderr) -> Path:
    """Design the default LQGi from the rig if ``path`` does not exist yet."""
    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    model = path.with_name("model_rig.npz")
    design = str(executable_path("amb_control", "design"))
    print(f"[experiment] no controller file at {path}; designing one from the rig", file=log)
    for cmd in ([design, "reduce-rig", "--out", str(model)],
                [design, "lqgi", "--model", str(model), "--out", str(path)]):
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise NodeStartError(f"{' '.join(cmd)} failed:\n{done.stdout}\n{done.stderr}")
    return path


def run_on_graph(controller_file: Path, n_samples: int, spin_hz: float = 0.0, seed: int = 0,
                 reference: dict[int, np.ndarray] | None = None, timeout_s: float = 600.0,
                 log_dir: Path | None = None, addon: dict | None = None,
                 orbit: dict | None = None, driver_parameters: dict | None = None) -> GraphRun:
    """Run driver and stabilizer in lockstep for ``n_samples`` and return what they published.

    ``reference`` maps sample indices to reference positions (m), each held until the next; they
    are published on /amb/reference before the driver starts, so they are in place in time.
    ``addon`` (parameters of ``amb_addon``) adds the add-on node and ``orbit`` (parameters of
    ``amb_reference``) the orbit reference source; the stabilizer then waits for their inputs in
    lockstep, so the graph reproduces the offline loop."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from amb_msgs.msg import BearingSensors, CoilCurrents, PositionReference, ReferenceCorrection
    from amb_driver.nodes.qos import MONITOR_QOS, SAMPLE_QOS

    positions, currents, tip, spin, received_at = {}, {}, {}, {}, {}
    refs, corrs = {}, {}
    touchdown = [False]

    def on_sensors(m: BearingSensors) -> None:
        positions[m.sample] = np.array(m.positions)
        tip[m.sample] = np.array(m.tip)
        spin[m.sample] = m.spin_hz
        received_at[m.sample] = time.monotonic()
        touchdown[0] |= m.touchdown

    def on_currents(m: CoilCurrents) -> None:
        currents[m.sample] = np.array(m.currents)

    def on_reference(m) -> None:
        refs[m.sample] = np.array(m.positions)

    def on_correction(m) -> None:
        corrs[m.sample] = np.array(m.correction)

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("amb_experiment", context=context)
        node.create_subscription(BearingSensors, "/amb/sensors", on_sensors, MONITOR_QOS)
        node.create_subscription(CoilCurrents, "/amb/currents", on_currents, MONITOR_QOS)
        node.create_subscription(PositionReference, "/amb/reference", on_reference, MONITOR_QOS)
        node.create_subscription(ReferenceCorrection, "/amb/addon/correction", on_correction, MONITOR_QOS)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        extra: list[NodeProcess] = []
        # With side channels in lockstep the wall-time watchdogs are widened (each below the one it
        # protects): in simulated time a loaded machine may pause a process, and a timeout would
        # make the run differ from the offline loop.
        timeouts = {"driver": 10.0, "stabilizer": 5.0, "addon": 2.5} if (addon or orbit) else {}
        if addon is not None:
            extra.append(NodeProcess("amb_control", "amb_addon_node", {
                **addon, "use_sim_time": True, "reference_lockstep": orbit is not None,
                "input_timeout_s": timeouts["addon"]}))
        if orbit is not None:
            extra.append(NodeProcess("amb_control", "amb_reference_node", {**orbit, "use_sim_time": True}))
        driver = NodeProcess("amb_driver", "amb_driver_node", {
            "seed": seed, "max_samples": n_samples, "wait_for_subscribers": 2 + len(extra),
            "spin_setpoint_hz": float(spin_hz),
            **({"command_timeout_s": timeouts["driver"]} if timeouts else {}), **(driver_parameters or {})})
        stabilizer = NodeProcess("amb_control", "amb_stabilizer_node", {
            "controller_file": str(controller_file), "use_sim_time": True,
            "correction_lockstep": addon is not None, "reference_lockstep": orbit is not None,
            **({"input_timeout_s": timeouts["stabilizer"]} if timeouts else {})})
        ref_pub = node.create_publisher(PositionReference, "/amb/reference", SAMPLE_QOS)
        for k, value in sorted((reference or {}).items()):
            msg = PositionReference(sample=int(k))
            msg.positions = np.asarray(value, dtype=float)
            ref_pub.publish(msg)
        # The stabilizer starts first; the driver only once the stabilizer has the references.
        with NodeGraph([stabilizer] + extra, log_dir=log_dir) as graph:
            deadline = time.monotonic() + timeout_s
            while reference and ref_pub.get_subscription_count() < 1:
                executor.spin_once(timeout_sec=0.05)
                graph.check_alive()
                if time.monotonic() > deadline:
                    raise NodeStartError("the stabilizer never subscribed to /amb/reference")
            if reference:
                time.sleep(0.5)  # transient-local history reaches the new subscriber
            driver.log_dir = graph.log_dir
            driver.start()
            graph.nodes.insert(0, driver)
            while len(currents) < n_samples or len(positions) < n_samples:
                executor.spin_once(timeout_sec=0.05)
                if driver.process.poll() is not None:
                    if driver.process.returncode != 0:
                        graph.check_alive()
                    break  # the driver finished its samples; drain what is in flight below
                if not all(n.running() for n in [stabilizer] + extra):
                    graph.check_alive()
                if time.monotonic() > deadline:
                    raise NodeStartError(f"timed out after {timeout_s:.0f} s with "
                                         f"{len(positions)} of {n_samples} samples")
            # Drain the backlog: a loaded machine can leave this process seconds behind the loop.
            # Give up only after 5 s without a new message.
            last_progress, seen = time.monotonic(), -1
            while len(currents) < n_samples or len(positions) < n_samples:
                executor.spin_once(timeout_sec=0.05)
                if len(currents) + len(positions) != seen:
                    last_progress, seen = time.monotonic(), len(currents) + len(positions)
                elif time.monotonic() - last_progress > 5.0:
                    break
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)

    ks = np.arange(n_samples)
    missing = [k for k in ks if k not in positions or k not in currents]
    if missing:
        raise NodeStartError(f"{len(missing)} samples missing on the graph, first {missing[:5]}")
    t = np.array([received_at[k] for k in ks])
    rate = (n_samples - 1) / (t[-1] - t[0]) if n_samples > 1 and t[-1] > t[0] else float("nan")
    held = lambda values: _held(values, ks)  # noqa: E731
    return GraphRun(ks, np.array([positions[k] for k in ks]), np.array([currents[k] for k in ks]),
                    np.array([tip[k] for k in ks]), np.array([spin[k] for k in ks]),
                    touchdown[0], rate, held(refs), held(corrs))


def _held(values: dict[int, np.ndarray], ks: np.ndarray) -> np.ndarray:
    """Per-sample values as the stabilizer uses them: each held until the next, zero before the first."""
    out = np.zeros((len(ks), 4))
    last = np.zeros(4)
    for i, k in enumerate(ks):
        last = values.get(int(k), last)
        out[i] = last
    return out


def rms_um(positions: np.ndarray) -> dict[str, float]:
    """RMS position error about the zero (levitation) reference, per axis, in µm."""
    values = np.sqrt(np.mean(positions ** 2, axis=0)) * 1e6
    return {axis: float(v) for axis, v in zip(AXES, values)}


def levitate(args: argparse.Namespace) -> int:
    controller = Path(args.controller) if args.controller else ensure_controller(default_controller_file())
    rate_hz = load_rig().sampling.rate_hz  # the driver runs the built-in rig
    settle = int(round(args.settle * rate_hz))
    n = settle + int(round(args.duration * rate_hz))
    run = run_on_graph(controller, n, spin_hz=args.spin_hz, seed=args.seed)
    rms = rms_um(run.positions[settle:])
    result = {"rms_um": rms, "samples": int(n - settle), "steps_per_s": run.steps_per_s,
              "spin_hz": args.spin_hz, "touchdown": run.touchdown, "controller_file": str(controller)}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"levitation at {args.spin_hz:g} Hz spin, {n - settle} samples after {args.settle:g} s settling "
              f"({run.steps_per_s:.0f} steps/s on the graph)")
        for axis, v in rms.items():
            print(f"  {axis}: {v:6.3f} um RMS")
        if run.touchdown:
            print("  touchdown: the rotor touched a backup bearing")
    return 0


# --------------------------------------------------------------------------------------------
# sec. 3.4: the add-on experiments

CIRCLE_UM = 7.5  # sec. 3.4.1: a 200 Hz circle of 7.5 um amplitude on the front axes


def orbit(frequency_hz: float, spin_hz: float, shape: str = "circle", motion: str = "rotational",
          amplitude_um: float = CIRCLE_UM, oval_ratio: float = 0.5) -> dict:
    """Parameters of ``amb_reference``: synchronized to the encoder when spinning, to time otherwise."""
    return {"shape": shape, "frequency_hz": float(frequency_hz), "amplitude_m": amplitude_um / 1e6,
            "motion": motion, "sync": "encoder" if spin_hz > 0 else "time", "oval_ratio": oval_ratio}


def ensure_addon(path: Path, controller: Path, log=sys.stderr) -> Path:
    """Design the default add-on file (all three internal models) if ``path`` does not exist yet."""
    if path.is_file():
        return path
    model = controller.with_name("model_rig.npz")
    design = str(executable_path("amb_control", "design"))
    print(f"[experiment] no add-on file at {path}; designing one for {controller}", file=log)
    first = path.with_name(path.stem + "_repetitive.npz")
    second = path.with_name(path.stem + "_peak.npz")
    steps = ([design, "repetitive", "--model", str(model), "--controller", str(controller), "--out", str(first)],
             [design, "peak", "--model", str(model), "--controller", str(controller), "--inversion", str(first),
              "--out", str(second)],
             [design, "phase_comp", "--model", str(model), "--controller", str(controller), "--inversion",
              str(second), "--out", str(path)])
    for cmd in steps:
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise NodeStartError(f"{' '.join(cmd)} failed:\n{done.stdout}\n{done.stderr}")
    for tmp in (first, second):
        tmp.unlink(missing_ok=True)
    return path


def run_condition(controller: Path, addon_file: Path | None, mode: str | None, spin_hz: float,
                  orbit_params: dict | None, settle: int, n: int, seed: int) -> tuple[GraphRun, dict]:
    """One graph run; returns it and the RMS tracking error (um) per axis after ``settle`` samples."""
    addon = {"mode": mode, "design_file": str(addon_file)} if mode else None
    run = run_on_graph(controller, settle + n, spin_hz=spin_hz, seed=seed, addon=addon, orbit=orbit_params)
    if run.touchdown:
        raise NodeStartError(f"the rotor touched down ({mode or 'lqgi'}, {spin_hz:g} Hz)")
    return run, rms_um(run.errors()[settle:])


def _log_condition(label: str, controller: str, rms: dict, steps_per_s: float) -> None:
    print(f"[experiment] {label:<14} {controller:<11} " + "  ".join(f"{a} {v:5.2f}" for a, v in rms.items())
          + f" um  ({steps_per_s:.0f} steps/s)", file=sys.stderr, flush=True)


def table3(args: argparse.Namespace, controller: Path, addon_file: Path, settle: int, n: int) -> dict:
    conditions = [("levitate", 0.0, None), ("track", 0.0, orbit(200.0, 0.0)),
                  ("spin", 200.0, None), ("spin_track", 200.0, orbit(200.0, 200.0))]
    rms: dict = {"lqgi": {}, "repetitive": {}}
    spectra: dict = {}
    for label, spin, orb in conditions:
        for name, mode in (("lqgi", None), ("repetitive", "repetitive")):
            run, r = run_condition(controller, addon_file, mode, spin, orb, settle, n, args.seed)
            rms[name][label] = r
            spectra[(label, name)] = run.errors()[settle:]
            _log_condition(label, name, r, run.steps_per_s)
    if args.out:
        write_error_spectra(Path(args.out) / "table3_spectra.png", spectra, 1.0 / load_rig().sampling.rate_hz)
    return {"rms_um": rms}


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
            x = e[:, 0] * 1e6
            amp = 2.0 * np.abs(np.fft.rfft(x * np.hanning(len(x)))) / np.sum(np.hanning(len(x)))
            ax.semilogy(np.fft.rfftfreq(len(x), Ts), np.maximum(amp, 1e-5), label=name, lw=0.8)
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


def compare_addons(args: argparse.Namespace, controller: Path, addon_file: Path, settle: int, n: int,
                   modes: tuple[str, str]) -> dict:
    """Secs. 3.4.2-3.4.3: spin and track at 200 and 400 Hz with two add-ons; worst-axis RMS."""
    conditions: dict = {}
    spectra: dict = {}
    for spin in (200.0, 400.0):
        label = f"spin_track_{spin:g}"
        conditions[label] = {}
        for mode in modes:
            run, r = run_condition(controller, addon_file, mode, spin, orbit(spin, spin), settle, n, args.seed)
            conditions[label][mode] = r
            spectra[(label, mode)] = run.errors()[settle:]
            _log_condition(label, mode, r, run.steps_per_s)
    if args.out:
        write_error_spectra(Path(args.out) / f"{args.command}_spectra.png", spectra,
                            1.0 / load_rig().sampling.rate_hz)
    worst = {mode: max(max(conditions[c][mode].values()) for c in conditions) for mode in modes}
    return {"max_rms_um": worst, "conditions": conditions}


def orbits(args: argparse.Namespace, controller: Path, addon_file: Path, settle: int, n: int) -> dict:
    """Sec. 3.4.4: translational against rotational circles and ovals, error and control effort."""
    cases: dict = {}
    for shape in ("circle", "oval"):
        for motion in ("translational", "rotational"):
            label = f"{shape}_{motion}"
            run, r = run_condition(controller, addon_file, "peak", 0.0, orbit(200.0, 0.0, shape, motion),
                                   settle, n, args.seed)
            effort = np.sqrt(np.mean(run.currents[settle:] ** 2, axis=0))
            cases[label] = {"rms_um": r, "effort_a": {a: float(v) for a, v in zip(AXES, effort)},
                            "effort_total_a": float(np.sqrt(np.sum(effort ** 2)))}
            _log_condition(label, "peak", r, run.steps_per_s)
    return {"orbits": cases}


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
    controller = Path(args.controller) if args.controller else ensure_controller(default_controller_file())
    addon_file = Path(args.addon) if args.addon else ensure_addon(
        default_controller_file().with_name("addon_rig.npz"), controller)
    rate_hz = load_rig().sampling.rate_hz
    settle, n = int(round(args.settle * rate_hz)), int(round(args.duration * rate_hz))
    if args.command == "table3":
        result = table3(args, controller, addon_file, settle, n)
    elif args.command == "peak":
        result = compare_addons(args, controller, addon_file, settle, n, ("repetitive", "peak"))
    elif args.command == "phase_comp":
        result = compare_addons(args, controller, addon_file, settle, n, ("peak", "phase_comp"))
    else:
        result = orbits(args, controller, addon_file, settle, n)
    result.update({"controller_file": str(controller), "addon_file": str(addon_file),
                   "settle_s": args.settle, "duration_s": args.duration})
    print_addon_tables(args.command, result)
    if args.json:
        print(json.dumps(result))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = CliParser(prog="experiment", description="Experiments on the ROS graph.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=CliParser)
    lev = sub.add_parser("levitate", help="driver + stabilizer in lockstep; RMS error per axis")
    lev.add_argument("--spin-hz", type=float, default=0.0, help="spin speed, Hz (default 0)")
    lev.add_argument("--duration", type=float, default=1.0, help="measured duration, s of simulated time")
    lev.add_argument("--settle", type=float, default=0.2, help="simulated seconds before measuring")
    lev.add_argument("--controller", help="LQGi design file (default results/lqgi_rig.npz)")
    lev.add_argument("--seed", type=int, default=0)
    lev.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    for name, text in (("table3", "sec. 3.4.1: LQGi alone and with the repetitive add-on, tables 3.1-3.2"),
                       ("peak", "sec. 3.4.2: classical repetitive against the peak filter"),
                       ("phase_comp", "sec. 3.4.3: peak filter against phase compensation"),
                       ("orbits", "sec. 3.4.4: translational against rotational circles and ovals")):
        e = sub.add_parser(name, help=text)
        e.add_argument("--controller", help="LQGi design file (default results/lqgi_rig.npz)")
        e.add_argument("--addon", help="add-on design file (default results/addon_rig.npz)")
        e.add_argument("--settle", type=float, default=1.0, help="simulated seconds before measuring")
        e.add_argument("--duration", type=float, default=0.5, help="measured duration, s of simulated time")
        e.add_argument("--seed", type=int, default=0)
        e.add_argument("--out", help="directory for the error-spectrum figures")
        e.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.command == "levitate":
            max_spin = load_rig().spin.max_speed_hz
            if not 0.0 <= args.spin_hz <= max_spin:
                raise UsageError(f"--spin-hz: accepted range is [0, {max_spin:g}] Hz (the rig's rated speed)")
            if not 0.0 < args.duration <= 3600.0 or not 0.0 <= args.settle <= 60.0:
                raise UsageError("--duration must be in (0, 3600] s and --settle in [0, 60] s")
            return levitate(args)
        if args.command in ("table3", "peak", "phase_comp", "orbits"):
            if not 0.0 < args.duration <= 600.0 or not 0.0 <= args.settle <= 60.0:
                raise UsageError("--duration must be in (0, 600] s and --settle in [0, 60] s")
            if args.controller and not args.addon:
                raise UsageError("--addon: required with --controller (the add-on is designed for one "
                                 "LQGi: `design repetitive --model M --controller C --out F`)")
            for flag in ("controller", "addon"):
                value = getattr(args, flag)
                if value and not Path(value).is_file():
                    raise UsageError(f"--{flag} {value}: no such file")
            return addon_experiment(args)
    except UsageError as err:
        print(err.report("experiment"), file=sys.stderr)
        return 2
    except NodeStartError as err:
        print(f"experiment: {err}", file=sys.stderr)
        return 1
    return 2


if __name__ == "__main__":
    sys.exit(main())
