"""``rectifier_sync``: the study of the add-ons off synchronism that docs/architecture.md quotes."""

from __future__ import annotations

import json

import pytest

from rectifier_control.circuit import default_config_path
from rectifier_control.cli.rectifier_sync import main


def test_the_unchecked_resonator_diverges_and_the_checked_one_is_faded_out(capsys):
    # sec. 8.5.2.3's six peaks: the default's seven hold off synchronism (test_rectifier_closed_loop.py)
    config = default_config_path().parent / "dissertation_peaks.yaml"
    assert main(["--config", str(config), "--modes", "resonator", "--offsets-hz", "0.05", "--seconds", "3",
                 "--json"]) == 0
    out = capsys.readouterr().out
    run, = json.loads(out.strip().splitlines()[-1])["runs"]
    assert run["frequency_hz"] == pytest.approx(50.05)
    # unchecked: past twice the synchronized peak within the 3 s (2.6 s when measured)
    assert run["unchecked"]["divergence_s"] < 3.0 and run["unchecked"]["peak_a"] > 2 * run["synchronized_peak_a"]
    # checked: off at sample 1 (the first whose angle advanced at 50.05 Hz), no rise of the peak (5 %:
    # the synchronized loop's own cycle-to-cycle spread is below 1 %)
    assert run["checked"]["fallback_sample"] == 1 and run["checked"]["mode_after"] == "pi"
    assert run["checked"]["peak_a"] < 1.05 * run["synchronized_peak_a"]
    assert "resonator" in out and "50.0500" in out


@pytest.mark.parametrize("args, message", [
    (["--modes", "pi"], "--modes: accepted values are repetitive, resonator"),
    (["--offsets-hz", "0.01,abc"], "--offsets-hz: expected comma-separated numbers"),
    (["--offsets-hz", "3"], "--offsets-hz: accepted values are finite offsets within [-1, 1] Hz"),
    (["--seconds", "0"], "--seconds: accepted range [0.1, 600] s"),
])
def test_bad_arguments_are_refused_with_the_accepted_range(capsys, args, message):
    assert main(args) == 2
    assert message in capsys.readouterr().err
