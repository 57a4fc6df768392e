"""Figs. 8.3-8.4: the averaged model (eq. 8.4) against the switched simulator (eq. 8.3) by a source sweep."""

from __future__ import annotations

import pytest

from rectifier_control.circuit import CircuitSpec
from rectifier_control.model_validation import validate_averaged_model


@pytest.fixture(scope="module")
def validation():
    return validate_averaged_model(CircuitSpec(), duties=(0.3, 0.5))


@pytest.mark.parametrize("duty", [0.3, 0.5])
def test_averaged_matches_switched_within_1_db_up_to_1_khz(validation, duty):
    """The admittance V_s -> I_L at constant duty, 10 Hz - 1 kHz: the issue's 1 dB bound."""
    s = validation.sweeps[duty]
    assert s.frequencies_hz.min() <= 10.0 and s.frequencies_hz.max() == pytest.approx(1000.0)
    assert s.worst_gap_db < 1.0
    # the averaged simulator reproduces eq. 8.4's transfer function exactly (integration check, 0.01 dB)
    assert s.averaged_gap_db < 0.01
