"""``rectifier_experiment``: the experiment of fig. 8.11 and tables 8.2-8.3 on the ROS graph.

``rectifier_experiment [--out DIR] [--config FILE] [--fidelity switched|averaged] [--open-loop S]``
``[--settle S] [--json]``

The rectifier driver and controller run as separate node processes in lockstep. The controller
starts in ``open_loop`` (the equilibrium duty of eq. 8.8) for 1 s as in fig. 8.11 (``--open-loop``);
then ``mode`` is switched through its parameter service to ``pi``, ``repetitive`` and ``resonator``
in turn, each left to settle (``--settle``, 1.5 s) and measured over the last 10 source periods
before the next switch. Every measurement and duty is recorded into a rosbag2 bag (``DIR/bag``),
the figures are computed from what the graph published, and the same experiment is run offline with
the same controller object for comparison.
Tables like 8.2 and 8.3 go to stdout, plots of the duty, DQ currents, output voltage and harmonic
content (figs. 8.9-8.12) into DIR; with ``--json`` the last line is one JSON object with ``thd_db``,
``phase_deg`` and ``vdc_error_pct`` per mode (and the rest of the figures). ``--config`` is a
rectifier YAML (circuit and controller, as ``rectifier_design`` takes), e.g. with a noisy current
sensor (``circuit.current_noise_a``): the figures are then of the measured current, as the bag holds
it, and the offline run adds ``true_thd_db``, the THD of the circuit's current.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from amb_driver.framework.arguments import CliParser, UsageError
from amb_driver.framework.node_processes import NodeGraph, NodeProcess, NodeStartError
from rectifier_control.circuit import CircuitSpec
from rectifier_control.errors import CircuitConfigError, SetpointError
from rectifier_control.cli.rectifier_design import write_design
from rectifier_control.closed_loop import run_experiment
from rectifier_control.controller_design import MODES
from rectifier_control.dq import DQTransform
from rectifier_control.metrics import harmonics, power_quality

OPEN_LOOP_S = 1.0  # fig. 8.11: the open-loop sinusoidal duty for the first second
MEASURE_PERIODS = 10
TOPICS = {"/rectifier/measurement": "amb_msgs/msg/RectifierMeasurement",
          "/rectifier/duty": "amb_msgs/msg/RectifierDuty"}


def log(msg: str) -> None:
    print(f"[rectifier_experiment] {msg}", file=sys.stderr, flush=True)


def run_on_graph(out: Path, fidelity: str, settle_s: float, circuit: CircuitSpec, design_file: Path,
                 timeout_s: float = 900.0, circuit_file: str = "", open_loop_s: float = OPEN_LOOP_S) -> dict:
    """The experiment on the graph (the driver on ``circuit_file``, '' for table 8.1's circuit,
    which must be ``circuit``); returns the published series and the switch samples."""
    from rclpy.serialization import deserialize_message

    from amb_msgs.msg import RectifierDuty, RectifierMeasurement
    from amb_driver.framework.bags import BagRecorder
    from amb_driver.framework.experiment_runner import ExperimentRunner
    from amb_driver.framework.timeline import ParameterAction
    from amb_driver.framework.wire import sample_of

    Ts = circuit.Ts
    spp = circuit.samples_per_period
    n_open = int(round(open_loop_s / Ts))
    n_mode = int(round(settle_s / Ts)) + MEASURE_PERIODS * spp
    # Each mode from its own sample on, exactly (amb_driver.framework.timeline): open loop for
    # n_open samples, then n_mode samples per mode, as the offline run switches them.
    starts = {mode: n_open + i * n_mode for i, mode in enumerate(MODES)}
    n_total = n_open + len(MODES) * n_mode
    bag_path = out / "bag"
    out.mkdir(parents=True, exist_ok=True)
    raw: dict[str, dict[int, bytes]] = {t: {} for t in TOPICS}
    bag = BagRecorder(bag_path, TOPICS)
    ts_ns = int(round(Ts * 1e9))
    try:
        with ExperimentRunner("rectifier_experiment", driver="rectifier_driver", timeout_s=timeout_s) as runner:
            def keep(topic):
                def on_message(buf: bytes) -> None:
                    k = sample_of(buf)
                    if k not in raw[topic]:
                        raw[topic][k] = buf
                        bag.write(topic, k * ts_ns, buf)
                return on_message

            runner.subscribe(RectifierMeasurement, "/rectifier/measurement", keep("/rectifier/measurement"))
            runner.subscribe(RectifierDuty, "/rectifier/duty", keep("/rectifier/duty"))
            first_hold = runner.plan([ParameterAction(k, "rectifier_controller", {"mode": mode})
                                      for mode, k in starts.items()])
            driver = NodeProcess("rectifier_control", "rectifier_driver_node", {
                "fidelity": fidelity, "wait_for_subscribers": 2, "circuit_file": circuit_file,
                "max_samples": n_total, "hold_at_sample": first_hold})
            controller = NodeProcess("rectifier_control", "rectifier_controller_node", {
                "mode": "open_loop", "use_sim_time": True, "design_file": str(design_file)})
            t0 = time.monotonic()
            with NodeGraph([controller, driver], log_dir=out / "logs") as graph:
                runner.graph = graph
                duty = raw["/rectifier/duty"]
                while len(duty) < n_total or len(raw["/rectifier/measurement"]) < n_total:
                    runner.spin()
                    runner.act(lambda k: (k - 1) in duty)  # the controller has answered sample k - 1
                    if driver.process.poll() not in (None, 0) or not controller.running():
                        graph.check_alive()
                    runner.check_time(f"{len(duty)} of {n_total} samples")
                runner.finish_timeline(lambda k: (k - 1) in duty)
                wall = time.monotonic() - t0
            for r in runner.timeline.results:
                if not r.successful:
                    raise NodeStartError(f"mode {r.values['mode']} refused: {r.reason}")
                log(f"mode {r.values['mode']} from sample {r.sample}")
    finally:
        bag.close()

    meas = [deserialize_message(raw["/rectifier/measurement"][k], RectifierMeasurement) for k in range(n_total)]
    duty = np.array([deserialize_message(raw["/rectifier/duty"][k], RectifierDuty).duty for k in range(n_total)])
    return {
        "source_voltage": np.array([m.source_voltage for m in meas]),
        "current": np.array([m.input_current for m in meas]),
        "dc_voltage": np.array([m.dc_voltage for m in meas]),
        "angle": np.array([m.source_angle for m in meas]),
        "duty": duty, "n_mode": n_mode, "starts": starts, "bag": str(bag_path),
        "steps_per_s": n_total / wall, "published": {t: len(v) for t, v in raw.items()},
    }


def dq_currents(current: np.ndarray, angle: np.ndarray, circuit: CircuitSpec) -> np.ndarray:
    """I_d, I_q of the input current by the transform of eq. 8.5 (90-degree delayed beta)."""
    dq = DQTransform.for_circuit(circuit)
    return np.array([dq.update(i, th) for i, th in zip(current, angle)])


def figures(series: dict, circuit: CircuitSpec) -> dict[str, dict]:
    """Per mode, the figures of tables 8.2-8.3 over the last MEASURE_PERIODS before the next switch."""
    spp = circuit.samples_per_period
    out = {}
    for mode in MODES:
        end = series["starts"][mode] + series["n_mode"]
        w = slice(end - MEASURE_PERIODS * spp, end)
        q = power_quality(series["current"][w], series["source_voltage"][w], series["dc_voltage"][w],
                          circuit.v_dc_setpoint_v, spp)
        out[mode] = {"thd_db": q.thd_db, "phase_deg": q.phase_deg, "vdc_error_pct": q.vdc_error_pct,
                     "power_factor": q.power_factor, "vdc_mean": q.vdc_mean}
    return out


def plot(out: Path, series: dict, circuit: CircuitSpec) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    Ts, spp = circuit.Ts, circuit.samples_per_period
    t = np.arange(series["duty"].size) * Ts
    idq = dq_currents(series["current"], series["angle"], circuit)
    paths = []
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    axes[0].plot(t, series["duty"], lw=0.4)
    axes[0].set_ylabel("duty D")
    axes[1].plot(t, idq[:, 0], lw=0.5, label="I_d")
    axes[1].plot(t, idq[:, 1], lw=0.5, label="I_q")
    axes[1].set_ylabel("DQ current, A")
    axes[1].legend(loc="upper right")
    axes[2].plot(t, series["dc_voltage"], lw=0.6)
    axes[2].axhline(circuit.v_dc_setpoint_v, color="k", lw=0.5, ls="--")
    axes[2].set_ylabel("V_dc, V")
    axes[2].set_xlabel("time, s")
    for mode in MODES:
        for ax in axes:
            ax.axvline(series["starts"][mode] * Ts, color="grey", lw=0.5)
        axes[0].annotate(mode, (series["starts"][mode] * Ts, 0.9),
                         xycoords=("data", "axes fraction"), fontsize=8)
    axes[0].set_title("Duty, DQ currents and output voltage on the graph (figs. 8.9-8.11)")
    fig.tight_layout()
    paths.append(out / "duty_dq_vdc.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4))
    orders = np.arange(1, 41)
    for mode in MODES:
        end = series["starts"][mode] + series["n_mode"]
        w = slice(end - MEASURE_PERIODS * spp, end)
        h = np.abs(harmonics(series["current"][w], spp, 40))
        ax.plot(orders, 20 * np.log10(h / h[0] + 1e-300), "o-", ms=3, label=mode)
    ax.set_xlabel("harmonic of 50 Hz")
    ax.set_ylabel("dB re fundamental")
    ax.set_ylim(-140, 5)
    ax.legend()
    ax.set_title("Harmonic content of the input current (fig. 8.12)")
    fig.tight_layout()
    paths.append(out / "harmonics.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def build_parser() -> argparse.ArgumentParser:
    p = CliParser(prog="rectifier_experiment", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/rectifier", help="output directory (default results/rectifier)")
    p.add_argument("--config", help="rectifier YAML (circuit and controller); default: the package's")
    p.add_argument("--fidelity", choices=("switched", "averaged"), default="switched")
    p.add_argument("--open-loop", type=float, default=OPEN_LOOP_S, dest="open_loop",
                   help=f"seconds of open-loop duty before the first controller (default {OPEN_LOOP_S:g}, fig. 8.11)")
    p.add_argument("--settle", type=float, default=1.5, help="seconds each controller settles (default 1.5)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if not 0.2 <= args.settle <= 60.0 or not math.isfinite(args.settle):
            raise UsageError("--settle: accepted range [0.2, 60] s")
        if not 0.1 <= args.open_loop <= 10.0 or not math.isfinite(args.open_loop):
            raise UsageError("--open-loop: accepted range [0.1, 10] s")
        out = Path(args.out)
        if (out / "bag").exists():  # before anything is written: an earlier run's files stay as they are
            raise UsageError(f"--out: {out / 'bag'} exists already; choose another directory")
        design, _ = write_design(out / "controller_design.npz", args.config)
        circuit = design.circuit
        log(f"controller designed (rectifier_design): {out / 'controller_design.npz'}")
        log(f"graph: open loop {args.open_loop:g} s, then {', '.join(MODES)} ({args.settle:g} s settling, "
            f"{MEASURE_PERIODS} periods measured each), {args.fidelity} plant")
        series = run_on_graph(out, args.fidelity, args.settle, circuit, out / "controller_design.npz",
                              circuit_file=str(Path(args.config).resolve()) if args.config else "",
                              open_loop_s=args.open_loop)
        graph = figures(series, circuit)
        log("offline: the same experiment with the same controller object")
        offline = run_experiment(design=design, fidelity=args.fidelity, open_loop_s=args.open_loop,
                                 settle_s=args.settle, measure_periods=MEASURE_PERIODS).summary()
        plots = plot(out, series, circuit)
    except UsageError as err:
        print(err.report("rectifier_experiment"), file=sys.stderr)
        return 2
    except (CircuitConfigError, SetpointError) as err:
        print(f"rectifier_experiment: --config: {err}", file=sys.stderr)
        return 2
    except NodeStartError as err:
        print(f"rectifier_experiment: {err}", file=sys.stderr)
        return 1
    result = {
        "thd_db": {m: graph[m]["thd_db"] for m in MODES},
        "phase_deg": {m: graph[m]["phase_deg"] for m in MODES},
        "vdc_error_pct": {m: graph[m]["vdc_error_pct"] for m in MODES},
        "power_factor": {m: graph[m]["power_factor"] for m in MODES},
        "offline": offline, "bag": series["bag"], "published": series["published"],
        "steps_per_s": series["steps_per_s"], "plots": [str(p) for p in plots],
    }
    (out / "rectifier.json").write_text(json.dumps(result, indent=2))
    print("Boost rectifier on the ROS graph (tables 8.2-8.3), last 10 periods of each controller")
    print(f"  {'controller':<12}{'THD dB':>9}{'table 8.2':>11}{'phase deg':>11}{'table 8.3':>11}"
          f"{'V_dc err %':>12}{'offline THD':>13}")
    table = {"pi": (-31, 0.648), "repetitive": (-51, 0.646), "resonator": (-56, 0.648)}
    for m in MODES:
        g = graph[m]
        print(f"  {m:<12}{g['thd_db']:9.1f}{table[m][0]:11d}{g['phase_deg']:11.2f}{table[m][1]:11.3f}"
              f"{g['vdc_error_pct']:12.3f}{offline[m]['thd_db']:13.1f}")
    if circuit.current_noise_a > 0:
        print(f"  current sensor noise {circuit.current_noise_a * 1e3:g} mA RMS; THD of the true current "
              "(offline): " + ", ".join(f"{m} {offline[m]['true_thd_db']:.1f} dB" for m in MODES))
    print(f"  {series['steps_per_s']:.0f} steps/s on the graph; bag {series['bag']}; plots in {out}")
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
