"""Balanced truncation that keeps the unstable part intact (sec. 2.3.1, 2.3.4).

The AMB plant is open-loop unstable, so its Hankel singular values are only defined for the
stable part. The reduction follows Hsu and Hou (real Schur splitting): the state space is split
into a stable and an unstable part by an ordered real Schur form and a Sylvester equation, the
stable part is reduced by square-root balanced truncation, and the unstable part is put back
untouched, so the unstable poles of the reduced model are exactly those of the original.

Why not ``control.balred``: in python-control 0.10.2 it calls SLICOT with ``dico='C'`` hard-coded
and returns a system without a sample time, i.e. it treats a discrete-time model as continuous
(stability by the sign of the real part, continuous Gramians). That is wrong for the 10 kHz
models here, so the discrete-time algorithm is written out below with SciPy; the tests check its
Hankel singular values against SLICOT's ``ab09md`` called with ``dico='D'``.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg as sla

from amb_ident.errors import ReductionError

#: A pole with modulus at or above this is treated as unstable and kept out of the reduction.
#: Slightly below 1 so that marginal poles (integrators, numerically at 1 +- 1e-12) are kept.
STABILITY_RADIUS = 1.0 - 1e-9


@dataclass(frozen=True)
class StableUnstableSplit:
    """A system written as the parallel connection ``stable + unstable`` (D with the stable part)."""

    stable: control.StateSpace
    unstable: control.StateSpace


def _require_discrete(sys: control.StateSpace) -> float:
    if not isinstance(sys, control.StateSpace):
        raise ReductionError(f"expected a control.StateSpace, got {type(sys).__name__}")
    dt = sys.dt
    if dt is None or dt is True or dt == 0:
        raise ReductionError(
            f"sys.dt = {dt!r}: a discrete-time system with a numeric sample time > 0 is required"
        )
    return float(dt)


def split_stable_unstable(sys: control.StateSpace) -> StableUnstableSplit:
    """Split a discrete-time system into its stable and unstable parts.

    An ordered real Schur form ``Z^T A Z = [[T11, T12], [0, T22]]`` puts the poles inside the
    unit circle first; the Sylvester equation ``T11 X - X T22 = -T12`` then removes the coupling
    block, so ``G = G_stable + G_unstable`` with the poles of each part exactly those of the
    respective Schur block.
    """
    dt = _require_discrete(sys)
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    if n == 0:
        return StableUnstableSplit(sys, control.ss([], [], [], np.zeros_like(D), dt))
    T, Z, ns = sla.schur(
        A, output="real", sort=lambda re, im: abs(complex(re, im)) < STABILITY_RADIUS
    )
    T11, T12, T22 = T[:ns, :ns], T[:ns, ns:], T[ns:, ns:]
    X = sla.solve_sylvester(T11, -T22, -T12) if 0 < ns < n else np.zeros((ns, n - ns))
    Bz, Cz = Z.T @ B, C @ Z
    B_s = Bz[:ns] - X @ Bz[ns:]
    C_u = Cz[:, ns:] + Cz[:, :ns] @ X
    stable = control.ss(T11, B_s, Cz[:, :ns], D, dt)
    unstable = control.ss(T22, Bz[ns:], C_u, np.zeros_like(D), dt)
    return StableUnstableSplit(stable, unstable)


def _gramian_factor(W: np.ndarray) -> np.ndarray:
    """A square factor F with F F^T = W for a symmetric positive semidefinite Gramian W."""
    vals, vecs = np.linalg.eigh((W + W.T) / 2.0)
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


def _stable_gramian_factors(A: np.ndarray, B: np.ndarray, C: np.ndarray):
    Wc = sla.solve_discrete_lyapunov(A, B @ B.T)
    Wo = sla.solve_discrete_lyapunov(A.T, C.T @ C)
    return _gramian_factor(Wc), _gramian_factor(Wo)


def hankel_singular_values(sys: control.StateSpace) -> np.ndarray:
    """Hankel singular values of a discrete-time system, largest first.

    The unstable poles have no finite Hankel singular value; following the usual convention
    (MATLAB's ``hsvd``) each unstable state is reported as ``inf`` at the front, followed by the
    Hankel singular values of the stable part (fig. 2.4 plots these).
    """
    split = split_stable_unstable(sys)
    nu = split.unstable.nstates
    st = split.stable
    if st.nstates == 0:
        return np.full(nu, np.inf)
    Lc, Lo = _stable_gramian_factors(st.A, st.B, st.C)
    hsv = np.linalg.svd(Lo.T @ Lc, compute_uv=False)
    return np.concatenate([np.full(nu, np.inf), hsv])


def _balanced_truncation_stable(st: control.StateSpace, order: int) -> control.StateSpace:
    """Square-root balanced truncation of a stable system to ``order`` states."""
    dt = st.dt
    if order >= st.nstates:
        return st
    if order == 0:
        return control.ss([], [], [], st.D, dt)
    A, B, C = (np.asarray(m, dtype=float) for m in (st.A, st.B, st.C))
    Lc, Lo = _stable_gramian_factors(A, B, C)
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    if s[order - 1] <= s[0] * 1e-14:
        raise ReductionError(
            f"order = {order}: the stable part has only "
            f"{int(np.sum(s > s[0] * 1e-14))} numerically nonzero Hankel singular values; "
            "choose a smaller order"
        )
    s_half = 1.0 / np.sqrt(s[:order])
    T = Lc @ Vt[:order].T * s_half  # right projection
    Ti = (s_half[:, None] * U[:, :order].T) @ Lo.T  # left projection, Ti @ T = I
    return control.ss(Ti @ A @ T, Ti @ B, C @ T, st.D, dt)


def balanced_truncation(sys: control.StateSpace, order: int) -> control.StateSpace:
    """Reduce a discrete-time system to ``order`` states, keeping every unstable pole exactly.

    The stable part is reduced by balanced truncation to ``order - n_unstable`` states; for it the
    classical bound ``||G_s - G_s,r||_inf <= 2 * sum(discarded Hankel singular values)`` holds, and
    since the unstable part is kept as is, the same bound holds for the whole system. The states of
    the result are ordered unstable first, then the balanced stable states.
    """
    dt = _require_discrete(sys)
    if not isinstance(order, (int, np.integer)) or isinstance(order, bool) or order < 0:
        raise ReductionError(f"order = {order!r}: must be a non-negative integer")
    split = split_stable_unstable(sys)
    nu = split.unstable.nstates
    if order < nu:
        raise ReductionError(
            f"order = {order}: the system has {nu} unstable poles, which are kept intact, "
            f"so the order must be at least {nu}"
        )
    if order > sys.nstates:
        raise ReductionError(f"order = {order}: must be at most the system order {sys.nstates}")
    st_r = _balanced_truncation_stable(split.stable, order - nu)
    un = split.unstable
    A = sla.block_diag(un.A, st_r.A) if order > 0 else np.zeros((0, 0))
    B = np.vstack([un.B, st_r.B])
    C = np.hstack([un.C, st_r.C])
    return control.ss(A, B, C, st_r.D, dt)


def truncation_error_bound(sys: control.StateSpace, order: int) -> float:
    """Twice the sum of the stable Hankel singular values that ``balanced_truncation`` discards."""
    hsv = hankel_singular_values(sys)
    if order < np.sum(np.isinf(hsv)):
        raise ReductionError(f"order = {order}: below the number of unstable poles")
    return float(2.0 * np.sum(hsv[order:]))
