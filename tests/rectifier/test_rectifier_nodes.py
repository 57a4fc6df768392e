"""The rectifier's driver and controller nodes in lockstep: the graph reproduces the offline closed
loop sample for sample (with the current sensor's seeded noise), and the controller's parameters are validated at runtime (an infeasible
setpoint is refused with the boost limit, an unknown mode with the accepted ones) while a valid
mode change takes effect without stopping the loop."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml

from amb_msgs.msg import RectifierDuty, RectifierMeasurement
from amb_driver.framework.node_processes import NodeGraph, NodeProcess
from amb_driver.framework.qos import MONITOR_QOS, SAMPLE_QOS
from graph_probe import GraphProbe
from rectifier_control.circuit import load_circuit, read_config
from rectifier_control.cli.rectifier_design import write_design
from rectifier_control.controller import RectifierController
from rectifier_control.controller_design import design_controller, load_controller_config
from rectifier_control.simulator import make_plant
from rectifier_control.design_file import load_rectifier_design

pytestmark = pytest.mark.ros

N = 4000  # 0.4 s: 20 source periods, the DC loop well under way


def test_graph_matches_offline_and_parameters_are_validated(tmp_path):
    # table 8.1's circuit with a noisy current sensor (5 mA RMS): the seeded noise repeats offline
    data, _ = read_config(None)
    data["circuit"].update(current_noise_a=5e-3, noise_seed=7)
    config = tmp_path / "noisy_sensor.yaml"
    config.write_text(yaml.safe_dump(data))
    probe = GraphProbe("test_rectifier_probe")
    duty: dict[int, float] = {}
    meas: dict[int, RectifierMeasurement] = {}
    probe.node.create_subscription(RectifierDuty, "/rectifier/duty", lambda m: duty.setdefault(m.sample, m.duty),
                                   MONITOR_QOS)
    probe.node.create_subscription(RectifierMeasurement, "/rectifier/measurement",
                                   lambda m: meas.setdefault(m.sample, m), MONITOR_QOS)
    driver = NodeProcess("rectifier_control", "rectifier_driver_node", {"max_samples": N + 2000,
                                                                       "wait_for_subscribers": 2,
                                                                       "circuit_file": str(config)})
    write_design(tmp_path / "design.npz", str(config))
    controller = NodeProcess("rectifier_control", "rectifier_controller_node",
                             {"use_sim_time": True, "design_file": str(tmp_path / "design.npz")})
    try:
        with NodeGraph([controller, driver], log_dir=tmp_path) as graph:
            assert probe.spin_until(lambda: len(duty) >= N, 120), graph.check_alive() or driver.log_text()
            too_high = probe.set_parameters("rectifier_controller", {"v_dc_setpoint": 40.0})
            unknown = probe.set_parameters("rectifier_controller", {"mode": "deadbeat"})
            switched = probe.set_parameters("rectifier_controller", {"mode": "repetitive"})
            assert probe.spin_until(lambda: len(duty) >= N + 1500 and len(meas) >= N + 1500, 120)
            assert controller.running() and driver.running() or driver.wait(30) == 0
    finally:
        probe.close()

    assert not too_high[0].successful and "33.54 V" in too_high[0].reason and "eq. 8.9" in too_high[0].reason
    assert not unknown[0].successful and "pi" in unknown[0].reason and "resonator" in unknown[0].reason
    assert switched[0].successful

    # The same controller object offline, fed the same plant: the graph's duties to the last bit
    # for the samples before the mode change (the change lands at a sample the graph chooses).
    circuit = load_circuit(config)
    assert circuit.current_noise_a == 5e-3
    ctl = RectifierController(design_controller(circuit, load_controller_config(config)), mode="pi")  # not the file
    plant = make_plant(circuit, "switched")
    plant.reset(dc_voltage=max(0.0, circuit.source_peak_v - circuit.bridge_drop_v))
    offline, measured = [], []
    for _ in range(N):
        m = plant.measure()
        measured.append(m.input_current)
        offline.append(ctl.step(m))
        plant.step(offline[-1])
    np.testing.assert_array_equal(np.array([duty[k] for k in range(N)]), np.array(offline))
    np.testing.assert_array_equal(np.array([meas[k].input_current for k in range(N)]), np.array(measured))
    vdc = np.array([meas[k].dc_voltage for k in range(N, N + 1500)])
    assert abs(vdc.mean() - 15.0) < 0.3  # 2 %: the 3 Hz voltage loop is still settling from the precharge at 0.4 s


def test_design_file_round_trip_is_exact(tmp_path):
    """The loaded design runs the controller to the last bit like the design it was written from."""
    design, figures = write_design(tmp_path / "design.npz")
    loaded = load_rectifier_design(figures["design_file"])
    assert loaded.circuit == design.circuit
    for mode in ("pi", "repetitive", "resonator"):
        a, b = RectifierController(design, mode=mode), RectifierController(loaded, mode=mode)
        plant_a, plant_b = make_plant(design.circuit, "averaged"), make_plant(design.circuit, "averaged")
        for _ in range(1500):
            da, db = a.step(plant_a.measure()), b.step(plant_b.measure())
            assert da == db, mode
            plant_a.step(da)
            plant_b.step(db)


def test_a_design_file_loads_and_runs_without_python_control(tmp_path):
    """What the controller node does at start-up (load the file, build the controller, step it)
    imports no python-control (about a second of a node's start): the loops load as plain
    matrices and the runtime objects need only their arrays."""
    path = tmp_path / "design.npz"
    write_design(path)
    code = ("import sys\n"
            "from rectifier_control.design_file import load_rectifier_design\n"
            "from rectifier_control.controller import RectifierController\n"
            "from rectifier_control.simulator import make_plant\n"
            f"design = load_rectifier_design({str(path)!r})\n"
            "plant = make_plant(design.circuit, 'averaged')\n"
            "for mode in ('pi', 'repetitive', 'resonator'):\n"
            "    ctl = RectifierController(design, mode=mode)\n"
            "    for _ in range(10):\n"
            "        plant.step(ctl.step(plant.measure()))\n"
            "assert 'control' not in sys.modules, 'python-control imported'\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_controller_node_refuses_a_missing_or_corrupt_design_file(tmp_path):
    (tmp_path / "corrupt.npz").write_bytes(b"junk")
    for params, reason in (({}, "design_file: required"),
                           ({"design_file": str(tmp_path / "corrupt.npz")}, "not a readable .npz")):
        node = NodeProcess("rectifier_control", "rectifier_controller_node", params, log_dir=tmp_path)
        node.start()
        assert node.wait(60) == 2, node.log_text()
        assert reason in node.log_text()


def test_realtime_safe_state_turns_every_gate_off(tmp_path):
    """Real-time mode without a controller: past command_timeout_s the driver reports the fault and
    holds every gate off; the bridge then only rectifies (about 0.2 A RMS), where a zero duty would
    drive the full source through the inductor (3.8 A amplitude)."""
    probe = GraphProbe("test_rectifier_safe_probe")
    meas: dict[int, float] = {}
    probe.node.create_subscription(RectifierMeasurement, "/rectifier/measurement",
                                   lambda m: meas.setdefault(m.sample, m.input_current), MONITOR_QOS)
    # a duty writer that never publishes: the driver starts only once its command reader is matched
    probe.node.create_publisher(RectifierDuty, "/rectifier/duty", SAMPLE_QOS)
    # The driver runs on (max_samples 0) until this probe has heard samples n - 1000 .. n - 1: a real-
    # time writer does not wait for a slow reader, and one that exits takes what it had not yet
    # delivered with it (on a loaded machine the probe once had only 646 of the 1000).
    n = 3000
    driver = NodeProcess("rectifier_control", "rectifier_driver_node", {
        "mode": "realtime", "realtime_rate_factor": 0.2, "command_timeout_s": 0.05, "max_samples": 0,
        "fidelity": "averaged"}, log_dir=tmp_path)
    window = range(n - 1000, n)
    try:
        driver.start()
        assert probe.spin_until(lambda: all(k in meas for k in window) or not driver.running(), 120), \
            (sorted(meas)[-1:], driver.log_text())
        assert driver.running(), driver.log_text()
    finally:
        driver.stop()
        probe.close()
    log = driver.log_text()
    assert "all gates off" in log, log
    tail = np.array([meas[k] for k in window])
    assert np.sqrt(np.mean(tail ** 2)) < 0.5, np.sqrt(np.mean(tail ** 2))


def test_controller_node_keeps_the_addons_off_a_source_out_of_synchronism(tmp_path):
    """A driver whose source runs at 50.05 Hz against a design for 50 Hz (two free-running clocks): the
    resonator asked for at start-up is faded out once the first period has been measured, the node's
    ``mode`` parameter follows to ``pi`` and its log says why, and asking for the repetitive is refused
    with the measured frequency; the loop runs on under the PI loops to the driver's last sample."""
    import yaml
    from rectifier_control.circuit import read_config
    data, _ = read_config(None)
    data["circuit"]["source_frequency_hz"] = 50.05
    (tmp_path / "fast_source.yaml").write_text(yaml.safe_dump(data))
    write_design(tmp_path / "design.npz")  # for 50 Hz
    probe = GraphProbe("test_rectifier_sync_probe")
    duty: dict[int, float] = {}
    probe.node.create_subscription(RectifierDuty, "/rectifier/duty", lambda m: duty.setdefault(m.sample, m.duty),
                                   MONITOR_QOS)
    driver = NodeProcess("rectifier_control", "rectifier_driver_node", {
        "max_samples": 3000, "wait_for_subscribers": 1, "circuit_file": str(tmp_path / "fast_source.yaml")})
    controller = NodeProcess("rectifier_control", "rectifier_controller_node", {
        "use_sim_time": True, "design_file": str(tmp_path / "design.npz"), "mode": "resonator"})
    try:
        with NodeGraph([controller, driver], log_dir=tmp_path) as graph:
            assert probe.spin_until(lambda: len(duty) >= 1000, 120), graph.check_alive() or driver.log_text()
            mode = probe.get_parameters("rectifier_controller", ["mode"])
            refused = probe.set_parameters("rectifier_controller", {"mode": "repetitive"})
            assert probe.spin_until(lambda: len(duty) >= 3000, 120)
            assert controller.running()
    finally:
        probe.close()
    assert mode["mode"] == "pi"
    assert "sample 200: add-on resonator faded out to pi: the source is at 50.05" in controller.log_text()
    assert not refused[0].successful and "50.05" in refused[0].reason and "sec. 8.5.1" in refused[0].reason
