"""The single-phase DQ frame (eq. 8.5), the DQ model's equilibrium and boost condition (eq. 8.7-8.9)
and its linearization (eq. 8.10)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rectifier_control.circuit import CircuitSpec
from rectifier_control.dq import (
    DQTransform, alpha_beta_model, boost_voltage_limit, check_setpoint, dq_model, dq_to_alpha_beta, equilibrium,
    inverse_dq, linearization_matrices, linearize, setpoint_limits,
)
from rectifier_control.errors import SetpointError

C = CircuitSpec()


def test_equilibrium_is_a_rest_point_of_eq_8_7():
    eq = check_setpoint(C, 15.0)
    rates = dq_model(eq.x, eq.u, [eq.v_d, 0.0], C)
    # rates are in A/s and V/s; states move by 1e-9 of their size per second at most (rounding only)
    assert np.max(np.abs(rates)) < 1e-9
    # eq. 8.8 (in its corrected form): V_c D^2 - V_d D + 2 R_esr V_c / R = 0
    r, R = C.r_esr_ohm, C.load_ohm
    assert eq.v_c * eq.d_d ** 2 - eq.v_d * eq.d_d + 2 * r * eq.v_c / R == pytest.approx(0.0, abs=1e-12)
    # power balance: the source's power V_d I_d / 2 = load + R_esr losses
    assert eq.v_d * eq.i_d / 2 == pytest.approx(eq.v_c ** 2 / R + r * eq.i_d ** 2 / 2, rel=1e-12)
    assert eq.duty_amplitude < 1.0


def test_boost_condition_limit_is_eq_8_9():
    v_max = boost_voltage_limit(C)
    assert v_max == pytest.approx(12.0 * math.sqrt(75.0 / (8 * 1.2)), rel=1e-12)  # 33.541 V
    check_setpoint(C, 0.999 * v_max)  # just inside: an equilibrium exists
    v_min, v_hi = setpoint_limits(C)
    assert v_hi == v_max
    # at v_min the equilibrium's duty amplitude is exactly 1 (the PWM's limit)
    assert equilibrium(C, v_min).duty_amplitude == pytest.approx(1.0, abs=1e-9)
    assert 11.0 < v_min < 12.0


@pytest.mark.parametrize("setpoint, quoted", [(40.0, "33.54 V"), (10.0, "11.67 V"), (34.0, "eq. 8.9")])
def test_infeasible_setpoint_is_refused_quoting_the_limit(setpoint, quoted):
    with pytest.raises(SetpointError) as info:
        check_setpoint(C, setpoint)
    assert quoted in str(info.value)
    assert f"{setpoint:g} V" in str(info.value)


@pytest.mark.parametrize("bad", [float("nan"), -5.0, 0.0, "fifteen"])
def test_malformed_setpoint_is_refused(bad):
    with pytest.raises(SetpointError):
        check_setpoint(C, bad)


def test_dq_of_a_pure_sinusoid_is_constant():
    """alpha = X cos(theta + phi) gives d = X cos(phi), q = X sin(phi) once a quarter period is buffered.

    At 50 Hz and 10 kHz the quarter period is exactly 50 samples, so the delayed beta is exactly
    X sin(theta + phi): the result is constant to rounding (1e-12).
    """
    X, phi = 0.7, 0.3
    tf = DQTransform.for_circuit(C)
    assert tf.quarter == 50
    w, Ts = C.omega, C.Ts
    out = []
    for k in range(400):
        th = (w * k * Ts) % (2 * math.pi)
        out.append(tf.update(X * math.cos(th + phi), th))
    d, q = np.array(out[50:]).T
    assert np.max(np.abs(d - X * math.cos(phi))) < 1e-12
    assert np.max(np.abs(q - X * math.sin(phi))) < 1e-12


def test_inverse_dq_round_trip():
    th = np.linspace(0, 2 * np.pi, 17)
    a, b = dq_to_alpha_beta(0.4, -0.2, th)
    assert np.allclose(a, [inverse_dq(0.4, -0.2, t) for t in th], atol=1e-15)
    # the DQ frame of [alpha, beta] built from (d, q) gives (d, q) back
    tf_d = np.cos(th) * a + np.sin(th) * b
    tf_q = -np.sin(th) * a + np.cos(th) * b
    assert np.allclose(tf_d, 0.4, atol=1e-15) and np.allclose(tf_q, -0.2, atol=1e-15)


def test_dq_model_is_eq_8_6_in_the_rotating_frame():
    """Eq. 8.7 = eq. 8.6 rotated (product rule): check at a random state, to rounding (1e-9 relative)."""
    rng = np.random.default_rng(0)
    th = 0.7
    x_dq = np.array([0.5, 0.1, 15.0])
    u_dq = np.array([0.7, -0.1])
    v_dq = np.array([12.0, 0.0])
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])  # dq -> alpha beta
    x_ab = np.r_[rot @ x_dq[:2], x_dq[2]]
    f_ab = alpha_beta_model(x_ab, rot @ u_dq, rot @ v_dq, C)
    # d/dt (R^-1 x_ab) = R^-1 f_ab - w J x_dq  with J the rotation generator
    J = np.array([[0.0, -1.0], [1.0, 0.0]])
    f_dq_from_ab = rot.T @ f_ab[:2] - C.omega * J @ x_dq[:2]
    f_dq = dq_model(x_dq, u_dq, v_dq, C)
    assert np.allclose(f_dq[:2], f_dq_from_ab, rtol=1e-9)
    assert f_dq[2] == pytest.approx(f_ab[2], rel=1e-12)
    del rng


def test_linearization_matches_finite_differences_of_eq_8_7():
    """A and B of eq. 8.10 against central differences of eq. 8.7 (step 1e-6 of each variable's scale:
    truncation error ~1e-12 relative, so 1e-6 relative tolerance is generous), and the poles agree."""
    eq = check_setpoint(C, 15.0)
    A, B = linearization_matrices(C, eq)
    v = [eq.v_d, 0.0]
    A_fd = np.zeros((3, 3))
    B_fd = np.zeros((3, 2))
    for j, h in enumerate([1e-6, 1e-6, 1e-5]):
        e = np.zeros(3)
        e[j] = h
        A_fd[:, j] = (dq_model(eq.x + e, eq.u, v, C) - dq_model(eq.x - e, eq.u, v, C)) / (2 * h)
    for j in range(2):
        e = np.zeros(2)
        e[j] = 1e-7
        B_fd[:, j] = (dq_model(eq.x, eq.u + e, v, C) - dq_model(eq.x, eq.u - e, v, C)) / (2e-7)
    assert np.allclose(A, A_fd, rtol=1e-6, atol=1e-6)
    assert np.allclose(B, B_fd, rtol=1e-6, atol=1e-6)
    poles = np.sort_complex(np.linalg.eigvals(linearize(C).A))
    assert np.allclose(poles, np.sort_complex(np.linalg.eigvals(A_fd)), rtol=1e-6)
    assert np.all(poles.real < 0)


def test_discretized_linearization_at_10_khz():
    cont, disc = linearize(C), linearize(C, dt=C.Ts)
    assert disc.dt == pytest.approx(1e-4)
    # ZOH: the discrete poles are exp(p Ts) of the continuous ones (to rounding)
    zp = np.sort_complex(np.exp(np.linalg.eigvals(cont.A) * C.Ts))
    assert np.allclose(np.sort_complex(np.linalg.eigvals(disc.A)), zp, rtol=1e-10)
