"""`experiment swap` and `experiment faults` end to end on the graph (sec. 4.4), with the JSON
interface of issue #7, on short runs (the tool's defaults are 1 s per swap and 10 s per clean
condition; the criteria are the same)."""

import json

import pytest

from amb_bringup.cli.experiment import main

pytestmark = pytest.mark.ros


def last_json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_swaps_lose_no_sample_and_stay_within_twice_the_steady_error(addon_file, capsys, tmp_path):
    argv = ["swap", "--controller", str(addon_file["controller"]), "--addon", str(addon_file["path"]),
            # the shortest dwell the tool takes: 0.1 s of transient window and 0.1 s of steady state
            # (here the worst transient is 17.3 um against the LQGi's 16.4 um steady, bound 2x)
            "--settle", "0.3", "--dwell", "0.2", "--calibration", "0.3", "--record", str(tmp_path / "swap"), "--json"]
    assert main(argv) == 0
    r = last_json(capsys)
    assert r["lost_samples"] == 0
    assert r["swaps_applied"] == r["swaps_requested"] == 6
    # The fault monitor beside the swaps: no alarm, both stabilizer swaps followed in time, and at the
    # end it judges for the LQGi that runs (A again).
    assert r["false_alarms"] == 0, r["timeline"]
    # Each controller is judged against its own calibrated threshold (B's with the add-on off),
    # from the thresholds file recorded with the bags.
    a, b = str(addon_file["controller"]), r["second_controller_file"]
    assert set(r["thresholds"]) == {a, b} and r["thresholds"][a] == r["threshold_m"], r["thresholds"]
    from amb_control.stabilizer import file_sha256
    from amb_control.residual_thresholds import load_residual_thresholds

    table = load_residual_thresholds(tmp_path / "swap" / "residual_thresholds.yaml")
    assert {e.controller_file: e.threshold_m for e in table.thresholds} == r["thresholds"]
    assert table.for_controller(file_sha256(b)).threshold_m == r["thresholds"][b]
    assert r["monitor"] == {"residual_controller": a, "residual_swaps": "2", "late_swap_samples": "0",
                            "residual_threshold_m": f"{r['threshold_m']:.6g}",
                            "residual_threshold_source": "thresholds file"}, r["monitor"]
    # the swap scenario's event metrics from its bag alone equal the live run's exactly: the same
    # /amb/switch events and samples through the same run_metrics code (tolerance 0)
    from amb_bringup.run_report import report_run

    report = report_run(tmp_path / "swap")
    assert not [p for run in report.runs for p in run.problems], [run.problems for run in report.runs]
    bag = report.metrics["swap"]
    assert bag["switch_transients_um"] == r["swaps"] and bag["steady_peak_um"] == r["steady_peak_um"]
    assert (bag["worst_transient_um"], bag["switches_applied"], bag["switches_rejected"]) == \
        (r["worst_transient_um"], 6, 1)
    assert (bag["alarms"], bag["warnings"]) == (r["false_alarms"], r["warnings"])
    # The bound: the worst peak error in the 100 ms after any swap at most twice the worst
    # steady peak of the configurations involved (the LQGi alone tracking the circle sets it).
    assert r["worst_transient_um"] <= 2.0 * r["steady_worst_um"], r["swaps"]
    assert r["unsafe_swap_refused"] and "switch it off" in r["unsafe_swap_reason"]


def test_every_fault_is_caught_the_addon_goes_off_and_clean_runs_raise_no_alarm(addon_file, capsys):
    argv = ["faults", "--controller", str(addon_file["controller"]), "--addon", str(addon_file["path"]),
            # injected after 0.25 s: the monitor arms at 0.2 s, and the calibration's clean peaks
            # count from there, so the 0.05 s (ten revolutions) before the fault is judged too
            "--settle", "0.25", "--after", "0.1", "--clean-duration", "0.3", "--calibration", "0.3",
            # the hardest clean condition only (the largest calibration peak: spinning and tracking);
            # the tool's default runs all four, 10 s each (README, "Swaps and faults")
            "--clean-conditions", "spin_track", "--json"]
    assert main(argv) == 0
    r = last_json(capsys)
    assert set(r["faults"]) == {"sensor_gain", "sensor_dropout", "actuator_gain", "amplifier_saturation",
                                "plant_change"}
    for kind, c in r["faults"].items():
        assert c["detected"], (kind, c)
        assert c["latency_ms"] <= 20.0, (kind, c)  # within 20 ms of simulated time
        assert c["addon_off"], (kind, c)
        assert c["levitating"], (kind, c)   # peak |r - y| after the fault below clearance / 4
    assert r["false_alarms"] == 0 and set(r["clean"]) == {"spin_track"}, r["clean"]


def test_thresholds_are_calibrated_per_swapped_controller_and_an_unloadable_one_is_left_out(addon_file, tmp_path):
    """``experiment swap`` calibrates each LQGi its stabilizer actions name; a swap to a file no
    controller loads from (the stabilizer refuses it) gets no entry, so the monitor keeps the
    parameter for it, and the run is not stopped by the calibration."""
    import dataclasses

    from amb_control.stabilizer import file_sha256
    from amb_control.residual_thresholds import load_residual_thresholds
    from amb_bringup.scenario_run import ScenarioFiles, calibrate_thresholds
    from amb_bringup.cli.experiment import resolve_scenario
    from amb_bringup.scenario import load_scenario

    scenario = load_scenario(resolve_scenario("swap"))
    scenario = dataclasses.replace(scenario, monitor_calibration=dataclasses.replace(
        scenario.monitor_calibration, duration_s=0.1))  # the entries, not the figures, are under test
    (run,) = scenario.runs
    garbage = tmp_path / "garbage.npz"
    garbage.write_text("not an archive")
    timeline = (*run.timeline, dataclasses.replace(run.timeline[-1], values={"controller_file": str(garbage)}))
    files = ScenarioFiles(addon_file["controller"], addon_file["path"])
    cal, table = calibrate_thresholds(scenario, [dataclasses.replace(run, timeline=timeline)], files,
                                      tmp_path / "thresholds.yaml")
    a, b = str(addon_file["controller"]), str(files.second)
    assert [e.controller_file for e in table.thresholds] == [a, b]
    assert table.for_controller(file_sha256(a)).threshold_m == cal.threshold_m
    assert table.for_controller(file_sha256(garbage)) is None
    assert load_residual_thresholds(tmp_path / "thresholds.yaml") == table
