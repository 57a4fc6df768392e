"""The real-time loop's own process (issue #28, ``amb_bringup.loop_process``) without ROS: what
crosses to it steps on as it would have here, its reports never block it, and a loop that cannot
start says why."""

from __future__ import annotations

import math
import os
import pickle
import threading
import time

import numpy as np
import pytest

from amb_driver.closed_loop import LoopSample

KINDS = ("repetitive", "peak", "phase_comp", "afc", "adaptive_im", "rhac", "decoupling")


@pytest.fixture(scope="module")
def designs(addon_file, adaptive_im_file, prediction_files, tmp_path_factory):
    """A design file of every registered add-on kind for the add-on pair's LQGi."""
    from amb_control.addons.afc import design_afc

    afc = tmp_path_factory.mktemp("afc") / "afc.npz"
    design_afc(str(addon_file["model"]), str(addon_file["controller"]), str(afc), speeds_hz=(50.0, 100.0, 200.0))
    folder = addon_file["path"].parent
    return {"repetitive": folder / "addon_repetitive.npz", "peak": folder / "addon_peak.npz",
            "phase_comp": folder / "addon_phase_comp.npz", "afc": afc, "adaptive_im": adaptive_im_file["path"],
            "rhac": prediction_files["rhac"], "decoupling": prediction_files["decoupling"]}


def _measurements(n: int, seed: int = 3):
    """Sensor samples of a spinning rotor: 1 um lines at 200 Hz and 450 Hz and noise on each probe,
    with the encoder angle, the spin and currents."""
    rng = np.random.default_rng(seed)
    t = 1e-4 * np.arange(n)
    y = 1e-6 * (np.sin(2 * np.pi * 200.0 * t[:, None] + np.array([0.0, 1.6, 0.3, 1.9]))
                + np.sin(2 * np.pi * 450.0 * t[:, None])) + 2e-8 * rng.standard_normal((n, 4))
    u = 0.1 * rng.standard_normal((n, 4))
    return y, [LoopSample(k, (2 * np.pi * 200.0 * t[k]) % (2 * np.pi), 200.0, u[k]) for k in range(n)]


@pytest.mark.parametrize("kind", KINDS)
def test_an_addon_sent_to_the_loop_process_mid_run_steps_on_bit_for_bit(kind, designs):
    """The host pickles the add-on's runtime to the loop's process. Each registered kind's runtime,
    pickled after 300 samples of a spinning rotor, gives the same corrections as the original for
    the next 300, exactly (tolerance 0: the same operations on the same state; a state split by
    the pickle, as the LQGi's views of its state vector were, gives zeros or a drift)."""
    from amb_control.addons.registry import addon_plugin

    plugin = addon_plugin(kind)
    runtime = plugin.runtime(plugin.load(str(designs[kind]), expected_Ts=1e-4), plugin.default_values())
    y, samples = _measurements(600)
    for k in range(300):
        runtime.step(y[k], None, out=np.zeros(4), sample=samples[k])
    copy = pickle.loads(pickle.dumps(runtime, protocol=pickle.HIGHEST_PROTOCOL))
    a, b = np.zeros((300, 4)), np.zeros((300, 4))
    for i, k in enumerate(range(300, 600)):
        runtime.step(y[k], None, out=a[i], sample=samples[k])
        copy.step(y[k], None, out=b[i], sample=samples[k])
    assert np.any(a != 0.0), "the add-on corrected nothing: the comparison would prove nothing"
    assert np.array_equal(a, b)


def test_the_lqgi_sent_to_the_loop_process_mid_run_answers_on_bit_for_bit(addon_file):
    """The same for the stabilizer's core: the LQGi pickled after 300 samples (its state vector's
    parts are views, rebuilt on unpickling) answers the next 300 exactly as the original."""
    from amb_control.stabilizer import LQGiController, StabilizerCore, load_controller_robust

    core = StabilizerCore(LQGiController(load_controller_robust(str(addon_file["controller"]), expected_Ts=1e-4)))
    y, _ = _measurements(600)
    zero = np.zeros(4)
    for k in range(300):
        core.answer(k, y[k], zero)
    copy = pickle.loads(pickle.dumps(core, protocol=pickle.HIGHEST_PROTOCOL))
    a = np.array([core.answer(k, y[k], zero).copy() for k in range(300, 600)])
    b = np.array([copy.answer(k, y[k], zero).copy() for k in range(300, 600)])
    assert np.abs(a).max() > 1e-3
    assert np.array_equal(a, b)


def test_a_non_finite_sample_or_correction_never_reaches_the_observer(addon_file):
    """The core holds the last command on a non-finite measurement and takes a non-finite
    correction as zero, saying which it refused; the samples after answer as if it never came."""
    from amb_control.stabilizer import LQGiController, StabilizerCore, load_controller_robust

    def core():
        return StabilizerCore(LQGiController(load_controller_robust(str(addon_file["controller"]), expected_Ts=1e-4)))

    y, _ = _measurements(40)
    clean, faulty = core(), core()
    zero, bad = np.zeros(4), np.array([0.0, math.nan, 0.0, 0.0])
    for k in range(20):
        clean.answer(k, y[k], zero)
        faulty.answer(k, y[k], zero)
    held = faulty.answer(20, np.full(4, math.nan), zero).copy()
    assert faulty.refused == "sensor" and np.array_equal(held, clean.u)
    u = faulty.answer(20, y[20], bad)
    assert faulty.refused == "correction" and faulty.refused_count == 2
    assert np.array_equal(u, clean.answer(20, y[20], zero))


def test_reports_never_block_the_loop_and_events_are_never_dropped():
    """With a host that does not read, 20,000 decimated samples go (the pipe and the backlog fill,
    then samples are dropped and counted) in well under the time a blocked write would take, and
    once the host reads, every event arrives, in order, among the samples that were kept."""
    from amb_bringup.loop_process import Reporter, read_frame

    r, w = os.pipe()
    reporter = Reporter(w)
    start = time.monotonic()
    for i in range(20_000):
        reporter.send(("sample", i, "x" * 200), droppable=True)
        if i % 5000 == 0:
            reporter.send(("event", i))
    elapsed = time.monotonic() - start
    assert reporter.dropped_samples > 0
    assert elapsed < 10.0  # nothing waited: a blocked write would never return here
    frames = []

    def read():
        with os.fdopen(r, "rb") as stream:
            while (frame := read_frame(stream)) is not None:
                frames.append(frame)

    reader = threading.Thread(target=read)
    reader.start()
    reporter.drain(10.0)
    os.close(w)
    reader.join(10.0)
    assert [f[1] for f in frames if f[0] == "event"] == [0, 5000, 10000, 15000]
    kept = [f[1] for f in frames if f[0] == "sample"]
    assert kept == sorted(kept) and len(kept) + reporter.dropped_samples == 20_000


def test_a_loop_that_cannot_open_its_target_says_why(addon_file):
    """A malformed target parameter reaches the loop's process, which refuses it naming the field
    and the range; the host's handle raises that reason and leaves no process behind."""
    from amb_bringup.loop_process import LoopProcess, LoopProcessError, LoopSpec
    from amb_control.stabilizer import LQGiController, load_controller_robust
    from amb_driver.framework.scheduling import RealtimeScheduling

    spec = LoopSpec(rig_file="", target={"target.port": 70000}, publish_every=10, scheduling=RealtimeScheduling(),
                    poll=False, spin=None, fade_samples=200, addon_mode="off",
                    controller=LQGiController(load_controller_robust(str(addon_file["controller"]), expected_Ts=1e-4)))
    with pytest.raises(LoopProcessError, match="target.port") as err:
        LoopProcess(spec, lambda report: None)
    assert "65535" in str(err.value)


def test_a_command_the_loop_cannot_take_is_refused_and_the_loop_goes_on(addon_file):
    """A controller request with a shadow of 0 samples (the host checks it; here it is sent as is)
    is refused with the reason, reported, and the loop answers the next samples as before."""
    from amb_bringup.loop_process import LoopProgram, LoopSpec, Reporter, read_frame
    from amb_control.stabilizer import LQGiController, load_controller_robust
    from amb_driver.backends import BackendContext
    from amb_driver.framework.scheduling import RealtimeScheduling
    from amb_driver.realtime_loop import RealtimeLoop
    from amb_driver.rig import load_rig
    from amb_driver.simulator import SensorSample
    from amb_driver.target_backend import TARGET
    from test_target_graph import free_port

    def controller():
        return LQGiController(load_controller_robust(str(addon_file["controller"]), expected_Ts=1e-4))

    r, w = os.pipe()
    spec = LoopSpec(rig_file="", target={}, publish_every=10, scheduling=RealtimeScheduling(), poll=False,
                    spin=None, controller=controller(), fade_samples=200, addon_mode="off")
    backend = TARGET.open(BackendContext(load_rig()), {"target.port": free_port(), "target.local_port": free_port()})
    program = LoopProgram(spec, backend, Reporter(w))
    program.loop = RealtimeLoop(backend, program, program)  # its stages, stepped here by hand
    y, _ = _measurements(3)
    for k in range(3):
        s = SensorSample(k=k, positions=y[k], tip=np.zeros(2), encoder_angle=0.0, spin_hz=0.0,
                         housing_accel=np.zeros(2), touchdown=False)
        if k == 1:
            program.commands.append(("controller", controller(), 0))
        u = program.answer(k, s.positions, np.zeros(4), "off").copy()
        program.correct(s, u)
        assert np.all(np.isfinite(u)) and (k == 0 or np.abs(u).max() > 0)  # u_0 is the state's at rest
    backend.close()
    os.close(w)
    with os.fdopen(r, "rb") as stream:
        reports = []
        while (report := read_frame(stream)) is not None:
            reports.append(report)
    (refused,) = [report for report in reports if report[0] == "refused"]
    assert refused[:2] == ("refused", "controller") and "shadow_samples" in refused[2], refused
    assert program.stabilizer.transfer.pending is None
