"""Frequency-weighted LQGi (amb_control.lqgi): design against known answers, runtime behaviour."""

from __future__ import annotations

import math
from dataclasses import replace

import control
import numpy as np
import pytest

from amb_control.errors import ControllerStateError, DesignError, DesignParamsError
from amb_control.lqgi import (LQGiDesignParams, augmented_system, design_lqgi, kalman_predictor_gain, lqr_gain,
                              save_design)
from amb_control.stabilizer import BumplessTransfer, LQGiController, lqgi_controller_matrices
from amb_control.weighting import InputWeightingParams
from amb_ident.error_bound import frequency_response
from lqgi_test_plants import TS, toy_amb_plant

PARAMS = LQGiDesignParams(position_weight=1e-3, integral_weight=1e-6)


@pytest.fixture(scope="module")
def plant():
    return toy_amb_plant()


@pytest.fixture(scope="module")
def design(plant):
    return design_lqgi(plant, PARAMS)


def _fr(sys, f_hz):
    # batched linear solves; python-control's sys(z) loses up to 1e-4 relative on these
    # realizations (checked while writing this test), too little for the comparisons below
    return frequency_response(sys, [f_hz])[0]


# ---------------------------------------------------------------- Riccati and gains


def test_scalar_lqr_with_cross_term_matches_closed_form():
    # x+ = a x + b u, J = q x^2 + 2 n x u + r u^2. The scalar DARE
    #   P = q + a^2 P - (a b P + n)^2 / (r + b^2 P)
    # is a quadratic in P: b^2 P^2 + (r - a^2 r - q b^2 + 2 a b n) P - (q r - n^2) = 0 ... solved
    # here with the positive root; K = (a b P + n) / (r + b^2 P). Rounding only: 1e-12 relative.
    a, b, q, n, r = 1.05, 0.3, 2.0, 0.4, 1.5
    c2 = b**2
    c1 = r - a**2 * r - q * b**2 + 2 * a * b * n
    c0 = -(q * r - n**2)
    P = (-c1 + math.sqrt(c1**2 - 4 * c2 * c0)) / (2 * c2)
    K_ref = (a * b * P + n) / (r + b**2 * P)
    K, P_num = lqr_gain(np.array([[a]]), np.array([[b]]), np.array([[q]]), np.array([[n]]),
                        np.array([[r]]))
    assert P_num[0, 0] == pytest.approx(P, rel=1e-12)
    assert K[0, 0] == pytest.approx(K_ref, rel=1e-12)
    assert abs(a - b * K[0, 0]) < 1


def test_design_riccati_residual_and_stabilizing(design):
    # Riccati residual of eq. 2.30 with cross terms, relative to ||Q|| + ||A'PA||: 1e-9 (the
    # augmented system has states on very different scales, so allow well above eps). A zero
    # residual together with a stable A - BK characterizes the stabilizing solution uniquely.
    A, B = design.augmented_system()
    Q, N, R = design.lqr_weights()
    P = design.P_lqr
    G = B.T @ P @ A + N.T
    res = A.T @ P @ A - P - G.T @ np.linalg.solve(R + B.T @ P @ B, G) + Q
    assert np.linalg.norm(res) <= 1e-9 * (np.linalg.norm(Q) + np.linalg.norm(A.T @ P @ A))
    K = design.K_design_units
    np.testing.assert_allclose(K, np.linalg.solve(R + B.T @ P @ B, G), rtol=1e-9, atol=0)
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1


def test_cross_term_lqr_agrees_with_control_dlqr_on_a_well_scaled_plant():
    # Independent solver (SLICOT sb02od via control.dlqr) on a well-scaled random plant with the
    # weighting filter, so the cross-term conventions of eq. 2.30 are checked; 1e-8 relative.
    np.random.seed(4)
    P = control.drss(6, 2, 2, dt=TS)
    P = control.ss(P.A, P.B, 1e-6 * np.asarray(P.C), np.zeros((2, 2)), TS)
    d = design_lqgi(P, LQGiDesignParams())
    A, B = d.augmented_system()
    Q, N, R = d.lqr_weights()
    K_ref, _, _ = control.dlqr(A, B, Q, R, N, method="slycot")
    assert d.sizes[2] > 0 and np.linalg.norm(N) > 0
    assert np.linalg.norm(d.K_design_units - K_ref) <= 1e-8 * np.linalg.norm(K_ref)


def test_kalman_predictor_gain_and_observer_poles(design, plant):
    # Predictor form of eq. 2.32: L = A P C' (C P C' + R)^{-1} (outputs in um in the design);
    # the filter Riccati residual is ~rounding relative to ||Qn|| + ||A P A'|| (1e-9), and
    # A - L C is stable.
    Ap, Cp = np.asarray(plant.A), np.asarray(plant.C) / 1e-6
    Bp = np.asarray(plant.B)
    Qn = PARAMS.process_noise_a**2 * Bp @ Bp.T
    Rn = PARAMS.sensor_noise_um**2 * np.eye(4)
    P = design.P_kf
    S = Cp @ P @ Cp.T + Rn
    res = Ap @ P @ Ap.T - P - Ap @ P @ Cp.T @ np.linalg.solve(S, Cp @ P @ Ap.T) + Qn
    assert np.linalg.norm(res) <= 1e-9 * (np.linalg.norm(Qn) + np.linalg.norm(Ap @ P @ Ap.T))
    L_um = design.L * 1e-6
    np.testing.assert_allclose(L_um, Ap @ P @ Cp.T @ np.linalg.inv(S), rtol=1e-9, atol=0)
    assert np.max(np.abs(np.linalg.eigvals(Ap - L_um @ Cp))) < 1


def test_scalar_kalman_predictor_closed_form():
    # x+ = a x + w, y = x + v: P = a^2 P - a^2 P^2 / (P + r) + q; L = a P / (P + r). 1e-12.
    a, q, r = 0.95, 0.2, 0.5
    # P^2 + (r - a^2 r - q) P - q r = 0
    c1 = r - a**2 * r - q
    P = (-c1 + math.sqrt(c1**2 + 4 * q * r)) / 2
    L, P_num = kalman_predictor_gain(np.array([[a]]), np.array([[1.0]]), np.array([[q]]),
                                     np.array([[r]]))
    assert P_num[0, 0] == pytest.approx(P, rel=1e-12)
    assert L[0, 0] == pytest.approx(a * P / (P + r), rel=1e-12)


def test_augmented_system_structure_eq_2_28(design, plant):
    A, B = augmented_system(plant, design.weighting)
    n_p, p, n_w = design.sizes
    # the design's own copy is in design units: the integrator rows carry -C_p / 1 um
    A_um, _ = design.augmented_system()
    np.testing.assert_array_equal(A_um[n_p : n_p + p, :n_p], -np.asarray(plant.C) / 1e-6)
    np.testing.assert_array_equal(A[n_p : n_p + p, :n_p], -np.asarray(plant.C))
    np.testing.assert_array_equal(A[n_p : n_p + p, n_p : n_p + p], np.eye(p))
    np.testing.assert_array_equal(A[n_p + p :, n_p + p :], np.asarray(design.weighting.A))
    np.testing.assert_array_equal(B[n_p : n_p + p], 0)
    np.testing.assert_array_equal(B[n_p + p :], np.asarray(design.weighting.B))


# ---------------------------------------------------------------- closed loop, eq. 2.33-2.34


def test_closed_loop_eq_2_34_matches_independent_interconnection(design, plant):
    # Close the loop with control.feedback on the 2-DOF controller: u = C1 y + C2 (r - y).
    # Input r, output y. The result (plant + full controller, observer included) must have the
    # transfer function of eq. 2.34 (observer excluded): 1e-9 relative at each test frequency
    # (the two realizations agree to ~1e-12; margin for the rigid-body poles near z = 1), and
    # the orders differ by the observer's n_p.
    ctrl = design.controller()
    p = 4
    Br = np.asarray(ctrl.B)
    # controller from [y; r] : inputs y and r - y  ->  B_y' = B_y - B_e, B_r' = B_e
    ctrl_yr = control.ss(ctrl.A, np.hstack([Br[:, :p] - Br[:, p:], Br[:, p:]]), ctrl.C,
                         np.zeros((p, 2 * p)), TS)
    # open loop: inputs [u_ext? no] -- build y = P u, u = ctrl_yr [y; r] by feedback on y
    plant_aug = control.ss(plant.A, plant.B, plant.C, plant.D, TS)
    series = plant_aug * ctrl_yr  # y = P * ctrl_yr [y; r]: inputs [y_fb; r], outputs y
    cl_full = control.feedback(series, np.hstack([np.eye(p), np.zeros((p, p))]).T, sign=1)
    # cl_full: inputs [v; r] where y_fb = y + v; take the r-columns
    cl_r = control.ss(cl_full.A, np.asarray(cl_full.B)[:, p:], cl_full.C,
                      np.asarray(cl_full.D)[:, p:], TS)
    G = design.closed_loop()
    assert G.nstates == cl_r.nstates - plant.nstates
    for f in (0.5, 20.0, 150.0, 1100.0, 2000.0, 4000.0):
        H_ref, H = _fr(cl_r, f), _fr(G, f)
        assert np.linalg.norm(H - H_ref) <= 1e-9 * np.linalg.norm(H_ref)


def test_integral_action_gives_unit_dc_gain(design):
    # z+ = z + r - y: any stable loop with these integrators has y = r at DC. 1e-8.
    G = design.closed_loop()
    np.testing.assert_allclose(_fr(G, 0.0).real, np.eye(4), atol=1e-8)


def test_design_errors_are_specific(plant):
    with pytest.raises(DesignError, match="discrete-time"):
        design_lqgi(control.ss(-np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2))))
    with pytest.raises(DesignError, match="square"):
        design_lqgi(control.ss(plant.A, np.asarray(plant.B)[:, :3], plant.C, np.zeros((4, 3)), TS))
    with pytest.raises(DesignError, match="D must be zero"):
        design_lqgi(control.ss(plant.A, plant.B, plant.C, np.eye(4), TS))
    with pytest.raises(DesignParamsError, match="position_weight"):
        design_lqgi(plant, LQGiDesignParams(position_weight=-1.0))


# ---------------------------------------------------------------- parameters


def test_params_from_yaml(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("lqgi:\n  position_weight: 2\n  weighting:\n    peak_hz: 1950\n")
    p = LQGiDesignParams.from_yaml(f)
    assert p.position_weight == 2.0 and p.weighting.peak_hz == 1950.0
    assert p.input_weight == LQGiDesignParams().input_weight
    f.write_text("position_wieght: 2\n")
    with pytest.raises(DesignParamsError, match=r"p.yaml:1: position_wieght: unknown key; accepted keys here: current_limit_a"):
        LQGiDesignParams.from_yaml(f)
    f.write_text("weighting: {peak_gain: 0.1}\n")
    with pytest.raises(DesignParamsError, match=r"p.yaml:1: weighting.peak_gain: 0.1 is outside the accepted range \[1, 10000\]"):
        LQGiDesignParams.from_yaml(f)
    f.write_text("lqgi:\n  weighting:\n    peak_hz: 2000\n    peak_width_hz: 2500\n")  # a cross-field condition
    with pytest.raises(DesignParamsError, match=r"p.yaml:4: weighting.peak_width_hz: 2500 Hz must be below"):
        LQGiDesignParams.from_yaml(f)
    f.write_text("weighting: {peak_hz: 7000}\n")  # above Nyquist: only known at design time
    with pytest.raises(DesignParamsError, match="weighting.peak_hz"):
        LQGiDesignParams.from_yaml(f).validate(TS)
    f.write_text("a: [1\n")
    with pytest.raises(DesignParamsError, match="not valid YAML"):
        LQGiDesignParams.from_yaml(f)
    assert not LQGiDesignParams().without_weighting().weighting.enabled


# ---------------------------------------------------------------- runtime controller


def _simulate_2dof(design, y_seq, r_seq):
    """Reference: eq. 2.33 as a control.StateSpace simulated by control.forced_response."""
    ctrl = design.controller()
    U = np.vstack([y_seq.T, (r_seq - y_seq).T])
    resp = control.forced_response(ctrl, T=np.arange(y_seq.shape[0]) * TS, U=U)
    return np.asarray(resp.outputs).T


def test_step_reproduces_eq_2_33_sample_for_sample(design):
    # Unsaturated: the fused product is eq. 2.33, so the outputs agree to rounding (1e-9
    # relative to the largest current) over 400 samples.
    rng = np.random.default_rng(0)
    y = 2e-7 * rng.standard_normal((400, 4))
    r = 1e-7 * rng.standard_normal((400, 4))
    ref = _simulate_2dof(design, y, r)
    c = LQGiController.from_design(design)
    c._limit[:] = 1e9  # noqa: SLF001 - no limits for this comparison
    u = np.array([c.step(y[k], r[k]) for k in range(400)])
    assert np.max(np.abs(u - ref)) <= 1e-9 * np.max(np.abs(ref))
    assert np.all(u[0] == 0.0)  # u_0 comes from the zero initial state, before y_0 is used


def test_limits_and_anti_windup(plant):
    # A constant large error saturates the currents: they never exceed the limit, the
    # integrators hold while clipped, and the state stays bounded (no windup).
    design = design_lqgi(plant, replace(PARAMS, current_limit_a=0.2))
    c = LQGiController.from_design(design)
    lim = design.params.current_limit_a
    n_p, p, _ = design.sizes
    y = np.full(4, 50e-6)
    us = []
    for _ in range(300):
        us.append(c.step(y, np.zeros(4)))
    us = np.array(us)
    assert np.max(np.abs(us)) <= lim * (1 + 1e-12)
    assert c.saturated and c.saturated_samples > 0
    # One saturated step against the scheme written out: observer and weighting filter driven by
    # the applied current (eq. 2.32 with u = sat(-K x)), integrators held. Rounding only: 1e-12.
    x = c.state
    Ac, Bc, Cc = lqgi_controller_matrices(plant, design.weighting, design.K, design.L)
    u_free = Cc @ x
    u_sat = np.clip(u_free, -lim, lim)
    Bu = np.vstack([np.asarray(plant.B), np.zeros((p, 4)), np.asarray(design.weighting.B)])
    expected = Ac @ x + Bc @ np.concatenate([y, -y]) + Bu @ (u_sat - u_free)
    expected[n_p : n_p + p] = x[n_p : n_p + p]
    u = c.step(y, np.zeros(4))
    assert c.saturated
    np.testing.assert_allclose(u, u_sat, rtol=0, atol=1e-15)
    np.testing.assert_allclose(c.state, expected, rtol=1e-12, atol=1e-12 * np.max(np.abs(expected)))


def test_save_restore_and_reset(design):
    rng = np.random.default_rng(1)
    y = 1e-7 * rng.standard_normal((50, 4))
    c = LQGiController.from_design(design)
    for k in range(20):
        c.step(y[k])
    snap = c.save_state()
    first = np.array([c.step(y[k]) for k in range(20, 50)])
    c.restore_state(snap)
    again = np.array([c.step(y[k]) for k in range(20, 50)])
    np.testing.assert_array_equal(first, again)
    c.reset()
    assert np.all(c.state == 0)
    bad = type(snap)(np.zeros(3), (1, 1, 1))
    with pytest.raises(ControllerStateError, match="partition"):
        c.restore_state(bad)


def test_match_output_gives_bumpless_transfer(design):
    # After match_output(u), the next step returns u (to rounding, 1e-9 relative).
    c = LQGiController.from_design(design)
    rng = np.random.default_rng(2)
    for _ in range(30):
        c.step(1e-7 * rng.standard_normal(4))
    target = np.array([0.1, -0.2, 0.05, 0.3])
    c.match_output(target)
    np.testing.assert_allclose(c.step(np.zeros(4)), target, rtol=1e-9, atol=1e-12)


def test_from_file_round_trip_runs_the_same(tmp_path, design):
    path = save_design(tmp_path / "c.npz", design)
    a, b = LQGiController.from_design(design), LQGiController.from_file(path, expected_Ts=TS)
    rng = np.random.default_rng(3)
    out = np.zeros(4)
    for _ in range(50):
        y = 1e-7 * rng.standard_normal(4)
        np.testing.assert_array_equal(a.step(y), b.step(y, None, out))


def test_unweighted_design_has_no_filter_states(plant):
    d = design_lqgi(plant, PARAMS.without_weighting())
    assert d.sizes[2] == 0
    assert d.controller().nstates == plant.nstates + 4


def test_weighting_reduces_controller_gain_at_the_peak(plant, design):
    # The input weight of eq. 2.27 penalizes u at 2 kHz: |K_lq| there must drop (fig. 2.29's
    # mechanism) by at least a factor 2 against the unweighted design.
    unweighted = design_lqgi(plant, PARAMS.without_weighting())
    f = InputWeightingParams().peak_hz
    kw = np.linalg.norm(_fr(design.feedback_controller(), f), 2)
    ku = np.linalg.norm(_fr(unweighted.feedback_controller(), f), 2)
    assert kw < 0.5 * ku


def test_shadow_tracking_then_match_output_switches_without_a_bump(plant, design):
    # The stabilizer node's switch: the incoming controller shadows the live one for a while
    # (step_tracking with the applied current), then match_output aligns its integrators. With
    # the same design on both sides the observer error decays with A - L C, so after 3000
    # samples the first commands after the switch agree to 1e-6 of their size.
    A, B, C = (np.asarray(x) for x in (plant.A, plant.B, plant.C))
    live, incoming = LQGiController.from_design(design), LQGiController.from_design(design)
    rng = np.random.default_rng(5)
    x = np.zeros(A.shape[0])
    r = np.zeros(4)
    for k in range(3000):
        y = C @ x + 1e-8 * rng.standard_normal(4)
        u = live.step(y, r)
        if k >= 500:
            incoming.step_tracking(y, r, u)
        x = A @ x + B @ u
    incoming.match_output(live.output())
    y = C @ x
    u_live, u_new = live.step(y, r), incoming.step(y, r)
    assert np.max(np.abs(u_new - u_live)) <= 1e-6 * np.max(np.abs(u_live)) + 1e-12


def test_bumpless_transfer_shadows_for_the_requested_samples_then_answers_with_the_live_output(plant, design):
    # What the stabilizer node runs on a swap (and an offline loop can replay): the new controller
    # shadows for exactly `shadow` samples, then its first command is the one the outgoing
    # controller would have given (match_output solves a square K_i system: 1e-9 relative).
    A, B, C = (np.asarray(x) for x in (plant.A, plant.B, plant.C))
    other = design_lqgi(plant, replace(PARAMS, position_weight=3e-3))
    transfer = BumplessTransfer(LQGiController.from_design(design))
    outgoing = LQGiController.from_design(design)  # the live controller had there been no swap
    incoming = LQGiController.from_design(other)
    rng = np.random.default_rng(7)
    x, r = np.zeros(A.shape[0]), np.zeros(4)
    request, shadow = 400, 250
    switched_at = []
    for k in range(1000):
        y = C @ x + 1e-8 * rng.standard_normal(4)
        if k == request:
            transfer.request(incoming, shadow)
        u = transfer.step(y, r)
        u_out = outgoing.step(y, r)
        if k <= request + shadow - 1:
            np.testing.assert_array_equal(u, u_out)  # the live one answers throughout the shadow
        if k == request + shadow:
            np.testing.assert_allclose(u, u_out, rtol=1e-9, atol=1e-15)
        if transfer.switched:
            switched_at.append(k)
        x = A @ x + B @ u
    assert switched_at == [request + shadow - 1] and transfer.live is incoming and transfer.pending is None
    with pytest.raises(ValueError, match=r"shadow_samples: got 0; accepted: an integer >= 1"):
        transfer.request(outgoing, 0)
