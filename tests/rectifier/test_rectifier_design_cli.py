"""``rectifier_design``: the design file, the small-gain figures and the chokes they hold for."""

from __future__ import annotations

import json

import pytest

from rectifier_control.cli.rectifier_design import main
from rectifier_control.design_file import load_rectifier_design


def test_design_reports_the_chokes_its_conditions_hold_for(tmp_path, capsys):
    """The JSON carries what ``choke_tolerance`` finds (checked against the norms themselves in
    test_rectifier_control_design.py): the resonator from 4.71 mH up past the scan's 50 mH, the
    repetitive over the whole 2-50 mH scan; the text report says the same in mH."""
    assert main(["--out", str(tmp_path / "d.npz"), "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["resonator_small_gain"] < 0.6 and figures["repetitive_small_gain"] < 1e-9
    assert figures["inductance_scan_h"] == pytest.approx([0.002, 0.05])
    assert figures["repetitive_inductance_range_h"] == [None, None]
    low, high = figures["resonator_inductance_range_h"]
    assert low == pytest.approx(4.71e-3, rel=0.01) and high is None
    assert load_rectifier_design(figures["design_file"]).circuit.inductance_h == 0.01

    assert main(["--out", str(tmp_path / "d.npz")]) == 0
    text = capsys.readouterr().out
    assert "holds: repetitive below 2 to beyond 50 mH, resonator 4.71 to beyond 50 mH" in text


def test_a_bad_configuration_is_refused_with_the_field(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("format_version: 1\ncontroller:\n  resonator:\n    peak_weight: 0.5\n")
    assert main(["--config", str(bad), "--out", str(tmp_path / "d.npz")]) == 2
    err = capsys.readouterr().err
    assert "controller.resonator.peak_weight" in err and "1" in err
    assert not (tmp_path / "d.npz").exists()
