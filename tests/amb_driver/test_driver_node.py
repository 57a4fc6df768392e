"""The amb_driver node as a real process on DDS: lockstep protocol, timeout to safe state, bad
commands refused without dying, parameters validated, real-time mode counting missing commands."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from amb_msgs.msg import BearingSensors, CoilCurrents, FaultStatus
from rosgraph_msgs.msg import Clock

from amb_driver.framework.node_processes import NodeProcess
from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS, SAMPLE_QOS
from graph_probe import GraphProbe

pytestmark = pytest.mark.ros

DISCOVERY_S = 30.0  # process start-up plus DDS discovery on a loaded 2-core machine


class Responder:
    """Plays the stabilizer: answers each sensor sample, optionally with a chosen command."""

    def __init__(self, probe: GraphProbe, answer=None) -> None:
        self.probe = probe
        self.sensors: dict[int, BearingSensors] = {}
        self.faults: list[FaultStatus] = []
        self.clock: list[float] = []
        self.answer = answer or (lambda msg: (msg.sample, [0.0] * 4))
        self.enabled = True
        node = probe.node
        self.pub = node.create_publisher(CoilCurrents, "/amb/currents", SAMPLE_QOS)
        node.create_subscription(BearingSensors, "/amb/sensors", self.on_sensors, MONITOR_QOS)
        node.create_subscription(FaultStatus, "/amb/fault", self.faults.append, EVENT_QOS)
        node.create_subscription(Clock, "/clock",
                                 lambda m: self.clock.append(m.clock.sec + 1e-9 * m.clock.nanosec), 10)

    def on_sensors(self, msg: BearingSensors) -> None:
        self.sensors[msg.sample] = msg
        if not self.enabled:
            return
        reply = self.answer(msg)
        if reply is None:
            return
        sample, currents = reply
        out = CoilCurrents(sample=sample)
        out.header = msg.header
        out.currents = np.asarray(currents, dtype=float)
        self.pub.publish(out)


@pytest.fixture
def probe():
    p = GraphProbe("test_driver_probe")
    yield p
    p.close()


def start_driver(tmp_path, **params) -> NodeProcess:
    node = NodeProcess("amb_driver", "amb_driver_node", params, log_dir=tmp_path)
    node.start()
    return node


def test_lockstep_publishes_every_sample_once_and_waits_for_each_answer(probe, tmp_path):
    r = Responder(probe)
    driver = start_driver(tmp_path, max_samples=300)
    try:
        assert probe.spin_until(lambda: driver.process.poll() is not None, 120), driver.log_text()
        probe.spin_for(0.3)
        assert driver.process.returncode == 0, driver.log_text()
        assert sorted(r.sensors) == list(range(300))
        # Header stamps are k * Ts exactly (10 kHz), /clock every 10 samples.
        stamps = np.array([r.sensors[k].header.stamp.sec + 1e-9 * r.sensors[k].header.stamp.nanosec
                           for k in range(300)])
        np.testing.assert_allclose(np.diff(stamps), 1e-4, atol=2e-9)
        assert len(r.clock) == 30 and r.clock[:3] == pytest.approx([0.0, 1e-3, 2e-3], abs=1e-9)
        assert "done after 300 samples: 300 commands applied, 0 refused" in driver.log_text()
    finally:
        driver.stop()


@pytest.mark.parametrize("currents", [[0.0] * 4, [10.0, -10.0, 10.0, -10.0]], ids=["bias only", "full current"])
def test_a_touchdown_is_reported_once_and_the_backup_bearings_hold_the_rotor(probe, tmp_path, currents):
    """Bias current only, or every axis driven to I_max into the backup bearings: the rotor touches
    down, the driver reports it once as a FAULT and runs on, and every reading stays finite and
    within the probes' 500 um range (the backups stop the rotor at their 225 um clearance plus the
    contact's give under at most the bearings' saturated force)."""
    r = Responder(probe, answer=lambda msg: (msg.sample, currents))
    driver = start_driver(tmp_path, max_samples=3000)
    try:
        assert probe.spin_until(lambda: driver.process.poll() is not None, 180), driver.log_text()
        probe.spin_for(0.3)
        touched = [k for k, m in sorted(r.sensors.items()) if m.touchdown]
        assert touched, "the rotor never reached the backup bearings"
        positions = np.array([r.sensors[k].positions for k in sorted(r.sensors)])
        assert np.all(np.isfinite(positions)), "touchdown produced non-finite positions"
        assert np.abs(positions).max() < 450e-6, np.abs(positions).max()
        reports = [f for f in r.faults if f.code == "touchdown" and f.source == "amb_driver"]
        assert len(reports) == 1 and reports[0].level == FaultStatus.FAULT and reports[0].sample == touched[0], \
            [(f.code, f.sample) for f in r.faults]
        assert "done after 3000 samples" in driver.log_text()
    finally:
        driver.stop()


def test_bad_commands_are_refused_counted_reported_and_the_driver_keeps_running(probe, tmp_path):
    bad = {3: (3, [math.nan, 0, 0, 0]), 5: (4, [0, 0, 0, 0]), 7: (7, [0, math.inf, 0, 0])}

    def answer(msg):
        k = msg.sample
        if k in bad:
            s, cur = bad.pop(k)
            out = CoilCurrents(sample=s)
            out.currents = np.asarray(cur, dtype=float)
            r.pub.publish(out)  # the bad one first, then the good answer
        return (k, [0.0] * 4)

    r = Responder(probe, answer)
    driver = start_driver(tmp_path, max_samples=20)
    try:
        assert probe.spin_until(lambda: driver.process.poll() is not None, 120), driver.log_text()
        probe.spin_for(0.5)
        assert driver.process.returncode == 0
        assert sorted(r.sensors) == list(range(20)), "a refused command cost a sample"
        codes = {f.code for f in r.faults if f.level == FaultStatus.WARN}
        assert {"non_finite", "wrong_sample"} <= codes, [f.code for f in r.faults]
        log = driver.log_text()
        assert "3 refused" in log and "refused command for sample 3" in log
    finally:
        driver.stop()


def test_missing_command_times_out_to_the_safe_state(probe, tmp_path):
    r = Responder(probe, lambda msg: (msg.sample, [0.0] * 4) if msg.sample < 10 else None)
    driver = start_driver(tmp_path, command_timeout_s=0.5)
    try:
        assert probe.spin_until(lambda: any(f.code == "command_timeout" for f in r.faults), 60), \
            driver.log_text()
        fault = next(f for f in r.faults if f.code == "command_timeout")
        assert fault.level == FaultStatus.FAULT and fault.sample == 10
        assert fault.residual >= 0.5 and fault.threshold == 0.5
        probe.spin_for(0.5)
        assert max(r.sensors) == 10, "the driver stepped on without a command"
        assert driver.running(), "the driver died instead of holding its safe state"
        assert "safe state" in driver.log_text()
    finally:
        driver.stop()


def test_parameters_are_validated_with_reasons(probe, tmp_path):
    Responder(probe)
    driver = start_driver(tmp_path)
    try:
        results = probe.set_parameters("/amb_driver", {"spin_setpoint_hz": -5.0}, timeout_s=DISCOVERY_S)
        assert not results[0].successful and "spin_setpoint_hz" in results[0].reason
        assert "[0, 833]" in results[0].reason  # the rig file's rated speed
        results = probe.set_parameters("/amb_driver", {"mode": "realtime"})  # fixed at start-up: read-only
        assert not results[0].successful and results[0].reason == "Trying to set a read-only parameter: mode."
        results = probe.set_parameters("/amb_driver", {"disturbances.hum.enabled": False})
        assert results[0].successful, results[0].reason
        results = probe.set_parameters("/amb_driver", {"spin_setpoint_hz": 200.0})
        assert results[0].successful, results[0].reason
        assert driver.running()
    finally:
        driver.stop()


def test_the_cut_is_parameters_refused_with_the_range_and_started_only_while_spinning(probe, tmp_path):
    """cutting.* (amb_driver.cutting): a feed of 0 is refused with its range and nothing changes; a
    cut at standstill is refused with the reason; once the spindle turns the cut starts, and the
    driver's diagnostics show it engaging; a retract (the fault monitor's fallback) is accepted."""
    from diagnostic_msgs.msg import DiagnosticArray

    responder = Responder(probe)
    status: list = []
    probe.node.create_subscription(DiagnosticArray, "/diagnostics",
                                   lambda m: status.extend(s for s in m.status if "amb_driver" in s.name), 10)
    driver = start_driver(tmp_path)
    try:
        results = probe.set_parameters("/amb_driver", {"cutting.feed_mm_per_s": 0.0}, timeout_s=DISCOVERY_S)
        assert not results[0].successful
        assert results[0].reason.startswith("cutting.feed_mm_per_s: 0.0 is outside the accepted range (0, 100] mm/s")
        results = probe.set_parameters("/amb_driver", {"cutting.enabled": True})
        assert not results[0].successful and "a cut needs at least 1 Hz" in results[0].reason
        assert probe.set_parameters("/amb_driver", {"spin_setpoint_hz": 100.0})[0].successful
        assert probe.spin_until(lambda: any(m.spin_hz > 5.0 for m in list(responder.sensors.values())[-5:]),
                                DISCOVERY_S)
        results = probe.set_parameters("/amb_driver", {"cutting.enabled": True, "cutting.feed_mm_per_s": 3.5})
        assert all(r.successful for r in results), [r.reason for r in results]

        def cut_state() -> str:
            values = {v.key: v.value for s in status[-3:] for v in s.values}
            return values.get("cut", "")

        assert probe.spin_until(lambda: cut_state() in ("engaging", "cutting"), DISCOVERY_S), cut_state()
        assert probe.set_parameters("/amb_driver", {"cutting.enabled": False})[0].successful
        assert driver.running()
    finally:
        driver.stop()


def test_malformed_rig_file_stops_start_up_with_the_field_named(tmp_path):
    rig = tmp_path / "bad_rig.yaml"
    rig.write_text("name: broken\nformat_version: 7\n")
    driver = start_driver(tmp_path, rig_file=str(rig))
    code = driver.wait(60)
    assert code == 2, driver.log_text()
    assert "rig_file" in driver.log_text() and "format_version" in driver.log_text()


def test_realtime_mode_holds_the_latest_command_and_counts_missing_ones(probe, tmp_path):
    r = Responder(probe)
    driver = start_driver(tmp_path, mode="realtime", realtime_rate_factor=0.05, max_samples=200,
                          command_timeout_s=5.0)
    try:
        assert probe.spin_until(lambda: len(r.sensors) >= 60, 60), driver.log_text()
        r.enabled = False  # the controller stops answering; the loop must go on at its rate
        assert probe.spin_until(lambda: driver.process.poll() is not None, 60), driver.log_text()
        probe.spin_for(0.3)
        assert sorted(r.sensors) == list(range(200)), "real-time mode skipped or repeated a sample"
        log = driver.log_text()
        missing = int(re.search(r"(\d+) missing", log).group(1))
        assert missing >= 100, log
    finally:
        driver.stop()
