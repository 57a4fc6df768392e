"""The adaptive internal model on the graph (ch. 6): driver, stabilizer and add-on in lockstep
reproduce the offline loop with the same add-on object sample for sample (the estimator reads u_k
from /amb/currents, as the offline loop hands it over), a setting eq. 6.4 does not cover or a
malformed one is refused with the reason while the running model goes on, and the add-on's
diagnostics carry the frequency estimates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_control.addons.adaptive_im import PLUGIN, load_adaptive_im_design
from amb_control.stabilizer import LQGiController
from amb_driver.closed_loop import simulate_closed_loop
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator
from amb_bringup.graph_run import run_on_graph

pytestmark = pytest.mark.ros

N = 3000
SPIN_HZ = 250.0


@pytest.mark.timeout(600)
def test_the_adaptive_im_on_the_graph_is_the_offline_one_and_refuses_uncovered_settings(
        addon_file, adaptive_im_file, tmp_path):
    actions = [(1000, "amb_addon", {"adaptive_im.band_high_hz": 1500.0}),   # beyond eq. 6.4's band: refused
               (1500, "amb_addon", {"adaptive_im.initial_hz": "x"})]         # malformed: refused
    bag = tmp_path / "bag"
    run = run_on_graph(addon_file["controller"], N, spin_hz=SPIN_HZ, log_dir=tmp_path, actions=actions,
                       addon={"mode": "adaptive_im", "design_file": str(adaptive_im_file["path"]),
                              "adaptive_im.initial_hz": "200"}, record=bag)
    assert not run.touchdown and len(run.samples) == N
    results = {key: (ok, reason) for _, node, values, ok, reason in run.action_results for key in values}
    ok, reason = results["adaptive_im.band_high_hz"]
    assert not ok and "break eq. 6.4" in reason, reason
    ok, reason = results["adaptive_im.initial_hz"]
    assert not ok and "adaptive_im.initial_hz: got 'x'" in reason, reason

    # The offline loop with the same seed, controller and setting: equal to rounding (the same
    # float64 operations in the same order; 1e-12 m on the corrections, as for the AFC)
    sim = Simulator(load_rig(), seed=0)
    sim.set_spin(SPIN_HZ, math.inf)
    addon = PLUGIN.runtime(load_adaptive_im_design(adaptive_im_file["path"]),
                           {**PLUGIN.default_values(), "initial_hz": "200"})
    offline = simulate_closed_loop(sim, LQGiController.from_file(addon_file["controller"]), N, addon=addon)
    np.testing.assert_allclose(run.corrections[1:], offline.corrections[1:], atol=1e-12, rtol=0)
    np.testing.assert_allclose(run.positions, offline.positions, atol=1e-9, rtol=0)
    # the estimate found the spin from 200 Hz (offline, the same object)
    assert abs(addon.frequencies_hz[0] - SPIN_HZ) < 1.0, addon.frequencies_hz

    # the bag holds the estimates every 100 samples from the first live sample: [sample, frequency,
    # std], the last one the offline object's to rounding
    from amb_driver.framework.bags import read_topic
    rows = [msg for _, msg in read_topic(bag, "/amb/addon/estimates", "std_msgs/msg/Float64MultiArray")]
    assert [d.label for d in rows[-1].layout.dim] == ["frequency_hz", "std_hz"]
    samples = [int(m.data[0]) for m in rows]
    assert samples == list(range(samples[0], N + 1, 100)) and samples[0] <= 201, samples[:3]
    last = np.asarray(rows[-1].data)
    # the spread over the estimator's memory (0.1 s) still holds the convergence from 200 Hz at
    # 0.3 s (it decays as lambda^k in variance), but it falls: the last below half the largest
    spread = np.array([m.data[2] for m in rows])
    assert abs(last[1] - SPIN_HZ) < 1.0 and 0.0 <= last[2] < 0.5 * spread.max(), spread
