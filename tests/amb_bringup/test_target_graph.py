"""The graph on a real-time I/O target (issue #28): the reference target (the simulator behind the
datagram protocol, in real time, in a process of its own), the driver's ``target`` backend in
``mode realtime``, and the unchanged stabilizer.

The target runs at 100 samples per wall second (rate factor 0.01): this graph's processes exchange
one message per sample and keep up with that on a loaded 2-core machine; 10 kHz is the in-process
loop's business. Each run's simulated time is what the assertions are about, not its wall time."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from amb_bringup.graph import amb_graph
from amb_driver.framework.bags import read_samples

pytestmark = [pytest.mark.ros, pytest.mark.slow]

RATE_FACTOR = 0.01
START_S = 60.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Target:
    """The reference target as a process (``ros2 run amb_driver reference_target``), on free ports."""

    def __init__(self, log_dir: Path, *faults: str) -> None:
        self.port, self.host_port = free_port(), free_port()
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log = log_dir / "reference_target.log"
        self.process = subprocess.Popen(
            [sys.executable, "-m", "amb_driver.reference_target", "--rate-factor", str(RATE_FACTOR),
             "--port", str(self.port), "--host-port", str(self.host_port), *faults],
            stdout=self.log.open("w"), stderr=subprocess.STDOUT)

    def driver_parameters(self, **more) -> dict:
        return {"backend": "target", "mode": "realtime", "target.port": self.port,
                "target.local_port": self.host_port, "command_timeout_s": 10.0, "target.timeout_s": 2.0,
                "target.late_after_s": 1.0, **more}

    def stop(self) -> None:
        self.process.terminate()
        self.process.wait(timeout=10)


def replayed_currents(controller_file, bag: Path, n: int, log_dir: Path, probe_name: str) -> dict:
    """The currents a fresh stabilizer answers with when ``bag`` is replayed into it in lockstep
    (the replay backend), by sample, once ``n`` samples have been answered."""
    NodeGraph, GraphProbe = graph_env()
    from amb_msgs.msg import BearingSensors, CoilCurrents
    from amb_driver.framework.qos import MONITOR_QOS

    definition = amb_graph(controller_file, listeners=1, driver_parameters={"backend": "replay", "replay.bag": str(bag)})
    probe = GraphProbe(probe_name)
    again: dict[int, np.ndarray] = {}
    probe.node.create_subscription(CoilCurrents, "/amb/currents",
                                   lambda m: again.setdefault(m.sample, np.array(m.currents)), MONITOR_QOS)
    probe.node.create_subscription(BearingSensors, "/amb/sensors", lambda m: None, MONITOR_QOS)
    try:
        processes = definition.processes()
        with NodeGraph(processes.all, log_dir=log_dir, stop_last=definition.stop_last):
            assert probe.spin_until(lambda: len(again) >= n, START_S), (len(again), processes.driver.log_text())
    finally:
        probe.close()
    return again


def graph_env():
    from amb_driver.framework.node_processes import NodeGraph
    from graph_probe import GraphProbe
    return NodeGraph, GraphProbe


def test_the_reference_target_levitates_and_spins_at_200_hz_and_its_recording_replays(controller_file, tmp_path):
    """1000 samples over the target with the spin commanded to 200 Hz at run time (ramp 10 kHz/s):
    the rotor levitates within 10 um RMS at 200 Hz (the lockstep graph gives about 5 um there; the
    bound leaves room for the holds a late command costs), far from the 225 um backup clearance;
    every sample reaches the recorder, once and in order. Replayed in lockstep into a fresh
    stabilizer, the bag gives the recorded currents to round-off (1e-12 A): a run on the target
    replays like a simulated one."""
    NodeGraph, GraphProbe = graph_env()
    from amb_msgs.msg import BearingSensors
    from amb_driver.framework.qos import MONITOR_QOS

    target = Target(tmp_path / "logs")
    bag = tmp_path / "on_target"
    probe = GraphProbe("test_target_probe")
    heard: list[int] = []
    probe.node.create_subscription(BearingSensors, "/amb/sensors", lambda m: heard.append(m.sample), MONITOR_QOS)
    try:
        definition = amb_graph(controller_file, n_samples=1000, record=bag,
                               description={"run": "reference target"}, driver_parameters=target.driver_parameters())
        processes = definition.processes()
        with NodeGraph(processes.all, log_dir=tmp_path / "logs", stop_last=definition.stop_last):
            assert probe.spin_until(lambda: bool(heard), START_S), processes.driver.log_text()
            result = probe.set_parameters("/amb_driver", {"spin_ramp_hz_per_s": 1e4, "spin_setpoint_hz": 200.0},
                                          atomically=True)
            assert all(r.successful for r in result), [r.reason for r in result]
            assert probe.spin_until(lambda: processes.driver.process.poll() is not None, START_S), \
                processes.driver.log_text()
            log = processes.driver.log_text()
    finally:
        target.stop()
        probe.close()
    assert processes.driver.process.returncode == 0, log
    assert "I/O target at 127.0.0.1" in log and "realtime mode" in log
    got = read_samples(bag, "/amb/sensors", ("positions", "spin_hz", "touchdown"), expected=(0, 999))
    assert not got["missing"] and not got["duplicates"], (got["missing"], got["duplicates"])
    x = got["positions"]
    assert got["spin_hz"][-1] == 200.0 and not got["touchdown"].any()
    spinning = np.flatnonzero(got["spin_hz"] == 200.0)
    assert spinning.size >= 500, spinning.size
    rms = np.sqrt(np.mean(x[-400:] ** 2, axis=0))
    assert np.all(rms < 10e-6) and np.abs(x).max() < 50e-6, (rms, np.abs(x).max())

    # The replay: lockstep, the whole recording, into a fresh stabilizer; this test hears its currents.
    again = replayed_currents(controller_file, bag, 1000, tmp_path / "replay_logs", "test_target_replay_probe")
    recorded = read_samples(bag, "/amb/currents", ("currents",), expected=(0, 999))
    assert not recorded["missing"] and sorted(again) == list(range(1000))
    assert np.max(np.abs(np.array([again[k] for k in range(1000)]) - recorded["currents"])) <= 1e-12


def test_wire_faults_are_counted_and_reported_and_the_rotor_stays_levitated(controller_file, tmp_path):
    """The target loses, duplicates, reorders, truncates and corrupts some of its samples, reboots
    at sample 600 and falls silent after 900; a foreign sender writes to the driver's port. Each
    class reaches /amb/fault (the reboot and the silence as FAULTs) and the driver's diagnostics,
    the driver runs on, and the rotor stays levitated at 200 Hz through all of it up to the silence
    (within 50 um: a reboot costs a few samples of bias only)."""
    NodeGraph, GraphProbe = graph_env()
    from diagnostic_msgs.msg import DiagnosticArray
    from amb_msgs.msg import BearingSensors, FaultStatus
    from amb_driver.framework.diagnostics import DIAGNOSTICS_QOS
    from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS

    target = Target(tmp_path / "logs", "--lose-every", "37", "--duplicate-every", "41", "--reorder-every", "43",
                    "--truncate-every", "47", "--corrupt-every", "53", "--first-sample", "100",
                    "--restart-at", "600", "--silent-after", "900", "--spin-hz", "0")
    probe = GraphProbe("test_target_faults_probe")
    positions: dict[int, np.ndarray] = {}
    faults: list = []
    status: dict[str, str] = {}

    def on_diagnostics(msg) -> None:
        for s in msg.status:
            if s.hardware_id == "amb_driver":
                status.update({kv.key: kv.value for kv in s.values})

    probe.node.create_subscription(BearingSensors, "/amb/sensors",
                                   lambda m: positions.__setitem__(m.sample, np.array(m.positions)), MONITOR_QOS)
    probe.node.create_subscription(FaultStatus, "/amb/fault", faults.append, EVENT_QOS)
    probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, DIAGNOSTICS_QOS)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    codes = lambda: {f.code for f in faults}  # noqa: E731
    try:
        definition = amb_graph(controller_file, spin_hz=200.0, listeners=1,
                               driver_parameters=target.driver_parameters(**{"target.timeout_s": 0.5}))
        processes = definition.processes()
        with NodeGraph(processes.all, log_dir=tmp_path / "logs", stop_last=definition.stop_last) as graph:
            assert probe.spin_until(lambda: len(positions) > 200, START_S), processes.driver.log_text()
            for _ in range(3):
                stranger.sendto(b"not a sample", ("127.0.0.1", target.host_port))
            # The target's schedule starts at the first sample the host answers, host sample 0
            # when the stabilizer's first answer is in time: the silence comes after host sample
            # 900 (none is spoilt at the reboot), or a few later.
            assert probe.spin_until(lambda: max(positions) >= 900 and "wire_silent" in codes(), START_S), \
                (max(positions), codes(), processes.driver.log_text())
            probe.spin_for(1.0)  # a diagnostics period after the silence
            graph.check_alive()  # the driver runs on through every class
            log = processes.driver.log_text()
    finally:
        stranger.close()
        target.stop()
        probe.close()
    by_code = {f.code: f for f in faults}
    for kind in ("lost", "duplicated", "reordered", "truncated", "corrupted", "foreign"):
        assert f"wire_{kind}" in by_code and by_code[f"wire_{kind}"].level == FaultStatus.WARN, (kind, codes())
        assert int(status[f"wire_{kind}"]) >= 1, status
    assert by_code["wire_restart"].level == FaultStatus.FAULT and by_code["wire_silent"].level == FaultStatus.FAULT
    assert int(status["wire_foreign"]) == 3 and int(status["wire_restart"]) == 1, status
    assert "the target restarted" in log and "no sample from the target" in log
    # The target's schedule, per boot from its sample 100 on: every 37th lost, every 47th and 53rd
    # refused (lost too: they never came intact), so 45 over both boots; a reordered one came.
    assert 30 <= int(status["wire_lost"]) <= 60, status
    ks = sorted(positions)
    x = np.array([positions[k] for k in ks])
    assert ks[-1] >= 900 and np.abs(x).max() < 50e-6, (ks[-1], np.abs(x).max())
