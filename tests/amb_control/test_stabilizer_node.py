"""The stabilizer node against a scripted sensor stream: it answers every sample by index, holds its
last command on non-finite sensors, refuses malformed inputs, and never dies on them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_msgs.msg import BearingSensors, CoilCurrents, PositionReference
from amb_control.cli.design import design_from_file, reduce_rig
from amb_control.lqgi import LQGiController, LQGiDesignParams
from amb_driver.node_processes import NodeProcess
from amb_driver.nodes.qos import MONITOR_QOS, SAMPLE_QOS
from graph_probe import GraphProbe

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def controller_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("stabilizer_node")
    reduce_rig(d / "model.npz")
    design_from_file(d / "model.npz", d / "lqgi.npz", LQGiDesignParams())
    return d / "lqgi.npz"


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
        for k, y in enumerate(ys):
            msg = BearingSensors(sample=k)
            msg.positions = y
            sensors_pub.publish(msg)
            assert probe.spin_until(lambda: k in answers, 20), f"no answer for sample {k}"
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
