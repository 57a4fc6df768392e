"""The stabilizer node against a scripted sensor stream: it answers every sample by index, holds its
last command on non-finite sensors, refuses malformed inputs, and never dies on them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_msgs.msg import BearingSensors, CoilCurrents, PositionReference
from amb_control.stabilizer import LQGiController
from amb_driver.framework.node_processes import NodeProcess
from amb_driver.framework.qos import MONITOR_QOS, SAMPLE_QOS
from graph_probe import GraphProbe

pytestmark = pytest.mark.ros


def test_answers_by_index_and_survives_bad_input(controller_file, tmp_path):
    probe = GraphProbe("test_stabilizer_probe")
    answers: dict[int, np.ndarray] = {}
    sensors_pub = probe.node.create_publisher(BearingSensors, "/amb/sensors", SAMPLE_QOS)
    ref_pub = probe.node.create_publisher(PositionReference, "/amb/reference", SAMPLE_QOS)
    probe.node.create_subscription(CoilCurrents, "/amb/currents",
                                   lambda m: answers.setdefault(m.sample, np.array(m.currents)), MONITOR_QOS)
    node = NodeProcess("amb_control", "amb_stabilizer_node", {"controller_file": str(controller_file)},
                       log_dir=tmp_path)
    node.start()
    rng = np.random.default_rng(5)
    ys = rng.normal(scale=1e-6, size=(40, 4))
    ys[10] = [math.nan, 0, 0, 0]
    ys[11] = [0, math.inf, 0, 0]
    try:
        assert probe.spin_until(lambda: sensors_pub.get_subscription_count() >= 1
                                and ref_pub.get_subscription_count() >= 1, 60), node.log_text()
        bad_ref = PositionReference(sample=5)
        bad_ref.positions = np.array([math.nan, 0.0, 0.0, 0.0])
        ref_pub.publish(bad_ref)  # refused: must not poison the reference
        far = PositionReference(sample=7)
        far.positions = np.array([0.0, 0.0, -1e-3, 0.0])  # 1 mm: four times the backup clearance
        ref_pub.publish(far)  # refused too: beyond max_reference_m
        for k, y in enumerate(ys):
            msg = BearingSensors(sample=k)
            msg.positions = y
            sensors_pub.publish(msg)
            assert probe.spin_until(lambda k=k: k in answers, 20), f"no answer for sample {k}"
        assert node.running(), node.log_text()
    finally:
        node.stop()
        probe.close()

    # The same controller offline: finite samples step it; non-finite ones hold the last command.
    ctrl = LQGiController.from_file(controller_file)
    expected, u = [], np.zeros(4)
    for y in ys:
        if np.all(np.isfinite(y)):
            u = ctrl.step(y, np.zeros(4))
        expected.append(u.copy())
    got = np.array([answers[k] for k in range(len(ys))])
    np.testing.assert_array_equal(got, np.array(expected))  # exact: same float64 operations
    log = node.log_text()
    assert "non-finite sensor values" in log and "refused reference for sample 5" in log
    assert "refused reference for sample 7: -1000.0 um on V24; accepted: within +/-112.5 um (max_reference_m)" in log


def test_excitation_lockstep_waits_for_the_samples_excitation(controller_file, tmp_path):
    # With excitation_lockstep the answer to sample k waits for x_k, so the excitation applied is
    # the one published whatever the timing; a source that falls silent is given up on after
    # excitation_timeout_s (but not before its first message), and waiting resumes when it
    # publishes again.
    from amb_msgs.msg import Excitation

    probe = GraphProbe("test_stabilizer_excitation_probe")
    answers: dict[int, np.ndarray] = {}
    sensors_pub = probe.node.create_publisher(BearingSensors, "/amb/sensors", SAMPLE_QOS)
    exc_pub = probe.node.create_publisher(Excitation, "/amb/excitation", SAMPLE_QOS)
    probe.node.create_subscription(CoilCurrents, "/amb/currents",
                                   lambda m: answers.setdefault(m.sample, np.array(m.currents)), MONITOR_QOS)
    node = NodeProcess("amb_control", "amb_stabilizer_node", {
        "controller_file": str(controller_file), "excitation_lockstep": True,
        "excitation_timeout_s": 0.5}, log_dir=tmp_path)
    node.start()
    rng = np.random.default_rng(8)
    ys = rng.normal(scale=1e-6, size=(12, 4))
    xs = rng.normal(scale=2e-6, size=(12, 4))

    def sensors(k):
        msg = BearingSensors(sample=k)
        msg.positions = ys[k]
        sensors_pub.publish(msg)

    def excitation(k):
        msg = Excitation(sample=k, signal="prbs")
        msg.excitation = xs[k]
        exc_pub.publish(msg)

    try:
        assert probe.spin_until(lambda: sensors_pub.get_subscription_count() >= 1
                                and exc_pub.get_subscription_count() >= 1, 60), node.log_text()
        for k in range(6):
            sensors(k)
            # Below the timeout the answer must wait for x_k; before the source's first message it
            # waits past the timeout too (a source still being discovered is not a silent one).
            probe.spin_for(0.8 if k == 0 else 0.15)
            assert k not in answers, f"sample {k} answered before its excitation"
            excitation(k)
            assert probe.spin_until(lambda k=k: k in answers, 20), f"no answer for sample {k}"
        sensors(6)  # the source falls silent: answered after the timeout with x_5 held
        assert probe.spin_until(lambda: 6 in answers, 20)
        sensors(7)  # no longer waiting: answered at once
        assert probe.spin_until(lambda: 7 in answers, 0.4)
        excitation(9)  # the source is back
        excitation(8)
        for k in (8, 9):
            sensors(k)
            assert probe.spin_until(lambda k=k: k in answers, 20)
        sensors(10)
        probe.spin_for(0.2)
        assert 10 not in answers  # waiting again
        excitation(10)
        assert probe.spin_until(lambda: 10 in answers, 20)
        assert node.running(), node.log_text()
    finally:
        node.stop()
        probe.close()

    ctrl = LQGiController.from_file(controller_file)
    applied = [xs[0], xs[1], xs[2], xs[3], xs[4], xs[5], xs[5], xs[5], xs[8], xs[9], xs[10]]
    expected = [ctrl.step(ys[k], applied[k]).copy() for k in range(11)]
    np.testing.assert_array_equal(np.array([answers[k] for k in range(11)]), np.array(expected))
    assert "sample 6: no excitation within excitation_timeout_s = 0.5 s" in node.log_text()


def test_a_foreign_publisher_of_an_input_is_named_and_its_messages_refused(controller_file, tmp_path):
    """With ``correction_source`` /amb_addon, this probe publishing /amb/addon/correction is a
    stranger: the stabilizer names it in an error within its 0.2 s check and refuses every
    correction while it is there, so its answers are the LQGi's without any correction, exactly;
    its diagnostics say ERROR and name the stranger."""
    from diagnostic_msgs.msg import DiagnosticArray
    from amb_msgs.msg import ReferenceCorrection
    from amb_driver.framework.diagnostics import DIAGNOSTICS_QOS

    probe = GraphProbe("test_stabilizer_stranger")
    answers: dict[int, np.ndarray] = {}
    status: dict[str, str] = {}

    def on_diagnostics(msg) -> None:
        for s in msg.status:
            if s.hardware_id == "amb_stabilizer":
                status.update({kv.key: kv.value for kv in s.values}, level=s.level)

    sensors_pub = probe.node.create_publisher(BearingSensors, "/amb/sensors", SAMPLE_QOS)
    correction_pub = probe.node.create_publisher(ReferenceCorrection, "/amb/addon/correction", SAMPLE_QOS)
    probe.node.create_subscription(CoilCurrents, "/amb/currents",
                                   lambda m: answers.setdefault(m.sample, np.array(m.currents)), MONITOR_QOS)
    probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, DIAGNOSTICS_QOS)
    node = NodeProcess("amb_control", "amb_stabilizer_node", {
        "controller_file": str(controller_file), "correction_source": "/amb_addon"}, log_dir=tmp_path)
    node.start()
    ys = np.random.default_rng(6).normal(scale=1e-6, size=(20, 4))
    try:
        assert probe.spin_until(lambda: sensors_pub.get_subscription_count() >= 1
                                and correction_pub.get_subscription_count() >= 1
                                and "foreign publisher /test_stabilizer_stranger" in node.log_text(), 60), \
            node.log_text()
        for k, y in enumerate(ys):
            c = ReferenceCorrection(sample=k, controller="repetitive")
            c.correction = np.full(4, 5e-6)
            correction_pub.publish(c)
            msg = BearingSensors(sample=k)
            msg.positions = y
            sensors_pub.publish(msg)
            assert probe.spin_until(lambda k=k: k in answers, 20), f"no answer for sample {k}"
        assert probe.spin_until(lambda: "test_stabilizer_stranger" in status.get(
            "foreign_correction_publishers", ""), 10), status
        assert node.running(), node.log_text()
    finally:
        node.stop()
        probe.close()
    assert status["level"] == b"\x02"  # ERROR
    ctrl = LQGiController.from_file(controller_file)
    expected = [ctrl.step(y, np.zeros(4)).copy() for y in ys]
    np.testing.assert_array_equal(np.array([answers[k] for k in range(len(ys))]), np.array(expected))
    assert "/amb/addon/correction (only /amb_addon may publish it)" in node.log_text()
