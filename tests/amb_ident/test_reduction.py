"""Balanced truncation keeping the unstable part (amb_ident.reduction) against known answers."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg as sla

from amb_ident.error_bound import frequency_response
from amb_ident.errors import ReductionError
from amb_ident.reduction import (
    balanced_truncation,
    hankel_singular_values,
    split_stable_unstable,
    truncation_error_bound,
)

TS = 1e-4


def _random_plant(n_stable=14, n_unstable=4, p=4, m=4, seed=3):
    """A random stable MIMO system in parallel with a known unstable part (two complex pairs)."""
    rng = np.random.default_rng(seed)
    np.random.seed(seed)  # control.drss draws from the global generator
    st = control.drss(n_stable, p, m, dt=TS)
    st = control.ss(st.A, st.B, st.C, np.zeros((p, m)), TS)
    blocks = []
    for _ in range(n_unstable // 2):
        r, th = 1.02 + 0.05 * rng.random(), 0.3 * rng.random()
        blocks.append(r * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]))
    Au = sla.block_diag(*blocks)
    un = control.ss(Au, rng.standard_normal((n_unstable, m)), rng.standard_normal((p, n_unstable)),
                    np.zeros((p, m)), TS)
    return control.parallel(st, un), un


def _response(sys, w):
    """Frequency response at normalized frequencies w (rad/sample), shape (nw, p, m)."""
    return frequency_response(sys, np.asarray(w) / (2 * np.pi * TS))


def test_hsv_of_first_order_system_matches_closed_form():
    # G = b c / (z - a): Wc = b^2/(1-a^2), Wo = c^2/(1-a^2), hsv = |b c| / (1 - a^2).
    # Tolerance 1e-12 relative: a scalar Lyapunov solve is exact to rounding.
    a, b, c = 0.9, 2.0, 0.5
    hsv = hankel_singular_values(control.ss([[a]], [[b]], [[c]], [[0.0]], TS))
    assert hsv == pytest.approx([abs(b * c) / (1 - a**2)], rel=1e-12)


def test_hsv_match_slicot_discrete_routine():
    # SLICOT ab09md with dico='D' does the same split and balancing independently; both are
    # backward stable, and the HSVs here are well separated from zero, so 1e-7 relative holds.
    slycot = pytest.importorskip("slycot")
    sys, _ = _random_plant()
    hsv = hankel_singular_values(sys)
    n = sys.nstates
    out = slycot.ab09md("D", "B", "N", n, 4, 4, sys.A, sys.B, sys.C, alpha=1.0, nr=n, tol=0.0)
    ns = out[-2]
    ref = out[-1][:ns]
    assert np.sum(np.isinf(hsv)) == 4
    np.testing.assert_allclose(hsv[4:], ref, rtol=1e-7)


def test_split_is_exact_parallel_decomposition():
    # stable + unstable must reproduce G at every frequency; 1e-9 relative to |G| (conditioning of
    # the Sylvester equation for well-separated pole sets is modest).
    sys, _ = _random_plant()
    split = split_stable_unstable(sys)
    assert split.unstable.nstates == 4
    assert np.all(np.abs(control.poles(split.stable)) < 1)
    w = np.linspace(0.01, np.pi, 60)
    G = _response(sys, w)
    Gs = _response(split.stable, w) + _response(split.unstable, w)
    assert np.max(np.abs(G - Gs)) <= 1e-9 * np.max(np.abs(G))


def test_unstable_poles_preserved_exactly():
    # The unstable Schur block is carried over untouched: its eigenvalues equal the original's
    # to rounding (1e-12 absolute on poles of modulus ~1).
    sys, un = _random_plant()
    red = balanced_truncation(sys, 10)
    assert red.nstates == 10
    p_red = control.poles(red)
    unstable_red = np.sort_complex(p_red[np.abs(p_red) >= 1])
    unstable_ref = np.sort_complex(control.poles(un))
    assert unstable_red.size == 4
    np.testing.assert_allclose(unstable_red, unstable_ref, atol=1e-12)
    assert red.dt == TS


def test_error_within_twice_sum_of_discarded_hsv_on_stable_system():
    # The H-infinity error of balanced truncation is at most 2 * sum(discarded HSVs). The grid
    # maximum is a lower estimate of the H-infinity norm, so checking it against the bound (with a
    # 1e-9 relative allowance for rounding) can only be harder than the true statement, never easier.
    np.random.seed(7)
    st = control.drss(16, 3, 3, dt=TS)
    hsv = hankel_singular_values(st)
    for order in (4, 8, 12):
        red = balanced_truncation(st, order)
        w = np.linspace(0, np.pi, 4001)
        err = np.max(np.linalg.norm(_response(st, w) - _response(red, w), ord=2, axis=(1, 2)))
        bound = 2 * np.sum(hsv[order:])
        assert bound == pytest.approx(truncation_error_bound(st, order))
        assert err <= bound * (1 + 1e-9)
        # and at least the first discarded HSV (the Hankel norm bounds the H-infinity norm from
        # below); 10 % allowance for the grid missing the exact peak
        assert err >= 0.9 * hsv[order]


def test_full_order_keeps_transfer_function_and_unstable_only_is_allowed():
    # Full order: the reduction is a similarity transform, 1e-9 relative.
    sys, _ = _random_plant(n_stable=6)
    full = balanced_truncation(sys, sys.nstates)
    w = np.linspace(0.01, np.pi, 50)
    ref = _response(sys, w)
    assert np.max(np.abs(_response(full, w) - ref)) <= 1e-9 * np.max(np.abs(ref))
    only_unstable = balanced_truncation(sys, 4)
    assert only_unstable.nstates == 4


def test_bad_orders_and_continuous_systems_are_refused():
    sys, _ = _random_plant()
    with pytest.raises(ReductionError, match="at least 4"):
        balanced_truncation(sys, 3)
    with pytest.raises(ReductionError, match="at most"):
        balanced_truncation(sys, sys.nstates + 1)
    with pytest.raises(ReductionError, match="non-negative integer"):
        balanced_truncation(sys, 2.5)
    with pytest.raises(ReductionError, match="discrete-time"):
        balanced_truncation(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]), 1)
