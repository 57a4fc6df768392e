"""The add-on node on the graph: corrections for k+1 equal the offline add-on's, malformed parameters
are refused with a reason while the running add-on stays, and table 3.1/3.2 on the full graph
(driver, stabilizer, add-on, orbit reference) meets the dissertation's figures and equals the offline
loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_msgs.msg import BearingSensors, ControllerSwitch, PositionReference, ReferenceCorrection
from amb_control.addon_file import load_addon_design
from amb_driver.closed_loop import simulate_closed_loop
from amb_control.stabilizer import LQGiController, file_sha256
from amb_control.nodes.switch_events import STABILIZER_NODE, SWITCH_TOPIC
from amb_control.orbits import OrbitReference, OrbitSettings
from amb_control.addon_runtime import RepetitiveAddon
from amb_bringup.scenario_run import orbit as experiment_orbit
from amb_driver.framework.node_processes import NodeProcess
from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS, SAMPLE_QOS
from amb_driver.framework.wire import unpack_sensor_sample
from amb_driver.rig import AXES, load_rig
from amb_driver.framework.sample_inputs import sample_stamp
from amb_driver.simulator import Simulator
from graph_probe import GraphProbe

pytestmark = pytest.mark.ros


def test_addon_node_answers_k_plus_one_and_refuses_bad_parameters(addon_file, tmp_path):
    full = str(addon_file["path"])
    rep_only = str(addon_file["path"].with_name("addon_repetitive.npz"))
    (tmp_path / "corrupt.npz").write_bytes(b"\x00garbage")
    probe = GraphProbe("test_addon_probe")
    got: dict[int, tuple] = {}
    sensors_pub = probe.node.create_publisher(BearingSensors, "/amb/sensors", SAMPLE_QOS)
    ref_pub = probe.node.create_publisher(PositionReference, "/amb/reference", SAMPLE_QOS)
    # The probe stands in for the stabilizer: its latched started event proves the pairing (the
    # add-on holds its correction at zero, and its first sample, until one does).
    switch_pub = probe.node.create_publisher(ControllerSwitch, SWITCH_TOPIC, EVENT_QOS)
    controller = addon_file["controller"]
    switch_pub.publish(ControllerSwitch(node=STABILIZER_NODE, event="started", active=str(controller),
                                        active_sha256=file_sha256(controller)))
    probe.node.create_subscription(ReferenceCorrection, "/amb/addon/correction",
                                   lambda m: got.setdefault(m.sample, (np.array(m.correction), m.controller,
                                                                     (m.header.stamp.sec, m.header.stamp.nanosec))),
                                   MONITOR_QOS)
    node = NodeProcess("amb_control", "amb_addon_node", {"mode": "repetitive", "design_file": rep_only,
                                                         "reference_lockstep": True}, log_dir=tmp_path)
    node.start()
    rng = np.random.default_rng(3)
    ys = rng.normal(scale=1e-6, size=(30, 4))
    rs = rng.normal(scale=1e-6, size=(30, 4))
    ys[12] = [math.nan, 0, 0, 0]
    try:
        assert probe.spin_until(lambda: sensors_pub.get_subscription_count() >= 1
                                and ref_pub.get_subscription_count() >= 1, 60), node.log_text()
        for k in range(len(ys)):
            if k > 0:  # r_k comes from the reference source after sample k-1; none for the first
                r = PositionReference(sample=k)
                r.positions = rs[k]
                ref_pub.publish(r)
            s = BearingSensors(sample=k)
            s.positions = ys[k]
            sensors_pub.publish(s)
            assert probe.spin_until(lambda k=k: k + 1 in got, 20), f"no correction for {k + 1}\n{node.log_text()}"

        # malformed values: each refused with a reason naming the field; the add-on stays
        # (a wrong type too: the spec judges types, see amb_driver/framework/ros_parameters.py)
        cases = [({"mode": "bogus"}, "mode: got 'bogus'"), ({"mode": 5}, "mode: got 5 (int)"),
                 ({"mode": "peak"}, "holds no peak design"),
                 ({"design_file": str(tmp_path / "missing.npz")}, "does not exist"),
                 ({"design_file": str(tmp_path / "corrupt.npz")}, "not a readable")]
        for values, reason in cases:
            (result,) = probe.set_parameters("amb_addon", values)
            assert not result.successful and reason in result.reason, (values, result.reason)
        # mode and design_file together: accepted as one change
        results = probe.set_parameters("amb_addon", {"mode": "peak", "design_file": full}, atomically=True)
        assert all(r.successful for r in results), [r.reason for r in results]
        assert node.running(), node.log_text()
    finally:
        node.stop()
        probe.close()

    design = load_addon_design(rep_only, check_stability=False)
    addon = RepetitiveAddon(design.F, design.models["repetitive"])
    expected, c = {}, np.zeros(4)
    for k, y in enumerate(ys):
        r = rs[k] if k > 0 else np.zeros(4)
        if np.all(np.isfinite(y)):
            c = addon.step(y, r)  # a non-finite sample holds the last correction
        expected[k + 1] = c.copy()
    for k in range(1, len(ys) + 1):
        np.testing.assert_array_equal(got[k][0], expected[k])  # exact: the same float64 operations
        assert got[k][1] == "repetitive"
        assert got[k][2] == sample_stamp(k, 1e-4)  # c_{k} carries sample k's time, as its sensors will
    assert "non-finite sensor values" in node.log_text()


def test_addon_node_refuses_an_unknown_mode_at_start(addon_file, tmp_path):
    node = NodeProcess("amb_control", "amb_addon_node", {"mode": "lms", "design_file": str(addon_file["path"])},
                       log_dir=tmp_path)
    node.start()
    assert node.wait(60) == 2
    assert "mode: got 'lms'" in node.log_text()


@pytest.mark.timeout(900)  # the first to ask for the recorded table 3 pays for its eight graphs
def test_table3_on_the_graph(addon_file, recorded_table3):
    """Tables 3.1-3.2 on the graph (``experiment run table3``, short runs: 0.2 s settling, 0.1 s
    measured, recorded; conftest.recorded_table3 says why that is enough). With the add-on at most
    1.0 um RMS on every axis in all four conditions; the LQGi alone at least 3 um on the front axes
    when tracking or spinning (the issue's floor; the dissertation: 0.4-0.8 and 4-9.5 um);
    levitating, the LQGi alone at most 0.6 um (table 3.2: 0.41-0.48 um)."""
    rms = recorded_table3["result"]["rms_um"]
    assert max(rms["lqgi"]["levitate"].values()) <= 0.6, rms["lqgi"]["levitate"]
    for cond in ("levitate", "track", "spin", "spin_track"):
        assert set(rms["repetitive"][cond]) == set(AXES)
        assert max(rms["repetitive"][cond].values()) <= 1.0, (cond, rms["repetitive"][cond])
    for cond in ("track", "spin", "spin_track"):
        assert min(rms["lqgi"][cond]["V13"], rms["lqgi"][cond]["W13"]) >= 3.0, (cond, rms["lqgi"][cond])

    # The graph is the offline loop: the same controller objects, seed and order of operations.
    settle = recorded_table3["settle_samples"]
    n = recorded_table3["n_samples"] - settle
    sim = Simulator(load_rig(), seed=0)
    sim.set_spin(200.0, math.inf)
    design = load_addon_design(addon_file["path"], check_stability=False)
    orbit = OrbitSettings(**experiment_orbit(200.0, 200.0))  # exactly the runner's settings: the
    # 16-bit sensor quantization turns a last-bit difference in the reference into a visible one
    run = simulate_closed_loop(sim, LQGiController.from_file(addon_file["controller"]), settle + n,
                               addon=RepetitiveAddon(design.F, design.models["repetitive"]),
                               reference_source=OrbitReference(orbit))
    offline = dict(zip(AXES, run.rms_um(settle)))
    for axis in AXES:
        assert rms["repetitive"]["spin_track"][axis] == pytest.approx(offline[axis], abs=1e-9)


def test_a_dead_addon_costs_one_pause_not_the_rotor(addon_file, tmp_path):
    """Kill the add-on mid-run (SIGKILL): the stabilizer waits input_timeout_s once, then goes on
    without corrections, so the driver never reaches its safe state and the rotor stays levitated."""
    import signal

    probe = GraphProbe("test_dead_addon_probe")
    seen: list[int] = []
    touchdown = [False]

    def on_sensors(raw):
        m = unpack_sensor_sample(raw)
        seen.append(m.sample)
        touchdown[0] |= m.touchdown

    probe.node.create_subscription(BearingSensors, "/amb/sensors", on_sensors, MONITOR_QOS, raw=True)
    n = 8000
    stabilizer = NodeProcess("amb_control", "amb_stabilizer_node", {
        "controller_file": str(addon_file["controller"]), "use_sim_time": True,
        "correction_lockstep": True, "input_timeout_s": 0.3}, log_dir=tmp_path)
    addon = NodeProcess("amb_control", "amb_addon_node", {
        "mode": "repetitive", "design_file": str(addon_file["path"]), "use_sim_time": True}, log_dir=tmp_path)
    driver = NodeProcess("amb_driver", "amb_driver_node", {
        "max_samples": n, "wait_for_subscribers": 3, "command_timeout_s": 2.0}, log_dir=tmp_path)
    try:
        stabilizer.start()
        addon.start()
        driver.start()
        assert probe.spin_until(lambda: len(seen) >= 2000, 120), driver.log_text() + addon.log_text()
        addon.process.send_signal(signal.SIGKILL)
        assert driver.wait(120) == 0, driver.log_text()
        probe.spin_for(1.0)
    finally:
        for node in (driver, addon, stabilizer):
            node.stop()
        probe.close()
    log = driver.log_text()
    assert f"done after {n} samples" in log and "safe state" not in log, log
    assert "no correction within input_timeout_s" in stabilizer.log_text()
    assert not touchdown[0]
