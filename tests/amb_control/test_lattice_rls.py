"""The multichannel QRD least-squares lattice (sec. 7.3.3, eq. 7.17-7.23) against the batch
exponentially weighted least-squares solution of the same data, as the issue asks: errors and
weights equal to 1e-9 on well-conditioned data, the filter applied to another sequence equal to
those weights' output, and no drift over a long run."""

from __future__ import annotations

import numpy as np
import pytest

from amb_control.errors import DesignError
from amb_control.lattice_rls import LatticeSettings, MultichannelLattice


def _regressors(x: np.ndarray, order: int) -> np.ndarray:
    """X(t) = [x(t); x(t-1); ...] of eq. 7.19, prewindowed (zero before the first sample)."""
    T, p = x.shape
    padded = np.vstack([np.zeros((order - 1, p)), x])
    return np.hstack([padded[order - 1 - j:order - 1 - j + T] for j in range(order)])


def _batch(X: np.ndarray, y: np.ndarray, lam: float) -> np.ndarray:
    """argmin_W sum_i lam^(t-i) |y(i) - W' X(i)|^2 over all rows (t the last), eq. 7.21."""
    w = lam ** np.arange(len(X) - 1, -1, -1)
    return np.linalg.solve((X.T * w) @ X, (X.T * w) @ y)


@pytest.mark.parametrize("order, channels, outputs", [(1, 4, 4), (3, 4, 4), (5, 2, 3)])
def test_errors_and_weights_equal_the_batch_solution(order, channels, outputs):
    """White inputs (well conditioned): at every checked sample the a posteriori error and the
    weights equal the batch solution's to 1e-9 (measured 1e-13; the batch solve itself carries
    1e-14, and the lattice's delta = 1e-6 prior is 1e-12 of the data's covariance)."""
    rng = np.random.default_rng(order)
    lam, T = 0.99, 800
    x = rng.standard_normal((T, channels))
    X = _regressors(x, order)
    y = X @ rng.standard_normal((order * channels, outputs)) + 0.1 * rng.standard_normal((T, outputs))
    lattice = MultichannelLattice(LatticeSettings(channels, outputs, order, lam, 1e-6), keep_weights=True)
    for t in range(T):
        e = lattice.update(x[t], y[t])
        if t in (60, 300, T - 1):
            W = _batch(X[:t + 1], y[:t + 1], lam)
            np.testing.assert_allclose(e, y[t] - W.T @ X[t], atol=1e-9, rtol=0)
            np.testing.assert_allclose(lattice.weights(), W, atol=1e-9, rtol=0)
            np.testing.assert_allclose(lattice.prior_error * lattice.gamma ** 2, e, atol=1e-12, rtol=0)


def test_the_filter_applied_to_another_sequence_is_the_weights_output():
    """``filter(x')`` is W(t)' X'(t) with X' the other sequence's regressor, to 1e-12: what the
    controllers need, which adapt on a delayed regressor and apply the filter to the current one."""
    rng = np.random.default_rng(7)
    x, other, y = rng.standard_normal((400, 4)), rng.standard_normal((400, 4)), rng.standard_normal((400, 4))
    X_other = _regressors(other, 3)
    lattice = MultichannelLattice(LatticeSettings(order=3, forgetting=0.98), keep_weights=True)
    for t in range(400):
        lattice.update(x[t], y[t])
        np.testing.assert_allclose(lattice.filter(other[t]), lattice.weights().T @ X_other[t], atol=1e-12, rtol=0)


def test_a_long_run_does_not_drift():
    """2e5 samples of a 4-channel coloured (AR(1), pole 0.9) input at lambda = 0.995: the last
    samples' a posteriori errors equal the batch solution's over the last 6000 samples (the older
    ones weigh 0.995^6000 = 1e-13) to 1e-9, and the factors stay upper triangular with a positive
    diagonal. ``benchmarks/lattice_rls.py --samples 10000000`` runs the same check over 10^7."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(3)
    T, lam = 200_000, 0.995
    x = lfilter([1.0], [1.0, -0.9], rng.standard_normal((T, 4)), axis=0)
    X = _regressors(x, 3)
    y = X @ rng.standard_normal((12, 4)) + 0.1 * rng.standard_normal((T, 4))
    lattice = MultichannelLattice(LatticeSettings(order=3, forgetting=lam))
    errors = [lattice.update(x[t], y[t]) for t in range(T)]
    for t in (T - 3, T - 2, T - 1):
        W = _batch(X[t - 6000:t + 1], y[t - 6000:t + 1], lam)
        np.testing.assert_allclose(errors[t], y[t] - W.T @ X[t], atol=1e-9, rtol=0)
    for R in lattice.factors():
        assert np.all(np.diag(R) > 0) and np.allclose(np.tril(R, -1), 0.0), R


def test_bad_input_is_refused_with_the_field_and_range():
    with pytest.raises(DesignError, match=r"order: 0; accepted: an integer in \[1, 64\]"):
        LatticeSettings(order=0)
    with pytest.raises(DesignError, match=r"forgetting: 1.5; accepted: \[0.5, 1\]"):
        LatticeSettings(forgetting=1.5)
    lattice = MultichannelLattice()
    with pytest.raises(ValueError, match="x has 3 channels"):
        lattice.update([0.0] * 3, [0.0] * 4)
    with pytest.raises(ValueError, match="finite"):
        lattice.update([0.0, float("nan"), 0.0, 0.0], [0.0] * 4)
    assert lattice.samples == 0   # refused before any cell moved
    with pytest.raises(ValueError, match="keep_weights"):
        lattice.weights()
