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
