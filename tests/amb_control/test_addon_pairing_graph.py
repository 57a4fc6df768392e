"""No safety check is skipped because nodes start together: the add-on holds its correction at zero
until the stabilizer's own announcement on /amb/switch proves that the add-on file was designed for
the controller it runs (the inversion filter F inverts that LQGi's loop, eq. 2.34, 3.5; the
small-gain and robustness figures of eq. 3.2/3.11 and 3.8 hold for it only).

Driver, stabilizer and add-on start at once, in lockstep (``experiment.run_on_graph``): with an
add-on file made for another LQGi the add-on never goes live (every correction exactly zero, a
``rejected`` event naming the pairing, ERROR in its diagnostics); with the matching file it goes
live from the first correction and the graph equals the offline add-on bit for bit. Without any
stabilizer the add-on waits ``pairing_timeout_s``, says so, and stays at zero."""

from __future__ import annotations

import numpy as np
import pytest

from amb_control.addon_file import load_addon_design
from amb_control.addon_runtime import RepetitiveAddon
from amb_control.stabilizer import file_sha256
from amb_bringup.graph_run import run_on_graph

pytestmark = pytest.mark.ros

N = 3000


def _addon_events(run, event):
    return [s for s in run.switches if s[1] == "amb_addon" and s[2] == event]


@pytest.mark.timeout(600)
def test_an_addon_designed_for_another_lqgi_never_goes_live(controller_file, addon_file, tmp_path):
    """The stabilizer runs the commissioning LQGi, the add-on file was designed for the add-on's own
    LQGi (``addon_file``): refused when the stabilizer's started event arrives, so every correction
    the loop received is exactly 0.0 (no tolerance: nothing but the held zero may be published)."""
    run = run_on_graph(controller_file, N, addon={"mode": "repetitive", "design_file": str(addon_file["path"])},
                       log_dir=tmp_path)
    assert not run.touchdown and len(run.samples) == N
    assert np.count_nonzero(run.corrections) == 0
    own, other = file_sha256(addon_file["controller"]), file_sha256(controller_file)
    (rejected,) = _addon_events(run, "rejected")
    reason = rejected[5]
    assert reason.startswith("not paired with the stabilizer's controller: ") and \
        f"designed for controller {own[:12]}, the stabilizer runs {other[:12]} ({controller_file})" in reason, reason
    assert rejected[3] == ["mode", "design_file"] and rejected[4] == ["repetitive", str(addon_file["path"])]
    assert rejected[6] == "off"  # what runs after the event: nothing
    final = run.final_reports["amb_addon"]
    assert final["stabilizer_pairing"] == "rejected" and final["live"] == "false", final
    assert final["pairing_reason"] == reason


@pytest.mark.timeout(600)
def test_the_matching_addon_goes_live_from_the_first_correction(addon_file, tmp_path):
    """The stabilizer runs the LQGi the file was designed for: paired, live from c_1 (the first
    sample waited for the pairing), and the graph's corrections equal the offline add-on's run on
    the graph's own sensor samples exactly (the same float64 operations in the same order)."""
    run = run_on_graph(addon_file["controller"], N, addon={"mode": "repetitive",
                                                           "design_file": str(addon_file["path"])}, log_dir=tmp_path)
    assert not _addon_events(run, "rejected")
    final = run.final_reports["amb_addon"]
    assert final["stabilizer_pairing"] == "paired" and final["live_from_sample"] == "1", final
    design = load_addon_design(addon_file["path"], check_stability=False)
    addon = RepetitiveAddon(design.F, design.models["repetitive"])
    expected = np.zeros_like(run.corrections)
    for i, y in enumerate(run.positions[:-1]):
        expected[i + 1] = addon.step(y, np.zeros(4))
    np.testing.assert_array_equal(run.corrections, expected)
    assert np.abs(run.corrections).max() > 1e-6  # the add-on ran: millimetre-scale corrections (eq. 2.34)


@pytest.mark.timeout(300)
def test_without_a_stabilizer_the_addon_waits_its_bound_and_stays_at_zero(addon_file, tmp_path):
    """No announcement within pairing_timeout_s (0.5 s here): the first sample waited for it, then
    the add-on answers with zeros, a ``rejected`` event and its log say why."""
    from amb_msgs.msg import BearingSensors, ControllerSwitch, ReferenceCorrection
    from amb_driver.framework.node_processes import NodeProcess
    from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS, SAMPLE_QOS
    from graph_probe import GraphProbe

    probe = GraphProbe("test_pairing_timeout_probe")
    got: dict[int, np.ndarray] = {}
    events: list = []
    sensors = probe.node.create_publisher(BearingSensors, "/amb/sensors", SAMPLE_QOS)
    probe.node.create_subscription(ReferenceCorrection, "/amb/addon/correction",
                                   lambda m: got.setdefault(m.sample, np.array(m.correction)), MONITOR_QOS)
    probe.node.create_subscription(ControllerSwitch, "/amb/switch", events.append, EVENT_QOS)
    node = NodeProcess("amb_control", "amb_addon_node", {"mode": "repetitive", "design_file": str(addon_file["path"]),
                                                         "pairing_timeout_s": 0.5}, log_dir=tmp_path)
    node.start()
    try:
        assert probe.spin_until(lambda: sensors.get_subscription_count() >= 1, 60), node.log_text()
        for k in range(20):
            s = BearingSensors(sample=k)
            s.positions = [1e-6, -1e-6, 2e-6, 0.0]
            sensors.publish(s)
            assert probe.spin_until(lambda k=k: k + 1 in got, 30), f"no correction for {k + 1}\n{node.log_text()}"
        assert probe.spin_until(lambda: any(e.event == "rejected" for e in events), 10)
    finally:
        node.stop()
        probe.close()
    assert all(np.count_nonzero(c) == 0 for c in got.values()) and len(got) == 20
    (rejected,) = [e for e in events if e.node == "amb_addon" and e.event == "rejected"]
    assert rejected.reason.startswith("no started/applied event from amb_stabilizer on /amb/switch within "
                                      "pairing_timeout_s = 0.5 s"), rejected.reason
    assert "held at zero: no started/applied event" in node.log_text()
