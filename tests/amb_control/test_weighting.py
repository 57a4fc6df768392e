"""The input weighting filter of eq. 2.27 / fig. 2.27 (amb_control.weighting)."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from amb_control.errors import DesignParamsError
from amb_control.weighting import InputWeightingParams, input_weighting, scalar_weight
from amb_ident.error_bound import frequency_response

TS = 1e-4


def _mag(sys, f_hz):
    return abs(frequency_response(sys, [f_hz])[0, 0, 0])


def test_default_shape_dc_peak_and_high_frequency_gain():
    # DC gain exactly 1 (both sections are unity at s = 0 and Tustin keeps z = 1): 1e-9.
    # At the pre-warped peak frequency the peak section contributes exactly peak_gain, so
    # |W(2 kHz)| = peak_gain * |high-pass(2 kHz)|, to 1e-9 relative.
    # At Nyquist the peak section is ~1 and the high-pass reaches its full highpass_gain (the
    # bilinear transform maps s = infinity to z = -1): 1e-6.
    p = InputWeightingParams()
    w = scalar_weight(p, TS)
    assert _mag(w, 0.0) == pytest.approx(1.0, abs=1e-9)
    hp_only = scalar_weight(InputWeightingParams(peak_gain=1.0), TS)
    assert _mag(w, p.peak_hz) == pytest.approx(p.peak_gain * _mag(hp_only, p.peak_hz), rel=1e-9)
    assert _mag(hp_only, 0.5 / TS) == pytest.approx(p.highpass_gain, rel=1e-6)
    # the peak is narrow: one width away from the centre it has lost most of its gain
    ratio = _mag(w, p.peak_hz + 2 * p.peak_width_hz) / _mag(hp_only, p.peak_hz + 2 * p.peak_width_hz)
    assert ratio < 0.4 * p.peak_gain


def test_filter_is_stable_and_minimum_phase_with_invertible_d():
    # Required by the LQR of eq. 2.30 (D_w invertible, zeros inside the unit circle).
    W = input_weighting(InputWeightingParams(), TS, 4)
    assert W.ninputs == W.noutputs == 4
    assert np.max(np.abs(control.poles(W))) < 1
    Dw = np.asarray(W.D)
    zeros = np.linalg.eigvals(np.asarray(W.A) - np.asarray(W.B) @ np.linalg.solve(Dw, np.asarray(W.C)))
    assert np.max(np.abs(zeros)) < 1
    np.testing.assert_allclose(Dw, Dw[0, 0] * np.eye(4))


def test_disabled_weighting_is_identity_without_states():
    W = input_weighting(InputWeightingParams(enabled=False), TS, 4)
    assert W.nstates == 0
    np.testing.assert_array_equal(np.asarray(W.D), np.eye(4))


@pytest.mark.parametrize(
    "field, value, fragment",
    [
        ("highpass_gain", 0.5, "weighting.highpass_gain"),
        ("peak_hz", 6000.0, "weighting.peak_hz"),
        ("peak_width_hz", 2500.0, "peak_width_hz"),
        ("peak_gain", math.nan, "weighting.peak_gain"),
        ("enabled", "yes", "weighting.enabled"),
    ],
)
def test_out_of_range_fields_are_named(field, value, fragment):
    with pytest.raises(DesignParamsError, match=fragment):
        scalar_weight(InputWeightingParams(**{field: value}), TS)


def test_from_mapping_rejects_unknown_keys():
    with pytest.raises(DesignParamsError, match="unknown key"):
        InputWeightingParams.from_mapping({"peak_freq": 2000})
    p = InputWeightingParams.from_mapping({"peak_hz": 1900, "enabled": True})
    assert p.peak_hz == 1900.0
