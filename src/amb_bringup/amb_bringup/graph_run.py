"""The AMB graph in lockstep, run from this process: driver and stabilizer, with the add-on, the
orbit reference, the fault monitor, the identification recorder and the bag recorder as asked, and
every sample they publish collected into a ``GraphRun`` (the experiments' and the demo's runs).

The process side is the framework's ``ExperimentRunner`` (start, timeline, final reports); this
module says which nodes run with which parameters and what is heard from them."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from amb_driver.framework.node_processes import NodeGraph, NodeStartError
from amb_driver.framework.sample_inputs import held as held_values
from amb_driver.framework.timeline import ParameterAction
from amb_driver.rig import load_rig
from amb_bringup.graph import amb_graph
from amb_bringup.run_metrics import ESTIMATES_TOPIC, FaultEvent, RunArrays, SwitchEvent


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
    encoder_angle: np.ndarray | None = None # rad, (n,)
    tip_force: np.ndarray | None = None     # N, (n, 2): the load cell's (the cut's force)
    housing_accel: np.ndarray | None = None # m/s^2, (n, 2): the housing accelerometer's (V, W)
    estimates: dict | None = None           # sample -> the add-on's estimates after it (/amb/addon/estimates)

    def arrays(self, Ts: float) -> RunArrays:
        """What the run saw as ``run_metrics`` arrays, events included: the same figures the
        ``report`` tool computes from the run's bag."""
        return RunArrays(self.samples, self.positions, self.currents, self.references, self.corrections, self.tip,
                         self.spin_hz, Ts, touchdown=self.touchdown,
                         switches=tuple(SwitchEvent(int(k), node, event, tuple(params), tuple(values), reason, active)
                                        for k, node, event, params, values, reason, active in self.switches or []),
                         faults=tuple(FaultEvent(int(k), int(level), code, source, detail, frequency)
                                      for k, level, code, source, detail, frequency in self.faults or []),
                         encoder_angle=self.encoder_angle, tip_force=self.tip_force,
                         housing_accel=self.housing_accel, estimates=dict(self.estimates or {}))

    def errors(self) -> np.ndarray:
        """Tracking error r - y, m."""
        return (0.0 if self.references is None else self.references) - self.positions




PROGRESS_S = 10.0    # wall time between progress lines of a long run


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


class GraphSamples:
    """What the runner hears of one run, by sample index: the per-sample topics taken raw and
    unpacked (``wire.py``; this process hears every message of the loop, and rosidl objects would
    make it the slowest process on the machine), and the fault and switch events."""

    def __init__(self, logger) -> None:
        # The codec once, here: the callbacks below run for every message of the loop.
        from amb_driver.framework import wire

        self.wire = wire
        self.logger = logger
        self.positions: dict[int, np.ndarray] = {}
        self.currents: dict[int, np.ndarray] = {}
        self.tip: dict[int, np.ndarray] = {}
        self.angle: dict[int, float] = {}
        self.tip_force: dict[int, tuple] = {}
        self.housing: dict[int, tuple] = {}
        self.spin: dict[int, float] = {}
        self.received_at: dict[int, float] = {}
        self.refs: dict[int, np.ndarray] = {}
        self.corrs: dict[int, np.ndarray] = {}
        self.modes: dict[int, str] = {}
        self.faults: list[tuple] = []
        self.switches: list[tuple] = []
        self.estimates: dict[int, tuple[float, ...]] = {}
        self.duplicated = 0
        self.touchdown = False

    def _decoded(self, decode, raw: bytes, type_name: str):
        return self.wire.decode_or_report(decode, raw, type_name, self.logger)  # logged and skipped if malformed

    def on_sensors(self, raw: bytes) -> None:
        m = self._decoded(self.wire.unpack_sensor_sample, raw, "BearingSensors")
        if m is None:
            return
        self.duplicated += m.sample in self.positions
        self.positions[m.sample] = np.array(m.positions)
        self.tip[m.sample] = np.array(m.tip)
        self.angle[m.sample] = m.encoder_angle
        self.tip_force[m.sample] = m.tip_force
        self.housing[m.sample] = m.housing_accel
        self.spin[m.sample] = m.spin_hz
        self.received_at[m.sample] = time.monotonic()
        self.touchdown |= m.touchdown

    def on_currents(self, raw: bytes) -> None:
        m = self._decoded(self.wire.unpack_currents, raw, "CoilCurrents")
        if m is not None:
            self.duplicated += m[0] in self.currents
            self.currents[m[0]] = np.array(m[1])

    def on_reference(self, raw: bytes) -> None:
        m = self._decoded(self.wire.unpack_reference, raw, "PositionReference")
        if m is not None:
            self.refs[m[0]] = np.array(m[1])

    def on_correction(self, raw: bytes) -> None:
        m = self._decoded(self.wire.unpack_correction, raw, "ReferenceCorrection")
        if m is not None:
            self.duplicated += m[0] in self.corrs
            self.corrs[m[0]] = np.array(m[1])
            self.modes[m[0]] = m[2]

    def on_fault(self, m) -> None:
        self.faults.append((int(m.sample), int(m.level), m.code, m.source, m.detail, float(m.frequency_hz)))

    def on_switch(self, m) -> None:
        self.switches.append((int(m.sample), m.node, m.event, list(m.parameters), list(m.new_values), m.reason,
                              m.active))

    def on_estimates(self, m) -> None:
        self.estimates[int(m.data[0])] = tuple(float(x) for x in m.data[1:])

    def held(self, values: dict[int, np.ndarray], n: int) -> np.ndarray:
        samples = sorted(values)
        return held_values(samples, [values[k] for k in samples] or np.zeros((0, 4)), n)

    def mode_per_sample(self, n: int) -> list[str]:
        """The add-on mode that computed c_k, per sample, held from the last correction heard."""
        out, last = [], ""
        for k in range(n):
            last = self.modes.get(k, last)
            out.append(last)
        return out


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
    parameter changes the runner makes through the node's parameter service (atomically), as an
    operator with ``ros2 param set`` would, but exactly at that sample: the driver holds it until
    they are answered (``amb_driver.framework.timeline``), so the same seed gives the same run.

    ``record`` adds the bag recorder (``amb_bag_recorder``) writing every topic of the run into
    that bag directory (``record_topics``, default the recorder's: /amb/*, /clock, /diagnostics,
    /rosout), with ``description`` as its ``amb.run`` entry; it starts first and stops
    last, and ``published`` collects the nodes' own publication counts from their final reports.
    ``label`` names the run in the progress lines (every ``PROGRESS_S`` of wall time).
    ``excitation`` (parameters of amb_ident's ``amb_ident_recorder``, with ``start_sample``,
    ``duration_s`` and ``bag_path``) adds the identification recorder, which excites the reference
    on /amb/excitation from that sample on (sec. 2.3) and records its experiment bag; the stabilizer
    then waits for the excitation of every sample (``excitation_lockstep``)."""
    from amb_msgs.msg import (BearingSensors, CoilCurrents, ControllerSwitch, FaultStatus, PositionReference,
                              ReferenceCorrection)

    from amb_driver.framework.diagnostics import publication_totals
    from amb_driver.framework.experiment_runner import ExperimentRunner
    from amb_driver.framework.qos import EVENT_QOS, SAMPLE_QOS

    with ExperimentRunner("amb_experiment", driver="amb_driver", timeout_s=timeout_s) as runner:
        heard = GraphSamples(runner.node.get_logger())
        runner.subscribe(BearingSensors, "/amb/sensors", heard.on_sensors)
        cur_sub = runner.subscribe(CoilCurrents, "/amb/currents", heard.on_currents)
        runner.subscribe(PositionReference, "/amb/reference", heard.on_reference)
        corr_sub = runner.subscribe(ReferenceCorrection, "/amb/addon/correction", heard.on_correction)
        runner.subscribe(FaultStatus, "/amb/fault", heard.on_fault, EVENT_QOS, raw=False)
        runner.subscribe(ControllerSwitch, "/amb/switch", heard.on_switch, EVENT_QOS, raw=False)
        if addon is not None:
            from std_msgs.msg import Float64MultiArray

            runner.subscribe(Float64MultiArray, ESTIMATES_TOPIC, heard.on_estimates, raw=False)
        # Actions land exactly at their sample (amb_driver.framework.timeline). Past the end none is due.
        first_hold = runner.plan([ParameterAction(int(k), name, values) for k, name, values in actions or []
                                  if k < n_samples])
        # The nodes, their parameters and lockstep links: amb_bringup.graph, as in the launch files.
        # This runner reads /amb/sensors too, so the driver waits for it as well (listeners=1).
        definition = amb_graph(controller_file, n_samples=n_samples, spin_hz=spin_hz, seed=seed, addon=addon,
                              orbit=orbit, monitor=monitor, excitation=excitation, record=record,
                              description=description, record_topics=record_topics, listeners=1,
                              wait_for_start=True,
                              driver_parameters={"hold_at_sample": first_hold, **(driver_parameters or {})},
                              # This runner publishes the scheduled references beside an orbit source:
                              # then two nodes may (the stabilizer's reference_source names one).
                              stabilizer_parameters={**({"reference_source": ""} if reference and orbit is not None
                                                        else {}), **(stabilizer_parameters or {})})
        processes = definition.processes()

        def finished_before(k: int) -> bool:
            # Every node has finished sample k - 1: the stabilizer answered it, the add-on sent c_k
            # and the orbit source r_k (they answer sample k - 1 with them).
            return ((k - 1) in heard.currents and (addon is None or k in heard.corrs)
                    and (orbit is None or k in heard.refs))

        if reference:  # only then a publisher: with an orbit source it would be a stranger
            ref_pub = runner.node.create_publisher(PositionReference, "/amb/reference", SAMPLE_QOS)
            for k, value in sorted(reference.items()):
                msg = PositionReference(sample=int(k))
                msg.positions = np.asarray(value, dtype=float)
                ref_pub.publish(msg)
        driver, stabilizer, extra = processes.driver, processes.stabilizer, processes.side
        # Every process starts at once; the driver holds sample 0 until this runner calls its
        # ~/start, once the stabilizer has the references and the runner's links are matched. The
        # recorder stops last, after the driver, after everything else (NodeGraph.stop).
        with NodeGraph(processes.all, log_dir=log_dir, stop_last=definition.stop_last) as graph:
            runner.graph = graph
            if reference:
                runner.wait_for(lambda: ref_pub.get_subscription_count() >= 1,
                                "the stabilizer never subscribed to /amb/reference")
                time.sleep(0.5)  # transient-local history reaches the new subscriber
            # This runner hears the stabilizer and the add-on from their first message on (the
            # command answering sample 0, c_1): their links to it are matched before sample 0.
            runner.wait_for(lambda: cur_sub.get_publisher_count() >= 1
                            and (addon is None or corr_sub.get_publisher_count() >= 1),
                            "the stabilizer or the add-on never came up on /amb/currents, /amb/addon/correction")
            runner.press_start(lambda: bool(heard.positions))
            progress = Progress(label or "run", n_samples, 1.0 / load_rig().sampling.rate_hz)
            while len(heard.currents) < n_samples or len(heard.positions) < n_samples:
                runner.spin()
                runner.act(finished_before)
                progress.report(len(heard.positions))
                if driver.process.poll() is not None:
                    if driver.process.returncode != 0:
                        graph.check_alive()
                    break  # the driver finished its samples; drain what is in flight below
                if not all(n.running() for n in [stabilizer] + extra):
                    graph.check_alive()
                runner.check_time(f"{len(heard.positions)} of {n_samples} samples")
            # Drain the backlog: a loaded machine can leave this process seconds behind the loop.
            # Give up only after 5 s without a new message.
            # With an add-on, its last correction (c_{n-1}) too: it may arrive after the last command.
            last_progress, seen = time.monotonic(), -1
            while (len(heard.currents) < n_samples or len(heard.positions) < n_samples
                   or (addon is not None and n_samples > 1 and n_samples - 1 not in heard.corrs)):
                runner.spin()
                count = len(heard.currents) + len(heard.positions) + len(heard.corrs)
                if count != seen:
                    last_progress, seen = time.monotonic(), count
                elif time.monotonic() - last_progress > 5.0:
                    break
            runner.finish_timeline(finished_before)
        # Every node sends a final report with its publication counts as it exits.
        names = [n.name for n in definition.nodes]
        missing_reports = runner.collect_final_reports(names)
        finals = runner.final_reports
        results = [(r.sample, r.node, dict(r.values), r.successful, r.reason) for r in runner.timeline.results]

    ks = np.arange(n_samples)
    # The add-on answers sample k with c_{k+1}: corrections exist for samples 1 .. n-1 (and n).
    missing = [k for k in ks if k not in heard.positions or k not in heard.currents]
    lost = len(missing) + (sum(1 for k in ks[1:] if k not in heard.corrs) if addon is not None else 0)
    if missing and not allow_lost:
        raise NodeStartError(f"{len(missing)} samples missing on the graph, first {missing[:5]}")
    present = [k for k in ks if k in heard.positions and k in heard.currents]
    t = np.array([heard.received_at[k] for k in present])
    rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else float("nan")
    zeros4 = np.zeros(4)
    published = None
    if record is not None:
        if missing_reports:
            raise NodeStartError(f"no final report (publication counts) from {', '.join(missing_reports)}")
        published = publication_totals(finals, definition.recorder.name)
        if reference:
            published["/amb/reference"] = published.get("/amb/reference", 0) + len(reference)
    return GraphRun(ks, np.array([heard.positions.get(k, zeros4) for k in ks]),
                    np.array([heard.currents.get(k, zeros4) for k in ks]),
                    np.array([heard.tip.get(k, np.zeros(2)) for k in ks]),
                    np.array([heard.spin.get(k, 0.0) for k in ks]), heard.touchdown, rate,
                    heard.held(heard.refs, n_samples), heard.held(heard.corrs, n_samples),
                    heard.mode_per_sample(n_samples), heard.faults, heard.switches, lost, heard.duplicated,
                    results, bag=record, published=published, final_reports=finals,
                    encoder_angle=np.array([heard.angle.get(k, np.nan) for k in ks]),
                    tip_force=np.array([heard.tip_force.get(k, (np.nan, np.nan)) for k in ks]),
                    housing_accel=np.array([heard.housing.get(k, (np.nan, np.nan)) for k in ks]),
                    estimates=dict(sorted(heard.estimates.items())))
