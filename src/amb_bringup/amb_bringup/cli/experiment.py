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
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from amb_control.addons.registry import addon_kinds
from amb_driver.framework.arguments import CliParser, UsageError
from amb_driver.framework.node_processes import NodeGraph, NodeProcess, NodeStartError, executable_path
from amb_driver.rig import AXES, load_rig
from amb_bringup.run_metrics import (SWITCH_WINDOW_S, FaultEvent, RunArrays, SwitchEvent,
                                     amplitude_spectrum, compute_metrics, nest_by_run)
from amb_driver.framework.sample_inputs import held as held_values
from amb_bringup.scenario import (PLACEHOLDERS, MonitorCalibration, Run, Scenario, ScenarioError, load_scenario,
                                 resolve_scenario)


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
    addon_modes: list[str] | None = None    # per sample: the add-on mode that computed c_k ('' if none)
    faults: list | None = None              # (sample, level, code, source, detail) from /amb/fault
    switches: list | None = None            # (sample, node, event, parameters, new values, reason, active) from /amb/switch
    lost_samples: int = 0                   # samples missing from the sensor, current or correction streams
    duplicated_samples: int = 0             # samples received more than once on those streams
    action_results: list | None = None      # (sample, node, values, successful, reason) of the runner's calls
    bag: Path | None = None                 # the run's bag, when recorded
    published: dict | None = None           # messages published per topic, from the nodes' own counters
    final_reports: dict | None = None       # node -> the values of its last /diagnostics report, as it exited

    def arrays(self, Ts: float) -> RunArrays:
        """What the run saw as ``run_metrics`` arrays, events included: the same figures the
        ``report`` tool computes from the run's bag."""
        return RunArrays(self.samples, self.positions, self.currents, self.references, self.corrections, self.tip,
                         self.spin_hz, Ts, touchdown=self.touchdown,
                         switches=tuple(SwitchEvent(int(k), node, event, tuple(params), tuple(values), reason, active)
                                        for k, node, event, params, values, reason, active in self.switches or []),
                         faults=tuple(FaultEvent(int(k), int(level), code, source, detail)
                                      for k, level, code, source, detail in self.faults or []))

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
        _run_tool(cmd)
    return path


# With side channels in lockstep (add-on, orbit reference, fault monitor, excitation) the wall-time
# watchdogs are widened, each below the one it protects: in simulated time a loaded machine may pause
# a process for seconds (an excitation source starting its experiment was once more than 1 s late,
# the stabilizer's default excitation_timeout_s), and a timeout would make the run differ from the
# offline loop. Seconds, by the node that waits.
SIDE_CHANNEL_TIMEOUTS_S = {"driver": 10.0, "stabilizer": 5.0, "addon": 2.5}


def run_on_graph(controller_file: Path, n_samples: int, spin_hz: float = 0.0, seed: int = 0,
                 reference: dict[int, np.ndarray] | None = None, timeout_s: float = 600.0,
                 log_dir: Path | None = None, addon: dict | None = None,
                 orbit: dict | None = None, driver_parameters: dict | None = None,
                 monitor: dict | None = None, actions: list | None = None,
                 stabilizer_parameters: dict | None = None, allow_lost: bool = False,
                 record: Path | None = None, description: dict | None = None,
                 record_topics: tuple[str, ...] | None = None, label: str = "",
                 excitation: dict | None = None) -> GraphRun:
    """Run driver and stabilizer in lockstep for ``n_samples`` and return what they published.

    ``reference`` maps sample indices to reference positions (m), each held until the next; they
    are published on /amb/reference before the driver starts, so they are in place in time.
    ``addon`` (parameters of ``amb_addon``) adds the add-on node and ``orbit`` (parameters of
    ``amb_reference``) the orbit reference source; the stabilizer then waits for their inputs in
    lockstep, so the graph reproduces the offline loop. ``monitor`` (parameters of
    ``amb_fault_monitor``) adds the fault monitor. ``actions`` are ``(sample, node, {name: value})``
    parameter changes the runner makes through the node's parameter service (atomically) once it
    has received that sensor sample, as an operator with ``ros2 param set`` would.

    ``record`` adds the bag recorder (``amb_bag_recorder``) writing every topic of the run into
    that bag directory (``record_topics``, default the recorder's: /amb/*, /clock, /diagnostics,
    /rosout), with ``description`` as its ``amb.run`` entry; it starts first and stops
    last, and ``published`` collects the nodes' own publication counts from their final reports.
    ``label`` names the run in the progress lines (every ``PROGRESS_S`` of wall time).
    ``excitation`` (parameters of amb_ident's ``amb_ident_recorder``, with ``start_sample``,
    ``duration_s`` and ``bag_path``) adds the identification recorder, which excites the reference
    on /amb/excitation from that sample on (sec. 2.3) and records its experiment bag; the stabilizer
    then waits for the excitation of every sample (``excitation_lockstep``)."""
    import rclpy
    from rclpy.parameter import Parameter

    from amb_msgs.msg import (BearingSensors, CoilCurrents, ControllerSwitch, FaultStatus, PositionReference,
                              ReferenceCorrection)
    from diagnostic_msgs.msg import DiagnosticArray
    from std_srvs.srv import Trigger
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from amb_driver.framework.diagnostics import FINAL_KEY, publication_totals
    from amb_driver.framework.executor import graph_executor
    from amb_driver.framework.ros_parameters import RemoteParameters
    from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS, SAMPLE_QOS
    from amb_driver.framework.wire import (decode_or_report, unpack_correction, unpack_currents, unpack_reference,
                                       unpack_sensor_sample)

    positions, currents, tip, spin, received_at = {}, {}, {}, {}, {}
    refs, corrs, modes = {}, {}, {}
    faults, switches, action_results = [], [], []
    duplicated = [0]
    touchdown = [False]

    # The per-sample topics are taken raw and unpacked (nodes/wire.py): this process hears every
    # message of the loop, and rosidl objects would make it the slowest process on the machine.
    # A buffer that does not decode is logged (by the runner's node, created below) and skipped.
    def decoded(decode, raw: bytes, type_name: str):
        return decode_or_report(decode, raw, type_name, node.get_logger())

    def on_sensors(raw: bytes) -> None:
        m = decoded(unpack_sensor_sample, raw, "BearingSensors")
        if m is None:
            return
        duplicated[0] += m.sample in positions
        positions[m.sample] = np.array(m.positions)
        tip[m.sample] = np.array(m.tip)
        spin[m.sample] = m.spin_hz
        received_at[m.sample] = time.monotonic()
        touchdown[0] |= m.touchdown

    def on_currents(raw: bytes) -> None:
        m = decoded(unpack_currents, raw, "CoilCurrents")
        if m is None:
            return
        duplicated[0] += m[0] in currents
        currents[m[0]] = np.array(m[1])

    def on_reference(raw: bytes) -> None:
        m = decoded(unpack_reference, raw, "PositionReference")
        if m is not None:
            refs[m[0]] = np.array(m[1])

    def on_correction(raw: bytes) -> None:
        m = decoded(unpack_correction, raw, "ReferenceCorrection")
        if m is None:
            return
        duplicated[0] += m[0] in corrs
        corrs[m[0]] = np.array(m[1])
        modes[m[0]] = m[2]

    def on_fault(m: FaultStatus) -> None:
        faults.append((int(m.sample), int(m.level), m.code, m.source, m.detail))

    def on_switch(m) -> None:
        switches.append((int(m.sample), m.node, m.event, list(m.parameters), list(m.new_values), m.reason,
                         m.active))

    finals: dict[str, dict[str, str]] = {}  # node -> the values of its final report

    def on_diagnostics(m: DiagnosticArray) -> None:
        for status in m.status:
            values = {kv.key: kv.value for kv in status.values}
            if FINAL_KEY in values:
                finals[status.hardware_id] = values

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("amb_experiment", context=context)
        node.create_subscription(BearingSensors, "/amb/sensors", on_sensors, MONITOR_QOS, raw=True)
        cur_sub = node.create_subscription(CoilCurrents, "/amb/currents", on_currents, MONITOR_QOS, raw=True)
        node.create_subscription(PositionReference, "/amb/reference", on_reference, MONITOR_QOS, raw=True)
        corr_sub = node.create_subscription(ReferenceCorrection, "/amb/addon/correction", on_correction,
                                            MONITOR_QOS, raw=True)
        node.create_subscription(FaultStatus, "/amb/fault", on_fault, EVENT_QOS)
        node.create_subscription(ControllerSwitch, "/amb/switch", on_switch, EVENT_QOS)
        node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics,
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        pending = sorted(actions or [], key=lambda a: a[0])
        clients = {name: RemoteParameters(node, name) for _, name, _ in pending}
        in_flight: list = []
        # The nodes' own executor: this process hears every sample's messages, and rclpy's
        # wait-set executor would make it the slowest process of the loop.
        executor = graph_executor(context)
        executor.add_node(node)
        extra: list[NodeProcess] = []
        side_channels = any(x is not None for x in (addon, orbit, monitor, excitation))
        timeouts = SIDE_CHANNEL_TIMEOUTS_S if side_channels else {}
        if addon is not None:
            extra.append(NodeProcess("amb_control", "amb_addon_node", {
                **addon, "use_sim_time": True, "reference_lockstep": orbit is not None,
                "input_timeout_s": timeouts["addon"]}))
        if orbit is not None:
            extra.append(NodeProcess("amb_control", "amb_reference_node", {**orbit, "use_sim_time": True}))
        if monitor is not None:
            # Its wall-time stale checks judge dead nodes: above the loop's own waits, so a loop
            # that pauses for a slow process is not taken for one.
            stale = {"sensor_timeout_s": timeouts["driver"], "command_timeout_s": timeouts["driver"]} \
                if timeouts else {}
            extra.append(NodeProcess("amb_control", "fault_monitor_node", {
                "controller_file": str(controller_file), "use_sim_time": True, **stale, **monitor}))
        if excitation is not None:
            extra.append(NodeProcess("amb_ident", "ident_recorder_node", {
                **excitation, "autostart": True, "exit_when_done": False, "use_sim_time": True}))
        recorder = None
        if record is not None:
            recorder = NodeProcess("amb_driver", "amb_bag_recorder_node", {
                "bag_path": str(record), "description": json.dumps(description or {}), "use_sim_time": False,
                **({"topics": list(record_topics)} if record_topics else {})})
        driver = NodeProcess("amb_driver", "amb_driver_node", {
            "seed": seed, "max_samples": n_samples, "wait_for_start": True,
            "wait_for_subscribers": 2 + len(extra) + (recorder is not None),
            "spin_setpoint_hz": float(spin_hz),
            **({"command_timeout_s": timeouts["driver"]} if timeouts else {}), **(driver_parameters or {})})
        stabilizer = NodeProcess("amb_control", "amb_stabilizer_node", {
            "controller_file": str(controller_file), "use_sim_time": True,
            "correction_lockstep": addon is not None, "reference_lockstep": orbit is not None,
            "excitation_lockstep": excitation is not None,
            **({"input_timeout_s": timeouts["stabilizer"]} if timeouts else {}),
            **({"excitation_timeout_s": timeouts["stabilizer"]} if excitation is not None else {}),
            **(stabilizer_parameters or {})})
        ref_pub = node.create_publisher(PositionReference, "/amb/reference", SAMPLE_QOS)
        for k, value in sorted((reference or {}).items()):
            msg = PositionReference(sample=int(k))
            msg.positions = np.asarray(value, dtype=float)
            ref_pub.publish(msg)
        # Every process starts at once; the driver holds sample 0 until this runner calls its
        # ~/start, once the stabilizer has the references and the runner's links are matched. The
        # recorder stops last, after the driver, after everything else (NodeGraph.stop).
        start = node.create_client(Trigger, "/amb_driver/start")
        with NodeGraph(([recorder] if recorder else []) + [driver, stabilizer] + extra, log_dir=log_dir,
                       stop_last=2 if recorder else 1) as graph:
            deadline = time.monotonic() + timeout_s
            while reference and ref_pub.get_subscription_count() < 1:
                executor.spin_once(timeout_sec=0.05)
                graph.check_alive()
                if time.monotonic() > deadline:
                    raise NodeStartError("the stabilizer never subscribed to /amb/reference")
            if reference:
                time.sleep(0.5)  # transient-local history reaches the new subscriber
            # This runner hears the stabilizer and the add-on from their first message on (the
            # command answering sample 0, c_1): their links to it are matched before sample 0.
            while cur_sub.get_publisher_count() < 1 or (addon is not None and corr_sub.get_publisher_count() < 1):
                executor.spin_once(timeout_sec=0.05)
                graph.check_alive()
                if time.monotonic() > deadline:
                    raise NodeStartError("the stabilizer or the add-on never came up on /amb/currents, "
                                         "/amb/addon/correction")
            while not start.service_is_ready():
                executor.spin_once(timeout_sec=0.05)
                graph.check_alive()
                if time.monotonic() > deadline:
                    raise NodeStartError("the driver's ~/start service never came up")
            # A loaded machine can lose the answer (Fast DDS gives up sending a response whose
            # reader is not matched yet, "failed to send response (timeout)") while the driver
            # does start: sample 0 arriving counts as the answer, and an unanswered call is
            # repeated (the driver then answers "already running").
            started, asked = start.call_async(Trigger.Request()), time.monotonic()
            while not started.done() and not positions:
                executor.spin_once(timeout_sec=0.05)
                if not positions:
                    graph.check_alive()
                if time.monotonic() - asked > 3.0:
                    started, asked = start.call_async(Trigger.Request()), time.monotonic()
                if time.monotonic() > deadline:
                    raise NodeStartError("the driver never answered ~/start")
            answer = started.result() if started.done() else None
            if answer is not None and not answer.success and not answer.message.startswith("already"):
                raise NodeStartError(f"the driver refused to start: {answer.message}")
            progress = Progress(label or "run", n_samples, 1.0 / load_rig().sampling.rate_hz)

            def act() -> None:
                # An action is due once its sensor sample has been seen (the loop may run ahead)
                # and its node's parameter services can answer (later ones wait behind it). Every
                # client is polled each time, so its discovery wait runs from the graph's start.
                ready = {name: c.ready() for name, c in clients.items()}
                while pending and pending[0][0] in positions and ready[pending[0][1]]:
                    at, name, values = pending.pop(0)
                    future = clients[name].client.set_parameters_atomically(
                        [Parameter(k, value=v) for k, v in values.items()])
                    in_flight.append((at, name, values, future))
                for item in list(in_flight):
                    if item[3].done():
                        in_flight.remove(item)
                        res = item[3].result()
                        action_results.append((item[0], item[1], item[2], bool(res and res.result.successful),
                                               res.result.reason if res else "no answer"))

            while len(currents) < n_samples or len(positions) < n_samples:
                executor.spin_once(timeout_sec=0.05)
                act()
                progress.report(len(positions))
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
            # With an add-on, its last correction (c_{n-1}) too: it may arrive after the last command.
            last_progress, seen = time.monotonic(), -1
            while (len(currents) < n_samples or len(positions) < n_samples
                   or (addon is not None and n_samples > 1 and n_samples - 1 not in corrs)):
                executor.spin_once(timeout_sec=0.05)
                progress = len(currents) + len(positions) + len(corrs)
                if progress != seen:
                    last_progress, seen = time.monotonic(), progress
                elif time.monotonic() - last_progress > 5.0:
                    break
            end = time.monotonic() + 2.0
            while in_flight and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
                act()
        # Every node sends a final report with its publication counts as it exits.
        names = [NODE_NAMES[n.executable] for n in graph.nodes]
        end = time.monotonic() + 5.0
        while any(name not in finals for name in names) and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)

    ks = np.arange(n_samples)
    # The add-on answers sample k with c_{k+1}: corrections exist for samples 1 .. n-1 (and n).
    missing = [k for k in ks if k not in positions or k not in currents]
    lost = len(missing) + (sum(1 for k in ks[1:] if k not in corrs) if addon is not None else 0)
    if missing and not allow_lost:
        raise NodeStartError(f"{len(missing)} samples missing on the graph, first {missing[:5]}")
    present = [k for k in ks if k in positions and k in currents]
    t = np.array([received_at[k] for k in present])
    rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else float("nan")
    def held(values: dict[int, np.ndarray]) -> np.ndarray:
        samples = sorted(values)
        return held_values(samples, [values[k] for k in samples] or np.zeros((0, 4)), n_samples)
    last_mode = [""]

    def mode_at(k: int) -> str:
        last_mode[0] = modes.get(int(k), last_mode[0])
        return last_mode[0]

    zeros4 = np.zeros(4)
    published = None
    if record is not None:
        missing_reports = [name for name in names if name not in finals]
        if missing_reports:
            raise NodeStartError(f"no final report (publication counts) from {', '.join(missing_reports)}")
        published = publication_totals(finals, RECORDER_NODE)
        if reference:
            published["/amb/reference"] = published.get("/amb/reference", 0) + len(reference)
    return GraphRun(ks, np.array([positions.get(k, zeros4) for k in ks]),
                    np.array([currents.get(k, zeros4) for k in ks]),
                    np.array([tip.get(k, np.zeros(2)) for k in ks]), np.array([spin.get(k, 0.0) for k in ks]),
                    touchdown[0], rate, held(refs), held(corrs), [mode_at(k) for k in ks], faults,
                    switches, lost, duplicated[0], action_results, bag=record, published=published,
                    final_reports=finals)


PROGRESS_S = 10.0    # wall time between progress lines of a long run
RECORDER_NODE = "amb_bag_recorder"
# Node names of the executables run_on_graph starts (hardware_id of their diagnostics).
NODE_NAMES = {"amb_driver_node": "amb_driver", "amb_stabilizer_node": "amb_stabilizer", "amb_addon_node": "amb_addon",
              "amb_reference_node": "amb_reference", "fault_monitor_node": "amb_fault_monitor",
              "amb_bag_recorder_node": RECORDER_NODE, "ident_recorder_node": "amb_ident_recorder"}


class Progress:
    """Progress of a long run on stderr, in simulated and wall time, every ``PROGRESS_S``."""

    def __init__(self, label: str, n_samples: int, Ts: float) -> None:
        self.label, self.n, self.Ts = label, n_samples, Ts
        self.start = self.last = time.monotonic()

    def report(self, done: int) -> None:
        now = time.monotonic()
        if now - self.last >= PROGRESS_S:
            self.last = now
            print(f"[experiment] {self.label}: {done * self.Ts:.2f} of {self.n * self.Ts:.2f} s simulated "
                  f"({100.0 * done / self.n:.0f} %), {now - self.start:.0f} s wall", file=sys.stderr, flush=True)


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


@dataclass
class ScenarioRun:
    """What ``run_scenario`` returns: the JSON result, each run's GraphRun and the files used."""

    result: dict
    graphs: dict[str, GraphRun]
    controller: Path
    addon_file: Path | None


def scenario_files(scenario: Scenario, controller: Path | None = None,
                   addon_file: Path | None = None) -> tuple[Path, Path | None]:
    """The controller and add-on files of a scenario (designed if they are the defaults and missing)."""
    if controller is not None:
        return controller, addon_file or (Path(scenario.addon_file) if scenario.addon_file else None)
    if scenario.controller == "commissioning":
        return ensure_controller(default_controller_file()), Path(scenario.addon_file) if scenario.addon_file else None
    if scenario.controller == "addon_pair":
        pair = default_addon_pair()
        return pair[0], addon_file or (Path(scenario.addon_file) if scenario.addon_file else pair[1])
    return Path(scenario.controller), addon_file or (Path(scenario.addon_file) if scenario.addon_file else None)


def excitation_parameters(run: Run, rate_hz: float, root: Path, files: "ScenarioFiles") -> dict:
    """The identification recorder's parameters for a run's ``excitation``: from ``at_s`` for
    ``duration_s``, its experiment bag in ``root``/<run name> (for ``identify bag``)."""
    e = run.excitation
    return {**files.fill(e.parameters), "start_sample": int(round(e.at_s * rate_hz)), "duration_s": e.duration_s,
            "sample_time_s": 1.0 / rate_hz, "experiment_name": e.parameters.get("experiment_name", run.name),
            "bag_path": str(root.joinpath(*run.name.split("/")))}


def run_bag_path(record: Path, run_name: str) -> Path:
    """A run's bag directory inside the scenario's record directory: its name's parts as folders."""
    return record.joinpath(*run_name.split("/"))


class ScenarioFiles:
    """The files a scenario's ``{placeholder}`` strings name; the second LQGi designed on first use."""

    def __init__(self, controller: Path, addon_file: Path | None, second: Path | None = None) -> None:
        self.controller, self.addon_file, self.second = controller, addon_file, second

    def value(self, name: str) -> str:
        if name == "controller":
            return str(self.controller)
        if name == "addon_file":
            if self.addon_file is None:
                raise UsageError("{addon_file}: the scenario has no add-on file (addon_file, or --addon)")
            return str(self.addon_file)
        if self.second is None:
            self.second = second_controller(self.controller)
        return str(self.second)

    def fill(self, values: dict) -> dict:
        """``values`` with every ``{controller}``, ``{addon_file}``, ``{second_controller}`` replaced."""
        def one(v):
            if isinstance(v, list):
                return [one(x) for x in v]
            if not isinstance(v, str) or "{" not in v:
                return v
            for name in PLACEHOLDERS:
                if "{" + name + "}" in v:
                    v = v.replace("{" + name + "}", self.value(name))
            return v
        return {k: one(v) for k, v in values.items()}


def timeline_outcomes(run: Run, actions: list, results: list, switches: list = ()) -> list[dict]:
    """Each timeline action of ``run`` with what its parameter call did against what was expected.

    A loaded machine can lose a service answer (as the driver's ~/start showed); for the nodes
    that report their switches, the /amb/switch event of the request ("accepted" or "rejected",
    same node, parameters and values) then tells the outcome. Its sample is the last the node had
    processed when the request came: in lockstep, at least the one before the action's (the
    driver publishes sensor sample k only once the loop has answered k - 1).
    """
    from amb_control.nodes.switch_events import SwitchRequest

    left, out = list(results), []
    events = [e for e in switches if e[2] in ("accepted", "rejected")]
    for action, (k, node, values) in zip(run.timeline, actions):
        r = next((r for r in left if r[0] == k and r[1] == node and r[2] == values), None)
        if r is not None:
            left.remove(r)
            outcome, reason = ("accepted" if r[3] else "refused"), r[4]
        else:
            asked = SwitchRequest.of(values, {})   # as the node reports it
            e = next((e for e in events if e[1] == node and e[0] >= k - 1 and tuple(e[3]) == asked.parameters
                      and tuple(e[4]) == asked.new_values), None)
            if e is not None:
                events.remove(e)
            outcome = "no answer" if e is None else "accepted" if e[2] == "accepted" else "refused"
            reason = "" if e is None else f"{e[5]} (from /amb/switch: the service's answer was lost)"
        out.append({"at_s": action.at_s, "sample": k, "node": node, "set": values, "expect": action.expect,
                    "outcome": outcome, "reason": reason, "as_expected": outcome == action.expect})
    return out


def calibrate_monitor(controller: Path, addon_file: Path | None, cal: MonitorCalibration, rig_file: str = "",
                      addon_off: bool = False):
    """The fault monitor's residual threshold for ``controller`` from clean offline runs of table 3's
    four conditions with the add-on in ``cal.mode`` (or off: a second stabilizer runs without it)
    (``amb_control.fault_calibration``, sec. 4.4)."""
    from amb_control.addon_file import load_addon_design
    from amb_control.fault_calibration import Condition, calibrate_threshold
    from amb_control.fault_detection import ResidualDesign, ResidualSettings
    from amb_control.lqgi import load_controller_checked

    if addon_file is None and not addon_off:
        raise UsageError("monitor_calibration: needs the add-on file its calibration runs use (addon_file, or --addon)")
    rig = load_rig(rig_file or None)
    cf = load_controller_checked(controller, expected_Ts=rig.Ts)
    print(f"[experiment] calibrating the residual threshold of {controller}: {cal.duration_s:g} s per condition, "
          f"seed {cal.seed}, add-on {'off' if addon_off else cal.mode}", file=sys.stderr, flush=True)
    return calibrate_threshold(rig, str(controller), ResidualDesign.from_controller_file(cf), ResidualSettings(),
                               [Condition(label, spin, orb) for label, spin, orb in table3_conditions()],
                               duration_s=cal.duration_s, seed=cal.seed, margin=cal.margin,
                               addon=None if addon_off else load_addon_design(addon_file, expected_Ts=rig.Ts),
                               mode=None if addon_off else cal.mode)


def calibrate_thresholds(scenario: Scenario, runs: list[Run], files: ScenarioFiles, out: Path):
    """The monitor's threshold for the scenario's controller (with the add-on in the calibration's
    mode) and for every other controller file its runs swap the stabilizer to (add-on off: the
    stabilizer refuses a swap while an add-on runs), written to ``out`` as the monitor's
    ``residual_thresholds_file``; returns the first controller's calibration and the table. A file
    no controller can be loaded from (a swap the stabilizer must refuse) is left out, saying why."""
    from amb_control.errors import AmbControlError
    from amb_control.lqgi import file_sha256
    from amb_control.residual_thresholds import ControllerThreshold, ResidualThresholds, save_residual_thresholds
    from amb_ident.errors import ModelFileError

    others = dict.fromkeys(files.fill(a.values)["controller_file"] for r in runs for a in r.timeline
                           if a.node == "amb_stabilizer" and "controller_file" in a.values)
    others.pop(str(files.controller), None)
    table, calibrations = ResidualThresholds(), []
    for path in (str(files.controller), *others):
        try:
            cal = calibrate_monitor(Path(path), files.addon_file, scenario.monitor_calibration, scenario.rig,
                                    addon_off=bool(calibrations))
        except (AmbControlError, ModelFileError, OSError) as err:
            if not calibrations:
                raise
            print(f"[experiment] no residual threshold for {path}: {err}", file=sys.stderr, flush=True)
            continue
        print(f"[experiment] residual threshold of {path}: {cal.threshold_m * 1e6:.3f} um", file=sys.stderr, flush=True)
        table = table.with_entry(ControllerThreshold(file_sha256(path), cal.threshold_m, path, cal.margin, cal.peaks_m))
        calibrations.append(cal)
    save_residual_thresholds(out, table)
    return calibrations[0], table


def run_scenario(scenario: Scenario, record: Path | None = None, overrides: dict | None = None,
                 controller: Path | None = None, addon_file: Path | None = None,
                 second_controller_file: Path | None = None) -> ScenarioRun:
    """Run every run of ``scenario`` on its own graph, recorded into ``record``/<run name> if given.

    ``overrides`` replace run fields (``settle_s``, ``duration_s``, ``seed``, ``spin_hz``) in every
    run. Returns the metrics per run (``runs``) and nested by the run names' parts (one key per
    metric), ``timeline`` (each run's actions with their outcome against ``expect``) and
    ``unexpected_actions``, the calibration when the scenario has one, and, when recorded, ``bag``
    (the record directory), ``bags`` and ``published`` (messages per topic over every run, from the
    nodes' own counters)."""
    import dataclasses

    if scenario.identification is not None:
        raise UsageError(f"scenario {scenario.name}: an identification scenario; run it with "
                         "`experiment run` or `identify run|whirl --scenario`")
    controller, addon_file = scenario_files(scenario, controller, addon_file)
    files = ScenarioFiles(controller, addon_file, second_controller_file)
    runs = [dataclasses.replace(r, **{k: v for k, v in (overrides or {}).items() if v is not None})
            for r in scenario.runs]
    if any(r.addon is not None and "design_file" not in r.addon for r in runs) and addon_file is None:
        raise UsageError(f"scenario {scenario.name}: a run has an add-on but no add-on file is given "
                         "(addon_file in the scenario, or --addon)")
    if record is not None:
        taken = [run_bag_path(record, r.name) for r in runs if run_bag_path(record, r.name).exists()]
        if taken:
            raise UsageError(f"--record {record}: {taken[0]} exists already; record into a new directory")
        record.mkdir(parents=True, exist_ok=True)
        if scenario.source is not None:
            (record / "scenario.yaml").write_text(scenario.source.read_text())
    rate_hz = load_rig(scenario.rig or None).sampling.rate_hz
    calibration = thresholds = scratch_thresholds = None
    if scenario.monitor_calibration is not None and any(
            r.monitor is not None and "residual_threshold_m" not in r.monitor for r in runs):
        # (kept with the bags when recorded; else in a directory removed with this object)
        if record is None:
            scratch_thresholds = tempfile.TemporaryDirectory(prefix="amb_thresholds_")
        thresholds_file = Path(scratch_thresholds.name if record is None else record) / "residual_thresholds.yaml"
        calibration, thresholds = calibrate_thresholds(scenario, runs, files, thresholds_file)
    per_run: dict[str, dict] = {}
    timeline: dict[str, list[dict]] = {}
    graphs: dict[str, GraphRun] = {}
    bags: dict[str, str] = {}
    published: dict[str, int] = {}
    started = time.monotonic()
    for i, run in enumerate(runs):
        settle = int(round(run.settle_s * rate_hz))
        n = settle + int(round(run.duration_s * rate_hz))
        addon = ({"design_file": str(addon_file), **files.fill(run.addon)} if run.addon is not None else None)
        monitor = None if run.monitor is None else {
            **({"residual_threshold_m": calibration.threshold_m, "residual_thresholds_file": str(thresholds_file)}
               if calibration is not None else {}),
            **files.fill(run.monitor)}
        orb = None
        if run.orbit is not None:
            o = run.orbit
            orb = {**orbit(o["frequency_hz"], run.spin_hz, o.get("shape", "circle"), o.get("motion", "rotational"),
                           o.get("amplitude_um", CIRCLE_UM), o.get("oval_ratio", 0.5)),
                   **{k: o[k] for k in ("phase_deg", "ramp_s") if k in o}}
        actions = [(int(round(a.at_s * rate_hz)), a.node, files.fill(a.values)) for a in run.timeline]
        references = {int(round(at * rate_hz)): np.array(pos) for at, pos in run.references}
        description = {"scenario": scenario.name, "run": run.name, "sample_time_s": 1.0 / rate_hz,
                       "n_samples": n, "settle_samples": settle, "metrics": list(scenario.metrics),
                       "spin_hz": run.spin_hz, "labels": run.labels, "controller_file": str(controller),
                       "addon_file": str(addon_file) if addon_file else "",
                       "fault": run.fault or {}, "monitor": monitor or {},
                       "excitation": ({"at_s": run.excitation.at_s, "duration_s": run.excitation.duration_s,
                                       **run.excitation.parameters} if run.excitation else {}),
                       "timeline": [{"at_s": a.at_s, "sample": k, "node": node, "set": values, "expect": a.expect}
                                    for a, (k, node, values) in zip(run.timeline, actions)]}
        bag = run_bag_path(record, run.name) if record is not None else None
        # An excitation's experiment bag goes beside the run's bags, or into a scratch directory
        # removed after the run when nothing is recorded.
        scratch = Path(tempfile.mkdtemp(prefix="amb_excitation_")) if run.excitation and record is None else None
        excitation = None if run.excitation is None else \
            excitation_parameters(run, rate_hz, scratch or record / "excitation", files)
        label = f"{scenario.name} {run.name} ({i + 1}/{len(runs)})"
        print(f"[experiment] {label}: {n / rate_hz:g} s simulated" + (f", recording into {bag}" if bag else ""),
              file=sys.stderr, flush=True)
        try:
            graph = run_on_graph(controller, n, spin_hz=run.spin_hz, seed=run.seed, reference=references or None,
                                 addon=addon, orbit=orb, monitor=monitor, actions=actions,
                                 driver_parameters={**({"rig_file": scenario.rig} if scenario.rig else {}),
                                                    **files.fill(run.driver_parameters(rate_hz))},
                                 stabilizer_parameters=files.fill(run.stabilizer), record=bag,
                                 description=description, record_topics=scenario.topics, label=label,
                                 excitation=excitation)
        finally:
            if scratch is not None:
                shutil.rmtree(scratch, ignore_errors=True)
        per_run[run.name] = compute_metrics(graph.arrays(1.0 / rate_hz), scenario.metrics, settle)
        graphs[run.name] = graph
        if run.timeline:
            timeline[run.name] = timeline_outcomes(run, actions, graph.action_results or [], graph.switches or [])
            for o in timeline[run.name]:
                if not o["as_expected"]:
                    print(f"[experiment] {run.name}: {o['node']} {o['outcome']} {o['set']} at {o['at_s']:g} s "
                          f"(expected {o['expect']}): {o['reason']}", file=sys.stderr)
        if graph.touchdown:
            print(f"[experiment] {run.name}: the rotor touched down", file=sys.stderr)
        if "rms_um" in per_run[run.name]:
            _log_condition(run.name, "", per_run[run.name]["rms_um"], graph.steps_per_s)
        if bag is not None:
            bags[run.name] = str(bag)
            for topic, count in (graph.published or {}).items():
                published[topic] = published.get(topic, 0) + count
    if scratch_thresholds is not None:
        scratch_thresholds.cleanup()
    print(f"[experiment] {scenario.name}: {len(runs)} run(s) in {time.monotonic() - started:.0f} s wall",
          file=sys.stderr, flush=True)
    result = {"scenario": scenario.name, "runs": per_run, **nest_by_run(per_run),
              "timeline": timeline,
              "unexpected_actions": sum(not o["as_expected"] for t in timeline.values() for o in t),
              "controller_file": str(controller), "addon_file": str(addon_file) if addon_file else ""}
    if files.second is not None:
        result["second_controller_file"] = str(files.second)
    if calibration is not None:
        result["monitor_calibration"] = {"threshold_m": calibration.threshold_m, "peaks_m": calibration.peaks_m,
                                         "margin": calibration.margin, "duration_s": calibration.duration_s,
                                         "seed": calibration.seed, "mode": scenario.monitor_calibration.mode,
                                         # per controller file: what the monitor follows the swaps with
                                         "thresholds": {e.controller_file: e.threshold_m for e in thresholds.entries},
                                         **({"thresholds_file": str(thresholds_file)} if record is not None else {})}
    if record is not None:
        result.update(bag=str(record), bags=bags, published=published)
        (record / "metrics.json").write_text(json.dumps(result, indent=2))
    return ScenarioRun(result, graphs, controller, addon_file)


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

CIRCLE_UM = 7.5  # sec. 3.4.1: a 200 Hz circle of 7.5 um amplitude on the front axes


def orbit(frequency_hz: float, spin_hz: float, shape: str = "circle", motion: str = "rotational",
          amplitude_um: float = CIRCLE_UM, oval_ratio: float = 0.5) -> dict:
    """Parameters of ``amb_reference``: synchronized to the encoder when spinning, to time otherwise."""
    return {"shape": shape, "frequency_hz": float(frequency_hz), "amplitude_m": amplitude_um / 1e6,
            "motion": motion, "sync": "encoder" if spin_hz > 0 else "time", "oval_ratio": oval_ratio}


# The add-on experiments' default pair. Add-ons must be robust against W_r (eq. 3.8) to go live, and
# no add-on is against the commissioning model's W_r (it covers the gyroscopic change up to 350 Hz
# and exceeds 1 at the harmonics); so, as after an identification at standstill, their LQGi and
# add-ons come from the rig reduced to 32 states with W_r bounding its error at 0 Hz.
ADDON_MODEL_ARGS = ["--order", "32", "--bound-speeds", "0"]
# The second stabilizer of `experiment swap`: the same model, a stiffer position weight.
SECOND_LQGI_PARAMS = {"position_weight": 0.05}


def _run_tool(cmd: list[str]) -> None:
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise NodeStartError(f"{' '.join(cmd)} failed:\n{done.stdout}\n{done.stderr}")


def default_addon_pair(log=sys.stderr) -> tuple[Path, Path]:
    """``results/lqgi_addon_rig.npz`` and ``results/addon_rig.npz``, designed if missing."""
    root = default_controller_file().parent
    model, controller, addon = root / "model_addon_rig.npz", root / "lqgi_addon_rig.npz", root / "addon_rig.npz"
    design = str(executable_path("amb_control", "design"))
    if not controller.is_file():
        root.mkdir(parents=True, exist_ok=True)
        print(f"[experiment] designing the add-on experiments' LQGi at {controller}", file=log)
        _run_tool([design, "reduce-rig", "--out", str(model), *ADDON_MODEL_ARGS])
        _run_tool([design, "lqgi", "--model", str(model), "--out", str(controller)])
        addon.unlink(missing_ok=True)
    return controller, ensure_addon(addon, controller, log)


def design_model_of(controller: Path, what: str) -> str:
    """The model file ``controller`` was designed from (its provenance), to design ``what`` from."""
    from amb_control.lqgi import load_controller_checked

    model = load_controller_checked(controller).metadata.get("provenance", {}).get("model_file")
    if not model or not Path(model).is_file():
        raise NodeStartError(f"{controller}: its model file {model!r} is not there to design {what} from")
    return model


def second_controller(controller: Path, log=sys.stderr) -> Path:
    """A second LQGi for the same model as ``controller`` (``SECOND_LQGI_PARAMS``), designed if missing."""
    import yaml

    out = controller.with_name(controller.stem + "_b.npz")
    if out.is_file() and out.stat().st_mtime >= controller.stat().st_mtime:
        return out
    model = design_model_of(controller, "a second LQGi")
    params = out.with_suffix(".yaml")
    params.write_text(yaml.safe_dump({"lqgi": SECOND_LQGI_PARAMS}))
    print(f"[experiment] designing a second LQGi at {out} ({SECOND_LQGI_PARAMS})", file=log)
    _run_tool([str(executable_path("amb_control", "design")), "lqgi", "--model", model, "--params", str(params),
               "--out", str(out)])
    return out


def ensure_addon(path: Path, controller: Path, log=sys.stderr) -> Path:
    """Design the add-on file (all three internal models) for ``controller`` if ``path`` does not exist yet."""
    if path.is_file():
        return path
    model = design_model_of(controller, "an add-on")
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
        _run_tool(cmd)
    for tmp in (first, second):
        tmp.unlink(missing_ok=True)
    return path


def _log_condition(label: str, controller: str, rms: dict, steps_per_s: float) -> None:
    print(f"[experiment] {label:<14} {controller:<11} " + "  ".join(f"{a} {v:5.2f}" for a, v in rms.items())
          + f" um  ({steps_per_s:.0f} steps/s)", file=sys.stderr, flush=True)


def table3_conditions() -> list[tuple[str, float, dict | None]]:
    """Sec. 3.4.1's four conditions: (label, spin Hz, ``amb_reference`` parameters or None)."""
    return [("levitate", 0.0, None), ("track", 0.0, orbit(200.0, 0.0)),
            ("spin", 200.0, None), ("spin_track", 200.0, orbit(200.0, 200.0))]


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
    except UsageError as err:
        print(err.report("experiment"), file=sys.stderr)
        return 2
    except ScenarioError as err:
        print(f"experiment: {err}", file=sys.stderr)
        return 2
    except NodeStartError as err:
        print(f"experiment: {err}", file=sys.stderr)
        return 1
    return 2


if __name__ == "__main__":
    sys.exit(main())
