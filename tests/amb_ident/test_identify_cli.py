"""The identify tool's refusals: bad arguments and unusable bags exit 2 with the reason, never a
traceback."""

from __future__ import annotations

import pytest

from amb_ident.cli.identify import main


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

    from amb_driver.bags import BagRecorder
    with BagRecorder(tmp_path / "plain", {"/amb/currents": "amb_msgs/msg/CoilCurrents"}):
        pass
    assert main(["bag", str(tmp_path / "plain"), "--out", str(tmp_path / "out")]) == 2
    assert "amb_ident.experiment" in capsys.readouterr().err
