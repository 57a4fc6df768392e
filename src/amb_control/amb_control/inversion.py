"""The inversion filter F of the plug-in add-ons (sec. 3.1.1) and the small-gain norms that judge
it (eq. 3.2, 3.11).

The add-on sees the tracking error ``e = r - y`` and adds a correction ``c`` to the reference of the
LQGi loop, whose reference-to-output map is ``G(z)`` of eq. 2.34 (fig. 3.1). Every internal model of
ch. 3 runs as ``v = X(z) (e + z^-m v)``, ``c = F(z) v`` (``amb_control.internal_model``), so with
``r = 0`` the loop's characteristic equation is ``det(I - X (z^-m I - G F)) = 0`` and by the
small-gain theorem ``sup |X0| sigma_max(z^-m I - G F) < 1`` (``X = z^-d X0``, ``|z^-d| = 1``) is
sufficient for stability: eq. 3.2 with ``|X0| = |q|``, eq. 3.11 with ``|X0| = |L|``. The product is
``G F`` (F acts first: it shapes the reference that G then tracks); eq. 3.2 prints ``F G``, which
has the same determinant but not the same norm for a MIMO G.

F solves the model-matching problem of eq. 3.5 on the generalized plant of fig. 3.3 by gamma
iteration (bisection on discrete-time H-infinity syntheses, SLICOT SB10DD through slycot, each
result checked by computing the closed loop's actual norm), and the preview m grows until eq. 3.2
holds. The same F serves every internal model (eq. 3.13).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from amb_control.errors import DesignError, DesignParamsFieldError
from amb_driver.framework import records

if TYPE_CHECKING:  # the design functions import it: the add-on node running a loaded design needs none
    import control

N_AXES = 4

Progress = Callable[[str], None]


def _quiet(_: str) -> None:
    pass


def zero_phase_lowpass(q_order: int) -> np.ndarray:
    """Taps of ``q(z) = (0.25 z + 0.5 + 0.25 z^-1)^Nq`` (eq. 3.3), centre tap at index Nq."""
    taps = np.array([1.0])
    for _ in range(q_order):
        taps = np.convolve(taps, [0.25, 0.5, 0.25])
    return taps


def fir_state_space(taps, Ts: float, n_ch: int = 1) -> control.StateSpace:
    """The causal FIR ``sum_j taps[j] z^-j`` as a state space, the same on ``n_ch`` channels."""
    import control

    taps = np.asarray(taps, float)
    n = len(taps) - 1
    if n == 0:
        return control.ss([], [], [], taps[0] * np.eye(n_ch), Ts)
    A = np.eye(n, k=-1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    siso = control.ss(A, B, taps[None, 1:], [[taps[0]]], Ts)
    return siso if n_ch == 1 else control.append(*[siso] * n_ch)


def delay_state_space(samples: int, Ts: float, n_ch: int = 1) -> control.StateSpace:
    """``z^-samples`` on ``n_ch`` channels."""
    return fir_state_space(np.r_[np.zeros(samples), 1.0], Ts, n_ch)


def diagonal(siso: control.StateSpace, n_ch: int = N_AXES) -> control.StateSpace:
    """The SISO ``siso`` on each of ``n_ch`` channels alike (block diagonal)."""
    import control

    return control.append(*[siso] * n_ch)


def hinf_norm(sys: control.StateSpace) -> float:
    """H-infinity norm of a stable system (SLICOT AB13DD through ``control.linfnorm``); inf if unstable.

    ``control.norm`` returns inf for any pole within 1e-5 of the unit circle, which the lightly damped
    housing mode of the closed loop (|z| = 0.9996) comes close to; AB13DD itself handles it. A
    discrete-time system is handed to AB13DD as its bilinear (Cayley) image in continuous time, which
    has the same norm and which AB13DD computes an order of magnitude faster
    (``benchmarks/controller_step.py`` times the two side by side on the add-on's model matching).
    """
    import control

    if not sys.nstates:
        return float(np.max(np.linalg.svd(np.asarray(sys.D, float), compute_uv=False), initial=0.0))
    A = np.asarray(sys.A, float)
    poles = np.linalg.eigvals(A)
    if np.max(np.abs(poles)) >= 1.0:
        return math.inf
    if sys.isdtime() and np.min(np.abs(poles + 1.0)) > 1e-6:
        sys = _cayley_continuous(A, np.asarray(sys.B, float), np.asarray(sys.C, float), np.asarray(sys.D, float))
    return float(control.linfnorm(sys, tol=1e-8)[0])


def _cayley_continuous(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> control.StateSpace:
    """The continuous-time system whose response on the imaginary axis is the discrete one's on the
    unit circle: z = (1 + s) / (1 - s), A_c = (A + I)^-1 (A - I), B_c = sqrt 2 (A + I)^-1 B,
    C_c = sqrt 2 C (A + I)^-1, D_c = D - C (A + I)^-1 B (= the response at z = -1). Stable discrete
    poles map to stable continuous ones, and the H-infinity norm is the same."""
    import control

    n = A.shape[0]
    ApI = A + np.eye(n)
    X = np.linalg.solve(ApI, np.hstack([A - np.eye(n), B]))
    Ac, XB = X[:, :n], X[:, n:]
    Cc = math.sqrt(2.0) * np.linalg.solve(ApI.T, C.T).T
    return control.ss(Ac, math.sqrt(2.0) * XB, Cc, D - C @ XB)



# --------------------------------------------------------------------------------------------
# the inversion filter (sec. 3.1.1)


@dataclass(frozen=True, kw_only=True)
class InversionSettings(records.CheckedRecord):
    """Tuning of the inversion filter F of eq. 3.5.

    Attributes:
        preview: the first preview m tried (samples).
        max_preview: the largest m tried before the design gives up.
        preview_step: the increment of m between tries.
        alpha: the scalar input weight of eq. 3.5 on the correction (m per m of reference): smaller
            inverts G over a wider band (more performance, less robustness, figs. 3.4-3.6). G of the
            LQGi passes the reference only through its integrators and falls to ~1e-3 at 400 Hz, so
            useful values are small.
        q_order: N_q of eq. 3.3 (5: cut-off about 800 Hz at 10 kHz).
        target_norm: the largest acceptable left side of eq. 3.2 (below 1; less leaves a margin
            for the model error).
        regularization: added to q's centre tap in the synthesis only: q is zero at the Nyquist
            frequency, which the H-infinity solver cannot take (its measurement must have full rank
            on the unit circle); since q >= 0 the regularized norm bounds the true one from above.
        gamma_tolerance: relative width at which the gamma bisection stops.
    """

    record_error = DesignParamsFieldError

    preview: int = records.number(1, 200, unit="samples", default=10)
    max_preview: int = records.number(1, 400, unit="samples", default=30)
    preview_step: int = records.number(1, 100, unit="samples", default=2)
    alpha: float = records.number(1e-9, 1e3, default=1e-4)
    q_order: int = records.number(0, 50, default=5)
    target_norm: float = records.number(1e-3, 1.0, default=0.95)
    regularization: float = records.number(1e-9, 0.1, default=1e-3)
    gamma_tolerance: float = records.number(1e-4, 0.5, default=0.01)

    def _check(self) -> None:
        if self.max_preview < self.preview:
            raise DesignParamsFieldError("max_preview", f"{self.max_preview!r} is below preview = {self.preview}: "
                                         "the largest preview tried cannot be below the first")

    @classmethod
    def from_mapping(cls, data: dict | None) -> "InversionSettings":
        """From a parsed YAML mapping (``records.from_mapping``); missing keys take the defaults,
        unknown keys and values outside their ranges are refused, naming the field."""
        return records.from_mapping(cls, data)

    def to_mapping(self) -> dict[str, Any]:
        return records.to_mapping(self)


@dataclass(frozen=True)
class InversionFilter:
    """F(z) of eq. 3.5 with the preview it was designed for and the figures it reached.

    ``gamma`` is the achieved H-infinity norm of ``[e; alpha u]`` (eq. 3.5, regularized weight);
    ``stability_norm`` the left side of eq. 3.2 with the true q; ``history`` the ``(m, gamma,
    stability_norm)`` of every preview tried.
    """

    F: control.StateSpace
    preview: int
    settings: InversionSettings
    gamma: float
    stability_norm: float
    history: tuple[tuple[int, float, float], ...] = ()


def butterworth_weight(cutoff_hz, btype: str, Ts: float) -> control.StateSpace:
    """A second-order digital Butterworth filter (``btype`` lowpass, highpass or bandpass, the
    latter with a (low, high) cutoff) as a SISO state space: the weights of eq. 6.5 and 7.27."""
    import control
    import scipy.signal

    return control.ss(*scipy.signal.zpk2ss(*scipy.signal.butter(2, cutoff_hz, btype=btype, fs=1.0 / Ts,
                                                                output="zpk")), Ts)


def rolloff_weight(alpha: float, rolloff_hz: float, rolloff_gain: float, Ts: float) -> control.StateSpace:
    """The weight on F of eq. 6.5 and 7.27: ``alpha`` plus, when ``rolloff_gain`` > 0, that gain
    times a second-order high-pass from ``rolloff_hz``, so that F rolls off where the model is
    not known instead of inverting G to Nyquist."""
    import control

    Wu = control.ss([], [], [], [[alpha]], Ts)
    if rolloff_gain > 0:
        Wu = control.parallel(Wu, rolloff_gain * butterworth_weight(rolloff_hz, "highpass", Ts))
    return Wu


def model_matching_plant(G: control.StateSpace, preview: int, alpha: float,
                         weight, floor: float = 0.0) -> control.StateSpace:
    """The generalized plant of fig. 3.3: inputs ``[w; u]``, outputs ``[e; alpha u; y]``.

    ``y = W w`` is what F sees, ``u = F y`` its output, ``e = z^-m W w - G u``; so the closed loop
    from w is ``[(z^-m I - G F) W; alpha F W]``, eq. 3.5 with the causal weight ``W = z^-Nq q``
    (``|W| = |q|``; ``weight`` its taps) or, for the band-limited inversion of eq. 6.5, a band-pass
    (``weight`` a SISO state space). ``floor > 0`` adds an unweighted input ``w_2`` to what F sees,
    ``y = W w + floor w_2``, which also penalizes ``floor [G F; alpha F]`` at every frequency: F
    tends to 0 where W is small (eq. 6.5's "F ~ 0 else")."""
    import control

    Ts = G.dt
    p = G.noutputs
    Wq = (diagonal(weight, p) if isinstance(weight, control.StateSpace) else fir_state_space(weight, Ts, p))
    Dl = delay_state_space(preview, Ts, p)
    Aq, Bq, Cq, Dq = (np.asarray(x, float) for x in (Wq.A, Wq.B, Wq.C, Wq.D))
    Ad, Bd, Cd, Dd = (np.asarray(x, float) for x in (Dl.A, Dl.B, Dl.C, Dl.D))
    Ag, Bg, Cg = (np.asarray(x, float) for x in (G.A, G.B, G.C))
    nq, nd, ng = Aq.shape[0], Ad.shape[0], Ag.shape[0]
    Z = np.zeros
    A = np.block([[Aq, Z((nq, nd)), Z((nq, ng))],
                  [Bd @ Cq, Ad, Z((nd, ng))],
                  [Z((ng, nq)), Z((ng, nd)), Ag]])
    B = np.block([[Bq, Z((nq, p))], [Bd @ Dq, Z((nd, p))], [Z((ng, p)), Bg]])
    C = np.block([[Dd @ Cq, Cd, -Cg], [Z((p, nq + nd + ng))], [Cq, Z((p, nd + ng))]])
    a0 = 0.0 if isinstance(alpha, control.StateSpace) else alpha
    D = np.block([[Dd @ Dq, Z((p, p))], [Z((p, p)), a0 * np.eye(p)], [Dq, Z((p, p))]])
    if isinstance(alpha, control.StateSpace):  # a frequency-dependent weight W_u on u: [e; W_u u; y]
        Wu = diagonal(alpha, p)
        Au, Bu, Cu, Du = (np.asarray(x, float) for x in (Wu.A, Wu.B, Wu.C, Wu.D))
        nu, n0 = Au.shape[0], A.shape[0]
        A = np.block([[A, Z((n0, nu))], [Z((nu, n0)), Au]])
        B = np.vstack([B, np.hstack([Z((nu, p)), Bu])])
        C = np.hstack([C, np.vstack([Z((p, nu)), Cu, Z((p, nu))])])
        D[p:2 * p, p:] = Du
    if floor > 0.0:  # w_2 enters y only, just before u
        B = np.hstack([B[:, :p], Z((B.shape[0], p)), B[:, p:]])
        D = np.hstack([D[:, :p], np.vstack([Z((2 * p, p)), floor * np.eye(p)]), D[:, p:]])
    return control.ss(A, B, C, D, Ts)


def hinf_model_matching(P: control.StateSpace, n_ch: int, tolerance: float = 0.01,
                        progress: Progress = _quiet) -> tuple[control.StateSpace, float]:
    """Gamma iteration on the model-matching plant: ``(F, achieved norm)``.

    Each step asks SB10DD for a suboptimal controller at gamma and accepts it only if F is stable
    (with ``P22 = 0`` the closed loop is stable iff F is) and the closed loop's H-infinity norm,
    computed independently, is at most gamma: SB10DD can return a controller at a gamma it does
    not reach.
    """
    import control
    from slycot import sb10dd

    A, B, C, D = (np.asarray(x, float) for x in (P.A, P.B, P.C, P.D))
    n, m_in, p_out = A.shape[0], B.shape[1], C.shape[0]
    lo, hi = 0.0, None
    best: tuple[control.StateSpace, float] | None = None
    gamma = 2.0
    for _ in range(40):
        ok = False
        try:
            out = sb10dd(n, m_in, p_out, n_ch, n_ch, gamma, A, B, C, D)
            Ak, Bk, Ck, Dk = out[1:5]
            if np.max(np.abs(np.linalg.eigvals(Ak))) < 1.0:
                F = control.ss(Ak, Bk, Ck, Dk, P.dt)
                achieved = hinf_norm(P.lft(F, n_ch, n_ch))
                ok = achieved <= gamma * (1 + 1e-6)
        except (ArithmeticError, ValueError, np.linalg.LinAlgError):
            ok = False
        if ok:
            best = (F, achieved)
            hi = min(gamma, achieved)
            progress(f"    gamma {gamma:.4f}: feasible, achieved {achieved:.4f}")
        else:
            lo = gamma
            progress(f"    gamma {gamma:.4f}: infeasible")
        if hi is None:
            gamma *= 2.0
            if gamma > 1e6:
                break
            continue
        if hi - lo <= tolerance * hi:
            break
        gamma = 0.5 * (lo + hi)
    if best is None:
        raise DesignError("the H-infinity model-matching problem of eq. 3.5 has no stabilizing "
                          "solution (SB10DD found none up to gamma = 1e6)")
    return best


def stability_system(G: control.StateSpace, F: control.StateSpace, preview: int,
                     weight: control.StateSpace) -> control.StateSpace:
    """``W (z^-m I - G F)`` with a SISO weight W on every axis: the system of eq. 3.2 (W = q) and 3.11 (W = L)."""
    import control

    Ts = G.dt
    p = G.noutputs
    E = control.parallel(delay_state_space(preview, Ts, p), -control.series(F, G))
    return control.series(E, diagonal(weight, p))


def stability_norm(G: control.StateSpace, F: control.StateSpace, preview: int,
                   weight: control.StateSpace) -> float:
    """``|| W (z^-m I - G F) ||_inf``: the small-gain norm of eq. 3.2 (W = q), eq. 3.11 (W = L)."""
    return hinf_norm(stability_system(G, F, preview, weight))


def design_inversion(G: control.StateSpace, settings: InversionSettings | None = None,
                     progress: Progress = _quiet) -> InversionFilter:
    """F for the closed loop G (eq. 2.34): the smallest preview m that meets eq. 3.2 within
    ``settings.target_norm``."""
    settings = InversionSettings() if settings is None else settings
    if G.dt in (None, True, 0):
        raise DesignError("G must be discrete-time")
    if np.max(np.abs(G.poles())) >= 1.0:
        raise DesignError("G (eq. 2.34) must be stable: design the add-on on a stabilized loop")
    taps = zero_phase_lowpass(settings.q_order)
    reg = taps.copy()
    reg[settings.q_order] += settings.regularization
    q_ss = fir_state_space(taps, G.dt)
    history = []
    best = None
    for m in range(settings.preview, settings.max_preview + 1, settings.preview_step):
        progress(f"  preview m = {m}: H-infinity model matching (eq. 3.5), alpha = {settings.alpha:g}")
        P = model_matching_plant(G, m, settings.alpha, reg)
        F, gamma = hinf_model_matching(P, G.noutputs, settings.gamma_tolerance, progress)
        norm = stability_norm(G, F, m, q_ss)
        history.append((m, gamma, norm))
        progress(f"  preview m = {m}: gamma {gamma:.4f}, eq. 3.2 norm {norm:.4f} "
                 f"(target < {settings.target_norm:g})")
        if best is None or norm < best[2]:
            best = (F, m, norm, gamma)
        if norm < settings.target_norm:
            return InversionFilter(F, m, settings, gamma, norm, tuple(history))
    raise DesignError(
        f"eq. 3.2 not met up to preview m = {settings.max_preview}: the best norm was "
        f"{best[2]:.4f} at m = {best[1]} (target < {settings.target_norm:g}); raise alpha or "
        "max_preview, or lower q's bandwidth (larger q_order)")

