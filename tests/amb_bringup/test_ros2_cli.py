"""The graph under the upstream ROS 2 command line, as a user of a stock Jazzy install drives it:
``ros2 launch`` of each shipped launch file levitates the rotor; ``ros2 node list``, ``ros2 param
get|set|describe``, ``ros2 service call``, ``ros2 topic hz`` and ``ros2 topic echo`` work on the
running graph and leave the loop undisturbed; Ctrl-C ends every node cleanly.

One launch per launch file, several checks on each running graph. Skipped, saying so, where neither
``ros2`` is on PATH nor the upstream command line wheels are importable
(``../shared/clients/install.sh`` installs them; ``.ci/run`` does where they are beside the clone).
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

_ROS2 = shutil.which("ros2")
if _ROS2 is None or any(importlib.util.find_spec(m) is None for m in ("ros2cli", "ros2launch", "launch_ros")):
    pytest.skip("the upstream ROS 2 command line is not here: no `ros2` on PATH with ros2cli, ros2launch and "
                "launch_ros importable (a stock Jazzy install, or ../shared/clients/install.sh into the venv)",
                allow_module_level=True)

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from amb_msgs.msg import BearingSensors, FaultStatus  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from amb_driver.framework.diagnostics import DIAGNOSTICS_QOS, FINAL_KEY  # noqa: E402
from amb_driver.framework.qos import EVENT_QOS  # noqa: E402
from amb_driver.framework.wire import unpack_sensor_sample  # noqa: E402
from graph_probe import GraphProbe  # noqa: E402

#: Bounded waits, wall time on a loaded 2-core machine: a ros2 command (its Python start and DDS
#: discovery), the graph's start (node imports, discovery, the controller file's checks), the exit.
COMMAND_S = 60.0
START_S = 120.0
EXIT_S = 30.0

#: "Levitated": every sensor position within 25 um of the centre and no touchdown. The backup
#: bearings' clearance is 225 um (config/spindle.yaml); the LQGi holds the rotor within about a
#: micrometre at standstill, and the orbit of the tracking graph is 7.5 um in amplitude.
LEVITATED_M = 25e-6


def ros2(*args: str, timeout_s: float = COMMAND_S) -> subprocess.CompletedProcess:
    """One ``ros2`` command, as typed in a shell beside the graph; output and errors together."""
    return subprocess.run([_ROS2, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=timeout_s, stdin=subprocess.DEVNULL)


def ros2_seeing(*args: str, until=lambda text: "Node not found" not in text) -> str:
    """A ``--no-daemon`` command that first discovers the graph, run again while its answer shows it
    had not seen the graph yet (``until`` the output says it had; by default: no "Node not found"),
    as a user would type it again. Each run discovers for ``--spin-time`` (ros2cli's default 0.5 s,
    which a loaded machine can overrun: an empty node list once failed a suite); the tries are
    bounded by COMMAND_S. Only commands that change nothing when they have not seen the node are
    repeated."""
    end = time.monotonic() + COMMAND_S
    while True:
        text = ros2(*args, "--no-daemon", "--spin-time", "2").stdout
        if until(text) or time.monotonic() > end:
            return text


class Watch:
    """The test's own view of the graph: the latest sensor samples (best effort, so it can never
    hold the loop back), faults, and every node's diagnostics, final reports included."""

    def __init__(self, name: str) -> None:
        self.probe = GraphProbe(name)
        self.positions: dict[int, np.ndarray] = {}
        self.touchdown = False
        self.faults: list[FaultStatus] = []
        self.status: dict[str, dict[str, str]] = {}
        self.finals: dict[str, dict[str, str]] = {}
        node = self.probe.node
        node.create_subscription(BearingSensors, "/amb/sensors", self._on_sensors,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT), raw=True)
        node.create_subscription(FaultStatus, "/amb/fault", self.faults.append, EVENT_QOS)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, DIAGNOSTICS_QOS)

    def _on_sensors(self, raw: bytes) -> None:
        m = unpack_sensor_sample(raw)
        self.positions[m.sample] = np.array(m.positions)
        self.touchdown |= m.touchdown

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            values = {kv.key: kv.value for kv in s.values}
            self.status[s.hardware_id] = values
            if values.get(FINAL_KEY) == "true":
                self.finals[s.hardware_id] = values

    def driver(self) -> dict[str, str]:
        return self.status.get("amb_driver", {})

    def samples_beyond(self, n: int, timeout_s: float = START_S) -> int:
        """Spin until the driver reports a sample past ``n``; returns the sample it reports."""
        assert self.probe.spin_until(lambda: int(self.driver().get("sample", -1)) > n, timeout_s), \
            f"the driver's diagnostics never reported a sample past {n}: {self.driver()}"
        return int(self.driver()["sample"])

    def assert_levitated(self) -> None:
        latest = max(self.positions)
        recent = np.array([self.positions[k] for k in sorted(self.positions)[-200:]])
        assert not self.touchdown, "touchdown"
        assert np.max(np.abs(recent)) < LEVITATED_M, (latest, np.max(np.abs(recent)))

    def assert_undisturbed(self) -> None:
        """No safe state, no refused, late or missing command (the driver's own counters), no fault."""
        d = self.driver()
        assert d.get("safe_state") == "false", d
        assert (d.get("commands_refused"), d.get("commands_late"), d.get("commands_missing")) == ("0", "0", "0"), d
        assert not [f for f in self.faults if f.level >= FaultStatus.FAULT], self.faults


class Launched:
    """``ros2 launch amb_bringup FILE args`` in a session of its own, as from a terminal, so that
    Ctrl-C (SIGINT to the process group) reaches launch and every node, as a terminal's does."""

    def __init__(self, launch_file: str, arguments: dict[str, str], log: Path) -> None:
        self.log = log
        self.out = open(log, "w")
        self.process = subprocess.Popen([_ROS2, "launch", "amb_bringup", launch_file,
                                         *(f"{k}:={v}" for k, v in arguments.items())],
                                        stdout=self.out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        start_new_session=True)

    def text(self) -> str:
        if not self.out.closed:
            self.out.flush()
        return self.log.read_text(errors="replace")

    def ctrl_c(self) -> int:
        """SIGINT to the whole group; the exit code of ``ros2 launch``."""
        os.killpg(self.process.pid, signal.SIGINT)
        try:
            return self.process.wait(timeout=EXIT_S)
        finally:
            self.close()

    def close(self) -> None:
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait()
        if not self.out.closed:
            self.out.close()


@pytest.fixture(scope="module", autouse=True)
def _stop_the_daemon():
    """`ros2 topic hz` and `ros2 service call` take no --no-daemon: stop the daemon they started
    (this session's domain only)."""
    yield
    ros2("daemon", "stop")


def _run_beside(commands: dict[str, list[str]], until: dict[str, str], out: Path, seconds: float) -> dict[str, str]:
    """Start ``commands`` together beside the loop and let them run for ``seconds`` and until each
    has exited or printed its ``until`` text (bounded by ``COMMAND_S``), then interrupt those still
    running (``ros2 topic hz`` runs until then); their outputs by name."""
    logs = {name: out / f"{name}.out" for name in commands}
    running = {}
    for name, c in commands.items():
        with open(logs[name], "w") as log:
            running[name] = subprocess.Popen([_ROS2, *c], stdout=log, stderr=subprocess.STDOUT,
                                             stdin=subprocess.DEVNULL)
    started = time.monotonic()

    def done(name: str) -> bool:
        return running[name].poll() is not None or until.get(name, "\0") in logs[name].read_text(errors="replace")

    while time.monotonic() - started < seconds or not all(done(n) for n in running):
        if time.monotonic() - started > COMMAND_S:
            break
        time.sleep(0.2)
    for p in running.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in running.values():
        try:
            p.wait(timeout=COMMAND_S)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    return {name: log.read_text(errors="replace") for name, log in logs.items()}


def _ends_cleanly(launched: Launched, watch: Watch, nodes: list[str]) -> None:
    """Ctrl-C: ``ros2 launch`` exits 0, no traceback, every node finished cleanly and its final report
    (publication counts, sent as it exits) arrived."""
    code = launched.ctrl_c()
    text = launched.text()
    watch.probe.spin_until(lambda: all(n in watch.finals for n in nodes), 10.0)
    assert code == 0, text[-3000:]
    assert "Traceback" not in text and "process has died" not in text, text[-3000:]
    assert text.count("process has finished cleanly") == len(nodes), text[-3000:]
    assert sorted(watch.finals) == sorted(nodes), (sorted(watch.finals), nodes)


def test_levitate_launch_under_the_command_line(addon_file, tmp_path):
    """``ros2 launch amb_bringup levitate.launch.py``: the rotor levitates; node list, param get,
    describe (ranges, read-only), set (refused with the spec's range; a read-only one refused),
    a service call, topic hz and echo beside the loop leave it undisturbed; Ctrl-C ends it cleanly."""
    watch = Watch("test_cli_levitate_probe")
    launched = Launched("levitate.launch.py", {"controller_file": str(addon_file["controller"])},
                        tmp_path / "launch.log")
    try:
        watch.samples_beyond(500)
        watch.assert_levitated()

        expected = {"/amb_driver", "/amb_stabilizer"}
        listed = ros2_seeing("node", "list", until=lambda text: expected <= set(text.split())).split()
        assert expected <= set(listed), listed
        got = ros2_seeing("param", "get", "/amb_driver", "spin_setpoint_hz")
        assert "Double value is: 0.0" in got, got
        described = ros2_seeing("param", "describe", "/amb_driver", "spin_setpoint_hz", "seed")
        spin, seed = described.split("Parameter name: seed")
        assert re.search(r"Type: double.*Min value: 0\.0\s+Max value: \d+", spin, re.S), described
        assert "Read only" not in spin and "Additional constraints: a number in [0, " in spin, described
        assert re.search(r"Read only: true.*Min value: 0\s+Max value: 2147483647", seed, re.S), described

        refused = ros2_seeing("param", "set", "/amb_driver", "spin_setpoint_hz", "-3")
        assert re.search(r"Setting parameter failed: spin_setpoint_hz: got -3\.0; accepted: a number in \[0, \d+",
                         refused), refused
        fixed = ros2_seeing("param", "set", "/amb_driver", "seed", "4")
        assert "Setting parameter failed: Trying to set a read-only parameter: seed." in fixed, fixed
        called = ros2("service", "call", "/amb_driver/start", "std_srvs/srv/Trigger").stdout
        assert "success=False" in called and "already running" in called, called

        before = watch.samples_beyond(0)
        beside = _run_beside({"hz": ["topic", "hz", "/amb/sensors"],
                              "echo": ["topic", "echo", "/amb/sensors", "--once", "--no-daemon"]},
                             {"hz": "average rate"}, tmp_path, seconds=4.0)
        hz, echo = beside["hz"], beside["echo"]
        rate = [float(r) for r in re.findall(r"average rate: ([\d.]+)", hz)]
        assert rate and rate[-1] > 50.0, hz  # it measured the loop (hundreds to thousands of Hz)
        assert "sample:" in echo and "positions:" in echo, echo
        watch.samples_beyond(before + 500)  # the loop ran on past the probes
        watch.probe.spin_for(1.5)  # a diagnostics report sent after them (every second)
        watch.assert_undisturbed()
        watch.assert_levitated()
        _ends_cleanly(launched, watch, ["amb_driver", "amb_stabilizer"])
    finally:
        launched.close()
        watch.probe.close()


def test_orbit_tracking_launch_under_the_command_line(addon_file, tmp_path):
    """``ros2 launch amb_bringup orbit_tracking.launch.py`` (spinning at 200 Hz, tracking the orbit
    with the repetitive add-on, the monitor beside it): five nodes, levitated, no fault; a mode switch
    with ``ros2 param set`` is taken; topic hz beside it leaves the loop undisturbed; Ctrl-C ends
    every node cleanly."""
    watch = Watch("test_cli_orbit_probe")
    launched = Launched("orbit_tracking.launch.py", {"controller_file": str(addon_file["controller"]),
                                                      "design_file": str(addon_file["path"])},
                        tmp_path / "launch.log")
    nodes = ["amb_driver", "amb_stabilizer", "amb_addon", "amb_reference", "amb_fault_monitor"]
    try:
        watch.samples_beyond(2000)
        watch.assert_levitated()
        expected = {f"/{n}" for n in nodes}
        listed = ros2_seeing("node", "list", until=lambda text: expected <= set(text.split())).split()
        assert expected <= set(listed), listed
        switched = ros2_seeing("param", "set", "/amb_addon", "mode", "peak")
        assert "Set parameter successful" in switched, switched
        assert "String value is: peak" in ros2_seeing("param", "get", "/amb_addon", "mode")

        before = watch.samples_beyond(0)
        hz = _run_beside({"hz": ["topic", "hz", "/amb/sensors"]}, {"hz": "average rate"}, tmp_path, seconds=4.0)["hz"]
        assert re.search(r"average rate: [\d.]+", hz), hz
        watch.samples_beyond(before + 500)
        watch.probe.spin_for(1.5)
        watch.assert_undisturbed()
        watch.assert_levitated()
        assert watch.status["amb_addon"].get("mode") == "peak", watch.status["amb_addon"]
        _ends_cleanly(launched, watch, nodes)
    finally:
        launched.close()
        watch.probe.close()


def test_realtime_loop_launch_under_the_command_line(addon_file, tmp_path):
    """``ros2 launch amb_bringup realtime_loop.launch.py`` on the reference target (100 samples per
    wall second, every sample published): one process whose three nodes are listed under their own
    names, the rotor levitated with the repetitive add-on paired, a params file's section for
    ``amb_loop`` applied, ``ros2 param set /amb_addon mode off`` taken; Ctrl-C ends it cleanly,
    each node's final report sent."""
    from test_target_graph import Target

    target = Target(tmp_path / "logs", "--start-on-answer")
    params = tmp_path / "loop.yaml"
    # At 100 samples per wall second the wire's default timeouts (for 10 kHz) would call it late.
    params.write_text("amb_loop:\n  ros__parameters:\n    target.timeout_s: 2.0\n    target.late_after_s: 1.0\n")
    watch = Watch("test_cli_loop_probe")
    design = addon_file["path"].with_name("addon_repetitive.npz")
    launched = Launched("realtime_loop.launch.py", {
        "controller_file": str(addon_file["controller"]), "design_file": str(design), "target_port": str(target.port),
        "local_port": str(target.host_port), "publish_every": "1", "params_file": str(params)}, tmp_path / "launch.log")
    nodes = ["amb_loop", "amb_stabilizer", "amb_addon"]
    try:
        assert watch.probe.spin_until(lambda: len(watch.positions) > 300, START_S), launched.text()[-3000:]
        watch.assert_levitated()
        expected = {f"/{n}" for n in nodes}
        listed = ros2_seeing("node", "list", until=lambda text: expected <= set(text.split())).split()
        assert expected <= set(listed), listed
        assert "Double value is: 2.0" in ros2_seeing("param", "get", "/amb_loop", "target.timeout_s")
        assert watch.probe.spin_until(lambda: watch.status.get("amb_addon", {}).get("stabilizer_pairing") == "paired",
                                      START_S), watch.status.get("amb_addon")
        switched = ros2_seeing("param", "set", "/amb_addon", "mode", "off")
        assert "Set parameter successful" in switched, switched
        before = max(watch.positions)
        assert watch.probe.spin_until(lambda: max(watch.positions) > before + 200, START_S)
        watch.assert_levitated()
        assert not [f for f in watch.faults if f.level >= FaultStatus.FAULT], watch.faults
        code = launched.ctrl_c()
        text = launched.text()
        watch.probe.spin_until(lambda: all(n in watch.finals for n in nodes), 10.0)
        assert code == 0, text[-3000:]
        assert "Traceback" not in text and "process has died" not in text, text[-3000:]
        assert text.count("process has finished cleanly") == 1, text[-3000:]
        assert sorted(watch.finals) == sorted(nodes), sorted(watch.finals)
    finally:
        launched.close()
        watch.probe.close()
        target.stop()
