"""The AFC add-on on the graph (ch. 5): driver, stabilizer and add-on in lockstep reproduce the
offline loop with the same AFC object sample for sample (the add-on waits for u_k, as the offline
loop computes c_{k+1} after u_k), and a setting whose LTI equivalent is unstable somewhere in its
band, or a malformed one, is refused with the reason while the running AFC goes on unchanged, and
switched off (as the fault monitor does) its correction fades out without a step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_control.addons.afc import PLUGIN, design_afc, load_afc_design
from amb_control.stabilizer import LQGiController
from amb_driver.closed_loop import simulate_closed_loop
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator
from amb_bringup.graph_run import run_on_graph

pytestmark = pytest.mark.ros

N = 4000
SPIN_HZ = 200.0
OFF_AT = 3000


@pytest.fixture(scope="module")
def afc_file(addon_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("afc_graph") / "afc.npz"
    design_afc(str(addon_file["model"]), str(addon_file["controller"]), str(out), speeds_hz=(200.0,))
    return out


@pytest.mark.timeout(600)
def test_the_afc_on_the_graph_is_the_offline_afc_and_refuses_unstable_settings(addon_file, afc_file, tmp_path):
    actions = [(1000, "amb_addon", {"afc.coupling": "siso"}),     # unstable from 175 Hz on: refused
               (1500, "amb_addon", {"afc.harmonics": "1,x"}),      # malformed: refused
               (2000, "amb_addon", {"afc.gain": 5000.0}),          # beyond the largest stable gain: refused
               (OFF_AT, "amb_addon", {"mode": "off"})]              # as the fault monitor's fallback does
    run = run_on_graph(addon_file["controller"], N, spin_hz=SPIN_HZ, log_dir=tmp_path, actions=actions,
                       addon={"mode": "afc", "design_file": str(afc_file), "afc.gain": 50.0})
    assert not run.touchdown and len(run.samples) == N
    results = {values_key: (ok, reason) for _, node, values, ok, reason in run.action_results
               for values_key in values}
    ok, reason = results["afc.coupling"]
    assert not ok and "siso on u with harmonics 1 and gain 50 1/s is unstable at" in reason, reason
    ok, reason = results["afc.harmonics"]
    assert not ok and "afc.harmonics: got '1,x'" in reason, reason
    ok, reason = results["afc.gain"]
    assert not ok and "mimo on u with harmonics 1 and gain 5000 1/s is unstable at" in reason, reason

    # The offline loop with the same seed, controller and AFC setting: equal to rounding (1e-9 m,
    # the tolerance of the repetitive add-on's graph test; the operations are the same float64 ones).
    sim = Simulator(load_rig(), seed=0)
    sim.set_spin(SPIN_HZ, math.inf)
    afc = PLUGIN.runtime(load_afc_design(afc_file), {**PLUGIN.default_values(), "gain": 50.0})
    offline = simulate_closed_loop(sim, LQGiController.from_file(addon_file["controller"]), OFF_AT + 1, addon=afc)
    np.testing.assert_allclose(run.corrections[1:OFF_AT + 1], offline.corrections[1:], atol=1e-12, rtol=0)
    np.testing.assert_allclose(run.positions[:OFF_AT + 1], offline.positions, atol=1e-9, rtol=0)
    # and the AFC did its work: the synchronous current of its last 0.1 s far below the first 0.02 s'
    from amb_control.afc import lock_in
    first = lock_in(run.currents[:200], run.encoder_angle[:200]).max()
    last = lock_in(run.currents[OFF_AT - 1000:OFF_AT], run.encoder_angle[OFF_AT - 1000:OFF_AT]).max()
    assert last < 0.1 * first, (first, last)
    # switched off: its correction fades out over fade_s (20 ms, 200 samples) and is zero after
    fade = 200
    assert np.all(run.corrections[OFF_AT + 2 + fade:] == 0.0)
    assert np.all(np.abs(np.diff(run.corrections[OFF_AT:OFF_AT + fade + 2], axis=0)) <=
                  2.0 * np.abs(np.diff(run.corrections[OFF_AT - 50:OFF_AT], axis=0)).max())
