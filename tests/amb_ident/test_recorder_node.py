"""The identification recorder on the graph: driver, stabilizer and recorder in lockstep. The bag
holds exactly what was published for the experiment's samples, every sample once, and the
excitation in the bag is the one the stabilizer applied (its currents are reproduced offline from
the bag's sensors and excitation to the last bit)."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from amb_msgs.msg import BearingSensors, CoilCurrents, Excitation
from amb_control.stabilizer import LQGiController
from amb_driver.framework.qos import MONITOR_QOS
from amb_driver.framework.wire import sample_of
from amb_driver.framework.bags import bag_custom_data, bag_status, read_topic
from amb_driver.framework.sample_inputs import sample_stamp
from amb_bringup.cli.identify import SETTLE_S, record_on_graph
from amb_ident.excitation import ExcitationSettings, excitation_signal
from amb_ident.experiment_bag import EXPERIMENT_KEY, read_experiment
from graph_probe import GraphProbe

pytestmark = pytest.mark.ros

N = 1500  # 0.15 s of PRBS: long enough to cross several bag chunks and flushes


def probe_ok(seen, ks) -> bool:
    return all(k in seen["currents"] and k in seen["sensors"] and k in seen["excitation"] for k in ks)


def test_bag_holds_what_was_published_and_what_was_applied(controller_file, tmp_path):
    probe = GraphProbe("test_recorder_probe")
    seen: dict[str, dict[int, object]] = {"sensors": {}, "currents": {}, "excitation": {}}
    probe.node.create_subscription(BearingSensors, "/amb/sensors",
                                   lambda m: seen["sensors"].setdefault(m.sample, m), MONITOR_QOS)
    probe.node.create_subscription(CoilCurrents, "/amb/currents",
                                   lambda m: seen["currents"].setdefault(m.sample, m), MONITOR_QOS)
    probe.node.create_subscription(Excitation, "/amb/excitation",
                                   lambda m: seen["excitation"].setdefault(m.sample, m), MONITOR_QOS)
    stop = threading.Event()
    spinner = threading.Thread(target=lambda: probe.spin_until(stop.is_set, 600), daemon=True)
    spinner.start()
    bag = tmp_path / "prbs_bag"
    try:
        record_on_graph(controller_file, {"signal": "prbs", "amplitude_m": 2e-6, "seed": 3}, N, bag,
                        log_dir=tmp_path / "logs", other_listeners=1)  # the probe
        first = int(round(SETTLE_S / 1e-4))
        ks = range(first, first + N)
        t0 = time.monotonic()
        while not probe_ok(seen, ks) and time.monotonic() - t0 < 30.0:
            time.sleep(0.1)
    finally:
        stop.set()
        spinner.join(10)
        probe.close()
    assert probe_ok(seen, ks), "the probe missed samples of the experiment"
    # Sample k carries the driver's time of sample k on every topic (sample_stamp), exactly.
    for k in ks:
        for key in ("sensors", "currents", "excitation"):
            stamp = seen[key][k].header.stamp
            assert (stamp.sec, stamp.nanosec) == sample_stamp(k, 1e-4), (key, k)

    status = bag_status(bag)
    assert status.finalized and status.message_counts["/amb/sensors"] == N
    assert status.message_counts["/amb/currents"] == N and status.message_counts["/amb/excitation"] == N
    description = json.loads(bag_custom_data(bag)[EXPERIMENT_KEY])
    assert (description["first_sample"], description["last_sample"]) == (first, first + N - 1)

    # Bag against what was published: the same messages, field by field, each sample once.
    for topic, key, fields in (("/amb/sensors", "sensors", ("positions", "tip", "tip_force", "spin_hz")),
                               ("/amb/currents", "currents", ("currents",)),
                               ("/amb/excitation", "excitation", ("excitation", "signal"))):
        rows = read_topic(bag, topic)
        assert [int(m.sample) for _, m in rows] == list(ks), topic
        for ts, m in rows:
            ref = seen[key][int(m.sample)]
            assert ts == int(m.sample) * 100_000  # bag time = sample time (0.1 ms per sample)
            for f in fields:
                assert np.array_equal(np.asarray(getattr(m, f)), np.asarray(getattr(ref, f))), (topic, f)

    # The excitation is the deterministic PRBS of the settings, from the first sample on.
    data = read_experiment(bag)
    gen = excitation_signal(ExcitationSettings(signal="prbs", amplitude_m=2e-6, seed=3, duration_s=N * 1e-4))
    np.testing.assert_array_equal(data.x, np.array([gen.value(j) for j in range(N)]))
    assert np.all(seen["excitation"][first - 1].excitation == 0) and seen["excitation"][first - 1].signal == "none"

    # What the stabilizer applied is what the bag says: replay its LQGi from the graph's start on
    # the published sensors (zero excitation before the experiment) and compare within the bag.
    ctrl = LQGiController.from_file(controller_file)
    for k in range(first + N):
        x = seen["excitation"][k].excitation if k in seen["excitation"] else np.zeros(4)
        u = ctrl.step(np.asarray(seen["sensors"][k].positions), np.asarray(x))
        if k >= first:
            np.testing.assert_array_equal(u, data.u[k - first])

    # The pipeline's record of the bag: the same arrays, described by the bag alone.
    from amb_bringup.cli.identify import record_from_bag

    rec = record_from_bag(bag)
    assert rec.kind == "prbs" and rec.channels == (0, 1, 2, 3) and rec.first_sample == first
    np.testing.assert_array_equal(rec.y, data.y)
    np.testing.assert_array_equal(rec.u, data.u)
    np.testing.assert_array_equal(rec.x, data.x)


def test_start_and_stop_through_the_services_and_no_change_while_recording(controller_file, tmp_path):
    # On a running graph: ~/start begins at the next unpublished sample, parameters are frozen
    # while recording (the change is refused with the reason), ~/stop finalizes the bag.
    from std_srvs.srv import Trigger

    from amb_driver.framework.node_processes import NodeGraph, NodeProcess

    bag = tmp_path / "manual"
    # Stabilizer, recorder and the probe: the driver starts only once all three have matched.
    driver = NodeProcess("amb_driver", "amb_driver_node", {"wait_for_subscribers": 3})
    stabilizer = NodeProcess("amb_control", "amb_stabilizer_node", {
        "controller_file": str(controller_file), "use_sim_time": True, "excitation_lockstep": True})
    recorder = NodeProcess("amb_ident", "ident_recorder_node", {
        "signal": "noise", "amplitude_m": 1e-6, "duration_s": 600.0, "bag_path": str(bag),
        "use_sim_time": True})
    probe = GraphProbe("test_recorder_services_probe")
    latest = [-1]
    probe.node.create_subscription(BearingSensors, "/amb/sensors",
                                   lambda raw: latest.__setitem__(0, max(latest[0], sample_of(raw))), MONITOR_QOS,
                                   raw=True)
    try:
        with NodeGraph([driver, stabilizer, recorder], log_dir=tmp_path / "logs") as graph:
            assert probe.spin_until(lambda: latest[0] >= 100, 120), graph.check_alive()  # the loop runs
            start = probe.node.create_client(Trigger, "/amb_ident_recorder/start")
            stop = probe.node.create_client(Trigger, "/amb_ident_recorder/stop")
            assert probe.spin_until(lambda: start.service_is_ready() and stop.service_is_ready(), 60), \
                graph.check_alive()

            def call(client):
                future = client.call_async(Trigger.Request())
                assert probe.spin_until(future.done, 30)
                return future.result()

            assert not call(stop).success  # nothing to stop yet
            started = call(start)
            assert started.success and str(bag) in started.message, started.message
            assert not call(start).success  # one experiment at a time
            begun = latest[0]
            assert probe.spin_until(lambda: latest[0] >= begun + 500, 60)
            refused = probe.set_parameters("amb_ident_recorder", {"amplitude_m": 2e-6})
            assert not refused[0].successful and "call ~/stop" in refused[0].reason
            stopped = call(stop)
            assert stopped.success, stopped.message
            bad = probe.set_parameters("amb_ident_recorder", {"band_low_hz": 3000.0})
            assert not bad[0].successful and "band_hz: (3000, 2500) Hz" in bad[0].reason
            assert recorder.running() and driver.running()
    finally:
        probe.close()
    status = bag_status(bag)
    assert status.finalized and status.message_counts["/amb/sensors"] > 100
    # Continuous from the first sample to the last one with every topic (the answer to the last
    # sensor sample may not have been in when ~/stop came).
    data = read_experiment(bag)
    counts = status.message_counts
    assert data.n_samples == min(counts["/amb/sensors"], counts["/amb/currents"])
