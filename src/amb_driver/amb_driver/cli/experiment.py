"""``experiment``: run an experiment on the ROS graph and report what a control engineer reads off it.

``experiment levitate [--spin-hz F] [--duration S] [--settle S] [--controller FILE] [--seed N] [--json]``
    Starts ``amb_driver`` (lockstep, the built-in simulator) and ``amb_stabilizer`` as separate node
    processes, records every sensor and current sample in this process, stops the nodes cleanly, and
    reports the RMS position error per axis in µm over the samples after ``--settle``. With
    ``--json`` the last line is ``{"rms_um": {...}, "samples": N, "steps_per_s": ...}``.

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
        if addon is not None:
            extra.append(NodeProcess("amb_control", "amb_addon_node", {
                **addon, "use_sim_time": True, "reference_lockstep": orbit is not None}))
        if orbit is not None:
            extra.append(NodeProcess("amb_control", "amb_reference_node", {**orbit, "use_sim_time": True}))
        driver = NodeProcess("amb_driver", "amb_driver_node", {
            "seed": seed, "max_samples": n_samples, "wait_for_subscribers": 2 + len(extra),
            "spin_setpoint_hz": float(spin_hz), **(driver_parameters or {})})
        stabilizer = NodeProcess("amb_control", "amb_stabilizer_node", {
            "controller_file": str(controller_file), "use_sim_time": True,
            "correction_lockstep": addon is not None, "reference_lockstep": orbit is not None})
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
    except UsageError as err:
        print(err.report("experiment"), file=sys.stderr)
        return 2
    except NodeStartError as err:
        print(f"experiment: {err}", file=sys.stderr)
        return 1
    return 2


if __name__ == "__main__":
    sys.exit(main())
