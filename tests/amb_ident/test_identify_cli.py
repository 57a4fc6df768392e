"""The identify tool's refusals: bad arguments and unusable bags exit 2 with the reason, never a
traceback."""

from __future__ import annotations

import pytest

from amb_bringup.cli.identify import main


@pytest.mark.parametrize("argv, expected", [
    (["run", "--order", "0"], "--order: accepted range [1, 1000]"),
    (["bag", "x", "--reduce", "2"], "--reduce: accepted range [4, 500]"),
    (["bag"], "the following arguments are required: bags"),
    (["fly"], "invalid choice: 'fly'"),
    (["whirl", "--speeds", "0,900"], "each speed must be in [0, 833] Hz"),
    (["whirl", "--speeds", "fast"], "is not a list of spin speeds"),
])
def test_bad_arguments_exit_2_with_the_reason(argv, expected, capsys):
    assert main(argv) == 2
    assert expected in capsys.readouterr().err


def test_a_missing_bag_and_a_bag_without_an_experiment_are_refused(tmp_path, capsys):
    assert main(["bag", str(tmp_path / "nowhere"), "--out", str(tmp_path / "out")]) == 2
    assert "does not exist" in capsys.readouterr().err

    from amb_driver.framework.bags import BagRecorder
    with BagRecorder(tmp_path / "plain", {"/amb/currents": "amb_msgs/msg/CoilCurrents"}):
        pass
    assert main(["bag", str(tmp_path / "plain"), "--out", str(tmp_path / "out")]) == 2
    assert "amb_ident.experiment" in capsys.readouterr().err


def test_the_identification_plan_is_a_scenario_and_its_errors_name_the_line(tmp_path, capsys):
    """`identify plan` prints the shipped scenario's plan (the default plan) in the layout a
    scenario's `plan:` takes; a scenario holding it runs the same plan; a bad value in it is refused
    by `identify run` and by `experiment run` alike, naming the file and line, before any graph."""
    import subprocess

    import yaml

    from amb_driver.framework.node_processes import executable_path
    from amb_bringup.cli.identify import identification_scenario, scenario_plan
    from amb_ident.experiment_plan import default_plan

    assert main(["plan"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed == {"plan": default_plan().to_mapping()}
    mine = tmp_path / "mine.yaml"
    mine.write_text(yaml.safe_dump({"scenario": "mine", "identification": {"plan": printed["plan"], "seed": 3}}))
    scenario = identification_scenario(str(mine), "plan")
    assert scenario_plan(scenario) == default_plan() and scenario.identification.seed == 3

    printed["plan"]["experiments"][0]["amplitude_m"] = -1.0
    text = "scenario: bad\nidentification:\n  kind: plan\n  plan: " + \
        yaml.safe_dump(printed["plan"], default_flow_style=True, width=10**6)
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    out = tmp_path / "out"
    assert main(["run", "--scenario", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:4: identification.plan: " in err and "amplitude_m" in err, err
    done = subprocess.run([str(executable_path("amb_bringup", "experiment")), "run", str(bad), "--record", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and f"{bad}:4: identification.plan: " in done.stderr, done.stderr
    assert not (out / "bags").exists()
    # the wrong kind for the command
    assert main(["whirl", "--scenario", "identification"]) == 2
    assert "`identify whirl` needs kind 'whirl'" in capsys.readouterr().err
