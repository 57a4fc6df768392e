"""`experiment` rejects bad arguments with a reason and exit code 2, before starting any node."""

import pytest

from amb_bringup.cli.experiment import main


@pytest.mark.parametrize("argv,words", [
    (["levitate", "--spin-hz", "-1"], "--spin-hz"),
    (["levitate", "--spin-hz", "5000"], "--spin-hz"),
    (["levitate", "--spin-hz", "900"], "rated speed"),  # above the rig file's 833 Hz
    (["levitate", "--duration", "0"], "--duration"),
    (["levitate", "--settle", "-2"], "--settle"),
    (["levitate", "--duration", "abc"], "--duration"),
    (["fly"], "invalid choice"),
    ([], "required"),
])
def test_bad_arguments_exit_2_with_reason(argv, words, capsys):
    assert main(argv) == 2
    assert words in capsys.readouterr().err


def test_addon_experiments_refuse_bad_arguments(tmp_path, capsys):
    """No graph starts: the arguments are checked first, each refusal names the flag."""
    ctrl = tmp_path / "lqgi.npz"
    ctrl.write_bytes(b"")
    assert main(["table3", "--controller", str(ctrl)]) == 2
    assert "--addon: required with --controller" in capsys.readouterr().err
    assert main(["peak", "--controller", str(ctrl), "--addon", str(tmp_path / "none.npz")]) == 2
    err = capsys.readouterr().err
    assert "--addon" in err and "no such file" in err
    assert main(["orbits", "--duration", "0"]) == 2
    assert "--duration" in capsys.readouterr().err


@pytest.mark.parametrize("argv,words", [
    (["swap", "--settle", "0.1"], "--settle"),
    (["swap", "--dwell", "100"], "--dwell"),
    (["faults", "--margin", "1.0"], "--margin"),
    (["faults", "--clean-duration", "0.1"], "--clean-duration"),
    (["faults", "--mode", "off"], "invalid choice"),
    (["swap", "--controller", "/nonexistent/lqgi.npz"], "--controller and --addon go together"),
])
def test_swap_and_faults_refuse_bad_arguments(argv, words, capsys):
    assert main(argv) == 2
    assert words in capsys.readouterr().err


def test_a_lost_service_answer_is_read_off_the_switch_events():
    """Timeline outcomes: the parameter service's answer when there is one; when a loaded machine
    lost it, the node's own /amb/switch event of the same request ("accepted"/"rejected", same
    parameters and values, at or after the sample before the action's); a node without switch events stays
    "no answer" and is reported as not expected."""
    from amb_bringup.scenario_run import timeline_outcomes
    from amb_bringup.scenario import parse_scenario

    run = parse_scenario("""scenario: t
runs:
  - name: r
    addon: {mode: "off"}
    settle_s: 0.1
    duration_s: 1.0
    timeline:
      - {at_s: 0.2, node: amb_addon, set: {mode: repetitive, change_reason: why}}
      - {at_s: 0.5, node: amb_stabilizer, set: {controller_file: /b.npz}, expect: refused}
      - {at_s: 0.6, node: amb_driver, set: {spin_setpoint_hz: 10.0}}
""", "t.yaml").runs[0]
    actions = [(int(round(a.at_s * 1e4)), a.node, dict(a.values)) for a in run.timeline]
    switches = [(1999, "amb_addon", "accepted", ["mode"], ["peak"], "earlier", "off"),        # another request
                (2001, "amb_addon", "accepted", ["mode"], ["repetitive"], "why", "off"),
                (5003, "amb_stabilizer", "rejected", ["controller_file"], ["/b.npz"], "an add-on runs", "/a.npz")]
    lost = timeline_outcomes(run, actions, [], switches)
    assert [(o["outcome"], o["as_expected"]) for o in lost] == [("accepted", True), ("refused", True),
                                                                ("no answer", False)]
    assert lost[1]["reason"].startswith("an add-on runs")
    # the node may have processed only the sample before the action's when the request came
    late = [(1999, "amb_addon", "accepted", ["mode"], ["repetitive"], "why", "off")]
    assert timeline_outcomes(run, actions, [], late)[0]["outcome"] == "accepted"
    assert timeline_outcomes(run, actions, [], [(1998, *late[0][1:])])[0]["outcome"] == "no answer"
    answered = timeline_outcomes(run, actions, [(2000, "amb_addon", dict(run.timeline[0].values), False, "bad mode")],
                                 switches)
    assert answered[0]["outcome"] == "refused" and answered[0]["reason"] == "bad mode"  # the answer wins
