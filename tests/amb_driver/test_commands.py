"""Command checks: a driver applies only finite commands that answer the sample it waits for."""

import math

import pytest

from amb_driver.framework.commands import CommandCounters, check_command


def test_good_command_is_accepted():
    assert check_command(7, [0.1, -0.2, 0.0, 3.0], expected_sample=7, n_values=4) is None


@pytest.mark.parametrize("values,kind", [
    ([math.nan, 0, 0, 0], "non_finite"),
    ([0, math.inf, 0, 0], "non_finite"),
    ([0, 0, -math.inf, 0], "non_finite"),
    ([0, 0, 0], "wrong_length"),
    ([0, 0, 0, 0, 0], "wrong_length"),
])
def test_malformed_command_is_refused_with_reason(values, kind):
    refusal = check_command(3, values, expected_sample=3, n_values=4)
    assert refusal is not None and refusal.kind == kind
    assert refusal.detail  # a sentence for the log and /amb/fault


def test_wrong_sample_is_refused_and_names_both_indices():
    refusal = check_command(5, [0, 0, 0, 0], expected_sample=6, n_values=4)
    assert refusal.kind == "wrong_sample"
    assert "5" in refusal.detail and "6" in refusal.detail


def test_counters_group_refusals_by_kind():
    c = CommandCounters()
    c.refuse("non_finite")
    c.refuse("non_finite")
    c.refuse("wrong_sample")
    assert c.refused == 3 and c.refusals_by_reason == {"non_finite": 2, "wrong_sample": 1}
