"""The driver's own watchdog (sec. 4.4, DESIGN.md "Time"): kill the stabilizer process mid-run and
the driver must be in its safe state with a fault reported, in lockstep and in real time; the
driver's /diagnostics say so; injected faults are driver parameters, refused with a reason when
malformed."""

import time

import pytest

from amb_msgs.msg import BearingSensors, FaultStatus
from amb_driver.framework.node_processes import NodeProcess
from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS
from amb_driver.framework.wire import sample_of
from diagnostic_msgs.msg import DiagnosticArray
from graph_probe import GraphProbe


@pytest.fixture
def probe():
    p = GraphProbe("watchdog_probe")
    p.faults, p.diagnostics, p.samples = [], {}, []
    p.node.create_subscription(FaultStatus, "/amb/fault", p.faults.append, EVENT_QOS)
    p.node.create_subscription(BearingSensors, "/amb/sensors", lambda raw: p.samples.append(sample_of(raw)),
                               MONITOR_QOS, raw=True)

    def on_diag(m):
        for s in m.status:
            p.diagnostics[s.hardware_id] = {kv.key: kv.value for kv in s.values} | {"_level": s.level[0],
                                                                                    "_message": s.message}
    p.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    yield p
    p.close()


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_killing_the_stabilizer_puts_the_driver_in_its_safe_state(probe, controller_file, tmp_path, mode):
    driver = NodeProcess("amb_driver", "amb_driver_node", {
        "mode": mode, "command_timeout_s": 0.5, "wait_for_subscribers": 2, "realtime_rate_factor": 0.2,
    }, log_dir=tmp_path)
    stabilizer = NodeProcess("amb_control", "amb_stabilizer_node", {
        "controller_file": str(controller_file), "use_sim_time": mode == "lockstep"}, log_dir=tmp_path)
    try:
        stabilizer.start()
        driver.start()
        # Levitating: well past start-up (2000 samples, 0.2 s simulated).
        assert probe.spin_until(lambda: len(probe.samples) > 2000, 90.0), driver.log_text()[-2000:]
        stabilizer.process.kill()  # SIGKILL: no goodbye on the graph
        stabilizer.process.wait(10)
        killed_at = time.monotonic()

        # Either watchdog may fire first: the controller's publisher leaving the graph, or the
        # 0.5 s command timeout (DDS may take longer to notice a killed process). In real time the
        # last command is held until then, and the rotor may touch down first: a FAULT of its own.
        watchdogs = ("controller_lost", "command_timeout")

        def watchdog_faults():
            return [f for f in probe.faults if f.source == "amb_driver" and f.level == FaultStatus.FAULT
                    and f.code in watchdogs]

        def safe():
            return probe.diagnostics.get("amb_driver", {}).get("safe_state") == "true" and bool(watchdog_faults())
        assert probe.spin_until(safe, 30.0), (probe.diagnostics.get("amb_driver"), driver.log_text()[-2000:])
        fault = watchdog_faults()[0]
        others = {f.code for f in probe.faults if f.source == "amb_driver" and f.level == FaultStatus.FAULT} - set(watchdogs)
        assert others <= ({"touchdown"} if mode == "realtime" else set()), others
        assert "safe state" in fault.detail
        # Within the command timeout and the 50 ms watchdog tick (the driver publishes its
        # diagnostics on entering the safe state), plus 4 s for a loaded machine's DDS and probe
        # (a CI run once took 3.4 s beyond the timeout and the tick, then waiting on the 1 s
        # diagnostics period as well).
        assert time.monotonic() - killed_at < 0.5 + 0.05 + 4.0
        assert driver.running()  # the driver reports; it does not die with its controller
        d = probe.diagnostics["amb_driver"]
        assert d["_level"] == 2 and d["mode"] == mode  # ERROR while in the safe state
        if mode == "realtime":
            # Real time runs on in the safe state (bias only): samples keep coming.
            n = len(probe.samples)
            assert probe.spin_until(lambda: len(probe.samples) > n + 100, 10.0)
    finally:
        stabilizer.stop()
        driver.stop()


def test_fault_parameters_are_validated_and_injected(probe, tmp_path):
    driver = NodeProcess("amb_driver", "amb_driver_node", {"wait_for_subscribers": 0, "max_samples": 0},
                         log_dir=tmp_path)
    try:
        driver.start()
        bad = [({"fault.kind": "meteor"}, "fault.kind"),
               ({"fault.gain": 3.0}, "fault.gain"),
               ({"fault.axis": "Z"}, "fault.axis"),
               ({"fault.kind": "sensor_gain", "fault.gain": "half"}, "fault.gain")]
        for values, name in bad:
            results = probe.set_parameters("/amb_driver", values, atomically=True)
            assert not results[0].successful and name in results[0].reason, (values, results[0].reason)
        ok = probe.set_parameters("/amb_driver", {"fault.kind": "actuator_gain", "fault.gain": 0.7,
                                                  "fault.at_sample": 100}, atomically=True)
        assert ok[0].successful, ok[0].reason
        assert probe.spin_until(lambda: "actuator_gain on V13, gain 0.7, from sample 100"
                                in probe.diagnostics.get("amb_driver", {}).get("injected_faults", ""), 10.0)
        cleared = probe.set_parameters("/amb_driver", {"fault.kind": "none"}, atomically=True)
        assert cleared[0].successful
        assert probe.spin_until(lambda: probe.diagnostics.get("amb_driver", {}).get("injected_faults") == "", 10.0)
    finally:
        driver.stop()
