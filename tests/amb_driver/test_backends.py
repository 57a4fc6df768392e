"""Driver backends and their registry (amb_driver.backends, issue #23): the installed registry holds
the simulator and replay, and the driver's ``backend`` choices are the registry's; the registry
refuses what is not a backend; the simulator backend is the simulator; and a backend written only
here, registered through real entry-point discovery, drives a lockstep run of the unchanged driver
node, which refuses what that backend cannot take with the reason.

The plug-in: ``LINEAR`` below, a linear plant per axis, y_{k+1} = pole * y_k + GAIN * u_k. A test
writes a ``<name>.dist-info`` with an ``entry_points.txt`` naming ``test_backends:LINEAR`` and
puts it, this directory and the tests directory on the driver process's PYTHONPATH, as an
installed package of its own would be."""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from importlib.metadata import EntryPoint
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from amb_driver.backends import ENTRY_POINT_GROUP, BackendContext, BackendRegistry, BackendType
from amb_driver.errors import BackendError
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.framework.sample_inputs import sample_stamp
from amb_driver.rig import AXES, load_rig
from amb_driver.simulator import SensorSample, Simulator

TESTS = Path(__file__).resolve().parent

# --- the plug-in: a backend that lives only in this test module -------------------------------------

#: m/A: each axis moves by GAIN * u per sample under u A.
GAIN = 1e-5
#: The initial position of each axis relative to ``linear_test.initial_m`` (distinct per axis, so a
#: swapped axis shows).
SHAPE = np.array([1.0, -1.0, 0.5, -0.25])


class LinearBackend:
    """Four decoupled first-order axes. No spin drive, disturbances, faults or side topics; its safe
    state is no control current, where each axis relaxes by its pole."""

    safe_state_text = "no control current (each axis relaxes by its pole)"
    notes = ()
    warnings = ()
    samples_available = None
    refusal_reason = None
    disturbances = None
    faults = None
    cutting = None
    side_topics = None
    spin_hz = 0.0

    def __init__(self, Ts: float, pole: float, initial_m: float) -> None:
        self.Ts = Ts
        self.pole = pole
        self.y = initial_m * SHAPE
        self.k = 0
        self.description = f"linear test plant, pole {pole:g}"

    def read(self) -> SensorSample:
        return SensorSample(self.k, self.y.copy(), np.zeros(2), 0.0, 0.0, np.zeros(2), False)

    def write(self, currents: np.ndarray) -> None:
        self.y = self.pole * self.y + GAIN * np.asarray(currents, dtype=float)
        self.k += 1

    def write_safe(self) -> None:
        self.y = self.pole * self.y
        self.k += 1

    def set_spin(self, setpoint_hz: float, ramp_hz_per_s: float) -> None:
        raise BackendError("spin", "backend linear_test is a plant without a spin drive")

    def health(self) -> dict[str, Any]:
        return {"linear_test_y0": float(self.y[0])}


def open_linear(context: BackendContext, values: Mapping[str, Any]) -> LinearBackend:
    return LinearBackend(context.rig.Ts, values["linear_test.pole"], values["linear_test.initial_m"])


LINEAR = BackendType("linear_test", "four first-order axes (a test's plug-in)", (
    ParameterSpec("linear_test.pole", float, 0.9, "each axis' pole", lo=-0.999, hi=0.999, runtime=False),
    ParameterSpec("linear_test.initial_m", float, 0.0, "initial position scale, m", lo=-1e-3, hi=1e-3,
                  runtime=False),
), open_linear)


def linear_run(pole: float, initial_m: float, feedback_a_per_m: float, n: int) -> np.ndarray:
    """The positions of n samples under u_k = -feedback * y_k, computed as the backend and the
    responder below compute them (the same float64 operations in the same order)."""
    y = initial_m * SHAPE
    out = []
    for _ in range(n):
        out.append(y.copy())
        u = -feedback_a_per_m * y
        y = pole * y + GAIN * u
    return np.array(out)


# --- unit ---------------------------------------------------------------------------------------------


def test_the_installed_registry_lists_the_simulator_and_replay():
    registry = BackendRegistry.installed()
    assert {"simulator", "replay"} <= set(registry.names)
    assert registry.names == tuple(sorted(registry.names))
    replay = registry.get("replay")
    assert replay.name == "replay" and registry.get("simulator").parameters == ()
    # The replay's parameters keep their names (scenarios, tests and bags' descriptions use them).
    assert [s.name for s in replay.parameters] == ["replay.bag", "replay.start_s", "replay.loop", "replay.topics"]
    assert not any(s.runtime for s in replay.parameters)


def _registry(*entries: tuple[str, str]) -> BackendRegistry:
    return BackendRegistry([EntryPoint(name, value, ENTRY_POINT_GROUP) for name, value in entries])


def test_the_registry_refuses_what_is_not_a_backend_naming_the_entry():
    registry = _registry(("replay", "amb_driver.replay:REPLAY"), ("twice", "amb_driver.replay:REPLAY"),
                         ("twice", "amb_driver.simulator_backend:SIMULATOR"), ("axes", "amb_driver.rig:AXES"),
                         ("other", "amb_driver.replay:REPLAY"), ("gone", "amb_driver.no_such_module:X"))
    assert registry.get("replay").name == "replay"
    for name, pattern in (
            ("nonesuch", r"^backend: got 'nonesuch'; accepted: one of 'axes', 'gone', 'other', 'replay', 'twice'$"),
            ("twice", r"^backend: 'twice' is registered more than once \(amb_driver.replay:REPLAY, "),
            ("axes", r"^backend: 'axes' \(amb_driver.rig:AXES\) is a tuple, not an amb_driver.backends.BackendType"),
            ("other", r"^backend: 'other' .* under another name than its own, 'replay'"),
            ("gone", r"^backend: 'gone' .* could not be loaded: ModuleNotFoundError")):
        with pytest.raises(BackendError, match=pattern):
            registry.get(name)


def test_a_backend_type_checks_its_parameters_before_it_opens():
    context = BackendContext(load_rig())
    for values, pattern in (({"linear_test.pole": 1.5}, r"^linear_test.pole: got 1.5; accepted: a number in \[-0.999, 0.999\]"),
                            ({"linear_test.gain": 1.0}, r"^linear_test.gain: unknown parameter; known: ")):
        with pytest.raises(BackendError, match=pattern):
            LINEAR.open(context, values)
    assert LINEAR.open(context).pole == 0.9  # the defaults for what is left out
    spec = ParameterSpec("pole", float, 0.9, "misnamed", runtime=False)
    with pytest.raises(BackendError, match=r"^pole: a parameter of backend linear_test must be named 'linear_test.<field>'"):
        BackendType("linear_test", "", (spec,), open_linear)
    spec = ParameterSpec("linear_test.pole", float, 0.9, "changeable")
    with pytest.raises(BackendError, match=r"^linear_test.pole: .* a start-up value; accepted: runtime=False"):
        BackendType("linear_test", "", (spec,), open_linear)


def test_the_simulator_backend_is_the_simulator():
    """Exact equality: the backend hands the same currents to the same seeded simulator, its safe
    state is the zero command, so every reading is the same float."""
    rig = load_rig()
    backend = BackendRegistry.installed().get("simulator").open(BackendContext(rig, seed=7))
    sim = Simulator(rig, seed=7)
    assert backend.disturbances is not None and backend.faults is not None and backend.side_topics is None
    assert backend.safe_state_text == "control currents zero, bias only" and backend.samples_available is None
    backend.set_spin(100.0, 1e4)
    sim.set_spin(100.0, 1e4)
    rng = np.random.default_rng(1)
    for k in range(40):
        a, b = backend.read(), sim.measure()
        assert a.k == b.k == k and np.array_equal(a.positions, b.positions) and a.spin_hz == b.spin_hz
        if k % 10 == 9:
            backend.write_safe()
            sim.step(np.zeros(len(AXES)))
        else:
            u = rng.normal(0.0, 0.1, 4)
            backend.write(u)
            sim.step(u)
    assert np.array_equal(backend.sim.state, sim.state)


# --- on the graph -------------------------------------------------------------------------------------

DISCOVERY_S = 60.0  # process start-up plus DDS discovery on a loaded 2-core machine


def plugin_environment(root: Path) -> dict[str, str]:
    """The child environment of a driver that finds ``LINEAR`` by entry-point discovery: a
    dist-info under ``root`` naming it, with this directory (its module) and the tests directory
    ahead of the inherited PYTHONPATH (``NodeProcess.start`` merges it over os.environ)."""
    dist = root / "amb_test_backends-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: amb-test-backends\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\nlinear_test = test_backends:LINEAR\n")
    path = [str(root), str(TESTS), str(TESTS.parent)] + [p for p in os.environ.get("PYTHONPATH", "").split(":") if p]
    return {"PYTHONPATH": ":".join(path)}


def _start_up_failure(tmp_path: Path, params: dict, env: dict | None = None) -> str:
    """The log of a driver that must refuse to start (exit code 2)."""
    from amb_driver.framework.node_processes import NodeProcess

    driver = NodeProcess("amb_driver", "amb_driver_node", params, log_dir=tmp_path)
    driver.start(env)
    try:
        code = driver.wait(DISCOVERY_S)
    finally:
        driver.stop()
    assert code == 2, driver.log_text()
    return driver.log_text()


@pytest.mark.ros
def test_the_drivers_backend_choices_are_the_registrys(tmp_path):
    """Without the plug-in on its path the driver offers the installed three; with it, four, and
    the plug-in's parameters are checked against its specs at start-up."""
    log = _start_up_failure(tmp_path / "plain", {"backend": "nonesuch"})
    assert "backend: got 'nonesuch'; accepted: one of 'replay', 'simulator', 'target'\n" in log, log
    env = plugin_environment(tmp_path / "site")
    log = _start_up_failure(tmp_path / "plugged", {"backend": "nonesuch"}, env)
    assert "accepted: one of 'linear_test', 'replay', 'simulator', 'target'\n" in log, log
    log = _start_up_failure(tmp_path / "bad_pole", {"backend": "linear_test", "linear_test.pole": 2.0}, env)
    assert "linear_test.pole: got 2.0; accepted: a number in [-0.999, 0.999]" in log, log


@pytest.mark.ros
def test_a_backend_from_a_test_module_drives_the_unchanged_driver_in_lockstep(tmp_path):
    """The driver with ``backend:=linear_test``, answered by a proportional controller
    u_k = -K y_k from this process. While it waits for the answer to sample 0 (start-up allows
    that wait up to startup_timeout_s), changes the plug-in cannot take are refused, each with its
    reason naming the parameter and the backend, and the driver runs on; then 300 samples in
    lockstep. The published positions equal the recurrence computed here exactly: the float64
    values cross the wire unchanged and both sides do the same operations in the same order."""
    from amb_msgs.msg import BearingSensors, CoilCurrents
    from amb_driver.framework.node_processes import NodeProcess
    from amb_driver.framework.qos import MONITOR_QOS, SAMPLE_QOS
    from graph_probe import GraphProbe

    pole, initial_m, feedback, n = 0.95, 2e-5, 2000.0, 300
    probe = GraphProbe("test_backends_probe")
    sensors: dict[int, BearingSensors] = {}
    answering = [False]
    pub = probe.node.create_publisher(CoilCurrents, "/amb/currents", SAMPLE_QOS)

    def answer(msg: BearingSensors) -> None:
        out = CoilCurrents(header=msg.header, sample=msg.sample)
        out.currents = -feedback * np.asarray(msg.positions)
        pub.publish(out)

    def on_sensors(msg: BearingSensors) -> None:
        sensors.setdefault(msg.sample, []).append(msg)
        if answering[0]:
            answer(msg)

    probe.node.create_subscription(BearingSensors, "/amb/sensors", on_sensors, MONITOR_QOS)
    driver = NodeProcess("amb_driver", "amb_driver_node", {
        "backend": "linear_test", "linear_test.pole": pole, "linear_test.initial_m": initial_m,
        "max_samples": n}, log_dir=tmp_path)
    driver.start(plugin_environment(tmp_path / "site"))
    try:
        assert probe.spin_until(lambda: 0 in sensors, DISCOVERY_S), driver.log_text()
        for values, reason in (
                ({"disturbances.hum.enabled": False},
                 "disturbances.hum.enabled: backend linear_test has no disturbances; the change is refused"),
                ({"fault.kind": "sensor_gain"}, "fault.kind: backend linear_test has no fault injection"),
                ({"spin_setpoint_hz": 100.0}, "spin_setpoint_hz: backend linear_test is a plant without a spin drive"),
                # A start-up parameter's descriptor is read-only (ros_parameters.py): rclpy refuses first.
                ({"linear_test.pole": 0.5}, "Trying to set a read-only parameter: linear_test.pole.")):
            result, = probe.set_parameters("/amb_driver", values, timeout_s=DISCOVERY_S)
            assert not result.successful and result.reason.startswith(reason), (values, result.reason)
        assert driver.running(), driver.log_text()
        answering[0] = True
        answer(sensors[0][0])
        assert probe.spin_until(lambda: driver.process.poll() is not None, DISCOVERY_S), driver.log_text()
        probe.spin_until(lambda: len(sensors) >= n, 10)
    finally:
        driver.stop()
        probe.close()
    log = driver.log_text()
    assert driver.process.returncode == 0, log
    assert sorted(sensors) == list(range(n)) and all(len(v) == 1 for v in sensors.values())
    positions = np.array([sensors[k][0].positions for k in range(n)])
    assert np.array_equal(positions, linear_run(pole, initial_m, feedback, n))
    assert all((m.header.stamp.sec, m.header.stamp.nanosec) == sample_stamp(k, 1e-4)
               for k, (m,) in sensors.items())
    assert all(m.spin_hz == 0.0 and not m.touchdown for (m,) in sensors.values())
    assert "linear test plant, pole 0.95, 10000 Hz, lockstep mode" in log
    assert re.search(rf"done after {n} samples: {n} commands applied, 0 refused", log), log
