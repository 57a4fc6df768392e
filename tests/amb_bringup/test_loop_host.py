"""The in-process real-time loop (issue #28, ``amb_bringup.loop_host``) on the reference target:
one process hosting ``amb_loop``, ``amb_stabilizer`` and ``amb_addon``, the controllers called in
memory for each sample, the topics published decimated.

The target runs at 100 samples per wall second (rate factor 0.01), so what is asserted is the
loop's function, not its speed (``benchmarks/realtime.py`` measures that)."""

from __future__ import annotations

import numpy as np
import pytest

from test_target_graph import START_S, Target, replayed_currents

pytestmark = [pytest.mark.ros, pytest.mark.slow]

PUBLISH_EVERY = 2


def loop_on(target: Target, controller, addon: dict | None = None, **parameters):
    """The loop's host on ``target`` with the wire's timeouts of a target at 100 samples per wall
    second (the defaults are for 10 kHz) and ``parameters`` of ``amb_loop``."""
    from amb_bringup.graph import loop_host

    return loop_host(controller, addon=addon, target_port=target.port, local_port=target.host_port,
                     loop_parameters={"target.timeout_s": 2.0, "target.late_after_s": 1.0, **parameters})


def positions_heard(probe) -> dict[int, np.ndarray]:
    """The probe's view of /amb/sensors: the positions by sample, filled as it spins."""
    from amb_driver.framework.qos import MONITOR_QOS
    from amb_msgs.msg import BearingSensors

    sensors: dict[int, np.ndarray] = {}
    probe.node.create_subscription(BearingSensors, "/amb/sensors",
                                   lambda m: sensors.__setitem__(m.sample, np.array(m.positions)), MONITOR_QOS)
    return sensors


def test_the_loop_levitates_with_the_repetitive_addon_publishes_decimated_and_its_nodes_take_parameters(
        addon_file, tmp_path):
    """The hosted repetitive add-on pairs with the hosted stabilizer and runs; every second sample
    is published (sensors k, the command answering k with the stabilizer's name as its source, the
    correction for k + 1), in order and without a gap; the rotor stays within 20 um of the centre
    (a levitated rig here is within a few um; the backup clearance is 225 um). ``amb_addon`` refuses
    an unknown mode naming the parameter and the choices, then switches off at a sample boundary:
    the corrections say so from then on, and the rotor stays levitated. Then ``amb_stabilizer``
    takes a new controller (the same design, 20 samples of shadowing) from the loop's process: its
    ``applied`` event names the first sample the new one answers, after the ``accepted`` one, and
    the rotor stays levitated through the takeover."""
    from amb_driver.framework.node_processes import NodeGraph
    from graph_probe import GraphProbe
    from amb_msgs.msg import CoilCurrents, ControllerSwitch, ReferenceCorrection
    from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS

    target = Target(tmp_path / "logs", "--start-on-answer")
    controller, design = addon_file["controller"], addon_file["path"].with_name("addon_repetitive.npz")
    loop = loop_on(target, controller, {"mode": "repetitive", "design_file": str(design)},
                   publish_every=PUBLISH_EVERY).process()
    probe = GraphProbe("test_loop_probe")
    sensors = positions_heard(probe)
    sources: dict[int, str] = {}
    corrections: dict[int, str] = {}
    probe.node.create_subscription(CoilCurrents, "/amb/currents",
                                   lambda m: sources.__setitem__(m.sample, m.source), MONITOR_QOS)
    probe.node.create_subscription(ReferenceCorrection, "/amb/addon/correction",
                                   lambda m: corrections.__setitem__(m.sample, m.controller), MONITOR_QOS)
    swaps: list[ControllerSwitch] = []
    probe.node.create_subscription(ControllerSwitch, "/amb/switch",
                                   lambda m: swaps.append(m) if m.node == "amb_stabilizer" else None, EVENT_QOS)
    try:
        with NodeGraph([loop], log_dir=tmp_path / "logs") as graph:
            assert probe.spin_until(lambda: len(sensors) >= 150, START_S), loop.log_text()
            bad = probe.set_parameters("/amb_addon", {"mode": "bogus"})
            assert not bad[0].successful and "mode" in bad[0].reason, bad[0].reason
            switched_after = max(sensors)
            good = probe.set_parameters("/amb_addon", {"mode": "off"})
            assert good[0].successful, good[0].reason
            assert probe.spin_until(lambda: max(sensors) >= switched_after + 100, START_S), loop.log_text()
            swap = probe.set_parameters("/amb_stabilizer", {"shadow_samples": 20, "controller_file": str(controller)})
            assert swap[0].successful, swap[0].reason
            assert probe.spin_until(lambda: any(m.event == "applied" for m in swaps), START_S), loop.log_text()
            applied_at = next(m.sample for m in swaps if m.event == "applied")
            assert probe.spin_until(lambda: max(sensors) >= applied_at + 100, START_S), loop.log_text()
            graph.check_alive()
            log = loop.log_text()
    finally:
        target.stop()
        probe.close()
    assert "real-time loop on I/O target at 127.0.0.1" in log and "paired with amb_stabilizer" in log, log
    ks = sorted(sensors)
    assert all(k % PUBLISH_EVERY == 0 for k in ks)
    # In order and without a gap from the first sample heard (a reliable topic; the probe matched late).
    assert ks == list(range(ks[0], ks[-1] + 1, PUBLISH_EVERY))
    x = np.array([sensors[k] for k in ks])
    assert np.abs(x).max() < 20e-6, np.abs(x).max()
    assert {sources[k] for k in ks if k in sources} == {"/amb_stabilizer"}
    # Up to where every topic was heard: the host publishes each batch of samples on the three
    # topics in turn, so when the probe stops the last batch can be cut at different samples.
    last = min(ks[-1], max(corrections) - 1)
    assert set(corrections) >= {k + 1 for k in ks if k < last} - {ks[0] + 1}
    modes = [corrections[k + 1] for k in ks if k + 1 in corrections]
    assert modes[0] == "repetitive" and modes[-1] == "off"
    first_off = modes.index("off")
    assert set(modes[first_off:]) == {"off"}  # one switch, at a sample boundary
    accepted = next(m.sample for m in swaps if m.event == "accepted")
    # The loop takes the request at its next sample and shadows for 20: the takeover comes 20
    # samples after it at the soonest (the request travels to the loop's process meanwhile).
    assert applied_at >= accepted + 20, (accepted, applied_at)
    assert max(sensors) >= applied_at + 100


def test_a_run_of_the_loop_recorded_in_full_replays_like_a_simulated_one(controller_file, tmp_path):
    """With ``publish_every`` 1 the loop's topics hold every sample: the bag recorder, which the
    loop waits for before it starts, writes samples 0..n once and in order, and replayed in
    lockstep into a fresh stabilizer (the graph's replay) they give the recorded currents to
    round-off (1e-12 A), as a run of the graph on the target does (``test_target_graph``)."""
    from amb_bringup.graph import GraphNode
    from amb_driver.framework.bags import read_samples
    from amb_driver.framework.node_processes import NodeGraph
    from amb_driver.framework.qos import MONITOR_QOS
    from amb_msgs.msg import BearingSensors
    from graph_probe import GraphProbe

    target = Target(tmp_path / "logs", "--start-on-answer")
    bag = tmp_path / "loop_run"
    loop = loop_on(target, controller_file, publish_every=1, wait_for_subscribers=2)
    recorder = GraphNode("amb_driver", "amb_bag_recorder_node", "amb_bag_recorder", {
        "bag_path": str(bag), "description": "{}", "use_sim_time": False})
    probe = GraphProbe("test_loop_record_probe")
    heard: list[int] = []
    probe.node.create_subscription(BearingSensors, "/amb/sensors", lambda m: heard.append(m.sample), MONITOR_QOS)
    try:
        processes = [recorder.process(), loop.process()]
        with NodeGraph(processes, log_dir=tmp_path / "logs", stop_last=1) as graph:
            assert probe.spin_until(lambda: len(heard) >= 400, START_S), processes[1].log_text()
            graph.check_alive()
    finally:
        target.stop()
        probe.close()
    got = read_samples(bag, "/amb/sensors", ("positions",))
    n = len(got["positions"])
    assert n >= 400 and not got["missing"] and not got["duplicates"], (n, got["missing"], got["duplicates"])
    recorded = read_samples(bag, "/amb/currents", ("currents",), expected=(0, n - 1))
    assert not recorded["missing"], recorded["missing"]

    again = replayed_currents(controller_file, bag, n, tmp_path / "replay_logs", "test_loop_replay_probe")
    assert sorted(again)[:n] == list(range(n))
    assert np.max(np.abs(np.array([again[k] for k in range(n)]) - recorded["currents"])) <= 1e-12


def test_the_hosted_adaptive_internal_model_reports_its_estimates(addon_file, adaptive_im_file, tmp_path):
    """The live add-on runs in the loop's process; its estimates come back with the loop's figures
    and ``amb_addon`` publishes them on /amb/addon/estimates as the lockstep node does ([sample,
    frequencies, spreads], labelled), for samples that advance; the rotor, spinning at 150 Hz,
    stays levitated."""
    from amb_driver.framework.node_processes import NodeGraph
    from amb_driver.framework.qos import MONITOR_QOS
    from graph_probe import GraphProbe
    from std_msgs.msg import Float64MultiArray

    target = Target(tmp_path / "logs", "--start-on-answer", "--spin-hz", "150")
    loop = loop_on(target, addon_file["controller"], {"mode": "adaptive_im", "design_file": str(adaptive_im_file["path"])},
                   publish_every=PUBLISH_EVERY).process()
    probe = GraphProbe("test_loop_estimates_probe")
    rows: list[Float64MultiArray] = []
    sensors = positions_heard(probe)
    probe.node.create_subscription(Float64MultiArray, "/amb/addon/estimates", rows.append, MONITOR_QOS)
    try:
        with NodeGraph([loop], log_dir=tmp_path / "logs") as graph:
            assert probe.spin_until(lambda: len(rows) >= 10, START_S), loop.log_text()
            graph.check_alive()
    finally:
        target.stop()
        probe.close()
    assert all([d.label for d in m.layout.dim] == ["frequency_hz", "std_hz"] for m in rows)
    samples = [int(m.data[0]) for m in rows]
    assert samples == sorted(samples) and samples[-1] > samples[0], samples
    assert all(np.all(np.isfinite(m.data)) for m in rows)
    assert np.abs(np.array(list(sensors.values()))).max() < 20e-6


def test_a_failed_probe_channel_is_refused_by_the_loop_and_reported_once(controller_file, tmp_path):
    """The target sends every 25th sample with a NaN on the first probe, in a valid datagram (a
    failed channel). The loop's stabilizer never feeds it to its observer (it holds the last
    command for that sample), ``amb_loop`` reports it once as a FAULT ``non_finite_state``, as the
    lockstep driver does, and the rotor stays within 20 um between the failures (the probes of the
    other samples; a held command for one sample in 25 is nothing to a levitated rotor)."""
    from amb_driver.framework.node_processes import NodeGraph
    from amb_driver.framework.qos import EVENT_QOS
    from amb_msgs.msg import FaultStatus
    from graph_probe import GraphProbe

    target = Target(tmp_path / "logs", "--start-on-answer", "--nan-every", "25")
    loop = loop_on(target, controller_file, publish_every=1).process()
    probe = GraphProbe("test_loop_nan_probe")
    faults: list[FaultStatus] = []
    sensors = positions_heard(probe)
    probe.node.create_subscription(FaultStatus, "/amb/fault", faults.append, EVENT_QOS)
    try:
        with NodeGraph([loop], log_dir=tmp_path / "logs") as graph:
            assert probe.spin_until(lambda: any(f.code == "non_finite_state" for f in faults) and len(sensors) > 300,
                                    START_S), loop.log_text()
            graph.check_alive()
    finally:
        target.stop()
        probe.close()
    reported = [f for f in faults if f.code == "non_finite_state"]
    assert len(reported) == 1 and reported[0].level == FaultStatus.FAULT and reported[0].source == "amb_loop"
    x = np.array(list(sensors.values()))
    failed = np.isnan(x[:, 0])
    assert failed.sum() >= 10 and np.isfinite(x[~failed]).all()
    assert np.abs(x[~failed]).max() < 20e-6 and np.abs(x[failed][:, 1:]).max() < 20e-6
