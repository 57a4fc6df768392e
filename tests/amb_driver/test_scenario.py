"""Scenario files (amb_bringup.scenario): the shipped ones load, malformed ones are refused with the
file, the line and the field named, and nothing runs."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from amb_driver.framework.node_processes import executable_path
from amb_driver.rig import load_rig
from amb_bringup.scenario import ScenarioError, builtin_scenario_dir, load_scenario, parse_scenario

GOOD = """\
scenario: probe
metrics: [rms_um, peak_um]
controller: commissioning
defaults:
  settle_s: 0.2
  duration_s: 0.1
runs:
  - name: a/levitate
  - name: a/spin
    spin_hz: 200.0
    timeline:
      - {at_s: 0.25, node: amb_driver, set: {spin_setpoint_hz: 250.0}}
    references:
      - {at_s: 0.1, positions_um: [1.0, 0, 0, 0]}
"""


def test_shipped_scenarios_load_and_cover_the_built_in_experiments():
    names = {p.stem for p in builtin_scenario_dir().glob("*.yaml")}
    assert {"levitate", "table3", "peak", "phase_comp", "orbits", "spin_up", "swap", "faults", "identification",
            "whirl"} <= names
    for path in builtin_scenario_dir().glob("*.yaml"):
        scenario = load_scenario(path)
        assert scenario.name == path.stem and (bool(scenario.runs) != (scenario.identification is not None))
    table3 = load_scenario(builtin_scenario_dir() / "table3.yaml")
    assert [r.name for r in table3.runs] == [f"{c}/{k}" for k in ("levitate", "track", "spin", "spin_track")
                                             for c in ("lqgi", "repetitive")]
    assert table3.run("repetitive/spin_track").addon == {"mode": "repetitive"}
    assert table3.run("lqgi/spin_track").orbit["amplitude_um"] == 7.5
    # sec. 4.4: six swaps one second apart and the unsafe one, expected refused
    swap = load_scenario(builtin_scenario_dir() / "swap.yaml").run("swap")
    assert [a.expect for a in swap.timeline].count("refused") == 1 and len(swap.timeline) == 7
    assert swap.timeline[2].values["controller_file"] == "{second_controller}"
    # every fault class of the simulator once, injected at the run's settle sample, and table 3's
    # four conditions clean, under a calibrated monitor
    faults = load_scenario(builtin_scenario_dir() / "faults.yaml")
    from amb_driver.fault_injection import FAULT_KINDS
    assert sorted(r.fault["kind"] for r in faults.runs if r.fault) == sorted(FAULT_KINDS)
    assert [r.name for r in faults.runs if not r.fault] == [f"clean/{c}" for c in ("levitate", "track", "spin",
                                                                                   "spin_track")]
    sensor = faults.run("fault/sensor_gain")
    assert sensor.driver_parameters(1e4) == {"fault.kind": "sensor_gain", "fault.axis": "V13", "fault.gain": 0.5,
                                             "fault.at_sample": 10000}
    assert faults.monitor_calibration.margin == 1.5 and all(r.monitor == {} for r in faults.runs)


def test_a_good_scenario_is_read_as_written():
    s = parse_scenario(GOOD, "probe.yaml")
    spin = s.run("a/spin")
    assert (spin.settle_s, spin.duration_s, spin.spin_hz) == (0.2, 0.1, 200.0)  # defaults merged
    assert spin.timeline[0].node == "amb_driver" and spin.timeline[0].values == {"spin_setpoint_hz": 250.0}
    assert spin.references == ((0.1, (1e-6, 0.0, 0.0, 0.0)),)
    assert s.metrics == ("rms_um", "peak_um")


@pytest.mark.parametrize("edit, where, words", [
    # (replace this text, expected "file:line: field" prefix, words the reason must contain)
    (("    spin_hz: 200.0", "    spin_hz: 900.0"), "probe.yaml:10: runs[1].spin_hz",
     f"[0, {load_rig().spin.max_speed_hz:g}]"),  # the rig's rated speed
    (("    spin_hz: 200.0", "    spin_hz: fast"), "probe.yaml:10: runs[1].spin_hz", "a number"),
    (("    spin_hz: 200.0", "    spin_hz: 200.0\n    spinhz: 3"), "probe.yaml:11: runs[1].spinhz", "unknown field"),
    (("[rms_um, peak_um]", "[rms_um, thd_db]"), "probe.yaml:2: metrics[1]", "rms_um"),
    (("node: amb_driver", "node: amb_addon"), "probe.yaml:12: runs[1].timeline[0].node", "not in this run"),
    (("at_s: 0.25", "at_s: 0.5"), "probe.yaml:12: runs[1].timeline[0].at_s", "[0, 0.3]"),
    (("[1.0, 0, 0, 0]", "[1.0, 0, 0]"), "probe.yaml:14: runs[1].references[0].positions_um", "four numbers"),
    (("  - name: a/spin", "  - name: a/levitate"), "probe.yaml:9: runs[1].name", "used twice"),
    (("  duration_s: 0.1", "  duration_s: 0"), "probe.yaml:6: defaults.duration_s", "(0, 3600]"),
    (("controller: commissioning", "controller: mine"), "probe.yaml:3: controller", "addon_pair"),
    (("scenario: probe\n", ""), "probe.yaml:1: (document)", "missing field 'scenario'"),
    (("controller: commissioning", "controller: commissioning\nrig: /no/such/rig.yaml"), "probe.yaml:4: rig",
     "/no/such/rig.yaml"),
    # sec. 4.4's additions: a fault block checked against the driver's fault.* parameters, file
    # placeholders, what a timeline call is expected to do, the monitor calibration
    (("    spin_hz: 200.0", "    spin_hz: 200.0\n    fault: {kind: sensor_gain, gain: 3.0}"),
     "probe.yaml:11: runs[1].fault.gain", "a number in [0, 2]"),
    (("    spin_hz: 200.0", "    spin_hz: 200.0\n    fault: {kind: none}"), "probe.yaml:11: runs[1].fault.kind",
     "leave the fault out"),
    (("    spin_hz: 200.0", "    spin_hz: 200.0\n    fault: {axis: V13}"), "probe.yaml:11: runs[1].fault",
     "missing field 'kind'"),
    (("    spin_hz: 200.0", "    spin_hz: 200.0\n    fault: {kind: sensor_gain}\n    driver: {fault.gain: 0.5}"),
     "probe.yaml:12: runs[1].driver.fault.gain", "fault block"),
    (("{spin_setpoint_hz: 250.0}", "{spin_setpoint_hz: 250.0}, expect: maybe"),
     "probe.yaml:12: runs[1].timeline[0].expect", "'accepted', 'refused'"),
    (("node: amb_driver, set: {spin_setpoint_hz: 250.0}", "node: amb_stabilizer, set: {controller_file: '{lqgi}'}"),
     "probe.yaml:12: runs[1].timeline[0].set.controller_file", "unknown placeholder {lqgi}"),
    (("controller: commissioning", "controller: commissioning\nmonitor_calibration: {margin: 1.5}"),
     "probe.yaml:4: monitor_calibration", "no run has a monitor"),
    (("controller: commissioning", "controller: commissioning\nmonitor_calibration: {margin: 1.0}"),
     "probe.yaml:4: monitor_calibration.margin", "(1, 100]"),
    # an excitation (the identification recorder in the run): inside the run, its own fields only
    (("    spin_hz: 200.0", "    spin_hz: 200.0\n    excitation: {at_s: 0.1, duration_s: 0.5, signal: prbs}"),
     "probe.yaml:11: runs[1].excitation.duration_s", "(0, 0.2]"),
    (("    spin_hz: 200.0", "    spin_hz: 200.0\n    excitation: {at_s: 0.1, duration_s: 0.1}"),
     "probe.yaml:11: runs[1].excitation", "missing field 'signal'"),
    (("    spin_hz: 200.0", "    spin_hz: 200.0\n    excitation: {at_s: 0.1, duration_s: 0.1, signal: prbs, bag_path: x}"),
     "probe.yaml:11: runs[1].excitation.bag_path", "set by the scenario"),
])
def test_malformed_scenarios_name_the_line_and_the_field(edit, where, words):
    text = GOOD.replace(*edit)
    assert text != GOOD
    with pytest.raises(ScenarioError) as err:
        parse_scenario(text, "probe.yaml")
    message = str(err.value)
    assert message.startswith(where), message
    assert words in message, message


def test_broken_yaml_names_the_line():
    with pytest.raises(ScenarioError, match=r"^probe.yaml:4: not valid YAML .*started at line 3"):
        parse_scenario("scenario: x\nruns:\n  - {name: a, spin_hz: [1, 2\n", "probe.yaml")


def test_experiment_run_refuses_a_malformed_scenario_before_starting_anything(tmp_path: Path):
    """Exit code 2 and the file:line: field message on stderr; no bag directory is created."""
    bad = tmp_path / "bad.yaml"
    bad.write_text(GOOD.replace("spin_hz: 200.0", "spin_hz: -5"))
    record = tmp_path / "rec"
    done = subprocess.run([str(executable_path("amb_bringup", "experiment")), "run", str(bad), "--record",
                           str(record), "--json"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert f"{bad}:10: runs[1].spin_hz: got -5.0" in done.stderr or f"{bad}:10: runs[1].spin_hz: got -5" in done.stderr
    assert not record.exists()
    missing = subprocess.run([str(executable_path("amb_bringup", "experiment")), "run", "no_such_scenario"],
                             capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and "shipped: " in missing.stderr and "table3" in missing.stderr


@pytest.mark.parametrize("text, where, words", [
    ("scenario: i\nidentification: {kind: plan}\nruns: [{name: a}]\n", "i.yaml:3: runs", "not for an identification"),
    ("scenario: i\nidentification: {kind: fit}\n", "i.yaml:2: identification.kind", "'plan', 'whirl'"),
    ("scenario: i\nidentification:\n  plan: [1, 2]\n", "i.yaml:3: identification.plan", "identify plan"),
    ("scenario: i\nidentification:\n  kind: whirl\n  speeds_hz: [0, 900]\n", "i.yaml:4: identification.speeds_hz[1]",
     f"[0, {load_rig().spin.max_speed_hz:g}]"),
    ("scenario: i\nidentification:\n  kind: plan\n  mode_hz: 900\n", "i.yaml:4: identification.mode_hz", "kind: whirl"),
    ("scenario: i\nidentification:\n  reduce: 2\n", "i.yaml:3: identification.reduce", "[4, 500]"),
    ("scenario: i\ncontroller: addon_pair\nidentification: {}\n", "i.yaml:2: controller", "commissioning"),
    ("scenario: i\n", "i.yaml:1: (document)", "missing field 'runs' (or 'identification'"),
])
def test_malformed_identification_scenarios_name_the_line_and_the_field(text, where, words):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(text, "i.yaml")
    assert str(err.value).startswith(where) and words in str(err.value), str(err.value)


def test_the_identification_runs_are_shipped_scenarios():
    """`identify run` and `identify whirl` run these files (the default plan; 0/200/400 Hz around
    the 1.1 kHz bending mode, figs. 2.13-2.15)."""
    ident = load_scenario(builtin_scenario_dir() / "identification.yaml")
    assert ident.identification.kind == "plan" and ident.identification.plan is None and not ident.runs
    whirl = load_scenario(builtin_scenario_dir() / "whirl.yaml").identification
    assert (whirl.kind, whirl.speeds_hz, whirl.mode_hz) == ("whirl", (0.0, 200.0, 400.0), 1100.0)
