"""``amb_bringup.offline_run`` refuses what the graph has beside the loop and it does not run (an
orbit, the fault monitor, other nodes' actions, an add-on action without an add-on), naming it,
instead of leaving it out and giving figures the graph would not."""

from __future__ import annotations

import pytest

from amb_bringup.offline_run import offline_run
from amb_bringup.scenario import Action, Run, ScenarioError


@pytest.mark.parametrize("run, named", [
    (Run("o", orbit={"shape": "circle"}), "an orbit"),
    (Run("m", monitor={}), "the fault monitor"),
    (Run("s", stabilizer={"controller_file": "x.npz"}), "stabilizer settings"),
    (Run("t", timeline=(Action(0.0, "amb_fault_monitor", {"enabled": True}),)), "amb_fault_monitor"),
    (Run("a", timeline=(Action(0.0, "amb_addon", {"mode": "afc"}),)), "the run has no add-on"),
    (Run("d", driver={"cutting.enabled": True}), "cutting.enabled"),
    (Run("p", addon={"mode": "off", "gain": 1.0}), "'gain'"),
])
def test_what_the_offline_run_does_not_have_is_refused(controller_file, run, named):
    with pytest.raises(ScenarioError, match=named):
        offline_run(run, controller_file, 10_000.0)
