"""THD (eq. 8.2), power factor (eq. 8.1), phase and DC regulation on signals with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rectifier_control.metrics import (
    dc_regulation_error_pct, harmonics, measured_power_factor, phase_deg, power_factor, power_quality, thd, thd_db,
)

SPP = 200
th = 2 * np.pi * np.arange(10 * SPP) / SPP


def test_thd_of_known_harmonics():
    """1 % third and 0.5 % fifth: THD = sqrt(1e-4 + 2.5e-5) exactly, -39.03 dB (exact bins: 1e-12)."""
    i = 0.5 * np.cos(th) + 0.005 * np.cos(3 * th + 0.2) + 0.0025 * np.sin(5 * th)
    assert thd(i, SPP) == pytest.approx(math.sqrt(1e-4 + 2.5e-5), rel=1e-10)
    assert thd_db(i, SPP) == pytest.approx(20 * math.log10(math.sqrt(1.25e-4)), abs=1e-9)
    h = harmonics(i, SPP, 5)
    assert abs(h[0]) == pytest.approx(0.5) and np.angle(h[2]) == pytest.approx(0.2)


def test_phase_and_power_factor():
    v = 12 * np.cos(th)
    i = 0.5 * np.cos(th + math.radians(0.648)) + 0.01 * np.cos(3 * th)
    assert phase_deg(i, v, SPP) == pytest.approx(0.648, abs=1e-9)  # leading current positive
    r = thd(i, SPP)
    pf = power_factor(r, 0.648)
    assert pf == pytest.approx(math.cos(math.radians(0.648)) / math.sqrt(1 + r * r))
    # for a sinusoidal voltage eq. 8.1 is the real over apparent power
    assert measured_power_factor(i, v, SPP) == pytest.approx(pf, rel=1e-12)


def test_dc_regulation_and_whole_periods():
    v = 15.15 + 0.05 * np.cos(2 * th)
    assert dc_regulation_error_pct(v, 15.0, SPP) == pytest.approx(1.0, abs=1e-9)
    q = power_quality(0.5 * np.cos(th[:-37]) + 1e-4 * np.cos(7 * th[:-37]), 12 * np.cos(th[:-37]),
                      v[:-37], 15.0, SPP)
    assert q.periods == 9  # the partial last period is dropped, the last 9 whole ones are used
    assert q.thd_db == pytest.approx(20 * math.log10(2e-4), abs=1e-6)
    with pytest.raises(ValueError, match="whole period"):
        thd(np.ones(50), SPP)
