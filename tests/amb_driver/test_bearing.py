"""The magnetic bearing's force law (eq. 2.1), its linearization (eq. 2.2-2.3), coil limits and amplifier."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_driver.bearing import (
    MIN_GAP_FRACTION,
    bearing_force,
    coil_references,
    linearized_gains,
    load_capacity_n,
)
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator


@pytest.fixture(scope="module")
def rig():
    return load_rig()


def test_default_rig_load_capacities_are_the_dissertations(rig):
    # Sec. 2.1: front 1400 N, rear 600 N (one coil at I_max, the other off, rotor centred).
    assert load_capacity_n(rig.bearings.front) == pytest.approx(1400.0, rel=1e-9)
    assert load_capacity_n(rig.bearings.rear) == pytest.approx(600.0, rel=1e-9)
    for b in (rig.bearings.front, rig.bearings.rear):
        assert 0.4e-3 <= b.nominal_gap_m <= 0.5e-3 and 2.0 <= b.bias_current_a <= 4.0


def test_force_is_zero_and_odd_about_the_centre(rig):
    b = rig.bearings.front
    k, g, ib = b.force_constant_n_m2_per_a2, b.nominal_gap_m, b.bias_current_a
    assert bearing_force(k, g, ib, ib, 0.0) == 0.0
    for x, i in [(1e-5, 0.3), (-4e-5, 1.0), (1e-4, -0.5)]:
        f = bearing_force(k, g, ib + i, ib - i, x)
        f_mirror = bearing_force(k, g, ib - i, ib + i, -x)
        assert f == pytest.approx(-f_mirror, rel=1e-12)


def test_linearization_gains_match_finite_differences_of_eq_2_1(rig):
    # eq. 2.2: k_i = 4 k I_b / g^2, eq. 2.3: k_s = 4 k (I_b^2 + i^2) / g^3; central differences
    # of eq. 2.1 agree to 1e-6 relative (the truncation error of the difference is ~ (h/g)^2).
    for b in (rig.bearings.front, rig.bearings.rear):
        k, g, ib = b.force_constant_n_m2_per_a2, b.nominal_gap_m, b.bias_current_a
        gains = linearized_gains(b)
        h_x, h_i = 1e-9, 1e-6
        ks_fd = (bearing_force(k, g, ib, ib, h_x) - bearing_force(k, g, ib, ib, -h_x)) / (2 * h_x)
        ki_fd = (bearing_force(k, g, ib + h_i, ib - h_i, 0.0) - bearing_force(k, g, ib - h_i, ib + h_i, 0.0)) / (2 * h_i)
        assert ks_fd == pytest.approx(gains.negative_stiffness_n_m, rel=1e-6)
        assert ki_fd == pytest.approx(gains.current_gain_n_a, rel=1e-6)
        assert gains.current_gain_n_a == pytest.approx(4 * k * ib / g ** 2, rel=1e-12)
        assert gains.negative_stiffness_n_m > 0  # pulls the rotor further off-centre
        # eq. 2.3 at a static control current i0: the stiffness grows with I_b^2 + i0^2
        i0 = 0.5
        ks_i0 = (bearing_force(k, g, ib + i0, ib - i0, h_x) - bearing_force(k, g, ib + i0, ib - i0, -h_x)) / (2 * h_x)
        assert ks_i0 == pytest.approx(linearized_gains(b, i0).negative_stiffness_n_m, rel=1e-6)


def test_force_is_nonlinear_in_gap_and_current(rig):
    # Beyond the linear range eq. 2.1 grows faster than k_s x: at half the gap it is 1.78x the
    # linear prediction ((1/0.25 - 1/2.25) / 2). At the centre the bias scheme keeps the force
    # linear in i right up to i = I_b, where one coil switches off: k (2 I_b)^2 / g^2 = k_i I_b.
    b = rig.bearings.front
    k, g, ib = b.force_constant_n_m2_per_a2, b.nominal_gap_m, b.bias_current_a
    gains = linearized_gains(b)
    x = 0.5 * g
    ratio = bearing_force(k, g, ib, ib, x) / (gains.negative_stiffness_n_m * x)
    assert ratio == pytest.approx((1 / 0.25 - 1 / 2.25) / 2, rel=1e-12)
    assert bearing_force(k, g, 2 * ib, 0.0, 0.0) == pytest.approx(gains.current_gain_n_a * ib, rel=1e-12)


def test_force_stays_finite_at_and_beyond_the_stator(rig):
    b = rig.bearings.front
    k, g = b.force_constant_n_m2_per_a2, b.nominal_gap_m
    f = bearing_force(k, g, 10.0, 0.0, np.array([g, 2 * g]))
    assert np.all(np.isfinite(f))
    assert f[0] == pytest.approx(k * 100.0 / (MIN_GAP_FRACTION * g) ** 2)


def test_saturation_caps_each_coils_force_at_the_load_capacity(rig):
    """With i / g saturating at I_max / g_0 a coil never pulls harder than the load capacity, at
    any gap; below saturation the force is eq. 2.1's exactly (the small-signal plant is unchanged)."""
    b = rig.bearings.front
    k, g, ib, imax = b.force_constant_n_m2_per_a2, b.nominal_gap_m, b.bias_current_a, b.max_coil_current_a
    capacity = load_capacity_n(b)
    assert bearing_force(k, g, imax, 0.0, 0.0, imax) == pytest.approx(capacity, rel=1e-12)
    x = np.array([0.5, 0.9, 1.0, 2.0]) * g
    np.testing.assert_allclose(bearing_force(k, g, imax, 0.0, x, imax), capacity, rtol=1e-12)
    assert bearing_force(k, g, imax, 0.0, 0.9 * g) > 50 * capacity  # what eq. 2.1 alone would give
    for xi, i in ((0.1 * g, 0.5), (-0.3 * g, 1.0), (0.4 * g, 0.0)):
        assert bearing_force(k, g, ib + i, ib - i, xi, imax) == bearing_force(k, g, ib + i, ib - i, xi)


def test_coil_references_are_bias_plus_minus_control_within_zero_and_imax():
    assert coil_references(0.5, 2.0, 10.0) == (2.5, 1.5)
    assert coil_references(3.0, 2.0, 10.0) == (5.0, 0.0)  # the opposite coil cannot go negative
    assert coil_references(-9.0, 2.0, 10.0) == (0.0, 10.0)  # limited to I_max
    assert coil_references(0.0, 2.0, 10.0) == (2.0, 2.0)


def quiet_sim(rig) -> Simulator:
    """The default rig with every disturbance off, so responses are deterministic."""
    sim = Simulator(rig, seed=0)
    for name in ("unbalance", "runout", "hum", "broadband", "current_noise"):
        sim.set_disturbance(name, enabled=False)
    return sim


def test_amplifier_is_a_first_order_current_loop_after_one_sample_of_delay(rig):
    # Command at sample 0 acts from t_1 on: coil currents unchanged at t_1, then
    # I = I_b +/- u (1 - exp(-w_a (t - t_1))), the exact first-order step response (to 1e-12).
    sim = quiet_sim(rig)
    ib = rig.bearings.front.bias_current_a
    wa = 2 * math.pi * rig.amplifier.bandwidth_hz
    u = 0.2
    sim.step(np.array([u, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(sim.coil_currents[:2], [ib, ib], rtol=0, atol=1e-12)
    for n in range(1, 6):
        sim.step(np.array([u, 0.0, 0.0, 0.0]))
        expected = u * (1 - math.exp(-wa * n * sim.Ts))
        np.testing.assert_allclose(sim.coil_currents[:2], [ib + expected, ib - expected], atol=1e-12)
    np.testing.assert_allclose(sim.coil_currents[2:], ib, atol=1e-12)


def test_coil_currents_saturate_at_zero_and_imax_in_the_simulator(rig):
    sim = quiet_sim(rig)
    imax = rig.bearings.front.max_coil_current_a
    for _ in range(40):
        sim.step(np.array([50.0, -50.0, 0.0, 0.0]))
        c = sim.coil_currents
        assert np.all(c >= -1e-12) and np.all(c <= imax + 1e-12)
    np.testing.assert_allclose(sim.coil_currents[:4], [imax, 0.0, 0.0, imax], atol=1e-3)


def test_zero_bias_is_rejected_by_the_rig_schema(rig):
    from amb_driver.errors import RigConfigError
    from amb_driver.rig import replace_checked
    with pytest.raises(RigConfigError, match=r"bearings\.front\.bias_current_a.*\(0, 50\] A"):
        replace_checked(rig.bearings.front, "bearings.front", bias_current_a=0.0)
