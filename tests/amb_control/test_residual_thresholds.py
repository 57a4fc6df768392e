"""The residual thresholds file the fault monitor follows swaps with: round trip and refusals.

A malformed file must be refused at start-up with the field and the accepted range, never read as
some other threshold: a wrong threshold either hides a fault or raises false alarms.
"""

from __future__ import annotations

import hashlib
import re

import pytest
import yaml

from amb_control.errors import ThresholdFileError
from amb_control.residual_thresholds import (ControllerThreshold, ResidualThresholds, load_residual_thresholds,
                                             save_residual_thresholds)

SHA_A = hashlib.sha256(b"controller A").hexdigest()
SHA_B = hashlib.sha256(b"controller B").hexdigest()


def test_a_saved_table_reads_back_entry_for_entry(tmp_path):
    table = ResidualThresholds((ControllerThreshold(SHA_A, 3.3e-6, "a.npz", 1.5, {"spin": 2.2e-6}),))
    table = table.with_entry(ControllerThreshold(SHA_B, 3.0e-6))
    table = table.with_entry(ControllerThreshold(SHA_A, 3.1e-6, "a.npz"))  # replaces A's
    path = save_residual_thresholds(tmp_path / "t.yaml", table)
    back = load_residual_thresholds(path)
    assert back == table
    assert back.for_controller(SHA_A.upper()).threshold_m == 3.1e-6  # the hex digits' case does not matter
    assert back.for_controller(SHA_B).margin is None
    assert back.for_controller(hashlib.sha256(b"C").hexdigest()) is None
    # the document may also sit under a residual_thresholds key (as in a parameters file)
    (tmp_path / "wrapped.yaml").write_text(yaml.safe_dump({"residual_thresholds": table.to_mapping()}))
    assert load_residual_thresholds(tmp_path / "wrapped.yaml") == table


def entry(**change):
    return {"controller_sha256": SHA_A, "threshold_m": 3e-6, **change}


@pytest.mark.parametrize("document, field, says", [
    ({"format_version": 1, "thresholds": [entry(threshold_m=0.0)]}, "thresholds[0].threshold_m", "[1e-09, 0.001] m"),
    ({"format_version": 1, "thresholds": [entry(threshold_m=float("nan"))]}, "thresholds[0].threshold_m", "finite"),
    ({"format_version": 1, "thresholds": [entry(threshold_m="3 um")]}, "thresholds[0].threshold_m", "a number"),
    ({"format_version": 1, "thresholds": [entry(), entry(controller_sha256="ab12")]},
     "thresholds[1].controller_sha256", "64 hexadecimal digits"),
    ({"format_version": 1, "thresholds": [entry(), entry(threshold_m=4e-6)]}, "thresholds[1].controller_sha256",
     "listed twice (also thresholds[0])"),
    ({"format_version": 1, "thresholds": [entry(margin=1.0)]}, "thresholds[0].margin", "(1, 10]"),
    ({"format_version": 1, "thresholds": [entry(peaks_m={"spin": -1e-6})]}, "thresholds[0].peaks_m.spin", "[0, 1] m"),
    ({"format_version": 1, "thresholds": [entry(threshold=3e-6)]}, "thresholds[0].threshold", "unknown key"),
    ({"format_version": 1, "thresholds": [{"threshold_m": 3e-6}]}, "thresholds[0].controller_sha256", "missing required field"),
    ({"format_version": 2, "thresholds": []}, "format_version", "2 is outside the accepted range [1, 1]"),
    ({"format_version": 1, "thresholds": {"a": 1}}, "thresholds", "expected a list"),
    ({"format_version": 1, "thresholds": [], "extra": 1}, "extra", "unknown key"),
])
def test_a_malformed_file_is_refused_naming_the_field_and_the_range(tmp_path, document, field, says):
    path = tmp_path / "thresholds.yaml"
    path.write_text(yaml.safe_dump(document))
    with pytest.raises(ThresholdFileError) as err:
        load_residual_thresholds(path)
    text = str(err.value)
    assert re.match(rf"{re.escape(str(path))}:\d+: {re.escape(field)}: ", text), text  # file:line: field: range
    assert says in text, text


def test_an_unreadable_file_names_itself(tmp_path):
    with pytest.raises(ThresholdFileError, match="cannot read"):
        load_residual_thresholds(tmp_path / "missing.yaml")
    (tmp_path / "bad.yaml").write_text("thresholds: [\n")
    with pytest.raises(ThresholdFileError, match="not valid YAML"):
        load_residual_thresholds(tmp_path / "bad.yaml")
