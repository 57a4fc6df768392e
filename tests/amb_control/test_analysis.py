"""Sensitivity, robustness and stability analysis (amb_control.analysis) against known answers."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from amb_control.analysis import (
    analyze_loop,
    bandwidth_hz,
    closed_loop_spectral_radius,
    controller_from_2dof,
    default_frequency_grid,
    iso_14839_zone,
    largest_singular_value,
    parse_speeds,
    robust_response,
    sensitivity_response,
    stability_over_speeds,
)
from amb_control.lqgi import LQGiDesignParams, design_lqgi
from amb_ident.error_bound import frequency_response
from lqgi_test_plants import TS, toy_amb_plant


def test_scalar_sensitivity_matches_closed_form():
    # P = b/(z - a), static K = k: S = (z - a)/(z - a + b k) exactly (rounding, 1e-12), and
    # T (eq. 2.36 with W_r = w) = -k b w / (z - a + b k).
    a, b, k, w = 1.02, 0.5, 0.3, 0.7
    P = control.ss([[a]], [[b]], [[1.0]], [[0.0]], TS)
    K = control.ss([], [], [], [[k]], TS)
    Wr = control.ss([], [], [], [[w]], TS)
    f = np.array([1.0, 300.0, 2500.0])
    z = np.exp(2j * np.pi * f * TS)
    S = sensitivity_response(P, K, f)[:, 0, 0]
    T = robust_response(P, K, Wr, f)[:, 0, 0]
    np.testing.assert_allclose(S, (z - a) / (z - a + b * k), rtol=1e-12)
    np.testing.assert_allclose(T, -k * b * w / (z - a + b * k), rtol=1e-12)
    assert closed_loop_spectral_radius(P, K) == pytest.approx(abs(a - b * k), rel=1e-12)


def test_bandwidth_interpolates_the_minus_3_db_crossing():
    # |S| = f / sqrt(f^2 + fb^2) crosses 1/sqrt(2) exactly at fb. On a 200-point log grid the
    # log-dB interpolation lands within 0.5 % of fb.
    fb = 47.0
    f = np.logspace(0, 3, 200)
    s = f / np.sqrt(f**2 + fb**2)
    assert bandwidth_hz(f, s) == pytest.approx(fb, rel=5e-3)
    assert math.isnan(bandwidth_hz(f, 0.1 * np.ones_like(f)))


@pytest.mark.parametrize("peak, zone", [(1.5, "A"), (3.0, "A"), (3.01, "B"), (4.0, "B"),
                                        (4.5, "C"), (5.0, "C"), (5.01, "D")])
def test_iso_14839_zones(peak, zone):
    assert iso_14839_zone(peak) == zone


@pytest.fixture(scope="module")
def toy_loop():
    P = toy_amb_plant()
    d = design_lqgi(P, LQGiDesignParams(position_weight=1e-3, integral_weight=1e-6))
    return P, d


def test_sensitivity_and_robust_function_match_control_feedback(toy_loop):
    # Independent construction with control.feedback: S = feedback(I, P K), T_i = feedback(K P, I)
    # (so T of eq. 2.36 = -T_i W_r). Compared through the same accurate evaluator: 1e-8
    # relative (two realizations of one transfer function, loop poles near z = 1).
    P, d = toy_loop
    K = d.feedback_controller()
    Wr = control.ss([], [], [], 0.3 * np.eye(4), TS)
    S_ref = control.feedback(control.ss([], [], [], np.eye(4), TS), P * K)
    Ti_ref = control.feedback(K * P, control.ss([], [], [], np.eye(4), TS))
    f = np.array([2.0, 50.0, 400.0, 1100.0, 2000.0, 3500.0])
    S = sensitivity_response(P, K, f)
    T = robust_response(P, K, Wr, f)
    Sr = frequency_response(S_ref, f)
    Tr = -frequency_response(Ti_ref, f) * 0.3
    assert np.max(np.abs(S - Sr)) <= 1e-8 * np.max(np.abs(Sr))
    assert np.max(np.abs(T - Tr)) <= 1e-8 * np.max(np.abs(Tr))


def test_spectral_radius_matches_poles_of_control_feedback(toy_loop):
    # Same closed loop, poles from python-control: largest modulus equal to 1e-9.
    P, d = toy_loop
    K = d.feedback_controller()
    ref = np.max(np.abs(control.poles(control.feedback(P, K))))
    assert closed_loop_spectral_radius(P, K) == pytest.approx(ref, rel=1e-9)


def test_controller_from_2dof_sign_convention(toy_loop):
    # u = C1 y + C2 (r - y) at r = 0 is u = (C1 - C2) y = -K_lq y.
    P, d = toy_loop
    C = d.controller()
    K = controller_from_2dof(C)
    f = [10.0, 700.0]
    H = frequency_response(C, f)
    np.testing.assert_allclose(frequency_response(K, f), H[:, :, 4:] - H[:, :, :4], rtol=1e-12, atol=0)


def test_analyze_loop_summary_is_consistent(toy_loop):
    P, d = toy_loop
    f = default_frequency_grid(TS)
    a = analyze_loop(P, d.feedback_controller(), control.ss([], [], [], 0.1 * np.eye(4), TS), f)
    assert a.sensitivity_peak == pytest.approx(np.max(a.sensitivity_sv))
    assert a.robust_peak == pytest.approx(np.max(a.robust_sv))
    assert a.iso_14839_zone == iso_14839_zone(a.sensitivity_peak)
    assert 0 < a.bandwidth_hz < a.sensitivity_peak_hz
    assert a.spectral_radius < 1
    assert f[0] == 1.0 and f[-1] < 0.5 / TS and np.all(np.diff(f) > 0)
    assert np.max(np.diff(f[f > 300])) <= 2.0 + 1e-9


def test_stability_over_speeds_uses_the_truth_at_each_speed(toy_loop):
    P, d = toy_loop
    K = d.feedback_controller()
    res = stability_over_speeds(K, lambda s: toy_amb_plant(spin_hz=s), [0.0, 300.0, 700.0])
    assert [r.speed_hz for r in res] == [0.0, 300.0, 700.0]
    assert res[0].spectral_radius == pytest.approx(closed_loop_spectral_radius(P, K))
    assert all(r.stable for r in res)
    # a loop that is unstable by construction: negated controller
    neg = control.ss(K.A, K.B, -np.asarray(K.C), -np.asarray(K.D), TS)
    assert not stability_over_speeds(neg, lambda s: P, [0.0])[0].stable


def test_parse_speeds():
    assert parse_speeds("0:700:50") == [50.0 * i for i in range(15)]
    assert parse_speeds("0, 200,700") == [0.0, 200.0, 700.0]
    for bad in ("0:700", "700:0:50", "a,b", "-5", "0:10:0"):
        with pytest.raises(ValueError, match="speeds"):
            parse_speeds(bad)


def test_largest_singular_value_of_a_stack():
    M = np.stack([np.diag([3.0, 1.0]), np.array([[0.0, 2.0], [0.0, 0.0]])])
    np.testing.assert_allclose(largest_singular_value(M), [3.0, 2.0])
