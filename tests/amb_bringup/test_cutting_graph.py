"""``experiment cutting`` on the graph (sec. 4.2-4.3): driver boring, stabilizer, the add-on
(repetitive at 100 Hz, a peak filter matched to 150 Hz), the fault monitor with its chatter check,
in lockstep; each run's feed from the turning cutter's predicted lobe. What a machining engineer checks: no chatter at 0.8 of the lobe,
chatter at 1.25 at the predicted frequency, the oval's form error, and the tool out of the cut
soon after a fault."""

from __future__ import annotations

import json

import pytest

from amb_driver.framework.node_processes import executable_path
from experiment_process import run_experiment

# The first test pays for the experiment: thirteen recorded graphs (about 3 min alone, 6 min beside
# the rest of the suite on 2 cores), the 150 Hz peak filter's design and, if no other test asked
# first, the add-on designs.
pytestmark = [pytest.mark.ros, pytest.mark.timeout(900)]


@pytest.fixture(scope="module")
def recorded(addon_file, tmp_path_factory):
    record = tmp_path_factory.mktemp("cutting") / "run"
    cmd = [str(executable_path("amb_bringup", "experiment")), "cutting", "--controller",
           str(addon_file["controller"]), "--addon", str(addon_file["path"]), "--record", str(record), "--json"]
    stdout, _ = run_experiment(cmd, 840, "experiment cutting")
    return {"runs": {r["name"]: r for r in json.loads(stdout.strip().splitlines()[-1])["runs"]}, "record": record}


@pytest.fixture(scope="module")
def cutting(recorded):
    return recorded["runs"]


def test_cuts_below_the_lobe_are_free_of_chatter_and_above_it_chatter_at_the_predicted_frequency(cutting):
    """At 0.8 of its lobe no run chatters (the chatter check never fires, nor the residual: the
    monitor's observer takes the load cell's force in), and no root of the cut grows; at 1.25 every
    run chatters, at one of its growing roots' frequencies within 5 % (the issue's bound). Measured:
    at 100 Hz 174.3 against 174.9 Hz (LQGi) and 166.1 against 166.2 (repetitive), the only growing
    roots; at 150 Hz 126.8 against 123.5 (LQGi, the fastest of three) and, with the peak filter,
    124.5 against 125.9 Hz, its second root (forward whirl; the fastest, 134.9 Hz backward, grows
    twice as fast: which line the probes see first depends on what the engage excites too)."""
    runs = [r for r in cutting.values() if not r["name"].startswith("fault/")]
    assert len(runs) == 12 and {r["spin_hz"] for r in runs} == {100.0, 150.0}
    for r in runs:
        assert r["chatter"] == r["predicted_chatter"], r
        assert r["predicted_chatter"] == bool(r["growing_roots"]) == (r["factor"] > 1.0), r
        assert not r["touchdown"], r
        if r["chatter"]:
            assert r["chatter_hz"] is not None, r
            assert r["chatter_hz"] == pytest.approx(r["chatter_hz_root"], rel=0.05), r
        else:
            assert r["alarm_code"] == "", r


def test_the_addon_lowers_the_lobe_and_bores_the_oval_within_a_micrometre(cutting):
    """The repetitive add-on lowers the lobe (0.74 against 1.42 N/um at 100 Hz), as K_crit falls in
    the dissertation (0.15 against 0.2 N/um); and with the add-on the 20/40 um oval's form error
    against its least-squares circle is at most 1 um RMS and at least 3 times lower than with the
    LQGi alone, at both spins (measured 0.71 against 7.65 um at 100 Hz, 0.84 against 7.21 at 150)."""
    assert cutting["repetitive/100/oval_0.8"]["k_lobe_n_per_um"] < 0.8 * cutting["lqgi/100/oval_0.8"]["k_lobe_n_per_um"]
    for lqgi, addon in (("lqgi/100/oval_0.8", "repetitive/100/oval_0.8"), ("lqgi/150/oval_0.8", "peak/150/oval_0.8")):
        assert cutting[addon]["form_error_um"] <= 1.0, cutting[addon]
        assert cutting[lqgi]["form_error_um"] >= 3.0 * cutting[addon]["form_error_um"], (cutting[lqgi], cutting[addon])


def test_a_fault_mid_cut_takes_the_tool_out_within_20_ms_and_the_rotor_stays_up(cutting):
    """A halved V13 sensor gain 0.3 s into the oval's cut: detected, the add-on off, the tool out
    of the cut within 20 ms of simulated time (measured 5.3 ms: detection at once, the monitor's
    parameter call, half a revolution of retract), no touchdown."""
    r = cutting["fault/100/sensor_gain"]
    assert r["detected"] and r["addon_off_after_ms"] is not None
    assert r["retract_after_ms"] is not None and r["retract_after_ms"] <= 20.0
    assert not r["touchdown"]


def test_the_report_of_the_recorded_cuts_repeats_the_live_figures_and_draws_the_bores(recorded, tmp_path):
    """``report DIR`` from the bags alone: the same chatter verdicts, chatter frequencies and form
    errors as the live runner (to 1e-9: the same samples through the same function), and a cut
    figure (the bore and the tip's spectrogram with the chatter onset) per run that cut."""
    from amb_bringup.run_report import report_run

    report = report_run(recorded["record"], tmp_path / "report")
    by_name = {r.name: r for r in report.runs}
    for name, live in recorded["runs"].items():
        m = by_name[name].metrics
        assert m["chatter"] == live["chatter"], name
        for key in ("chatter_hz", "form_error_um"):
            if live[key] is None:
                assert m[key] != m[key], (name, key)  # NaN
            else:
                assert m[key] == pytest.approx(live[key], rel=1e-9, abs=1e-12), (name, key)
    cuts = sorted(p.name for p in (tmp_path / "report" / "figures").glob("cut_*.png"))
    assert len(cuts) == len(recorded["runs"]), cuts
