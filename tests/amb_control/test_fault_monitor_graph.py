"""The `amb_fault_monitor` node on the graph (sec. 4.4): it detects an injected fault at the very
sample the offline loop does, turns the add-on off and spins the rotor down while the LQGi keeps it
levitated; it follows the stabilizer's controller swaps; a FAULT latches until ~/reset; stale
sensors are a FAULT too."""

import math

import numpy as np
import pytest
from std_srvs.srv import Trigger

from amb_msgs.msg import BearingSensors, CoilCurrents, ControllerSwitch, FaultStatus
from amb_control.addon_file import load_addon_design
from amb_control.fault_calibration import Condition, StabilizerSwap, calibrate_threshold, monitored_run
from amb_control.fault_detection import ResidualDesign, ResidualDetector, ResidualSettings
from amb_control.stabilizer import LQGiController, file_sha256, load_controller_checked
from amb_control.nodes.fault_monitor_node import SWITCH_HOLD_SAMPLES
from amb_control.orbits import OrbitReference, OrbitSettings
from amb_control.residual_thresholds import ControllerThreshold, ResidualThresholds, save_residual_thresholds
from amb_control.addon_runtime import AddonHandover, RepetitiveAddon
from amb_bringup.scenario_run import orbit, table3_conditions
from amb_bringup.graph_run import run_on_graph
from amb_driver.fault_injection import InjectedFault
from amb_driver.framework.node_processes import NodeProcess
from amb_driver.framework.qos import EVENT_QOS, SAMPLE_QOS
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator
from diagnostic_msgs.msg import DiagnosticArray
from graph_probe import GraphProbe

AT, N = 6000, 7500


@pytest.fixture(scope="module")
def calibrated(addon_file):
    rig = load_rig()
    cf = load_controller_checked(addon_file["controller"])
    design = ResidualDesign.from_controller_file(cf)
    addon = load_addon_design(addon_file["path"])
    cal = calibrate_threshold(rig, str(addon_file["controller"]), design, ResidualSettings(),
                              [Condition(*c) for c in table3_conditions()], duration_s=0.3, seed=1,
                              addon=addon, mode="repetitive")
    return rig, cf, design, addon, cal.threshold_m


def test_graph_monitor_detects_at_the_offline_sample_and_falls_back(addon_file, calibrated, tmp_path):
    rig, cf, design, addon, threshold = calibrated
    # Offline: the same loop, the same detector objects.
    sim = Simulator(rig, seed=0)
    sim.set_spin(200.0, math.inf)
    sim.inject_fault(InjectedFault("actuator_gain", AT, "V13", gain=0.7))
    offline = monitored_run(sim, LQGiController.from_file(addon_file["controller"]), N,
                            ResidualDetector(design, ResidualSettings(), cf.Ts), threshold,
                            AddonHandover(RepetitiveAddon(addon.F, addon.models["repetitive"])),
                            OrbitReference(OrbitSettings.from_mapping(orbit(200.0, 200.0)), cf.Ts))
    assert offline.detected_sample is not None
    run = run_on_graph(addon_file["controller"], N, spin_hz=200.0, addon={"mode": "repetitive",
                       "design_file": str(addon_file["path"])}, orbit=orbit(200.0, 200.0),
                       monitor={"residual_threshold_m": threshold}, log_dir=tmp_path,
                       driver_parameters={"fault.kind": "actuator_gain", "fault.gain": 0.7, "fault.at_sample": AT})
    faults = [f for f in run.faults if f[3] == "amb_fault_monitor" and f[1] == FaultStatus.FAULT]
    assert faults, run.faults
    # Lockstep makes the graph the offline loop up to the fault: the same sample, exactly.
    assert faults[0][0] == offline.detected_sample and faults[0][2] == "residual"
    assert (faults[0][0] - AT) * cf.Ts <= 0.020
    # Before the fault the monitor said nothing worse than WARN.
    assert not [f for f in run.faults if f[3] == "amb_fault_monitor" and f[1] == FaultStatus.FAULT and f[0] < AT]
    # The add-on went off through its parameter service, and the driver spins down.
    off = [k for k in range(faults[0][0], N) if run.addon_modes[k] == "off"]
    assert off, "the add-on never went off"
    assert any(sw[2] == "applied" and "fault_monitor" in sw[5] for sw in run.switches), run.switches
    assert run.spin_hz[-1] < 200.0
    # Levitating on the LQGi alone: peak |r - y| below a quarter of the backup clearance.
    assert not run.touchdown
    assert np.max(np.abs(run.errors()[AT:])) < 0.25 * rig.backup_bearings.front.clearance_m


def test_graph_monitor_follows_a_stabilizer_swap_and_detects_at_the_offline_sample(addon_file, controller_file,
                                                                                   tmp_path):
    """The stabilizer swaps from the 32-state LQGi to the commissioning one while the rotor spins;
    the monitor judges from the applied sample on against the new file's model and S (eq. 2.35),
    re-arms, and catches a fault injected after the swap at the sample, and with the residual, that
    the offline loop replaying the same swap gives. The new file's threshold comes from the
    thresholds file; the parameter, 4 times higher, would catch the fault later or not at all."""
    rig = load_rig()
    old_cf, new_cf = load_controller_checked(addon_file["controller"]), load_controller_checked(controller_file)
    old, new = ResidualDesign.from_controller_file(old_cf), ResidualDesign.from_controller_file(new_cf)
    threshold = calibrate_threshold(rig, str(controller_file), new, ResidualSettings(), [Condition("spin", 200.0)],
                                    duration_s=0.3, seed=1).threshold_m
    shadow, request_at = 500, 1000
    # The fault comes after the re-arming: the model changes with the file, so the observer
    # restarts and the residual is judged only after OBSERVER_SETTLE_S (1 s) plus the shadowing,
    # wherever the swap lands (the runner asks once it has seen sample 1000, the loop runs on).
    at = 14000
    n = at + 1000
    table = save_residual_thresholds(tmp_path / "thresholds.yaml", ResidualThresholds(
        (ControllerThreshold(file_sha256(controller_file), threshold, str(controller_file)),)))
    run = run_on_graph(addon_file["controller"], n, spin_hz=200.0, monitor={
                           "residual_threshold_m": 4 * threshold, "residual_thresholds_file": str(table)},
                       stabilizer_parameters={"shadow_samples": shadow}, log_dir=tmp_path,
                       actions=[(request_at, "amb_stabilizer", {"controller_file": str(controller_file),
                                                                "change_reason": "test: commissioning LQGi"})],
                       driver_parameters={"fault.kind": "actuator_gain", "fault.gain": 0.7, "fault.at_sample": at})
    ((accepted, *_),) = [sw for sw in run.switches if sw[1] == "amb_stabilizer" and sw[2] == "accepted"]
    ((applied, *_),) = [sw for sw in run.switches if sw[1] == "amb_stabilizer" and sw[2] == "applied"]
    assert applied == accepted + shadow + 1 and applied + 10000 + shadow < at, (accepted, applied)
    report = run.final_reports["amb_fault_monitor"]
    assert report["residual_controller"] == str(controller_file) and report["residual_swaps"] == "1"
    assert report["late_swap_samples"] == "0" and report["residual_off"] == ""
    assert report["residual_threshold_source"] == "thresholds file", report
    # Offline: the same loop with the same swap (BumplessTransfer, requested before the sample after
    # the accepted event's) and a detector that follows it.
    sim = Simulator(rig, seed=0)
    sim.set_spin(200.0, math.inf)
    sim.inject_fault(InjectedFault("actuator_gain", at, "V13", gain=0.7))
    offline = monitored_run(sim, LQGiController(old_cf), n, ResidualDetector(old, ResidualSettings(), rig.Ts),
                            4 * threshold, swap=StabilizerSwap(accepted + 1, LQGiController(new_cf), shadow, new,
                                                               threshold_m=threshold))
    assert offline.switch_sample == applied and offline.detected_sample is not None
    assert (offline.detected_sample - at) * rig.Ts <= 0.020
    faults = [f for f in run.faults if f[3] == "amb_fault_monitor" and f[1] == FaultStatus.FAULT]
    assert faults and faults[0][2] == "residual", run.faults
    # Lockstep: the graph is the offline loop, so the same sample exactly, and the FAULT's detail
    # quotes the offline detection signal of that sample (to the 3 digits it prints).
    k = offline.detected_sample
    assert faults[0][0] == k
    assert f"filtered residual {offline.signal[k] * 1e6:.3g} um above" in faults[0][4], (faults[0], offline.signal[k])
    assert not [f for f in run.faults if f[3] == "amb_fault_monitor" and f[1] == FaultStatus.FAULT and f[0] < at]
    assert not run.touchdown


def test_monitor_holds_through_a_shadowed_swap_and_turns_the_residual_off_for_a_file_it_cannot_use(
        controller_file, addon_file, tmp_path):
    """A scripted stream and scripted /amb/switch events (as the stabilizer sends them): between
    accepted and applied the monitor judges nothing past the accepted sample; a swap to a file it
    cannot load turns the residual off with a WARN (residual_model), and the next swap to a file it
    can load turns it back on, judged against the threshold the thresholds file holds for it; a hold
    whose applied event never comes is given up; the watchdogs judge throughout."""
    probe = GraphProbe("monitor_swap_probe")
    faults, diag = [], {}
    node = probe.node
    node.create_subscription(FaultStatus, "/amb/fault", faults.append, EVENT_QOS)
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: diag.update({s.hardware_id: {kv.key: kv.value for kv in s.values}
                                                    for s in m.status}), 10)
    sensors = node.create_publisher(BearingSensors, "/amb/sensors", SAMPLE_QOS)
    currents = node.create_publisher(CoilCurrents, "/amb/currents", SAMPLE_QOS)
    switch = node.create_publisher(ControllerSwitch, "/amb/switch", EVENT_QOS)
    missing = str(tmp_path / "gone.npz")
    other = str(addon_file["controller"])
    # The start file is not in the table (the parameter serves it); `other` is.
    thresholds = save_residual_thresholds(tmp_path / "thresholds.yaml", ResidualThresholds(
        (ControllerThreshold(file_sha256(other), 2.5e-6, other),)))
    monitor = NodeProcess("amb_control", "fault_monitor_node", {
        "controller_file": str(controller_file), "addon_node": "", "driver_node": "",
        "residual_threshold_m": 4e-6, "residual_thresholds_file": str(thresholds),
        "sensor_timeout_s": 600.0, "command_timeout_s": 600.0}, log_dir=tmp_path)

    def publish(first: int, last: int) -> None:  # a rotor at rest on the model: zero residual
        for k in range(first, last):
            currents.publish(CoilCurrents(sample=k))
            sensors.publish(BearingSensors(sample=k))

    def event(kind: str, sample: int, active: str, sha: str) -> None:
        switch.publish(ControllerSwitch(sample=sample, node="amb_stabilizer", event=kind,
                                        parameters=["controller_file"], new_values=[active], active=active,
                                        active_sha256=sha))

    def judged(at_least: int) -> bool:
        return int(diag.get("amb_fault_monitor", {}).get("samples_judged", -1)) >= at_least

    try:
        monitor.start()
        assert probe.spin_until(lambda: sensors.get_subscription_count() >= 1 and switch.get_subscription_count() >= 1,
                                60.0), monitor.log_text()[-2000:]
        publish(0, 1000)
        assert probe.spin_until(lambda: judged(1000), 30.0), diag
        report = diag["amb_fault_monitor"]
        assert (report["residual_threshold_m"], report["residual_threshold_source"]) == ("4e-06", "parameter"), report
        assert "has no threshold for" in monitor.log_text(), monitor.log_text()[-2000:]
        event("accepted", 999, missing, "")
        publish(1000, 2000)
        probe.spin_for(2.0)  # two reports: nothing past the accepted sample is judged while it shadows
        assert diag["amb_fault_monitor"]["samples_judged"] == "1000", diag["amb_fault_monitor"]
        event("applied", 1500, missing, "0" * 64)
        assert probe.spin_until(lambda: judged(2000), 30.0), diag
        report = diag["amb_fault_monitor"]
        assert f"the stabilizer runs {missing}, which the monitor cannot use: controller_file: " \
               f"{missing!r} does not exist" == report["residual_off"], report
        warned = [f for f in faults if f.code == "residual_model"]
        assert [(f.level, f.sample) for f in warned] == [(FaultStatus.WARN, 1500)], warned
        event("applied", 2500, other, file_sha256(other))
        publish(2000, 4000)
        assert probe.spin_until(lambda: judged(4000), 30.0), diag
        report = diag["amb_fault_monitor"]
        assert (report["residual_off"], report["residual_controller"], report["residual_swaps"],
                report["late_swap_samples"]) == ("", other, "1", "0"), report
        assert (report["residual_threshold_m"], report["residual_threshold_source"]) == \
            ("2.5e-06", "thresholds file"), report
        # Another parameter changed at runtime leaves the table's threshold; the threshold set
        # at runtime overrides it for this controller.
        assert probe.set_parameters("amb_fault_monitor", {"warn_fraction": 0.6})[0].successful
        assert probe.spin_until(lambda: diag["amb_fault_monitor"] is not report, 5.0)
        assert diag["amb_fault_monitor"]["residual_threshold_m"] == "2.5e-06", diag["amb_fault_monitor"]
        assert probe.set_parameters("amb_fault_monitor", {"residual_threshold_m": 5e-6})[0].successful
        assert probe.spin_until(lambda: diag["amb_fault_monitor"]["residual_threshold_m"] == "5e-06", 5.0)
        assert diag["amb_fault_monitor"]["residual_threshold_source"] == "parameter"
        # A recalibrated table set at runtime applies to the running controller; a malformed one is
        # refused whole, with the field and the range, and changes nothing.
        bad = tmp_path / "bad_thresholds.yaml"
        bad.write_text(thresholds.read_text().replace("2.5e-06", "0.01"))
        line = next(i for i, text in enumerate(bad.read_text().splitlines(), 1) if "0.01" in text)
        (refused,) = probe.set_parameters("amb_fault_monitor", {"residual_thresholds_file": str(bad)})
        assert not refused.successful and refused.reason == (
            f"residual_thresholds_file: {bad}:{line}: thresholds[0].threshold_m: 0.01 is outside the accepted "
            "range [1e-09, 0.001] m"), refused.reason
        recalibrated = save_residual_thresholds(tmp_path / "recalibrated.yaml", ResidualThresholds(
            (ControllerThreshold(file_sha256(other), 2e-6, other),)))
        assert probe.set_parameters("amb_fault_monitor", {"residual_thresholds_file": str(recalibrated)})[0].successful
        assert probe.spin_until(lambda: diag["amb_fault_monitor"]["residual_threshold_m"] == "2e-06", 5.0), \
            diag["amb_fault_monitor"]
        assert diag["amb_fault_monitor"]["residual_threshold_source"] == "thresholds file"
        # cleared like any check, after 1000 quiet samples
        assert [(f.level, f.sample) for f in faults if f.code == "residual_model"] == \
            [(FaultStatus.WARN, 1500), (FaultStatus.OK, 3499)], faults
        assert not [f for f in faults if f.level == FaultStatus.FAULT], faults
        # An accepted swap whose applied event never comes: the hold is given up after
        # SWITCH_HOLD_SAMPLES and every sample is judged (against the S it has).
        event("accepted", 3999, str(controller_file), "")
        publish(4000, 4002 + SWITCH_HOLD_SAMPLES)
        assert probe.spin_until(lambda: judged(4002 + SWITCH_HOLD_SAMPLES), 60.0), diag.get("amb_fault_monitor")
        assert diag["amb_fault_monitor"]["residual_controller"] == other
    finally:
        monitor.stop()
        probe.close()


def test_a_malformed_thresholds_file_stops_the_monitor_at_start_up_naming_the_field(controller_file, tmp_path):
    """A monitor must not run on a threshold it misread: it exits (code 2) with the file, the entry's
    field and the accepted range."""
    bad = tmp_path / "thresholds.yaml"
    bad.write_text(f"format_version: 1\nthresholds:\n  - {{controller_sha256: {file_sha256(controller_file)}, "
                   "threshold_m: -3.0e-6}\n")
    monitor = NodeProcess("amb_control", "fault_monitor_node", {
        "controller_file": str(controller_file), "residual_thresholds_file": str(bad)}, log_dir=tmp_path)
    monitor.start()
    try:
        assert monitor.process.wait(timeout=60) == 2, monitor.log_text()
        assert (f"residual_thresholds_file: {bad}:3: thresholds[0].threshold_m: -3e-06 is outside the accepted "
                "range [1e-09, 0.001] m") in monitor.log_text(), monitor.log_text()
    finally:
        monitor.stop()


def test_fault_latches_until_reset_and_stale_sensors_are_a_fault(controller_file, tmp_path):
    probe = GraphProbe("monitor_probe")
    faults, diag = [], {}
    probe.node.create_subscription(FaultStatus, "/amb/fault", faults.append, EVENT_QOS)
    probe.node.create_subscription(DiagnosticArray, "/diagnostics",
                                   lambda m: diag.update({s.hardware_id: s for s in m.status}), 10)
    # A threshold no real loop stays under: the residual FAULT comes right after arming.
    monitor = NodeProcess("amb_control", "fault_monitor_node", {
        "controller_file": str(controller_file), "use_sim_time": True, "residual_threshold_m": 1e-9,
        "arm_s": 0.05, "addon_node": "", "driver_node": "", "sensor_timeout_s": 0.5}, log_dir=tmp_path)
    stabilizer = NodeProcess("amb_control", "amb_stabilizer_node", {"controller_file": str(controller_file),
                                                                    "use_sim_time": True}, log_dir=tmp_path)
    driver = NodeProcess("amb_driver", "amb_driver_node", {"wait_for_subscribers": 2, "command_timeout_s": 30.0},
                         log_dir=tmp_path)
    try:
        for n in (monitor, stabilizer, driver):
            n.start()
        from_monitor = lambda level: [f for f in faults if f.source == "amb_fault_monitor" and f.level == level]  # noqa: E731
        assert probe.spin_until(lambda: from_monitor(FaultStatus.FAULT), 90.0), monitor.log_text()[-2000:]
        assert from_monitor(FaultStatus.FAULT)[0].code == "residual"
        assert probe.spin_until(lambda: "amb_fault_monitor" in diag and diag["amb_fault_monitor"].level[0] == 2, 10.0)
        assert "FAULT latched: residual" in diag["amb_fault_monitor"].message
        client = probe.node.create_client(Trigger, "/amb_fault_monitor/reset")
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(Trigger.Request())
        assert probe.spin_until(future.done, 10.0)
        assert future.result().success and "cleared residual" in future.result().message
        assert probe.spin_until(lambda: any(f.code == "reset" for f in faults), 10.0)
        # Re-armed, it latches again (the threshold is still impossible).
        n_before = len(from_monitor(FaultStatus.FAULT))
        assert probe.spin_until(lambda: len(from_monitor(FaultStatus.FAULT)) > n_before, 30.0)
        # The stabilizer dies: the driver waits (lockstep), the sensors stop, the monitor says so.
        future = client.call_async(Trigger.Request())
        assert probe.spin_until(future.done, 10.0)
        stabilizer.process.kill()
        assert probe.spin_until(lambda: any(f.code in ("sensor_stale", "command_stale") and f.level == FaultStatus.FAULT
                                            for f in from_monitor(FaultStatus.FAULT)), 20.0), \
            [(f.code, f.level) for f in faults]
    finally:
        for n in (stabilizer, monitor, driver):
            n.stop()
        probe.close()
