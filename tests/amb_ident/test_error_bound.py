"""Multiplicative error (eq. 2.13) and the fitted bound W_r (eq. 2.14) against known answers."""

from __future__ import annotations

import control
import numpy as np
import pytest

from amb_ident.error_bound import (
    fit_error_bound,
    fit_error_bound_details,
    frequency_response,
    multiplicative_error,
)
from amb_ident.errors import ErrorBoundError
from amb_ident.model_file import SystemMatrices

TS = 1e-4


def _plant(seed=1):
    np.random.seed(seed)
    return control.drss(8, 4, 4, dt=TS)


def test_frequency_response_matches_python_control():
    # Same transfer function evaluated two ways; rounding only, 1e-10 relative.
    P = _plant()
    f = np.array([1.0, 100.0, 1234.5, 4999.0])
    H = frequency_response(P, f)
    for k, fk in enumerate(f):
        ref = np.asarray(P(np.exp(2j * np.pi * fk * TS)))
        np.testing.assert_allclose(H[k], ref, rtol=1e-10, atol=1e-12 * np.max(np.abs(ref)))


def test_frequency_response_of_plain_matrices_is_the_same():
    """A system loaded as ``SystemMatrices`` (no python-control, as the nodes load design files)
    has the StateSpace's response to the bit: the same arrays go through the same solves."""
    P = _plant()
    f = np.array([1.0, 100.0, 1234.5, 4999.0])
    np.testing.assert_array_equal(frequency_response(SystemMatrices.of(P), f), frequency_response(P, f))


def test_known_input_multiplicative_error():
    # H = P (I + Delta) with a constant Delta gives E = Delta at every frequency (eq. 2.13), so
    # sigma_max(E) = ||Delta||_2. Tolerance 1e-8: P^{-1} of a random 4x4 at some frequencies has a
    # condition number up to ~1e3.
    P = _plant()
    rng = np.random.default_rng(0)
    Delta = 0.1 * rng.standard_normal((4, 4))
    truth = P * control.ss([], [], [], np.eye(4) + Delta, TS)
    f = np.linspace(1, 4900, 40)
    err = multiplicative_error(truth, P, f)
    np.testing.assert_allclose(err, np.linalg.norm(Delta, 2), rtol=1e-8)


def test_frd_and_array_truth_agree_with_state_space():
    # Three representations of the same truth: identical to rounding (1e-12 relative).
    P = _plant()
    truth = P * (1 + 0.05)
    f = np.linspace(10, 2500, 25)
    ref = multiplicative_error(truth, P, f)
    frd = control.frd(np.moveaxis(frequency_response(truth, f), 0, -1), 2 * np.pi * f)
    np.testing.assert_allclose(multiplicative_error(frd, P, f), ref, rtol=1e-12)
    np.testing.assert_allclose(multiplicative_error(frequency_response(truth, f), P, f), ref, rtol=1e-12)
    np.testing.assert_allclose(ref, 0.05, rtol=1e-9)


def test_multiplicative_error_refuses_mismatches():
    P = _plant()
    with pytest.raises(ErrorBoundError, match="4x4"):
        multiplicative_error(control.drss(3, 2, 2, dt=TS), P, [10.0])
    with pytest.raises(ErrorBoundError, match="Nyquist"):
        multiplicative_error(P, P, [6000.0])
    with pytest.raises(ErrorBoundError, match="dt"):
        multiplicative_error(control.drss(3, 4, 4, dt=2 * TS), P, [10.0])


def _grid():
    return np.unique(np.concatenate([np.logspace(0, np.log10(4990), 600),
                                     np.arange(300, 4990, 5.0)]))


def test_fit_over_bounds_data_and_is_stable_and_diagonal():
    # A rising error with two narrow humps, like fig. 2.9 with bending modes, plus scatter.
    # The bound must cover every point (ratio >= 1 up to 1e-9 rounding), be stable, and be
    # the same scalar on the diagonal with zero off-diagonal terms (1e-12 absolute).
    f = _grid()
    rng = np.random.default_rng(2)
    e = 0.02 * np.sqrt(1 + (f / 300) ** 2) / np.sqrt(1 + (f / 3000) ** 2)
    e *= 1 + 3 * np.exp(-(((f - 1100) / 60) ** 2)) + 8 * np.exp(-(((f - 2000) / 150) ** 2))
    e *= 0.7 + 0.3 * rng.random(f.size)
    W, fit = fit_error_bound_details(f, e, TS)
    assert W.ninputs == W.noutputs == 4
    assert np.max(np.abs(control.poles(W))) < 1
    H = frequency_response(W, f)
    mag = np.abs(H[:, 0, 0])
    assert np.min(mag / e) >= 1 - 1e-9
    off = H - H[:, :1, :1] * np.eye(4)
    assert np.max(np.abs(off)) <= 1e-12 * np.max(mag)
    assert fit.min_ratio >= 1 - 1e-12
    # Tightness: on log-frequency average the bound stays within 4 dB of this data (a low-order
    # filter over scattered data; the scatter alone is up to 3 dB).
    assert fit.mean_excess_db < 4.0


def test_fit_recovers_a_known_low_order_bound():
    # Data exactly |w0| of a 2nd-order lead: a fit with enough sections must be tight (mean
    # excess below 0.5 dB) -- the fit is exact up to the optimizer's convergence.
    s = control.tf("s")
    w0 = 0.05 * (1 + s / (2 * np.pi * 200)) ** 2 / (1 + s / (2 * np.pi * 3000)) ** 2
    w0d = control.c2d(w0, TS, "tustin")
    f = _grid()
    e = np.abs(frequency_response(control.ss(w0d), f)[:, 0, 0])
    W, fit = fit_error_bound_details(f, e, TS, n_real=2, n_resonant=0)
    assert fit.min_ratio >= 1 - 1e-12
    assert fit.mean_excess_db < 0.5


def test_fit_validates_inputs():
    f = _grid()
    e = np.full(f.size, 0.1)
    with pytest.raises(ErrorBoundError, match="Ts"):
        fit_error_bound(f, e, -1.0)
    with pytest.raises(ErrorBoundError, match="err_sv"):
        fit_error_bound(f, -e, TS)
    with pytest.raises(ErrorBoundError, match="same length"):
        fit_error_bound(f, e[:-1], TS)
    with pytest.raises(ErrorBoundError, match="Nyquist"):
        fit_error_bound(np.append(f, 5000.0), np.append(e, 0.1), TS)
