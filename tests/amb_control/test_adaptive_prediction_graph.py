"""RHAC on the graph (ch. 7): driver, stabilizer and add-on in lockstep reproduce the offline loop
with the same add-on object sample for sample, the adaptation switched off through the add-on
node's parameter service lands in place at its sample (no handover: the offline run does the same
at the same sample), a setting out of range is refused with the reason while the add-on goes on,
and the bag carries the prediction's target and error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_control.addons.rhac import PLUGIN, load_rhac_design
from amb_control.stabilizer import LQGiController
from amb_driver.closed_loop import simulate_closed_loop
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator
from amb_bringup.graph_run import run_on_graph

pytestmark = pytest.mark.ros

N = 3000
SPIN_HZ = 350.0
OFF_AT = 1500


@pytest.mark.timeout(600)
def test_rhac_on_the_graph_is_the_offline_one_and_switches_adaptation_in_place(addon_file, prediction_files,
                                                                                tmp_path):
    actions = [(OFF_AT, "amb_addon", {"rhac.adapt": False}),
               (2000, "amb_addon", {"rhac.order": 9})]            # beyond the lattice's range: refused
    bag = tmp_path / "bag"
    run = run_on_graph(addon_file["controller"], N, spin_hz=SPIN_HZ, log_dir=tmp_path, actions=actions,
                       addon={"mode": "rhac", "design_file": str(prediction_files["rhac"])}, record=bag)
    assert not run.touchdown and len(run.samples) == N
    results = {key: (ok, reason) for _, node, values, ok, reason in run.action_results for key in values}
    assert results["rhac.adapt"][0], results
    ok, reason = results["rhac.order"]
    assert not ok and "rhac.order" in reason and "[1, 8]" in reason, reason
    # the in-place switch: applied for sample OFF_AT + 1, and no new add-on (no fade, no restart)
    applied = [e for e in run.arrays(1e-4).switches if e.node == "amb_addon" and e.event == "applied"]
    assert [e.sample for e in applied] == [OFF_AT + 1] and applied[0].parameters == ("rhac.adapt",), applied

    # offline: the same seed, controller and object, the adaptation off at the same sample; equal to
    # rounding (the same float64 operations in the same order: 1e-12 m on the corrections)
    sim = Simulator(load_rig(), seed=0)
    sim.set_spin(SPIN_HZ, math.inf)
    addon = PLUGIN.runtime(load_rhac_design(prediction_files["rhac"]), PLUGIN.default_values())
    lqgi = LQGiController.from_file(addon_file["controller"])
    first = simulate_closed_loop(sim, lqgi, OFF_AT, addon=addon)
    addon.retune({**PLUGIN.default_values(), "adapt": False})
    second = simulate_closed_loop(sim, lqgi, N - OFF_AT, addon=addon)
    corrections = np.vstack([first.corrections, second.corrections])
    np.testing.assert_allclose(run.corrections[1:], corrections[1:], atol=1e-12, rtol=0)
    np.testing.assert_allclose(run.positions, np.vstack([first.positions, second.positions]), atol=1e-9, rtol=0)

    # the bag: [sample, target (4), error (4)] every 100 samples; from the switch on the lattice
    # no longer adapts, so the error published is the last one it had
    from amb_driver.framework.bags import read_topic
    rows = [msg for _, msg in read_topic(bag, "/amb/addon/estimates", "std_msgs/msg/Float64MultiArray")]
    assert [d.label for d in rows[-1].layout.dim] == ["prediction_target", "prediction_error"]
    after = [np.asarray(m.data[5:]) for m in rows if m.data[0] > OFF_AT + 1]
    assert len(after) >= 10 and all(np.array_equal(a, after[0]) for a in after)
    np.testing.assert_allclose(after[-1], addon.prediction.prediction_error, atol=1e-15, rtol=0)
