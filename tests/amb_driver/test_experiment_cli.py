"""`experiment` rejects bad arguments with a reason and exit code 2, before starting any node."""

import pytest

from amb_driver.cli.experiment import main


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
