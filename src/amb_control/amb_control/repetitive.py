"""Plug-in repetitive control on the stabilized loop (ch. 3): the inversion filter, the internal
models, their stability and robustness analysis, and the runtime add-on.

Structure (fig. 3.1). The add-on sees the tracking error ``e = r - y`` and adds a correction ``c`` to
the reference of the LQGi loop, whose reference-to-output map is ``G(z)`` of eq. 2.34. Every variant
here is one loop::

    v = X(z) (e + z^-m v),      c = F(z) v

with a SISO ``X`` applied to each axis alike. Its transfer function ``D = X / (1 - z^-m X)`` is the
internal model with the preview ``z^m`` folded in (eq. 3.4, 3.7, 3.9, 3.17):

- classical (eq. 3.3-3.4): ``X = z^(-N+m) q(z)``, ``q`` the zero-phase low-pass of eq. 3.3, so
  ``D = z^(-N+m) q / (1 - z^-N q)``; infinite gain at the harmonics of fs/N inside q's pass band;
- peak filter (eq. 3.9-3.12): ``X = z^(-N+m) L(z)`` with ``L = (1 - A) / 2`` exactly 1 at the chosen
  harmonics and about 0 elsewhere;
- phase compensation (eq. 3.14, 3.17): ``X = z^-1 AP(z) L(z)``: no period delay, the all-pass ``AP``
  supplies the phase of ``z^(m+1)`` at the target frequencies, so they need not be harmonics (60 and
  180 Hz hum with spin harmonics). Eq. 3.17 prints ``1 - z^m AP L`` in the denominator; with AP
  carrying the advance, the causal form is ``1 - z^-m AP L``. The extra ``z^-1`` makes the add-on's
  output for sample k+1 depend on data up to k only (DESIGN.md, "One sample, k").

With ``r = 0`` the loop's characteristic equation is ``det(I - X (z^-m I - G F)) = 0``, so by the
small-gain theorem ``sup |X0| sigma_max(z^-m I - G F) < 1`` (``X = z^-d X0``, ``|z^-d| = 1``) is
sufficient for stability: eq. 3.2 with ``|X0| = |q|``, eq. 3.11 with ``|X0| = |L|``. The product is
``G F`` (F acts first: it shapes the reference that G then tracks); eq. 3.2 prints ``F G``, which
has the same determinant but not the same norm for a MIMO G.

The inversion filter F (sec. 3.1.1) solves the model-matching problem of eq. 3.5 on the generalized
plant of fig. 3.3 by gamma iteration (bisection on discrete-time H-infinity syntheses, SLICOT SB10DD
through slycot, each result checked by computing the closed loop's actual norm), and the preview m
grows until eq. 3.2 holds. The same F serves all three internal models (eq. 3.13).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from amb_control.analysis import controller_from_2dof
from amb_control.controller_file import ControllerFile
from amb_control.errors import DesignError, DesignParamsError
from amb_driver.framework.config_file import fields_mapping
from amb_control.lqgi import reference_closed_loop

if TYPE_CHECKING:  # the design functions import it: the add-on node running a loaded design needs none
    import control

MODES = ("repetitive", "peak", "phase_comp")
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


def _diagonal(siso: control.StateSpace, n_ch: int = N_AXES) -> control.StateSpace:
    import control

    return control.append(*[siso] * n_ch)


def hinf_norm(sys: control.StateSpace) -> float:
    """H-infinity norm of a stable system (SLICOT AB13DD through ``control.linfnorm``); inf if unstable.

    ``control.norm`` returns inf for any pole within 1e-5 of the unit circle, which the lightly damped
    housing mode of the closed loop (|z| = 0.9996) comes close to; AB13DD itself handles it. A
    discrete-time system is handed to AB13DD as its bilinear (Cayley) image in continuous time, which
    has the same norm and which AB13DD computes an order of magnitude faster (0.7 s against 9.8 s for
    the 256 states of the add-on's model matching, to 1e-10 of each other).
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


def _freq_response(sys: control.StateSpace, freqs_hz) -> np.ndarray:
    """``sys(e^{j 2 pi f Ts})`` as ``(nf, p, m)``."""
    from amb_ident.error_bound import frequency_response
    return frequency_response(sys, freqs_hz)


# --------------------------------------------------------------------------------------------
# the inversion filter (sec. 3.1.1)


def _check_setting(name: str, value: Any, lo: float, hi: float, integer: bool = False) -> None:
    kind = "an integer" if integer else "a number"
    ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
          and (not integer or float(value).is_integer()) and math.isfinite(value) and lo <= value <= hi)
    if not ok:
        raise DesignParamsError(f"{name} = {value!r}: must be {kind} in [{lo:g}, {hi:g}]")


@dataclass(frozen=True)
class InversionSettings:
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

    preview: int = 10
    max_preview: int = 30
    preview_step: int = 2
    alpha: float = 1e-4
    q_order: int = 5
    target_norm: float = 0.95
    regularization: float = 1e-3
    gamma_tolerance: float = 0.01

    def __post_init__(self) -> None:
        _check_setting("preview", self.preview, 1, 200, integer=True)
        _check_setting("max_preview", self.max_preview, self.preview, 400, integer=True)
        _check_setting("preview_step", self.preview_step, 1, 100, integer=True)
        _check_setting("alpha", self.alpha, 1e-9, 1e3)
        _check_setting("q_order", self.q_order, 0, 50, integer=True)
        _check_setting("target_norm", self.target_norm, 1e-3, 1.0)
        _check_setting("regularization", self.regularization, 1e-9, 0.1)
        _check_setting("gamma_tolerance", self.gamma_tolerance, 1e-4, 0.5)

    @classmethod
    def from_mapping(cls, data: dict | None) -> "InversionSettings":
        """From a parsed YAML mapping; missing keys take the defaults, unknown keys are refused."""
        return cls(**fields_mapping(data, cls, "inversion setting", DesignParamsError))

    def to_mapping(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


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


def model_matching_plant(G: control.StateSpace, preview: int, alpha: float,
                         weight_taps) -> control.StateSpace:
    """The generalized plant of fig. 3.3: inputs ``[w; u]``, outputs ``[e; alpha u; y]``.

    ``y = W w`` is what F sees, ``u = F y`` its output, ``e = z^-m W w - G u``; so the closed loop
    from w is ``[(z^-m I - G F) W; alpha F W]``, eq. 3.5 with the causal weight ``W = z^-Nq q``
    (``|W| = |q|``).
    """
    import control

    Ts = G.dt
    p = G.noutputs
    Wq = fir_state_space(weight_taps, Ts, p)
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
    D = np.block([[Dd @ Dq, Z((p, p))], [Z((p, p)), alpha * np.eye(p)], [Dq, Z((p, p))]])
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
    return control.series(E, _diagonal(weight, p))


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


# --------------------------------------------------------------------------------------------
# internal models


@dataclass(frozen=True)
class InternalModel:
    """``v = X (e + z^-m v)`` with ``X = z^-delay X0``, X0 SISO on every axis (module docstring).

    ``parameters`` is the JSON description a design file keeps (period, q order, peaks, ...).
    """

    kind: str
    preview: int
    delay: int
    x0: control.StateSpace
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def Ts(self) -> float:
        return float(self.x0.dt)

    def weight(self) -> control.StateSpace:
        """The SISO weight of the small-gain condition: ``|X0|`` is ``|q|`` or ``|L|``."""
        return self.x0

    def response(self, freqs_hz) -> np.ndarray:
        """``D(e^{jw}) = X / (1 - z^-m X)`` (complex, per frequency)."""
        f = np.asarray(freqs_hz, float)
        z = np.exp(2j * math.pi * f * self.Ts)
        x = _freq_response(self.x0, f)[:, 0, 0] * z ** (-self.delay)
        return x / (1.0 - z ** (-self.preview) * x)

    def state_space(self, n_ch: int = N_AXES) -> control.StateSpace:
        """D as a diagonal ``n_ch x n_ch`` state space (for closed-loop stability checks)."""
        import control

        X = control.series(delay_state_space(self.delay, self.Ts), self.x0)
        D = control.feedback(X, delay_state_space(self.preview, self.Ts), sign=+1)
        return _diagonal(D, n_ch)


def _check_period(period: int, preview: int, extra: int, what: str) -> None:
    if not isinstance(period, int) or isinstance(period, bool) or period - preview - extra < 1:
        raise DesignError(f"{what}: the period N = {period!r} samples must exceed the preview m = {preview} "
                          f"plus {extra} (the add-on's output for k+1 may use data up to k only)")


def classical_internal_model(period_samples: int, preview: int, q_order: int, Ts: float) -> InternalModel:
    """Eq. 3.4 with the preview: ``X = z^(-N+m) q = z^-(N-m-Nq) [z^-Nq q]``."""
    _check_period(period_samples, preview, q_order, "repetitive")
    x0 = fir_state_space(zero_phase_lowpass(q_order), Ts)
    return InternalModel("repetitive", preview, period_samples - preview - q_order, x0,
                         {"period_samples": period_samples, "base_hz": 1.0 / (period_samples * Ts),
                          "q_order": q_order})


def peak_internal_model(period_samples: int, preview: int, peaks_hz, bandwidth_hz: float,
                        Ts: float) -> InternalModel:
    """Eq. 3.9 with the preview: ``X = z^(-N+m) L``; the peaks must be harmonics of fs/N."""
    from amb_control.allpass import design_peak_filter

    _check_period(period_samples, preview, 0, "peak")
    base = 1.0 / (period_samples * Ts)
    peaks = [float(p) for p in peaks_hz]
    off = [p for p in peaks if abs(p / base - round(p / base)) > 1e-9 or round(p / base) < 1]
    if off:
        raise DesignError(f"peak: {off} Hz are not harmonics of the base frequency {base:g} Hz "
                          f"(fs / N, N = {period_samples}); use phase_comp for other frequencies")
    L = design_peak_filter(peaks, bandwidth_hz, 1.0 / Ts)
    return InternalModel("peak", preview, period_samples - preview, L.state_space(),
                         {"period_samples": period_samples, "base_hz": base, "peaks_hz": peaks,
                          "bandwidth_hz": float(bandwidth_hz)})


def phase_comp_internal_model(preview: int, targets_hz, bandwidth_hz: float, Ts: float) -> InternalModel:
    """Eq. 3.17 in causal form: ``X = z^-1 AP L`` with AP the phase of ``z^(m+1)`` at the targets."""
    import control

    from amb_control.allpass import design_peak_filter, design_phase_compensator

    targets = [float(f) for f in targets_hz]
    L = design_peak_filter(targets, bandwidth_hz, 1.0 / Ts)
    AP = design_phase_compensator(targets, preview + 1, 1.0 / Ts)
    x0 = control.series(L.state_space(), AP.state_space())
    return InternalModel("phase_comp", preview, 1, x0,
                         {"targets_hz": targets, "bandwidth_hz": float(bandwidth_hz)})


# --------------------------------------------------------------------------------------------
# analysis (sec. 3.1.2, 3.2.1, 3.3.1)


def lqgi_closed_loop(cf: ControllerFile) -> control.StateSpace:
    """G(z) of eq. 2.34 for a controller file."""
    return reference_closed_loop(cf.plant, cf.weighting, cf.K)


def addon_feedback_controller(cf: ControllerFile, F: control.StateSpace,
                              model: InternalModel) -> control.StateSpace:
    """``K_rep`` of eq. 3.7 with ``u = -K_rep y`` at ``r = 0``: the LQGi with ``c = F D (-y)`` added
    to its reference (the two share the LQGi's states, so this is one interconnection)."""
    import control

    p = cf.plant.noutputs
    ctrl = control.ss(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts)
    FD = control.series(model.state_space(p), F)                       # y -> F D y
    eye = control.ss([], [], [], np.eye(p), cf.Ts)
    # inputs of the 2-DOF controller: [y; r - y] with r = c = -F D y
    pre = control.ss([], [], [], np.vstack([np.eye(p), -np.eye(p)]), cf.Ts)
    lower = control.ss([], [], [], np.vstack([np.zeros((p, p)), -np.eye(p)]), cf.Ts)
    to_inputs = control.parallel(control.series(eye, pre), control.series(FD, lower))
    return -control.series(to_inputs, ctrl)


def addon_controller_response(cf: ControllerFile, F: control.StateSpace, model: InternalModel,
                              freqs_hz) -> np.ndarray:
    """``K_rep(e^{jw}) = K_lq + C_1 F D`` (eq. 3.7), ``(nf, m, p)``; C_1 is the LQGi's reference path."""
    import control

    p = cf.plant.noutputs
    ctrl = control.ss(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts)
    K_lq = _freq_response(controller_from_2dof(ctrl), freqs_hz)
    C1 = _freq_response(control.ss(cf.Ac, np.asarray(cf.Bc)[:, p:], cf.Cc, np.asarray(cf.Dc)[:, p:], cf.Ts),
                        freqs_hz)
    Fr = _freq_response(F, freqs_hz)
    d = model.response(freqs_hz)
    return K_lq + (C1 @ Fr) * d[:, None, None]


def loop_responses(P: np.ndarray, K: np.ndarray, W_r: np.ndarray | None):
    """``S = (I + P K)^-1`` (eq. 3.6) and ``T = -K (I + P K)^-1 P W_r`` (eq. 3.8) from responses."""
    eye = np.eye(P.shape[1])
    S = np.linalg.inv(eye + P @ K)
    T = -K @ S @ P
    if W_r is not None:
        T = T @ W_r
    return S, T


@dataclass
class AddonAnalysis:
    """Eq. 3.2/3.11 on the nominal model, and S, T of eq. 3.6-3.8 beside the LQGi alone."""

    kind: str
    stability_norm: float
    robust_peak: float
    lqgi_robust_peak: float
    freqs_hz: np.ndarray
    sensitivity: np.ndarray        # sigma_max(S_rep) per frequency
    robustness: np.ndarray         # sigma_max(T_rep)
    lqgi_sensitivity: np.ndarray
    lqgi_robustness: np.ndarray

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, "stability_norm": self.stability_norm, "robust_peak": self.robust_peak,
                "lqgi_robust_peak": self.lqgi_robust_peak, "robustly_stable": self.robust_peak < 1.0}


def analysis_grid(Ts: float, model: InternalModel | None = None) -> np.ndarray:
    """The loop-analysis grid plus points beside every internal-model peak (where S dips and T rises)."""
    from amb_control.analysis import default_frequency_grid
    grid = [default_frequency_grid(Ts)]
    nyq = 0.5 / Ts
    if model is not None:
        if "base_hz" in model.parameters:
            base = model.parameters["base_hz"]
            centres = base * np.arange(1, int(min(3000.0, nyq) / base))
        else:
            centres = np.asarray(model.parameters.get("targets_hz", []), float)
        for c in centres:
            grid.append(c + np.array([-3.0, -1.0, -0.3, 0.3, 1.0, 3.0]))
    g = np.unique(np.concatenate(grid))
    return g[(g > 0) & (g < nyq)]


def analyze_addon(cf: ControllerFile, inversion: InversionFilter, model: InternalModel,
                  freqs_hz=None) -> AddonAnalysis:
    """The figures of sec. 3.1.2 for one internal model, against the controller file's nominal model."""
    import control

    G = lqgi_closed_loop(cf)
    norm = stability_norm(G, inversion.F, model.preview, model.weight())
    f = analysis_grid(cf.Ts, model) if freqs_hz is None else np.asarray(freqs_hz, float)
    P = _freq_response(cf.plant, f)
    W = _freq_response(cf.error_bound, f) if cf.error_bound is not None else None
    ctrl = control.ss(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts)
    S0, T0 = loop_responses(P, _freq_response(controller_from_2dof(ctrl), f), W)
    S, T = loop_responses(P, addon_controller_response(cf, inversion.F, model, f), W)
    sv = lambda M: np.linalg.svd(M, compute_uv=False)[:, 0]  # noqa: E731
    t, t0 = sv(T), sv(T0)
    return AddonAnalysis(model.kind, norm, float(t.max()), float(t0.max()), f, sv(S), t, sv(S0), t0)


# --------------------------------------------------------------------------------------------
# the runtime add-on


class RepetitiveAddon:
    """Runs ``v = X (e + z^-m v)``, ``c = F v`` one sample per ``step()`` (module docstring).

    ``step(y_k, r_k)`` returns the correction for sample k+1, computed from data up to k. The state
    is a ring of the last m values of v, a delay line of d samples, X0's state per axis and F's
    state; each step is a few small matrix products.
    """

    def __init__(self, F: control.StateSpace, model: InternalModel) -> None:
        p = F.noutputs
        if F.ninputs != p:
            raise DesignError(f"F must be square, got {F.noutputs}x{F.ninputs}")
        self.kind = model.kind
        self.preview = m = model.preview
        self.delay = d = model.delay
        A0, B0, C0, D0 = (np.asarray(x, float) for x in (model.x0.A, model.x0.B, model.x0.C, model.x0.D))
        n0 = A0.shape[0]
        self._M0 = np.ascontiguousarray(np.block([[A0, B0], [C0, D0]]))  # [x0'; v] = M0 [x0; t]
        AF, BF, CF, DF = (np.asarray(x, float) for x in (F.A, F.B, F.C, F.D))
        nF = AF.shape[0]
        self._MF = np.ascontiguousarray(np.block([[AF, BF], [CF, DF]]))  # [xF'; c] = MF [xF; v]
        self._n0, self._nF, self._p = n0, nF, p
        self._v = np.zeros((m + 1, p))   # v_{k-m} .. v_k, ring indexed by k mod (m+1)
        self._s = np.zeros((d, p))       # s_{k-d+1} .. s_k, ring indexed by k mod d
        self._x0t = np.zeros((n0 + 1, p))  # [x0; t] per axis (columns)
        self._x0n = np.zeros((n0 + 1, p))
        self._xFv = np.zeros(nF + p)     # [xF; v]
        self._xFn = np.zeros(nF + p)
        self._e = np.zeros(p)
        self.k = 0

    def reset(self) -> None:
        for a in (self._v, self._s, self._x0t, self._x0n, self._xFv, self._xFn):
            a[:] = 0.0
        self.k = 0

    def step(self, y, r=None, out: np.ndarray | None = None) -> np.ndarray:
        """Take ``y_k`` and ``r_k`` (m); return ``c_{k+1}`` (m)."""
        k, m, d = self.k, self.preview, self.delay
        e = self._e
        if r is None:
            np.negative(y, out=e)
        else:
            np.subtract(r, y, out=e)
        ring = self._v
        s = self._s[k % d]
        np.add(e, ring[(k - m) % (m + 1)], out=s)        # s_k = e_k + v_{k-m}
        n0 = self._n0
        self._x0t[n0] = self._s[(k + 1) % d]             # t_{k+1} = s_{k+1-d}
        np.dot(self._M0, self._x0t, out=self._x0n)
        self._x0t[:n0] = self._x0n[:n0]
        v_next = self._x0n[n0]                           # v_{k+1}
        ring[(k + 1) % (m + 1)] = v_next
        nF = self._nF
        self._xFv[nF:] = v_next
        np.dot(self._MF, self._xFv, out=self._xFn)
        self._xFv[:nF] = self._xFn[:nF]
        self.k = k + 1
        c = self._xFn[nF:]
        if out is None:
            return c.copy()
        out[:] = c
        return out


class AddonHandover:
    """Switches add-ons without a bump (sec. 4.4: the add-on is disconnected, the LQGi stays).

    A correction that stops at once leaves the LQGi's integrators holding part of a
    millimetre-sized oscillating integral: on the rig, switching the repetitive add-on off at
    200 Hz this way gave a 66 um transient against the LQGi's steady 16 um. So the outgoing add-on
    keeps running and its correction fades out with a raised cosine over ``fade_samples`` (20 ms
    gave 16.7 um), while the incoming one starts from rest and adds its own. ``None`` is "off".
    """

    def __init__(self, active: "RepetitiveAddon | None" = None, fade_samples: int = 200) -> None:
        if fade_samples < 1:
            raise DesignError(f"fade_samples must be >= 1, got {fade_samples}")
        self.active = active
        self.fade_samples = fade_samples
        self._fading: list[list] = []   # [add-on, samples faded so far]
        self._c = None

    @property
    def fading(self) -> bool:
        return bool(self._fading)

    def switch(self, new: "RepetitiveAddon | None") -> None:
        """From the next step on, ``new`` runs (from rest) and the active one fades out."""
        if self.active is not None:
            self._fading.append([self.active, 0])
        self.active = new

    def step(self, y, r=None, out: np.ndarray | None = None) -> np.ndarray:
        """``c_{k+1}`` from y_k and r_k, like ``RepetitiveAddon.step``."""
        p = len(y)
        c = out if out is not None else np.zeros(p)
        if self.active is not None:
            self.active.step(y, r, out=c)
        else:
            c[:] = 0.0
        if self._fading:
            n = self.fade_samples
            buf = np.zeros(p) if self._c is None or len(self._c) != p else self._c
            self._c = buf
            for item in self._fading:
                item[1] += 1
                weight = 0.5 * (1.0 + math.cos(math.pi * min(item[1], n) / n))
                item[0].step(y, r, out=buf)
                c += weight * buf
            self._fading = [item for item in self._fading if item[1] < n]
        return c
