"""``experiment afc --json`` (ch. 5): MIMO AFC on u against the LQGi alone, as sec. 5.5 measures
it, with the add-on pair's LQGi (the rig reduced to 32 states at standstill, the identified model's
stand-in) and its AFC design.

The table comes from ``--offline`` (the same runs with the simulator and the same controller and
add-on objects the nodes run, ``amb_bringup.offline_run``); that the graph gives the same is shown
on two rows that ``--only`` runs on the graph: the AFC at 250 Hz from the start against its LQGi
run, and the convergence run, whose AFC is switched on mid-run through the add-on node's parameter
service. Their levels equal the offline ones to 1e-6 dB (the runs agree sample for sample; the
tolerance is the JSON's printed precision and the lock-in's rounding, far below any bound).

Bounds are the issue's where this rig reaches them; where physics does not let it (the run-up's
housing below about 85 Hz: with the current at the spin minimized, the bearings' negative stiffness
still passes k_s x of the unbalance response to the housing, 16 dB down at a steady 55 Hz,
``tests/amb_control/test_afc.py`` and README), the bound is what the rig gives, with its margin.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from amb_driver.framework.node_processes import executable_path
from experiment_process import run_experiment

pytestmark = pytest.mark.ros

GRAPH_ROWS = ("one_freq_250", "convergence_200")


def _experiment(addon_file, *extra):
    cmd = [str(executable_path("amb_bringup", "experiment")), "afc", "--controller",
           str(addon_file["controller"]), "--json", *extra]
    stdout, stderr = run_experiment(cmd, 900, "experiment afc")
    print(stderr[-3000:])
    return json.loads(stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def offline(addon_file):
    return _experiment(addon_file, "--offline")


@pytest.mark.timeout(900)
def test_the_graph_gives_the_offline_levels(addon_file, offline):
    graph = _experiment(addon_file, "--only", ",".join(GRAPH_ROWS))
    assert not graph["offline"] and not any(graph["touchdown"].values()), graph["touchdown"]
    assert set(graph["runs"]) == set(GRAPH_ROWS)
    for row in GRAPH_ROWS:
        got, want = graph["runs"][row], offline["runs"][row]
        for key, value in want.items():
            if isinstance(value, float):
                assert got[key] == pytest.approx(value, abs=1e-6), (row, key, got[key], value)
    # the graph's switch-on is where the offline run put it: the parameter held to its sample
    assert graph["runs"]["convergence_200"]["live_from_sample"] == offline["runs"]["convergence_200"]["live_from_sample"]


@pytest.mark.timeout(900)
def test_the_afc_levels_against_the_lqgi_alone(offline):
    runs = offline["runs"]
    assert offline["offline"] and not any(offline["touchdown"].values()), offline["touchdown"]
    # 500 Hz steady (sec. 5.5.2): 60 and 30 dB (the dissertation: 100 and 35)
    steady = runs["steady_500"]
    assert steady["sync_current_db"] <= -60.0 and steady["housing_accel_db"] <= -30.0, steady
    # 250 Hz: 1x and 2x both 40 dB down in u; centering: the position 40 dB down
    two = runs["two_freq_250"]
    assert two["sync_current_db"] <= -40.0 and two["sync_current_db_2x"] <= -40.0, two
    assert runs["one_freq_250"]["sync_current_db"] <= -40.0, runs["one_freq_250"]
    assert runs["centering_250"]["sync_position_db"] <= -40.0, runs["centering_250"]
    # the convergence time at 200 Hz within 25 % of the LTI equivalent's (sec. 5.2.1)
    conv = runs["convergence_200"]
    assert conv["convergence_time_s"] == pytest.approx(conv["convergence_time_predicted_s"], rel=0.25), conv
    # the run-up (figs. 5.9, 5.11): 20 dB down in housing vibration from 100 Hz on (measured from
    # about 85 Hz), and never above, anywhere past 50 Hz, 10 dB below the LQGi alone's (measured -12.5)
    run_up = runs["run_up"]
    assert run_up["housing_20db_from_hz"] is not None and run_up["housing_20db_from_hz"] <= 100.0, run_up
    assert run_up["housing_accel_db"] <= -10.0, run_up
    above_200 = [w["housing_accel_db"] for w in run_up["windows"] if w["spin_hz"] >= 200.0]
    assert max(above_200) <= -30.0, above_200


def test_the_reports_weights_are_the_corrections_fourier_coefficients(tmp_path):
    """The report's fig. 5.10 reads the weights back from the published correction: for
    c = a sin(theta) + b cos(theta) at a constant spin, each revolution gives back a and b (to 1e-9
    of their size: one revolution is whole to a sample, 50 samples at 200 Hz), and the figure is drawn."""
    from amb_bringup.run_metrics import RunArrays
    from amb_bringup.run_report import RunSummary, fourier_weights, plot_afc

    n, Ts = 2000, 1e-4
    angle = (2 * math.pi * 200.0 * Ts * np.arange(n)) % (2 * math.pi)
    a, b = 3e-4, -1e-4
    corrections = np.zeros((n, 4))
    corrections[:, 0] = a * np.sin(angle) + b * np.cos(angle)
    arrays = RunArrays(np.arange(n), np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4)), corrections,
                       np.zeros((n, 2)), np.full(n, 200.0), Ts, encoder_angle=angle,
                       housing_accel=np.zeros((n, 2)))
    t, wa, wb = fourier_weights(arrays)
    assert len(t) == 38 and np.allclose(wa, a, rtol=1e-9) and np.allclose(wb, b, rtol=1e-9)
    summary = RunSummary(name="afc/test", bag=tmp_path, description={}, samples=n, received=n, touchdown=False,
                         spin_hz=200.0, settle_samples=0, labels={}, metrics={}, problems=[], sample_time_s=Ts)
    assert plot_afc(summary, arrays, tmp_path / "afc.png").stat().st_size > 20_000
