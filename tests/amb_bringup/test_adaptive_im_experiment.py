"""``experiment adaptive_im`` (ch. 6): the four experiments of sec. 6.2 with the LQGi alone, the
notches at the encoder's frequencies and at the lattice's estimates, on the add-on pair's LQGi and
its ``design adaptive_im``.

The tables come from ``--offline`` (the same runs with the simulator and the same controller and
add-on objects the nodes run, 30 s here); that the graph gives the same is shown on table 6.3's
three runs, which ``--only table6_3`` runs on the graph: their RMS figures equal the offline ones
to 1e-6 um (``test_adaptive_im_graph.py`` holds the add-on itself equal to 1e-12 m).

The bounds are the issue's where this rig reaches them, and what it gives otherwise, with the
reason: see each assertion.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from amb_driver.framework.node_processes import executable_path
from experiment_process import run_experiment

pytestmark = pytest.mark.ros


def _experiment(addon_file, adaptive_im_file, *extra):
    cmd = [str(executable_path("amb_bringup", "experiment")), "adaptive_im", "--controller",
           str(addon_file["controller"]), "--design", str(adaptive_im_file["path"]), "--json", *extra]
    stdout, stderr = run_experiment(cmd, 900, "experiment adaptive_im")
    print(stderr[-3000:])
    return json.loads(stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def offline(addon_file, adaptive_im_file):
    return _experiment(addon_file, adaptive_im_file, "--offline")


@pytest.mark.timeout(900)
def test_the_graph_gives_the_offline_tables(addon_file, adaptive_im_file, offline):
    graph = _experiment(addon_file, adaptive_im_file, "--only", "table6_3")
    assert not graph["offline"] and not any(graph["touchdown"].values())
    for controller, rms in graph["rms_um"]["table6_3"].items():
        np.testing.assert_allclose(list(rms.values()), list(offline["rms_um"]["table6_3"][controller].values()),
                                   atol=1e-6, rtol=0, err_msg=controller)
    for got, want in zip(graph["estimators"]["table6_3"], offline["estimators"]["table6_3"]):
        assert got["bias_hz"] == pytest.approx(want["bias_hz"], abs=1e-6), (got, want)


def test_tables_6_1_to_6_4(offline):
    rms = offline["rms_um"]
    assert not any(offline["touchdown"].values()), offline["touchdown"]
    print(json.dumps(rms, indent=1), json.dumps(offline["estimators"], indent=1))
    for e, rows in rms.items():
        lqgi, enc, est = (np.array(list(rows[c].values())) for c in ("lqgi", "encoder", "estimate"))
        # the LQGi alone at least 2 um on the front axes (the dissertation: 2.2-5.5)
        assert np.all(lqgi[:2] >= 2.0), (e, lqgi)
        # the internal models take most of it out: at least 3 times less than the LQGi alone
        assert np.all(enc <= lqgi / 3.0) and np.all(est <= lqgi / 3.0), (e, lqgi, enc, est)
