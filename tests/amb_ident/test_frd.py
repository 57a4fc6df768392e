"""Multisine (eq. 2.9) and closed-loop frequency response (eq. 2.10-2.12) against known systems."""

from __future__ import annotations

import control
import numpy as np
import pytest

from amb_ident.error_bound import frequency_response, multiplicative_error
from amb_ident.errors import FrdError
from amb_ident.frd import (
    ClosedLoopFrd,
    Multisine,
    closed_loop_frd,
    multisine,
    open_loop_frd,
    schroeder_phases,
)

TS = 1e-4
PERIOD = 4000  # 0.4 s per period: a 2.5 Hz grid


# -- the multisine ---------------------------------------------------------------------------------

def test_multisine_snaps_to_the_grid_and_has_no_leakage():
    # The DFT of one period is exactly a_k N / 2 at the snapped bins and zero elsewhere
    # (rounding only: 1e-9 relative), which is what "no leakage" means.
    ms = multisine([10.3, 101.0, 1234.5], [1.0, 0.5, 0.25], PERIOD, TS)
    assert isinstance(ms, Multisine) and ms.n_samples == PERIOD
    assert list(ms.bins) == [4, 40, 494]  # round(f * 4000 * 1e-4)
    assert ms.freqs_hz == pytest.approx(ms.bins / (PERIOD * TS), rel=1e-15)
    X = np.fft.rfft(ms.signal)
    assert np.abs(X[ms.bins]) == pytest.approx(ms.amplitudes * PERIOD / 2, rel=1e-9)
    other = np.delete(np.abs(X), ms.bins)
    assert np.max(other) < 1e-9 * PERIOD
    # sin(w t + phi) has DFT phase phi - pi/2 at its bin.
    rotated = X[ms.bins] * np.exp(-1j * (ms.phases - np.pi / 2))
    assert np.angle(rotated) == pytest.approx(0, abs=1e-9)
    assert ms.periods(3).size == 3 * PERIOD


def test_schroeder_phases_match_the_closed_form_and_lower_the_crest_factor():
    # Equal amplitudes: phi_k = -pi k (k-1) / K exactly. Crest factor (peak / RMS) of 40 unit
    # tones: in-phase cosines peak at 40 with RMS sqrt(40 / 2), i.e. sqrt(80) ~ 8.9; Schroeder
    # phases keep a flat spectrum near 1.7-1.9 (measured 1.91 here), so below 2 and below half.
    K = 40
    ph = schroeder_phases(np.ones(K))
    k = np.arange(1, K + 1)
    assert ph == pytest.approx(-np.pi * k * (k - 1) / K, abs=1e-12)
    freqs = np.arange(1, K + 1) * 25.0
    sch = multisine(freqs, 1.0, PERIOD, TS).signal
    flat = multisine(freqs, 1.0, PERIOD, TS, phases=np.pi / 2).signal  # all cosines in phase
    crest = lambda x: np.max(np.abs(x)) / np.sqrt(np.mean(x**2))  # noqa: E731
    assert crest(sch) < 2.0 < 0.5 * crest(flat)


def test_multisine_rejects_bad_requests_with_reasons():
    with pytest.raises(FrdError, match="same bin"):
        multisine([10.0, 10.5], 1.0, PERIOD, TS)
    with pytest.raises(FrdError, match="bins 1"):
        multisine([0.1], 1.0, PERIOD, TS)
    with pytest.raises(FrdError, match="bins 1"):
        multisine([5000.0], 1.0, PERIOD, TS)
    with pytest.raises(FrdError, match="amplitudes"):
        multisine([100.0], -1.0, PERIOD, TS)
    with pytest.raises(FrdError, match="n_samples"):
        multisine([100.0], 1.0, 2, TS)


# -- closed loop ------------------------------------------------------------------------------

def _plant(seed: int = 3) -> control.StateSpace:
    """A random stable 2x2 system (6 states) behind a one-sample input delay."""
    np.random.seed(seed)  # control.drss draws from the global generator
    st = control.drss(6, 2, 2, dt=TS)
    A, B, C = np.asarray(st.A), np.asarray(st.B), np.asarray(st.C)
    Ad = np.block([[A, B], [np.zeros((2, 6)), np.zeros((2, 2))]])
    Bd = np.vstack([np.zeros((6, 2)), np.eye(2)])
    return control.ss(Ad, Bd, np.hstack([C, np.zeros((2, 2))]), np.zeros((2, 2)), TS)


def _closed_loop(P: control.StateSpace) -> control.StateSpace:
    """Loop ``u = K y + r`` (known LQG ``K``), ``y = P u + v``; in ``[r; v]``, out ``[u; y]``.

    The LQG uses a current estimator, so ``K`` has a direct term; the plant's delay keeps the loop
    well posed.
    """
    a, b, c = np.asarray(P.A), np.asarray(P.B), np.asarray(P.C)
    n = a.shape[0]
    k, _, _ = control.dlqr(a, b, c.T @ c + 1e-9 * np.eye(n), np.eye(2), method="scipy")
    _, pe, _ = control.dlqe(a, b, c, np.eye(2), np.eye(2), method="scipy")
    mg = pe @ c.T @ np.linalg.inv(c @ pe @ c.T + np.eye(2))
    eye = np.eye(n)
    Ac, Bc = (a - b @ k) @ (eye - mg @ c), (a - b @ k) @ mg
    Cc, Dc = -k @ (eye - mg @ c), -k @ mg
    A = np.block([[a + b @ Dc @ c, b @ Cc], [Bc @ c, Ac]])
    B = np.block([[b, b @ Dc], [np.zeros((n, 2)), Bc]])
    C = np.block([[Dc @ c, Cc], [c, np.zeros((2, n))]])
    D = np.block([[np.eye(2), Dc], [np.zeros((2, 2)), np.eye(2)]])
    cl = control.ss(A, B, C, D, TS)
    rho = np.max(np.abs(control.poles(cl)))
    # Set-up check: stable, and one period is long enough for the transient to die out (< 1e-12).
    assert rho ** PERIOD < 1e-12
    return cl


def _experiments(noise_rms: float, periods: int, seed: int = 0):
    """One multisine experiment per reference channel (10 Hz - 2.5 kHz, 30 tones)."""
    P = _plant()
    cl = _closed_loop(P)
    ms = multisine(np.geomspace(10.0, 2500.0, 30), 0.2, PERIOD, TS)
    rng = np.random.default_rng(seed)
    n = periods * PERIOD
    t = np.arange(n) * TS
    rs, us, ys = [], [], []
    for m in range(2):
        r = np.zeros((n, 2))
        r[:, m] = ms.periods(periods)
        v = noise_rms * rng.standard_normal((n, 2))
        out = control.forced_response(cl, t, np.hstack([r, v]).T).outputs.T
        rs.append(r)
        us.append(out[:, :2])
        ys.append(out[:, 2:])
    return P, ms, rs, us, ys


def _relative_error(H: np.ndarray, G: np.ndarray) -> np.ndarray:
    return np.linalg.norm(H - G, 2, axis=(1, 2)) / np.linalg.norm(G, 2, axis=(1, 2))


def test_open_loop_frd_equals_the_plant_without_noise():
    # Noise-free, steady state after one discarded period, no leakage: eq. 2.10-2.12 are then
    # exact up to rounding and the transient left after a period (< 1e-12 by the set-up check),
    # so 1e-6 relative is a loose bound (the issue asks for 1 %).
    P, ms, rs, us, ys = _experiments(noise_rms=0.0, periods=3)
    cl = closed_loop_frd(rs, us, ys, TS, ms.freqs_hz, period=PERIOD, discard_periods=1)
    assert isinstance(cl, ClosedLoopFrd) and cl.periods == (2, 2)
    assert cl.H_ur.shape == (30, 2, 2) and cl.H_yr.shape == (30, 2, 2)
    H = open_loop_frd(cl.H_yr, cl.H_ur)
    G = frequency_response(P, ms.freqs_hz)
    assert np.max(_relative_error(H, G)) < 1e-6
    assert np.allclose(cl.open_loop(), H)
    # The same data through eq. 2.13: the multiplicative error against the true plant is ~0.
    assert np.max(multiplicative_error(H, P, ms.freqs_hz)) < 1e-6
    # A single 1-D excited channel per experiment gives the same answer.
    cl1 = closed_loop_frd([r[:, m] for m, r in enumerate(rs)], us, ys, TS, ms.freqs_hz,
                          period=PERIOD, discard_periods=1)
    assert np.allclose(cl1.H_yr, cl.H_yr)


def test_open_loop_frd_with_sensor_noise_averages_over_periods():
    # White sensor noise of RMS 2 on both sensors (5 % of the larger sensor's RMS of ~40, about
    # half of the smaller one's ~4), 8 averaged periods. The noise is uncorrelated with r, so it
    # only adds variance ~ 1 / (periods * SNR per bin); there is no closed-loop bias because the
    # spectra are taken against the reference, not against u. Measured over seeds 1-3: max
    # relative error 1.1-1.7 % (at the top of the band where |G| and the loop gain peak), median
    # 0.4-0.6 %; 5 % and 1.5 % leave margin (the noise-free figure is 1 %).
    P, ms, rs, us, ys = _experiments(noise_rms=2.0, periods=9, seed=1)
    cl = closed_loop_frd(rs, us, ys, TS, ms.freqs_hz, period=PERIOD, discard_periods=1)
    err = _relative_error(open_loop_frd(cl.H_yr, cl.H_ur), frequency_response(P, ms.freqs_hz))
    assert np.max(err) < 0.05
    assert np.median(err) < 0.015


def test_closed_loop_frd_rejects_bad_data_with_reasons():
    P, ms, rs, us, ys = _experiments(noise_rms=0.0, periods=2)
    with pytest.raises(FrdError, match="DFT grid"):
        closed_loop_frd(rs, us, ys, TS, ms.freqs_hz + 1.0, period=PERIOD)
    with pytest.raises(FrdError, match="none left"):
        closed_loop_frd(rs, us, ys, TS, ms.freqs_hz, period=PERIOD, discard_periods=2)
    with pytest.raises(FrdError, match="one of each"):
        closed_loop_frd(rs, us[:1], ys, TS, ms.freqs_hz, period=PERIOD)
    with pytest.raises(FrdError, match="no power"):
        closed_loop_frd([np.zeros_like(r) for r in rs], us, ys, TS, ms.freqs_hz, period=PERIOD)
    with pytest.raises(FrdError, match="square"):
        open_loop_frd(np.ones((3, 2, 2)), np.ones((3, 2, 3)))
    with pytest.raises(FrdError, match="singular"):
        open_loop_frd(np.ones((3, 2, 2)), np.ones((3, 2, 2)))
