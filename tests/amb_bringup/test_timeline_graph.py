"""Timeline actions land exactly at their sample on the lockstep graph (amb_driver.framework.timeline):
two runs with the same seed and the same actions are equal sample for sample, a hammer hit asked for
at sample j changes the rotor from sample j + 1 on (its force acts over [t_j, t_j+1]) and nothing
before, and an add-on switch asked for at sample k computes c_{k+1} with the new mode."""

from __future__ import annotations

import numpy as np
import pytest

from amb_bringup.graph_run import run_on_graph

pytestmark = pytest.mark.ros

N = 1800
SWITCH_AT = 900
HIT_AT = 1300
HIT = {"disturbances.impulse.enabled": True, "disturbances.impulse.peak_force_n": 100.0}


def run(addon_file, actions):
    return run_on_graph(addon_file["controller"], N, seed=4, actions=actions,
                        addon={"mode": "off", "design_file": str(addon_file["path"])})


@pytest.fixture(scope="module")
def runs(addon_file):
    switch = (SWITCH_AT, "amb_addon", {"mode": "repetitive", "change_reason": "timeline test"})
    hit = (HIT_AT, "amb_driver", HIT)
    return run(addon_file, [switch, hit]), run(addon_file, [hit, switch]), run(addon_file, [switch])


def test_the_same_timeline_gives_the_same_run_bit_for_bit(runs):
    first, again, _ = runs
    assert all(r[3] for r in first.action_results) and len(first.action_results) == 2, first.action_results
    for name in ("positions", "currents", "corrections", "tip"):
        assert np.array_equal(getattr(first, name), getattr(again, name)), name


def test_a_hit_asked_for_at_sample_j_acts_from_sample_j(runs):
    """Without the hit the run is the same up to and including sample j; with it, y_{j+1} moves by
    far more than the sensor's quantum (the hammer's 100 N on a rotor levitated within a micrometre)."""
    hit, _, no_hit = runs
    assert np.array_equal(hit.positions[: HIT_AT + 1], no_hit.positions[: HIT_AT + 1])
    assert np.array_equal(hit.currents[: HIT_AT + 1], no_hit.currents[: HIT_AT + 1])
    assert not np.array_equal(hit.tip[HIT_AT + 1:HIT_AT + 5], no_hit.tip[HIT_AT + 1:HIT_AT + 5])


def test_a_switch_asked_for_at_sample_k_computes_c_k_plus_1(runs):
    first, _, _ = runs
    modes = first.addon_modes
    assert modes[SWITCH_AT] == "off" and modes[SWITCH_AT + 1] == "repetitive"
    applied = [s for s in first.switches if s[1] == "amb_addon" and s[2] == "applied" and s[0] > 0]
    assert [s[0] for s in applied] == [SWITCH_AT + 1], first.switches
