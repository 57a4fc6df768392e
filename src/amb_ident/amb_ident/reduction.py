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

The identification pipeline reduces with an output weight (``weighted_balanced_truncation``,
Enns): plain truncation ranks states by Hankel singular values dominated by the response near
Nyquist and at low frequency, while the multiplicative error of eq. 2.13 asks for relative accuracy
up to 1 kHz. Spurious unstable poles of a high-order model are reflected into the unit circle
first (``reflect_spurious_unstable``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import control
import numpy as np
import scipy.linalg as sla
import scipy.signal

from amb_ident.errors import IdentificationError, ReductionError

if TYPE_CHECKING:
    from amb_ident.identification_settings import IdentificationSettings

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


def reduction_weight(settings: IdentificationSettings, Ts: float) -> control.StateSpace:
    """The scalar output weight ``w(z)`` of the frequency-weighted truncation (SISO, stable).

    A Butterworth low-pass of ``weight_lowpass_order`` at ``weight_lowpass_hz`` times the lead
    ``(1 + s/w_z) / (1 + s/w_p)`` with ``weight_rise_hz = [f_z, f_p]`` (bilinear transform).
    """
    b, a = scipy.signal.butter(settings.weight_lowpass_order, settings.weight_lowpass_hz, fs=1.0 / Ts)
    lowpass = control.ss(control.tf(b, a, Ts))
    wz, wp = (2 * np.pi * f for f in settings.weight_rise_hz)
    lead = control.c2d(control.ss(control.tf([1 / wz, 1], [1 / wp, 1])), Ts, method="tustin")
    return control.ss(lowpass * lead)


def _psd_factor(W: np.ndarray) -> np.ndarray:
    """A square F with F F^T = W for a symmetric positive semidefinite Gramian W."""
    vals, vecs = np.linalg.eigh((W + W.T) / 2.0)
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


def weighted_balanced_truncation(sys: control.StateSpace, order: int, weight: control.StateSpace
                                 ) -> tuple[control.StateSpace, np.ndarray]:
    """Frequency-weighted balanced truncation (Enns, output weight ``weight * I``), unstable part kept.

    The system is split into stable and unstable parts (``amb_ident.reduction``); the stable part
    is balanced with its controllability Gramian and the observability Gramian of ``W G_s`` (the
    block of the cascade's Gramian belonging to G's states) and truncated; the unstable part is put
    back untouched. With the weight on one side only, the controllability Gramian still solves the
    Lyapunov equation of the truncated system, so the reduced stable part stays stable. Returns the
    reduced system (unstable states first) and the weighted Hankel singular values of the stable
    part.
    """
    split = split_stable_unstable(sys)
    st, un = split.stable, split.unstable
    nu = un.nstates
    if order < nu:
        raise IdentificationError(f"reduced_order = {order}: the model has {nu} unstable poles, which "
                                  f"are kept, so the order must be at least {nu}")
    if order > sys.nstates:
        raise IdentificationError(f"reduced_order = {order}: must be at most the model's order {sys.nstates}")
    A, B, C, D = (np.asarray(m, dtype=float) for m in (st.A, st.B, st.C, st.D))
    p = C.shape[0]
    W = control.append(*([weight] * p)) if p > 1 else weight
    Aw, Bw, Cw, Dw = (np.asarray(m, dtype=float) for m in (W.A, W.B, W.C, W.D))
    n, nw = A.shape[0], Aw.shape[0]
    Ac = np.block([[A, np.zeros((n, nw))], [Bw @ C, Aw]])
    Cc = np.hstack([Dw @ C, Cw])
    Q = sla.solve_discrete_lyapunov(Ac.T, Cc.T @ Cc)[:n, :n]
    P = sla.solve_discrete_lyapunov(A, B @ B.T)
    Lc, Lo = _psd_factor(P), _psd_factor(Q)
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    k = min(order - nu, n)
    if k > 0 and s[k - 1] <= s[0] * 1e-14:
        raise IdentificationError(f"reduced_order = {order}: the stable part has only "
                                  f"{int(np.sum(s > s[0] * 1e-14))} numerically nonzero weighted Hankel "
                                  "singular values; choose a smaller order")
    sh = 1.0 / np.sqrt(s[:k])
    T = Lc @ Vt[:k].T * sh
    Ti = (sh[:, None] * U[:, :k].T) @ Lo.T
    Ar = sla.block_diag(np.asarray(un.A, float), Ti @ A @ T) if order > 0 else np.zeros((0, 0))
    Br = np.vstack([np.asarray(un.B, float), Ti @ B])
    Cr = np.hstack([np.asarray(un.C, float), C @ T])
    return control.ss(Ar, Br, Cr, D, sys.dt), s


def reflect_spurious_unstable(sys: control.StateSpace, limit_hz: float, min_rate: float
                              ) -> tuple[control.StateSpace, np.ndarray]:
    """Reflect the spurious unstable poles into the unit circle; returns the system and them.

    An unstable pole is spurious when its natural frequency exceeds ``limit_hz`` (the ARX
    polynomial is poorly determined where the data carry little information) or its growth rate
    ``ln|z| / Ts`` is below ``min_rate`` 1/s (a nearly cancelled pole-zero pair that drifted across
    the unit circle); an AMB's own unstable poles are its negative-stiffness rates, hundreds of 1/s
    at a few tens of hertz. The unstable part of the stable/unstable split is split once more
    (ordered real Schur form, Sylvester decoupling) into the kept and the spurious poles; each
    spurious mode ``R/(z - p)`` becomes ``R/(|p| (z - 1/conj(p)))``, which has the same magnitude on
    the unit circle (the reflection of ``polystab``), and joins the stable part.
    """
    split = split_stable_unstable(sys)
    un = split.unstable
    if un.nstates == 0:
        return sys, np.zeros(0, dtype=complex)
    Ts = float(sys.dt)
    Au = np.asarray(un.A, float)

    def physical(re, im):
        s = np.log(complex(re, im)) / Ts
        return abs(s) <= 2 * np.pi * limit_hz and s.real >= min_rate

    z = np.linalg.eigvals(Au)
    bad = np.array([not physical(v.real, v.imag) for v in z])
    if not np.any(bad):
        return sys, np.zeros(0, dtype=complex)
    T, Z, nk = sla.schur(Au, output="real", sort=physical)
    Bz, Cz = Z.T @ np.asarray(un.B, float), np.asarray(un.C, float) @ Z
    if 0 < nk < Au.shape[0]:
        X = sla.solve_sylvester(T[:nk, :nk], -T[nk:, nk:], -T[:nk, nk:])
        Bk, Cs = Bz[:nk] - X @ Bz[nk:], Cz[:, nk:] + Cz[:, :nk] @ X
    else:
        Bk, Cs = Bz[:nk], Cz[:, nk:]
    As, Bs = T[nk:, nk:], Bz[nk:]
    lam, V = np.linalg.eig(As)
    Vi = np.linalg.inv(V)
    A_ref = np.real(V @ np.diag(lam / np.abs(lam) ** 2) @ Vi)  # eigenvalues 1/conj(p)
    B_ref = np.real(V @ np.diag(1.0 / np.abs(lam)) @ Vi) @ Bs
    st = split.stable
    A = sla.block_diag(T[:nk, :nk], A_ref, np.asarray(st.A, float))
    B = np.vstack([Bk, B_ref, np.asarray(st.B, float)])
    C = np.hstack([Cz[:, :nk], Cs, np.asarray(st.C, float)])
    return control.ss(A, B, C, np.asarray(st.D, float), Ts), z[bad]
