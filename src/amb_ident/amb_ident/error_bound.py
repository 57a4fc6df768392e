"""Multiplicative model error (eq. 2.13) and a fitted error bound W_r(z) (eq. 2.14).

The uncertain plant is modelled as ``P(z) = P_nom(z) (I + W_r(z) Delta(z))`` with a full 4x4
block ``Delta`` of norm below one (eq. 2.14). ``multiplicative_error`` measures the relative
error ``E = P_mod^{-1} (H - P_mod)`` of eq. 2.13 against a truth (the rig's linearization, or
frequency-response data) and returns its largest singular value per frequency;
``fit_error_bound`` turns such a curve, usually the maximum over several spin speeds, into a
stable low-order ``W_r(z) = w_r(z) I`` whose magnitude is at least the error at every frequency
of the grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
from scipy.optimize import least_squares

from amb_ident.errors import ErrorBoundError
from amb_ident.model_file import SystemMatrices

_CHUNK = 256  # frequencies per batched linear solve (bounds the memory of the batch)
FIT_BINS = 300  # log-frequency bins the W_r fit runs on


def frequency_response(sys, freqs_hz: np.ndarray) -> np.ndarray:
    """Complex frequency response of a discrete-time LTI system, shape ``(nf, outputs, inputs)``.

    Evaluates ``C (zI - A)^{-1} B + D`` at ``z = exp(j 2 pi f Ts)`` by batched linear solves,
    which stays accurate for lightly damped and defective (delay-chain) state matrices. ``sys`` is a
    ``control.StateSpace`` or ``TransferFunction``, or a ``model_file.SystemMatrices`` (a system
    loaded from a design file as plain matrices).
    """
    freqs = np.asarray(freqs_hz, dtype=float).ravel()
    if isinstance(sys, control.TransferFunction):
        sys = control.ss(sys)
    if not isinstance(sys, (control.StateSpace, SystemMatrices)):
        raise ErrorBoundError(f"expected a control.StateSpace or SystemMatrices, got {type(sys).__name__}")
    dt = sys.dt
    if dt is None or dt is True or dt == 0:
        raise ErrorBoundError(f"sys.dt = {dt!r}: a discrete-time system with a sample time is needed")
    A, B, C, D = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    z = np.exp(2j * np.pi * freqs * float(dt))
    out = np.empty((freqs.size, D.shape[0], D.shape[1]), dtype=complex)
    if n == 0:
        out[:] = D
        return out
    eye = np.eye(n)
    for start in range(0, freqs.size, _CHUNK):
        zc = z[start : start + _CHUNK]
        M = zc[:, None, None] * eye - A
        X = np.linalg.solve(M, np.broadcast_to(B, (zc.size,) + B.shape))
        out[start : start + _CHUNK] = C @ X + D
    return out


def _truth_response(truth, freqs_hz: np.ndarray) -> np.ndarray:
    if isinstance(truth, np.ndarray):
        H = np.asarray(truth, dtype=complex)
        if H.ndim != 3 or H.shape[0] != freqs_hz.size:
            raise ErrorBoundError(
                f"truth array has shape {H.shape}; expected (len(freqs_hz)={freqs_hz.size}, p, m)"
            )
        return H
    if isinstance(truth, control.FrequencyResponseData):
        omega = 2 * np.pi * freqs_hz
        if truth.omega.size != omega.size or not np.allclose(truth.omega, omega, rtol=1e-9):
            raise ErrorBoundError(
                "truth FRD frequencies differ from freqs_hz; evaluate the model on the FRD's own "
                "grid (freqs_hz = frd.omega / (2 pi))"
            )
        data = truth.frdata if hasattr(truth, "frdata") else truth.fresp
        return np.moveaxis(np.asarray(data, dtype=complex), -1, 0)
    return frequency_response(truth, freqs_hz)


def multiplicative_error(truth, model, freqs_hz) -> np.ndarray:
    """Largest singular value of the multiplicative error of eq. 2.13 at each frequency.

    ``E(e^{jw}) = P_mod^{-1}(e^{jw}) (H(e^{jw}) - P_mod(e^{jw}))``, so that ``H = P_mod (I + E)``
    as in eq. 2.14 (an input-multiplicative error). ``truth`` is a discrete-time LTI system with
    the model's sample time, a ``control.FrequencyResponseData`` on the same grid, or a complex
    array ``(nf, p, m)``; ``model`` is a discrete-time LTI system. Both must be square with the same
    number of channels (use the 4x4 current-to-sensor block of a 6x6 rig model).
    """
    freqs = np.asarray(freqs_hz, dtype=float).ravel()
    if freqs.size == 0 or not np.all(np.isfinite(freqs)) or np.any(freqs < 0):
        raise ErrorBoundError("freqs_hz must be a non-empty array of finite frequencies >= 0 Hz")
    if isinstance(model, control.TransferFunction):
        model = control.ss(model)
    if isinstance(model, control.StateSpace) and not isinstance(truth, (np.ndarray,
                                                                     control.FrequencyResponseData)):
        if truth.dt != model.dt:
            raise ErrorBoundError(f"truth.dt = {truth.dt} differs from model.dt = {model.dt}")
    nyquist = 0.5 / float(model.dt)
    if np.any(freqs > nyquist):
        raise ErrorBoundError(f"freqs_hz must lie in [0, {nyquist:g}] Hz (the Nyquist frequency)")
    Pm = frequency_response(model, freqs)
    H = _truth_response(truth, freqs)
    if Pm.shape[1] != Pm.shape[2]:
        raise ErrorBoundError(f"model is {Pm.shape[1]}x{Pm.shape[2]}; eq. 2.13 needs a square plant")
    if H.shape[1:] != Pm.shape[1:]:
        raise ErrorBoundError(
            f"truth is {H.shape[1]}x{H.shape[2]} but model is {Pm.shape[1]}x{Pm.shape[2]}"
        )
    E = np.linalg.solve(Pm, H - Pm)
    return np.linalg.svd(E, compute_uv=False)[:, 0]


@dataclass(frozen=True)
class ErrorBoundFit:
    """A fitted scalar bound ``w_r(z)`` and how tightly it covers the data."""

    w_r: control.StateSpace  # SISO, stable, discrete-time
    magnitude: np.ndarray  # |w_r| on the fitting grid
    min_ratio: float  # min over the grid of |w_r| / err (>= 1: the bound covers the data)
    mean_excess_db: float  # log-frequency mean of 20 log10(|w_r| / err)


def _log_mag(params: np.ndarray, w: np.ndarray, n_real: int, n_res: int,
             jacobian: bool = False):
    """log|W(jw)| of ``k prod (1 + s/z)/(1 + s/p) prod (s^2/wz^2 + 2 zz s/wz + 1)/(... p ...)``.

    The parameters are ``log k`` and the logarithms of every corner frequency and damping ratio;
    with ``jacobian`` the derivative of log|W| with respect to each is returned too.
    """
    m = np.full(w.shape, params[0])
    J = np.zeros((w.size, params.size)) if jacobian else None
    if jacobian:
        J[:, 0] = 1.0
    idx = 1
    for _ in range(n_real):
        for sign, k in ((1.0, idx), (-1.0, idx + 1)):
            x2 = (w / np.exp(params[k])) ** 2
            m += sign * 0.5 * np.log1p(x2)
            if jacobian:
                J[:, k] = -sign * x2 / (1 + x2)
        idx += 2
    for _ in range(n_res):
        for sign, k in ((1.0, idx), (-1.0, idx + 2)):
            om, zeta = np.exp(params[k : k + 2])
            x2 = (w / om) ** 2
            D = (1 - x2) ** 2 + 4 * zeta**2 * x2
            m += sign * 0.5 * np.log(D)
            if jacobian:
                J[:, k] = sign * (2 * x2 * (1 - x2) - 4 * zeta**2 * x2) / D
                J[:, k + 1] = sign * 4 * zeta**2 * x2 / D
        idx += 4
    return (m, J) if jacobian else m


def _discrete_sections(params: np.ndarray, n_real: int, n_res: int, Ts: float) -> control.StateSpace:
    """The fitted analog filter mapped section by section with ``s = (2/Ts)(z-1)/(z+1)``.

    Mapping each first- or second-order section on its own keeps the coefficients well scaled
    (a single polynomial in s would carry coefficients like 1/w^4 ~ 1e-16).
    """
    c = 2.0 / Ts
    sys = control.ss([], [], [], [[np.exp(params[0])]], Ts)
    idx = 1
    for _ in range(n_real):
        z, p = np.exp(params[idx : idx + 2])
        num = [1 + c / z, 1 - c / z]
        den = [1 + c / p, 1 - c / p]
        sys = sys * control.ss(control.tf(num, den, Ts))
        idx += 2
    for _ in range(n_res):
        wz, zz, wp, zp = np.exp(params[idx : idx + 4])
        az, ap = c / wz, c / wp
        num = [az**2 + 2 * zz * az + 1, 2 - 2 * az**2, az**2 - 2 * zz * az + 1]
        den = [ap**2 + 2 * zp * ap + 1, 2 - 2 * ap**2, ap**2 - 2 * zp * ap + 1]
        sys = sys * control.ss(control.tf(num, den, Ts))
        idx += 4
    return sys


def fit_error_bound(
    freqs_hz,
    err_sv,
    Ts: float,
    *,
    n_real: int = 3,
    n_resonant: int = 4,
    n_channels: int = 4,
    underbound_penalty: float = 30.0,
) -> control.StateSpace:
    """Fit a stable, minimum-phase ``W_r(z) = w_r(z) I`` over-bounding ``err_sv`` on the grid.

    The scalar ``w_r`` is a biproper analog filter with ``n_real`` real pole/zero pairs and
    ``n_resonant`` second-order (peaking) sections, fitted in log magnitude on the frequencies
    pre-warped by ``w_a = (2/Ts) tan(pi f Ts)`` and mapped to discrete time by the bilinear
    transform, which reproduces the analog magnitude at exactly the grid frequencies. The fit runs
    on the largest error in each of ``FIT_BINS`` equal log-frequency bins (an upper envelope with
    equal weight per decade; resonant sections are kept at least one bin wide). It is an
    asymmetric least squares (points below the data cost ``underbound_penalty`` times more), after
    which the gain is raised until ``|w_r| >= err_sv`` at every point of the full grid, so the
    bound of eq. 2.14 covers the data by construction. The order of the result is
    ``n_channels * (n_real + 2 n_resonant)`` states. See ``fit_error_bound_details`` for the
    quality figures.
    """
    return fit_error_bound_details(
        freqs_hz, err_sv, Ts, n_real=n_real, n_resonant=n_resonant, n_channels=n_channels,
        underbound_penalty=underbound_penalty,
    )[0]


def fit_error_bound_details(
    freqs_hz,
    err_sv,
    Ts: float,
    *,
    n_real: int = 3,
    n_resonant: int = 4,
    n_channels: int = 4,
    underbound_penalty: float = 30.0,
) -> tuple[control.StateSpace, ErrorBoundFit]:
    """``fit_error_bound`` that also returns the scalar fit and its quality figures."""
    f = np.asarray(freqs_hz, dtype=float).ravel()
    e = np.asarray(err_sv, dtype=float).ravel()
    if not (isinstance(Ts, (float, int)) and np.isfinite(Ts) and Ts > 0):
        raise ErrorBoundError(f"Ts = {Ts!r}: must be a finite sample time > 0 s")
    if f.size < 4 or f.shape != e.shape:
        raise ErrorBoundError(
            f"freqs_hz ({f.size}) and err_sv ({e.size}) must have the same length, at least 4"
        )
    nyq = 0.5 / Ts
    if not np.all(np.isfinite(f)) or np.any(f <= 0) or np.any(f >= nyq):
        raise ErrorBoundError(f"freqs_hz must lie in (0, {nyq:g}) Hz, the open Nyquist band")
    if not np.all(np.isfinite(e)) or np.any(e <= 0):
        raise ErrorBoundError("err_sv must be finite and > 0 at every frequency")
    for name, val in (("n_real", n_real), ("n_resonant", n_resonant), ("n_channels", n_channels)):
        if not isinstance(val, int) or val < 0:
            raise ErrorBoundError(f"{name} = {val!r}: must be a non-negative integer")
    if n_real + n_resonant == 0 or n_channels == 0:
        raise ErrorBoundError("need at least one section (n_real + n_resonant >= 1) and one channel")

    order = np.argsort(f)
    f, e = f[order], e[order]
    w_all = 2.0 / Ts * np.tan(np.pi * f * Ts)
    t_all = np.log(e)
    # Log-frequency share of each grid point, for the reported mean excess.
    lf = np.log(f)
    edges = np.concatenate([[lf[0]], 0.5 * (lf[1:] + lf[:-1]), [lf[-1]]])
    share = np.diff(edges) / max(lf[-1] - lf[0], 1e-300)
    # The fit runs on the maximum of the data in each of FIT_BINS equal log-frequency bins: the
    # shape of the upper envelope at a fraction of the cost, and equal weight per decade. The
    # gain is raised over the full grid afterwards, so no point of the data is left uncovered.
    bins = np.minimum((FIT_BINS * (lf - lf[0]) / max(lf[-1] - lf[0], 1e-300)).astype(int),
                      FIT_BINS - 1)
    pick = np.array([np.flatnonzero(bins == b)[np.argmax(t_all[bins == b])]
                     for b in np.unique(bins)])
    w, t = w_all[pick], t_all[pick]

    lo, hi = np.log(w[0] / 10), np.log(w[-1] * 10)
    # A resonant section narrower than a bin could peak unseen between the bins' points; its
    # half-power width 2 zeta f is kept to at least one bin.
    zeta_min = max(1e-3, 0.5 * (lf[-1] - lf[0]) / FIT_BINS)

    def residual(p, n_re, n_rs, penalty):
        r = _log_mag(p, w, n_re, n_rs) - t
        return np.where(r >= 0, r, penalty * r)

    def residual_jac(p, n_re, n_rs, penalty):
        m, J = _log_mag(p, w, n_re, n_rs, jacobian=True)
        scale = np.where(m - t >= 0, 1.0, penalty)
        return J * scale[:, None]

    def bounds(n_re, n_rs):
        lb = [-np.inf] + [lo, lo] * n_re + [lo, np.log(zeta_min), lo, np.log(zeta_min)] * n_rs
        ub = [np.inf] + [hi, hi] * n_re + [hi, np.log(5.0), hi, np.log(5.0)] * n_rs
        return np.array(lb), np.array(ub)

    def solve(p0, n_re, n_rs):
        """Symmetric least squares first (smooth, finds the shape), then the asymmetric one."""
        b = bounds(n_re, n_rs)
        p1 = least_squares(residual, p0, jac=residual_jac, args=(n_re, n_rs, 1.0), bounds=b).x
        res = least_squares(residual, p1, jac=residual_jac, args=(n_re, n_rs, underbound_penalty),
                            bounds=b)
        return res.x, float(res.cost)

    # Stage 1: real sections; several starts with the corners spread differently over the band.
    p = np.array([float(np.mean(t))])
    if n_real:
        best = None
        span = np.log(w[-1]) - np.log(w[0])
        for shift in (0.0, -0.25, 0.25):
            corners = np.log(w[0]) + span * (np.arange(n_real) + 0.5 + shift) / n_real
            p0 = np.concatenate([[np.mean(t)], np.repeat(corners, 2)])
            p0[2::2] += 0.05  # pole slightly above the zero: a gentle lead to start from
            cand = solve(np.clip(p0, lo + 1e-9, hi - 1e-9), n_real, 0)
            if best is None or cand[1] < best[1]:
                best = cand
        p = best[0]
    # Stage 2: one resonant section at a time where the data stand highest above the fit.
    for j in range(n_resonant):
        gap = t - _log_mag(p, w, n_real, j)
        k = int(np.argmax(gap))
        height = max(float(gap[k]), 0.1)
        zeta_p = max(0.05, zeta_min)
        zeta_z = min(zeta_p * np.exp(height), 5.0)
        wk = float(np.clip(w[k], np.exp(lo), np.exp(hi)))
        p = np.concatenate([p, [np.log(wk), np.log(zeta_z), np.log(wk), np.log(zeta_p)]])
        p = least_squares(residual, p, jac=residual_jac, args=(n_real, j + 1, underbound_penalty),
                          bounds=bounds(n_real, j + 1)).x

    p[0] += float(np.max(t_all - _log_mag(p, w_all, n_real, n_resonant)))  # |w_r| >= err on the grid

    w_r = _discrete_sections(p, n_real, n_resonant, Ts)
    mag = np.abs(frequency_response(w_r, f)[:, 0, 0])
    ratio = mag / e
    # Guard against the tiny difference between the analytic and the realized magnitude.
    if np.min(ratio) < 1.0:
        w_r = w_r * (1.0 / float(np.min(ratio)))
        mag = mag / np.min(ratio)
        ratio = mag / e
    if np.max(np.abs(control.poles(w_r)), initial=0.0) >= 1.0:
        raise ErrorBoundError("the fitted w_r(z) is not stable; try fewer sections")
    excess_db = 20 * np.log10(ratio)
    fit = ErrorBoundFit(w_r, mag[np.argsort(order)], float(np.min(ratio)),
                        float(np.sum(share * excess_db)))
    W_r = control.append(*([w_r] * n_channels)) if n_channels > 1 else w_r
    return W_r, fit


def bound_data(freqs: np.ndarray, err: np.ndarray, Ts: float, n_extra: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """The points ``W_r`` is fitted over: the error on the FRD lines, held flat up to Nyquist.

    The frequency-response data end at the multisine band (2.5 kHz); a fitted ``w_r`` is free
    beyond its grid and its rising sections would carry on to Nyquist, which makes any robustness figure meaningless there. Above the band the bound is held at the
    largest error of the band's top octave: the data say nothing more about those frequencies.
    """
    f = np.asarray(freqs, float)
    e = np.maximum(np.asarray(err, float), 1e-6)
    nyq = 0.5 / Ts
    top = f[-1]
    if top >= 0.9 * nyq:
        return f, e
    level = float(np.max(e[f >= top / 2]))
    extra = np.geomspace(top * 1.02, 0.98 * nyq, n_extra)
    return np.r_[f, extra], np.r_[e, np.full(n_extra, level)]
