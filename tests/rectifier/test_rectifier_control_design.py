"""Designs from the linearization: LQR + PI (sec. 8.4.1, 8.4.4), repetitive (eq. 8.11-8.17), resonator
(eq. 8.18-8.25)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rectifier_control.circuit import CircuitSpec
from rectifier_control.choke_tolerance import choke_tolerance
from rectifier_control.controller_design import design_controller
from rectifier_control.errors import DesignError
from rectifier_control.repetitive import RepetitiveDesign, design_repetitive, q_response, q_taps
from rectifier_control.repetitive import small_gain_norm as repetitive_small_gain
from amb_control.allpass import allpass_coefficients, peak_phase_conditions
from rectifier_control.resonator import (
    ResonatorDesign, design_peak_filter, design_resonator, fir_inverse, fir_response, small_gain_norm,
)


@pytest.fixture(scope="module")
def design():
    return design_controller(CircuitSpec())


def test_lqr_pi_closed_loop_is_stable(design):
    """All poles of the whole nominal loop (plant, LQR, PI, voltage PI and its ripple filter) inside the
    unit circle, with margin: |z| < 0.9995 (no mode slower than 0.2 s)."""
    assert np.max(np.abs(design.dq.poles())) < 0.9995
    assert np.max(np.abs(np.linalg.eigvals(design.dq.current_loop.A))) < 0.9999
    # the LQR alone speeds the current up: its current poles are well inside (faster than 1 ms)
    Ad, Bd = np.asarray(design.dq.plant.A), np.asarray(design.dq.plant.B)
    lqr = np.sort(np.abs(np.linalg.eigvals(Ad - Bd @ design.dq.Kx)))
    assert lqr[0] < math.exp(-1e-4 / 1e-3)


def test_pi_loops_are_diagonal_and_the_current_loop_tracks_dc(design):
    H = design.dq.current_loop
    assert design.dq.kp.shape == (2,) and design.dq.ki.shape == (2,)
    # integral action: unit DC gain from reference to current, no cross-coupling at DC (1e-9)
    assert np.allclose(np.asarray(H(1.0)), np.eye(2), atol=1e-9)


def test_repetitive_inverse_and_delays(design):
    rep = design.repetitive
    assert rep.relative_degree == 1 and rep.N == 200
    assert (rep.N1, rep.N2) == (200 - 1 - 2, 1)  # eq. 8.16-8.17 with N_q = 2
    # F = z^d F_c inverts H exactly (eq. 8.14): F H = I at any frequency, to rounding
    H, Fc, d = design.dq.current_loop, rep.inverse, rep.relative_degree
    for f in (0.0, 50.0, 170.0, 1000.0, 4000.0):
        z = np.exp(2j * math.pi * f * H.dt)
        assert np.allclose(z ** d * np.asarray(Fc(z)) @ np.asarray(H(z)), np.eye(2), atol=1e-8)
    assert rep.small_gain < 1.0  # eq. 8.11 for the nominal model
    assert np.max(np.abs(np.linalg.eigvals(Fc.A))) < 1.0  # H minimum phase


def test_q_filter_is_zero_phase_unity_at_dc():
    taps = q_taps(2)
    assert taps.sum() == pytest.approx(1.0) and np.allclose(taps, taps[::-1])
    assert q_response(2, 0.0, 1e4) == 1.0 and q_response(2, 5000.0, 1e4) == pytest.approx(0.0, abs=1e-30)


def test_repetitive_refuses_a_too_short_period(design):
    with pytest.raises(DesignError, match="eq. 8.16"):
        design_repetitive(design.dq.current_loop, 3, RepetitiveDesign(q_order=2))


def test_peak_filter_has_unit_peaks_and_3db_points():
    """Eq. 8.19-8.21: |L| = 1 at each peak and 1/sqrt(2) at peak - BW/2 (to 1e-9), |A| = 1 everywhere,
    L near 0 between peaks and far above them."""
    peaks = [50.0, 150.0, 200.0, 250.0, 300.0, 400.0]
    lf = design_peak_filter(peaks, 10.0, 1e4)
    assert np.allclose(np.abs(lf.response(peaks)), 1.0, atol=1e-9)
    assert np.allclose(np.abs(lf.response(np.array(peaks) - 5.0)), 1 / math.sqrt(2), atol=1e-9)
    f = np.linspace(1, 4999, 500)
    assert np.allclose(np.abs(lf.allpass.at(np.exp(2j * math.pi * f / 1e4))), 1.0, atol=1e-12)
    assert np.all(lf.radius < 1.0)  # stable all-pass
    assert np.all(np.abs(lf.response([100.0, 175.0, 2000.0, 4000.0])) < 0.05)
    # eq. 8.21 as written is what the dissertation warns about: badly conditioned for clustered peaks
    _, cond = allpass_coefficients(*peak_phase_conditions(peaks, 10.0, 1e4))
    assert cond > 1e10


def test_resonator_fir_inverse_meets_the_small_gain_condition(design):
    res = design.resonator
    assert res.small_gain < 1.0  # eq. 8.22 on the nominal model
    # eq. 8.23 at the peaks, least squares, not exact: 0.29 measured, the price of the band points that
    # keep eq. 8.22 off the peaks (test below); at the peaks |I - F H z^-1| below 1 is what converges
    assert res.interpolation_error < 0.35
    # bounded F: interpolating the seven peaks alone needs taps of 1e5 (fir_inverse); with the band
    # points the largest entry is 38.5, at 2.2 kHz where |L| is about 0.03 (eq. 8.22 holds above)
    assert np.max(np.abs(fir_response(res.fir, np.linspace(0, 5000, 201), 1e4))) < 60.0
    exact = fir_inverse(design.dq.current_loop, design.config.resonator.peaks_hz, 16, fit_points=0, ridge=0.0)
    assert np.max(np.abs(exact)) > 1e4  # measured 1.3e5


def loop_on_choke(design, inductance_h: float):
    """The closed current loop the design's gains give with another choke (``current_loop_on``)."""
    return design.dq.current_loop_on(dataclasses.replace(design.circuit, inductance_h=inductance_h))


@pytest.fixture(scope="module")
def heavy_resonator(design):
    """The default resonator with eq. 8.25's peaks weighted 1000, the weight before 300."""
    return design_resonator(design.dq.current_loop, ResonatorDesign(peak_weight=1000.0))


def test_resonator_small_gain_holds_for_an_inductor_from_6_to_15_mh(design, heavy_resonator):
    """Eq. 8.22 against the current loop the nominal gains give on another choke
    (``current_loop_on``): measured 0.72 at 6 mH (-40 %), 0.44 at 10 mH, 0.38-0.48 at 13-15 mH;
    asserted below 0.8. With the peaks weighted 1000 in eq. 8.25 (0.74 nominal) it is lost below
    7.62 mH (measured 1.09 at 7 mH), which is why the default weight is 300."""
    for inductance in (0.006, 0.007, 0.008, 0.012, 0.015):
        assert small_gain_norm(design.resonator, loop_on_choke(design, inductance)) < 0.8, inductance
    assert heavy_resonator.small_gain < 0.8
    assert small_gain_norm(heavy_resonator, loop_on_choke(design, 0.007)) > 1.0


def test_choke_tolerance_brackets_where_the_conditions_are_lost(design, heavy_resonator):
    """choke_tolerance's bounds, checked against the norms themselves: the resonator's eq. 8.22 holds
    down to 4.71 mH (measured) and is lost 0.2 % below it (the bisection's 0.1 %, with room), and
    holds at the scan's 50 mH; the repetitive's eq. 8.11 holds over the whole 2-50 mH scan (measured
    0.55 at 5 mH, its exact inverse of H only at 10 mH). With the peaks weighted 1000 the resonator's
    bound rises to 7.62 mH."""
    tol = choke_tolerance(design)
    assert tol.nominal_h == 0.01 and tol.repetitive_h == (None, None)
    low, high = tol.resonator_h
    assert high is None and low == pytest.approx(4.71e-3, rel=0.01)

    def resonator_norm(inductance):
        return small_gain_norm(design.resonator, loop_on_choke(design, inductance))

    assert resonator_norm(low) < 1.0 <= resonator_norm(0.998 * low) and resonator_norm(0.05) < 1.0
    for inductance in (0.002, 0.05):
        assert repetitive_small_gain(design.repetitive, loop_on_choke(design, inductance)) < 1.0
    heavy = dataclasses.replace(design, resonator=heavy_resonator)
    assert choke_tolerance(heavy).resonator_h[0] == pytest.approx(7.62e-3, rel=0.01)
