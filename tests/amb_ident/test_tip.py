"""Tip dynamics (sec. 2.3.5-2.4): B_w and C_w fits, static calibration, quadrature peak picking, whirl."""

from __future__ import annotations

import control
import numpy as np
import pytest

from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator
from amb_ident.error_bound import frequency_response
from amb_ident.errors import TipError
from amb_ident.mode_shapes import mode_shape_by_quadrature_peak, whirl_frequencies
from amb_ident.tip import (
    fit_tip_input_matrix,
    fit_tip_kinematics,
    fit_tip_output_matrix,
    static_calibration,
    tip_responses,
)

TS = 1e-4
FREQS = np.linspace(10.0, 2500.0, 400)  # the identification band of the FRD (10 Hz to 2.5 kHz)


def _rel(a, b) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def known_tip_system():
    """A random stable 8-state plant with 4 currents and 4 sensors, plus known B_w (8x2) and C_w (2x8)."""
    np.random.seed(3)
    P = control.drss(8, 4, 4, dt=TS)
    rng = np.random.default_rng(4)
    Bw = rng.standard_normal((8, 2))
    Cw = rng.standard_normal((2, 8))
    # A small-gain stabilizing feedback u = -K y for the closed-loop hammer test.
    np.random.seed(5)
    K = control.drss(3, 4, 4, dt=TS)
    K = control.ss(K.A, 0.05 * K.B, K.C, 0.02 * K.D, TS)
    return np.asarray(P.A), np.asarray(P.B), np.asarray(P.C), Bw, Cw, K


def _augmented(A, B, C, Bw, Cw):
    """The augmented plant of eq. 2.18 as one system: inputs [u; w], outputs [y; z]."""
    m, p, q = B.shape[1], C.shape[0], Cw.shape[0]
    return control.ss(A, np.hstack([B, Bw]), np.vstack([C, Cw]), np.zeros((p + q, m + Bw.shape[1])), TS)


def _closed_loop_hammer(A, B, C, Bw, Cw, K):
    """w -> [y; z] with u = -K y, built in the time domain (independent of the fits' formulas)."""
    Ak, Bk, Ck, Dk = (np.asarray(M) for M in (K.A, K.B, K.C, K.D))
    nk = Ak.shape[0]
    Acl = np.block([[A - B @ Dk @ C, -B @ Ck], [Bk @ C, Ak]])
    Bcl = np.vstack([Bw, np.zeros((nk, Bw.shape[1]))])
    Ccl = np.hstack([np.vstack([C, Cw]), np.zeros((C.shape[0] + Cw.shape[0], nk))])
    assert np.max(np.abs(np.linalg.eigvals(Acl))) < 1.0  # the loop of the test is stable
    return control.ss(Acl, Bcl, Ccl, np.zeros((Ccl.shape[0], Bw.shape[1])), TS)


# -- (1) B_w and C_w of a known system -------------------------------------------------------------------


def test_open_loop_fit_recovers_known_tip_matrices(known_tip_system):
    # Exact responses: the least squares of eq. 2.22-2.24 is consistent, so only rounding is left;
    # 1e-8 relative allows for the conditioning of the stacked resolvents.
    A, B, C, Bw, Cw, _ = known_tip_system
    H = frequency_response(_augmented(A, B, C, Bw, Cw), FREQS)
    Bw_hat = fit_tip_input_matrix(A, B, C, FREQS, H[:, :4, 4:], TS)
    Cw_hat = fit_tip_output_matrix(A, B, C, Bw_hat, FREQS, H[:, 4:, 4:], TS)
    assert _rel(Bw_hat, Bw) < 1e-8
    assert _rel(Cw_hat, Cw) < 1e-8


def test_closed_loop_fit_recovers_known_tip_matrices(known_tip_system):
    # The dissertation's case: hammer data inside the loop u = -K y, divided out through the
    # sensitivity of eq. 2.21. Same 1e-8 tolerance as the open-loop fit.
    A, B, C, Bw, Cw, K = known_tip_system
    H = frequency_response(_closed_loop_hammer(A, B, C, Bw, Cw, K), FREQS)
    Bw_hat = fit_tip_input_matrix(A, B, C, FREQS, H[:, :4], TS, controller=K)
    Cw_hat = fit_tip_output_matrix(A, B, C, Bw_hat, FREQS, H[:, 4:], TS, controller=K)
    assert _rel(Bw_hat, Bw) < 1e-8
    assert _rel(Cw_hat, Cw) < 1e-8
    # The controller may also be given as its frequency response; the model's responses match.
    Kf = frequency_response(K, FREQS)
    Bw_f = fit_tip_input_matrix(A, B, C, FREQS, H[:, :4], TS, controller=Kf)
    np.testing.assert_allclose(Bw_f, Bw_hat, rtol=1e-10, atol=1e-12)
    Hy, Hz = tip_responses(A, B, C, Bw_hat, Cw_hat, FREQS, TS, controller=K)
    assert _rel(np.concatenate([Hy, Hz], axis=1), H) < 1e-8


def test_noisy_fit_stays_within_noise_level(known_tip_system):
    # 2 % complex relative noise on every response entry at 400 frequencies: the errors average
    # down over the grid. B_w is within 1.5 % (measured 0.2-0.7 % over five noise seeds) and both
    # fitted responses within 0.5 % of the noise-free ones (measured 0.1-0.2 %). C_w's entries are
    # less well determined (the fast states, |z| ~ 0.1, barely shape the response over the band):
    # within 20 % (measured 3-12 %).
    A, B, C, Bw, Cw, K = known_tip_system
    H = frequency_response(_closed_loop_hammer(A, B, C, Bw, Cw, K), FREQS)
    rng = np.random.default_rng(11)
    noise = 0.02 / np.sqrt(2) * (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape))
    Hn = H * (1 + noise)
    Bw_hat = fit_tip_input_matrix(A, B, C, FREQS, Hn[:, :4], TS, controller=K)
    Cw_hat = fit_tip_output_matrix(A, B, C, Bw_hat, FREQS, Hn[:, 4:], TS, controller=K)
    assert _rel(Bw_hat, Bw) < 0.015
    assert _rel(Cw_hat, Cw) < 0.20
    Hy, Hz = tip_responses(A, B, C, Bw_hat, Cw_hat, FREQS, TS, controller=K)
    assert _rel(Hy, H[:, :4]) < 0.005 and _rel(Hz, H[:, 4:]) < 0.005


def test_fit_rejects_mismatched_data(known_tip_system):
    A, B, C, Bw, _, K = known_tip_system
    H = np.zeros((FREQS.size, 3, 2), dtype=complex)  # 3 sensors, the model has 4
    with pytest.raises(TipError, match="outputs"):
        fit_tip_input_matrix(A, B, C, FREQS, H, TS)
    with pytest.raises(TipError, match="sample time"):
        fit_tip_input_matrix(A, B, C, FREQS, np.zeros((FREQS.size, 4, 2)), TS, controller=control.ss(K.A, K.B, K.C, K.D, 2 * TS))
    with pytest.raises(TipError, match="Bw"):
        fit_tip_output_matrix(A, B, C, Bw[:5], FREQS, np.zeros((FREQS.size, 2, 2)), TS)


# -- (2) static calibration (eq. 2.19) -------------------------------------------------------------------


def test_static_calibration_recovers_gain_and_offset():
    # Two channels, 200 points each, noise sigma 0.2 um on a 0-2 mm range: the least-squares line
    # recovers gain and offset within 5 standard errors of the fit.
    rng = np.random.default_rng(2)
    gain = np.array([2.0e-4, 1.6e-4])  # m/V
    offset = np.array([-3.0e-5, 1.2e-5])  # m
    readings = rng.uniform(0.0, 10.0, size=(200, 2))  # V
    sigma = 2e-7
    disp = readings * gain + offset + sigma * rng.standard_normal(readings.shape)
    g_hat, o_hat = static_calibration(readings, disp)
    se_gain = sigma / (np.std(readings, axis=0) * np.sqrt(readings.shape[0]))
    se_off = sigma * np.sqrt(1 / readings.shape[0] + np.mean(readings, axis=0) ** 2
                             / (readings.shape[0] * np.var(readings, axis=0)))
    assert np.all(np.abs(g_hat - gain) < 5 * se_gain)
    assert np.all(np.abs(o_hat - offset) < 5 * se_off)
    g1, o1 = static_calibration(readings[:, 0], readings[:, 0] * gain[0] + offset[0])
    np.testing.assert_allclose([g1[0], o1[0]], [gain[0], offset[0]], rtol=1e-10)
    with pytest.raises(TipError, match="same"):
        static_calibration(np.ones(5), np.arange(5.0))


def test_tip_kinematics_of_eq_2_19():
    # Translation (y1 = y2), rotation about the front sensor (y1 = 0) and y1 = -y2 as in fig. 2.19;
    # exact data give a and b to rounding, noisy data within 1 %.
    a, b = 1.35, 1.0
    s = np.linspace(-1e-4, 1e-4, 21)
    y1 = np.r_[s, np.zeros_like(s), s]
    y2 = np.r_[s, s, -s]
    y_tip = a * (y1 - y2) + b * y1
    np.testing.assert_allclose(fit_tip_kinematics(y1, y2, y_tip), (a, b), rtol=1e-10)
    rng = np.random.default_rng(7)
    noisy = y_tip + 2e-7 * rng.standard_normal(y_tip.size)
    a_hat, b_hat, c_hat = fit_tip_kinematics(y1, y2, noisy, offset=True)
    assert abs(a_hat - a) < 0.01 * a and abs(b_hat - b) < 0.01 * b and abs(c_hat) < 1e-6
    with pytest.raises(TipError, match="rotation"):
        fit_tip_kinematics(s, s, 2 * s)  # translation only: a is not determined


# -- quadrature peak picking on a known mode (eq. 2.16-2.17) ---------------------------------------------


def test_quadrature_peak_of_a_known_mode():
    # One lightly damped mode with shape phi seen from input at point 0: G_i = phi_i phi_0 / (wr^2 -
    # w^2 + 2 j zeta wr w). Re G = 0 exactly at wr, and Im G there is phi phi_0 (times -1/(2 zeta wr^2)).
    phi = np.array([0.3, -0.7, 1.0, -0.2])
    fr, zeta = 1100.0, 0.005
    f = np.linspace(1000.0, 1200.0, 401)
    w, wr = 2 * np.pi * f, 2 * np.pi * fr
    G = (phi * phi[1])[None, :] / (wr**2 - w**2 + 2j * zeta * wr * w)[:, None]
    f_hat, shape = mode_shape_by_quadrature_peak(f, G, 1100.0, 50.0)
    assert abs(f_hat - fr) < 1e-6 * fr
    np.testing.assert_allclose(shape, phi / np.max(np.abs(phi)), atol=1e-9)  # sign kept: +phi_0 phi / neg.
    f_pk, shape_pk = mode_shape_by_quadrature_peak(f, G, 1100.0, 50.0, method="imag_peak")
    assert abs(f_pk - fr) <= 0.5  # grid spacing 0.5 Hz
    np.testing.assert_allclose(shape_pk, shape, atol=1e-3)
    with pytest.raises(TipError, match="cross zero"):
        mode_shape_by_quadrature_peak(f, G, 1030.0, 20.0)


# -- (3), (4) the rig's truth -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rig_truth():
    rig = load_rig()
    sim = Simulator(rig)
    return rig, sim, sim.linearize(0.0)


def _first_order(f, bandwidth_hz):
    return 1.0 / (1.0 + 1j * np.asarray(f) / bandwidth_hz)


def test_rig_first_mode_shape_by_quadrature_peak(rig_truth):
    # V plane at standstill. Column f_tipV -> [y_V13, y_V24, z_tipV] gives phi_tip [phi_fs, phi_rs,
    # phi_tip]; row z_tipV <- [i_V13, f_tipV] gives phi_tip [k_i phi_fa, phi_tip]. The current path
    # lags by the computation delay, the zero-order hold and the amplifier, the tip sensor by its
    # bandwidth; that known electronics is divided out (``chain``) so eq. 2.16 applies.
    rig, sim, P = rig_truth
    first = sim.flexible_modes(0.0)[0]
    truth = first.shape
    f = np.linspace(1000.0, 1200.0, 801)
    H = frequency_response(P, f)
    tip_sensor = _first_order(f, rig.sensors.tip.bandwidth_hz)
    hold = np.exp(-0.5j * 2 * np.pi * f * rig.Ts)
    current = np.exp(-1j * 2 * np.pi * f * rig.Ts) * _first_order(f, rig.amplifier.bandwidth_hz)

    f_col, col = mode_shape_by_quadrature_peak(f, H[:, [0, 2, 4], 4], 1100.0, 50.0)
    col = col * np.sign(col[2])  # tip positive, as the rig reports its shapes
    f_row, row = mode_shape_by_quadrature_peak(
        f, H[:, 4, [0, 4]], 1100.0, 50.0, chain=np.c_[current * hold * tip_sensor, hold * tip_sensor])
    row = row * np.sign(row[1])
    fs, rs, tip = col
    fa = row[0]
    # Sign pattern of fig. 2.12: front sensor and front actuator out of phase, the rear sensor moves
    # more than the front one, the tip most of all; and the same signs as the rig's modal analysis.
    assert np.sign(fs) != np.sign(fa)
    assert abs(rs) > abs(fs) and tip == 1.0
    assert np.sign(fs) == np.sign(truth["front_sensor"]) and np.sign(rs) == np.sign(truth["rear_sensor"])
    assert np.sign(fa) == np.sign(truth["front_actuator"])
    # Sensor-to-tip ratios within 10 % of the modal shape (the sensors' own lag shifts the pick a little).
    np.testing.assert_allclose([fs, rs], np.array([truth["front_sensor"], truth["rear_sensor"]]) / truth["tip"],
                               rtol=0.10)
    assert abs(f_col - first.freq_hz) < 0.01 * first.freq_hz
    assert abs(f_row - first.freq_hz) < 0.002 * first.freq_hz


def test_rig_tip_fit_reproduces_tip_response_at_bending_modes(rig_truth):
    # Full-order 4x4 current-to-sensor block of the linearization; exact open-loop responses from
    # the two tip-force columns over 10 Hz-2.5 kHz. The fitted model's tip-force-to-tip response is
    # within 1 dB of the truth at the first two bending-mode peaks (both planes), and within 1 dB
    # over the whole band on the diagonal.
    rig, sim, P = rig_truth
    A, B, C = np.asarray(P.A), np.asarray(P.B)[:, :4], np.asarray(P.C)[:4]
    H = frequency_response(P, FREQS)
    Bw = fit_tip_input_matrix(A, B, C, FREQS, H[:, :4, 4:], rig.Ts)
    Cw = fit_tip_output_matrix(A, B, C, Bw, FREQS, H[:, 4:, 4:], rig.Ts)
    assert Bw.shape == (A.shape[0], 2) and Cw.shape == (2, A.shape[0])
    peaks = np.array([m.freq_hz for m in sim.flexible_modes(0.0)[:2]])
    _, Hz_model = tip_responses(A, B, C, Bw, Cw, peaks, rig.Ts)
    Hz_true = frequency_response(P, peaks)[:, 4:, 4:]
    for axis in range(2):
        db = 20 * np.log10(np.abs(Hz_model[:, axis, axis]) / np.abs(Hz_true[:, axis, axis]))
        assert np.all(np.abs(db) < 1.0), db
    _, Hz_band = tip_responses(A, B, C, Bw, Cw, FREQS, rig.Ts)
    db_band = 20 * np.log10(np.abs(np.diagonal(Hz_band, axis1=1, axis2=2)) / np.abs(np.diagonal(H[:, 4:, 4:], axis1=1, axis2=2)))
    assert np.max(np.abs(db_band)) < 1.0


def test_rig_whirl_frequencies_split_with_speed(rig_truth):
    # First bending mode at 0, 300 and 700 Hz spin: the two peaks of the largest singular value of
    # the current-to-sensor response are the backward and forward whirl of the modal analysis,
    # within 0.5 % (grid spacing 0.25 Hz); the split grows with speed (fig. 2.15).
    rig, sim, _ = rig_truth
    f = np.linspace(1000.0, 1200.0, 801)
    speeds = (0.0, 300.0, 700.0)
    responses = {s: frequency_response(sim.linearize(s), f)[:, :4, :4] for s in speeds}
    pairs = whirl_frequencies(f, responses, 1100.0, 90.0)
    assert [p.spin_hz for p in pairs] == list(speeds)
    for pair in pairs:
        modes = [m for m in sim.flexible_modes(pair.spin_hz) if abs(m.freq_hz - 1100.0) < 90.0]
        if pair.spin_hz == 0.0:
            assert abs(pair.forward_hz - modes[0].freq_hz) < 0.005 * modes[0].freq_hz
            continue
        bwd = next(m.freq_hz for m in modes if m.whirl == "backward")
        fwd = next(m.freq_hz for m in modes if m.whirl == "forward")
        assert abs(pair.backward_hz - bwd) < 0.005 * bwd and abs(pair.forward_hz - fwd) < 0.005 * fwd
    assert pairs[0].split_hz < pairs[1].split_hz < pairs[2].split_hz
