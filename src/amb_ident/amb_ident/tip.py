"""Tip dynamics of the spindle (sec. 2.3.5-2.4): mode shapes, static calibration, B_w and C_w.

The cutting forces act at the tool tip, which the feedback sensors do not see, so the identified
4x4 plant ``[A, B, C]`` is augmented with a tip-force input and a tip-displacement output
(eq. 2.18)::

    x(t+1) = A x(t) + B u(t) + B_w w(t)
    y(t)   = C x(t)
    z(t)   = C_w x(t)

With ``A, B, C`` known, both new matrices enter the responses linearly, so they follow from an
impulse-hammer test by the real least-squares fits of eq. 2.22-2.24. The rotor is open-loop
unstable, so the hammer test runs inside the stabilized loop ``u = -K(z) y`` (``K = C_2 - C_1``
of eq. 2.20-2.21 at ``r = 0``); pass that ``controller`` and the fits divide the loop out exactly
as the dissertation does. Without a controller the data are taken as open-loop responses
``P_21 = C (zI - A)^{-1} B_w`` and ``P_11 = C_w (zI - A)^{-1} B_w`` (for example after the
point-wise inversion of eq. 2.12, or from a simulation).

Also here: the static calibration line and the tip kinematics of eq. 2.19, and the fit from an
identification run's hammer records (``fit_tip``: the hammer responses over the hits, then eq.
2.22-2.24 with the identified A, B, C). Mode shapes and whirl frequencies picked from measured
responses are in ``mode_shapes.py``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import control
import numpy as np

from amb_ident.error_bound import frequency_response
from amb_ident.errors import IdentificationError, TipError
from amb_ident.frd import closed_loop_frd

if TYPE_CHECKING:
    from amb_ident.excitation_record import ExcitationRecord

_CHUNK = 256  # frequencies per batched resolvent solve (bounds the memory of the batch)


# -- shared frequency-domain pieces ----------------------------------------------------------------------


def _state_matrices(A, B, C) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.atleast_2d(np.asarray(B, dtype=float))
    C = np.atleast_2d(np.asarray(C, dtype=float))
    n = A.shape[0]
    if A.shape != (n, n) or n == 0:
        raise TipError(f"A has shape {A.shape}; expected a non-empty square matrix")
    if B.shape[0] != n:
        raise TipError(f"B has {B.shape[0]} rows; A has {n} states")
    if C.shape[1] != n:
        raise TipError(f"C has {C.shape[1]} columns; A has {n} states")
    return A, B, C


def _grid(freqs_hz, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    if not np.isfinite(Ts) or Ts <= 0:
        raise TipError(f"Ts = {Ts!r}: the sample time must be a positive number of seconds")
    f = np.asarray(freqs_hz, dtype=float).ravel()
    if f.size == 0 or not np.all(np.isfinite(f)):
        raise TipError("freqs_hz must be a non-empty array of finite frequencies")
    return f, np.exp(2j * np.pi * f * Ts)


def _response_array(H, nf: int, rows: int | None, name: str) -> np.ndarray:
    H = np.asarray(H, dtype=complex)
    if H.ndim == 2:
        H = H[:, :, None]
    if H.ndim != 3 or H.shape[0] != nf:
        raise TipError(f"{name} has shape {H.shape}; expected (len(freqs_hz)={nf}, outputs, inputs)")
    if rows is not None and H.shape[1] != rows:
        raise TipError(f"{name} has {H.shape[1]} outputs; the model has {rows}")
    if not np.all(np.isfinite(H)):
        raise TipError(f"{name} contains non-finite values")
    return H


def _controller_response(controller, freqs_hz: np.ndarray, Ts: float, m: int, p: int) -> np.ndarray | None:
    """``K(e^{jwTs})`` of the feedback ``u = -K y``, shape ``(nf, m, p)``, or None for open-loop data."""
    if controller is None:
        return None
    if isinstance(controller, (control.StateSpace, control.TransferFunction)):
        dt = controller.dt
        if dt is None or dt is True or dt == 0 or not np.isclose(float(dt), Ts, rtol=1e-9):
            raise TipError(f"controller.dt = {dt!r}; it must be the plant's sample time Ts = {Ts}")
        K = frequency_response(controller, freqs_hz)
    else:
        K = np.asarray(controller, dtype=complex)
    if K.shape != (freqs_hz.size, m, p):
        raise TipError(
            f"controller response has shape {K.shape}; expected (len(freqs_hz), inputs, outputs) = "
            f"({freqs_hz.size}, {m}, {p}) for u = -K y"
        )
    return K


def real_lstsq(M: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Real ``X`` minimizing ``||M X - G||_F`` for complex ``M``, ``G`` (eq. 2.23).

    Eq. 2.23 writes the normal equations ``Re(M* M) X = Re(M* G)``; stacking the real and the
    imaginary parts and solving by SVD gives the same minimizer without squaring the condition
    number. Columns are scaled to unit norm first; directions the data cannot see (a rank-deficient
    ``M``) get the minimum-norm answer.
    """
    Mr = np.vstack([M.real, M.imag])
    Gr = np.vstack([G.real, G.imag])
    scale = np.linalg.norm(Mr, axis=0)
    scale[scale == 0] = 1.0
    X, *_ = np.linalg.lstsq(Mr / scale, Gr, rcond=None)
    return X / scale[:, None]


def _chunks(n: int):
    for start in range(0, n, _CHUNK):
        yield slice(start, min(start + _CHUNK, n))


# -- B_w and C_w (eq. 2.20-2.24) ------------------------------------------------------------------------


def fit_tip_input_matrix(A, B, C, freqs_hz, H_yw, Ts: float, controller=None) -> np.ndarray:
    """Tip-force input matrix ``B_w`` (n x m_w) from the hammer response to the feedback sensors.

    Eq. 2.22: at every frequency ``G_yw(e^{jw}) = S(e^{jw}) C (e^{jw} I - A)^{-1} B_w`` with the
    sensitivity ``S = (I + P_22 K)^{-1}`` of eq. 2.21 built from the identified plant
    ``P_22 = C (zI - A)^{-1} B`` and the controller. Stacked over the grid this is linear in the
    real ``B_w`` and solved by eq. 2.23.

    ``H_yw`` is (nf, p, m_w) complex (a 2-D (nf, p) array means one tip axis). ``controller`` is
    the stabilizing feedback ``u = -K(z) y`` active during the hammer test (``K = C_2 - C_1`` of
    eq. 2.20 at ``r = 0``): a discrete ``control.StateSpace``/``TransferFunction`` with ``dt = Ts``
    or its response as an (nf, m, p) array. The hammer data are closed-loop in the dissertation,
    so pass it for measured data; ``None`` treats ``H_yw`` as the open-loop ``P_21``.
    """
    A, B, C = _state_matrices(A, B, C)
    f, z = _grid(freqs_hz, Ts)
    n, p, m = A.shape[0], C.shape[0], B.shape[1]
    G = _response_array(H_yw, f.size, p, "H_yw")
    K = _controller_response(controller, f, Ts, m, p)
    M = np.empty((f.size, p, n), dtype=complex)
    eye = np.eye(n)
    for s in _chunks(f.size):
        Z = z[s, None, None] * eye - A
        CR = np.linalg.solve(np.swapaxes(Z, 1, 2), np.broadcast_to(C.T, (Z.shape[0], n, p)))
        CR = np.swapaxes(CR, 1, 2)  # C (zI - A)^{-1}, (c, p, n)
        if K is not None:
            P22 = CR @ B
            S = np.linalg.inv(np.eye(p) + P22 @ K[s])  # eq. 2.21
            CR = S @ CR
        M[s] = CR
    return real_lstsq(M.reshape(-1, n), G.reshape(-1, G.shape[2]))


def fit_tip_output_matrix(A, B, C, Bw, freqs_hz, H_zw, Ts: float, controller=None) -> np.ndarray:
    """Tip-displacement output matrix ``C_w`` (q x n) from the hammer response to the tip sensors.

    Eq. 2.20 with ``u = -K y`` and ``y = S P_21 w`` gives
    ``G_zw = C_w (zI - A)^{-1} (B_w - B K S P_21)``; transposed and stacked over the grid this is
    eq. 2.24, linear in the real ``C_w^T`` and solved like eq. 2.23. ``B_w`` is the input matrix
    already fitted by ``fit_tip_input_matrix`` (so ``P_21 = C (zI - A)^{-1} B_w`` is known).

    ``H_zw`` is (nf, q, m_w) complex. ``controller`` as in ``fit_tip_input_matrix``: the loop
    closed during the hammer test (the dissertation's case), or ``None`` for the open-loop
    ``P_11 = C_w (zI - A)^{-1} B_w``.
    """
    A, B, C = _state_matrices(A, B, C)
    f, z = _grid(freqs_hz, Ts)
    n, p, m = A.shape[0], C.shape[0], B.shape[1]
    Bw = np.atleast_2d(np.asarray(Bw, dtype=float))
    if Bw.ndim != 2 or Bw.shape[0] != n:
        raise TipError(f"Bw has shape {Bw.shape}; expected ({n}, tip inputs)")
    G = _response_array(H_zw, f.size, None, "H_zw")
    mw = Bw.shape[1]
    if G.shape[2] != mw:
        raise TipError(f"H_zw has {G.shape[2]} inputs; Bw has {mw} columns")
    K = _controller_response(controller, f, Ts, m, p)
    X = np.empty((f.size, n, mw), dtype=complex)
    eye = np.eye(n)
    for s in _chunks(f.size):
        Z = z[s, None, None] * eye - A
        if K is None:
            X[s] = np.linalg.solve(Z, np.broadcast_to(Bw, (Z.shape[0], n, mw)))
            continue
        RBB = np.linalg.solve(Z, np.broadcast_to(np.hstack([Bw, B]), (Z.shape[0], n, mw + m)))
        RBw, RB = RBB[:, :, :mw], RBB[:, :, mw:]
        P21, P22 = C @ RBw, C @ RB
        S = np.linalg.inv(np.eye(p) + P22 @ K[s])
        X[s] = RBw - RB @ (K[s] @ (S @ P21))  # state response to w inside the loop
    # z^T = X^T C_w^T at every frequency (eq. 2.24)
    Xt = np.swapaxes(X, 1, 2).reshape(-1, n)
    Gt = np.swapaxes(G, 1, 2).reshape(-1, G.shape[1])
    return real_lstsq(Xt, Gt).T


def tip_responses(A, B, C, Bw, Cw, freqs_hz, Ts: float, controller=None) -> tuple[np.ndarray, np.ndarray]:
    """The augmented model's hammer responses ``(H_yw, H_zw)``, each (nf, outputs, m_w) (eq. 2.20).

    Open loop (``controller=None``): ``P_21`` and ``P_11`` of eq. 2.18. With the feedback
    ``u = -K y``: ``S P_21`` and ``P_11 - P_12 K S P_21``, the quantities the fits of eq. 2.22
    and 2.24 match, for comparing a fit against its data (figs. 2.21-2.24).
    """
    A, B, C = _state_matrices(A, B, C)
    f, z = _grid(freqs_hz, Ts)
    n, p, m = A.shape[0], C.shape[0], B.shape[1]
    Bw = np.atleast_2d(np.asarray(Bw, dtype=float))
    Cw = np.atleast_2d(np.asarray(Cw, dtype=float))
    if Bw.shape[0] != n or Cw.shape[1] != n:
        raise TipError(f"Bw {Bw.shape} and Cw {Cw.shape} do not fit a model with {n} states")
    K = _controller_response(controller, f, Ts, m, p)
    mw = Bw.shape[1]
    Hy = np.empty((f.size, p, mw), dtype=complex)
    Hz = np.empty((f.size, Cw.shape[0], mw), dtype=complex)
    eye = np.eye(n)
    for s in _chunks(f.size):
        Z = z[s, None, None] * eye - A
        RBB = np.linalg.solve(Z, np.broadcast_to(np.hstack([Bw, B]), (Z.shape[0], n, mw + m)))
        RBw, RB = RBB[:, :, :mw], RBB[:, :, mw:]
        P21 = C @ RBw
        if K is None:
            Hy[s], Hz[s] = P21, Cw @ RBw
            continue
        S = np.linalg.inv(np.eye(p) + (C @ RB) @ K[s])
        Hy[s] = S @ P21
        Hz[s] = Cw @ (RBw - RB @ (K[s] @ Hy[s]))
    return Hy, Hz


# -- static calibration (eq. 2.19) ----------------------------------------------------------------------


def static_calibration(readings, displacements) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel least-squares calibration line ``displacement = gain * reading + offset``.

    The static calibration of sec. 2.4.1-2.4.2 relates a sensor's reading to a displacement known
    from a reference probe (the tip eddy-current sensors against the Magnescale probe), the
    straight-line fit behind eq. 2.19 and fig. 2.19. ``readings`` and ``displacements`` are
    (N,) or (N, channels) with the same shape; returns ``gain`` and ``offset``, each (channels,)
    (scalars' shape (1,) for 1-D input).
    """
    r = np.asarray(readings, dtype=float)
    d = np.asarray(displacements, dtype=float)
    if r.shape != d.shape:
        raise TipError(f"readings {r.shape} and displacements {d.shape} must have the same shape")
    if r.ndim == 1:
        r, d = r[:, None], d[:, None]
    if r.ndim != 2 or r.shape[0] < 2:
        raise TipError(f"need at least two calibration points per channel, got shape {r.shape}")
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(d))):
        raise TipError("calibration data contain non-finite values")
    gain = np.empty(r.shape[1])
    offset = np.empty(r.shape[1])
    for ch in range(r.shape[1]):
        x = r[:, ch]
        if np.ptp(x) == 0:
            raise TipError(f"channel {ch}: every reading is the same, so no gain can be fitted")
        X = np.column_stack([x, np.ones_like(x)])
        (gain[ch], offset[ch]), *_ = np.linalg.lstsq(X, d[:, ch], rcond=None)
    return gain, offset


def fit_tip_kinematics(y1, y2, y_tip, offset: bool = False) -> tuple[float, float] | tuple[float, float, float]:
    """Parameters ``a`` (rotation) and ``b`` (translation) of ``y_tip = a (y1 - y2) + b y1`` (eq. 2.19).

    ``y1`` and ``y2`` are the front and rear feedback-sensor readings at several static rotor
    positions, ``y_tip`` the tip displacement measured at each; the least-squares fit stands in
    for the unknown sensor distances of the similar triangles (fig. 2.18). The data must hold both
    a translation (``y1 = y2``) and a rotation for both parameters to be determined. With
    ``offset=True`` a constant term ``c`` is fitted too and ``(a, b, c)`` returned.
    """
    y1 = np.asarray(y1, dtype=float).ravel()
    y2 = np.asarray(y2, dtype=float).ravel()
    yt = np.asarray(y_tip, dtype=float).ravel()
    if not (y1.size == y2.size == yt.size):
        raise TipError(f"y1, y2 and y_tip differ in length ({y1.size}, {y2.size}, {yt.size})")
    cols = [y1 - y2, y1] + ([np.ones_like(y1)] if offset else [])
    X = np.column_stack(cols)
    if np.linalg.matrix_rank(X) < X.shape[1]:
        raise TipError("the positions do not separate rotation from translation (eq. 2.19); "
                       "include both y1 = y2 and y1 != y2 positions")
    theta, *_ = np.linalg.lstsq(X, yt, rcond=None)
    return tuple(float(t) for t in theta)  # type: ignore[return-value]


# --------------------------------------------------------------------------------------------
# the fit from hammer records


def _detect_period(force: np.ndarray) -> tuple[int, int]:
    """Hit spacing and first hit of a hammer record from its load cell (samples)."""
    mag = np.abs(force).sum(axis=1)
    on = mag > mag.max() * 1e-6 if mag.max() > 0 else np.zeros_like(mag, dtype=bool)
    starts = np.flatnonzero(on & ~np.r_[False, on[:-1]])
    if starts.size < 2:
        raise IdentificationError("a hammer record needs at least two hits to find their period "
                                  "(or give `period`)")
    return int(np.median(np.diff(starts))), int(starts[0])



@dataclass(frozen=True, eq=False)
class TipResult:
    """Hammer responses and the fitted tip matrices (sec. 2.4.3, figs. 2.21-2.24).

    ``H_yw`` (nf, 4, 2), ``H_zw`` (nf, 2, 2) and ``H_uw`` (nf, 4, 2) are the measured closed-loop
    responses from tip force to sensors, tip and currents (column = tip axis hit);
    ``model_H_yw``/``model_H_zw`` the augmented model's in the same loop. ``method`` is
    ``closed_loop`` (eq. 2.22-2.24 with the stabilizer's K) or ``measured_input`` (the measured
    currents in place of K). ``H_zw_rel_se`` is the relative standard error of ``H_zw`` from the
    scatter between the periods (hits).
    """

    freqs_hz: np.ndarray
    H_yw: np.ndarray
    H_zw: np.ndarray
    H_uw: np.ndarray
    Bw: np.ndarray
    Cw: np.ndarray
    model_H_yw: np.ndarray
    model_H_zw: np.ndarray
    method: str
    periods: tuple[int, ...]
    H_zw_rel_se: np.ndarray

    def comparison(self, mode_freqs_hz: Sequence[float], peak_window: float = 0.05,
                   max_rel_se: float = 0.25) -> dict[str, Any]:
        """Model against measurement, tip force to tip displacement (the diagonal V-V, W-W), dB.

        For each bending mode frequency the measured peak within +-``peak_window`` (relative) is
        found on each diagonal entry; ``peak_error_db`` lists the model's error there.
        ``max_error_db`` is the largest error over the tip band where the measurement itself is
        meaningful: its relative standard error (scatter between hits) below ``max_rel_se``
        (about +-2 dB). At the response's deep anti-resonances (300-4000 times below its peak)
        the measurement is sensor noise; those lines are counted in ``excluded`` and listed by
        frequency range in ``excluded_hz``.
        """
        f = self.freqs_hz
        meas = np.stack([self.H_zw[:, 0, 0], self.H_zw[:, 1, 1]], axis=1)
        model = np.stack([self.model_H_zw[:, 0, 0], self.model_H_zw[:, 1, 1]], axis=1)
        se = np.stack([self.H_zw_rel_se[:, 0, 0], self.H_zw_rel_se[:, 1, 1]], axis=1)
        err_db = 20 * np.log10(np.abs(model) / np.abs(meas))
        ok = se < max_rel_se
        peaks = []
        for fm in mode_freqs_hz:
            sel = np.flatnonzero(np.abs(f - fm) <= peak_window * fm)
            if sel.size == 0:
                continue
            for ax in range(2):
                k = sel[int(np.argmax(np.abs(meas[sel, ax])))]
                peaks.append({"mode_hz": float(fm), "axis": "VW"[ax], "peak_hz": float(f[k]),
                              "error_db": float(err_db[k, ax])})
        bad = np.flatnonzero(~ok.all(axis=1))
        ranges: list[list[float]] = []
        for b in bad:
            if ranges and b - ranges[-1][2] <= 3:
                ranges[-1][1], ranges[-1][2] = float(f[b]), b
            else:
                ranges.append([float(f[b]), float(f[b]), b])
        return {"peak_error_db": peaks,
                "max_peak_error_db": max((abs(p["error_db"]) for p in peaks), default=float("nan")),
                "max_error_db": float(np.max(np.abs(err_db[ok]))) if np.any(ok) else float("nan"),
                "max_error_db_all_lines": float(np.max(np.abs(err_db))),
                "excluded": int(np.sum(~ok)), "lines": int(ok.size),
                "excluded_hz": [r[:2] for r in ranges], "max_rel_se": max_rel_se,
                "band_hz": [float(f[0]), float(f[-1])]}


def hammer_responses(records: Sequence[ExcitationRecord], band_hz) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                             np.ndarray, tuple[int, ...]]:
    """Closed-loop responses from tip force to sensors, tip probes and currents (H1, periodic hits).

    One record per tip axis; the hits repeat every ``period`` samples, so after the discarded
    periods the loop is in periodic steady state and the cross-spectra at the period's bins
    (``amb_ident.frd.closed_loop_frd`` with the load cell as the reference) carry no leakage.
    Returns ``freqs, H_yw (nf, 4, 2), H_zw (nf, 2, 2), H_uw (nf, 4, 2), periods used, relative
    standard error of H_zw (nf, 2, 2)`` (scatter of the per-hit responses / sqrt(hits)).
    """
    by_axis = {}
    for rec in records:
        by_axis.setdefault(rec.channels[0], rec)
    if sorted(by_axis) != [0, 1]:
        raise IdentificationError(f"hammer records hit tip axes {sorted(by_axis)}; B_w and C_w need one "
                                  "record per axis, V (0) and W (1)")
    recs = [by_axis[0], by_axis[1]]
    periods = []
    for rec in recs:
        per = rec.period
        if per is None:
            per, _ = _detect_period(np.asarray(rec.tip_force))
        periods.append(per)
    if periods[0] != periods[1]:
        raise IdentificationError(f"hammer records have periods {periods}; they must share one grid")
    P = periods[0]
    Ts = recs[0].Ts
    df = 1.0 / (P * Ts)
    lo, hi = band_hz
    bins = np.arange(max(1, int(math.ceil(lo / df))), int(math.floor(hi / df)) + 1)
    bins = bins[2 * bins < P]
    if bins.size < 4:
        raise IdentificationError(f"the hammer period of {P} samples gives fewer than 4 lines in "
                                  f"{list(band_hz)} Hz")
    freqs = bins * df
    r = [np.asarray(rec.tip_force, float)[:, rec.channels[0]] for rec in recs]
    outs = [np.hstack([np.asarray(rec.y, float), np.asarray(rec.u, float)]) for rec in recs]
    tips = [np.asarray(rec.tip, float) for rec in recs]
    # Trim each record to whole periods from its first hit (the generator starts with a hit).
    def trim(a, rec, per):
        start = 0
        if rec.period is None:
            _, start = _detect_period(np.asarray(rec.tip_force))
        n = (a.shape[0] - start) // per * per
        return a[start:start + n]
    r = [trim(x[:, None], rec, P)[:, 0] for x, rec in zip(r, recs)]
    outs = [trim(x, rec, P) for x, rec in zip(outs, recs)]
    tips = [trim(x, rec, P) for x, rec in zip(tips, recs)]
    discard = min(rec.discard_periods for rec in recs)
    frd = closed_loop_frd(r, outs, tips, Ts, freqs, period=P, discard_periods=discard)
    H_yuw = frd.H_ur  # (nf, 8, 2): sensors then currents
    rel_se = np.empty((bins.size, 2, 2))
    for m in range(2):
        n_per = r[m].size // P - discard
        seg = slice(discard * P, (discard + n_per) * P)
        W = np.fft.rfft(r[m][seg].reshape(n_per, P), axis=1)[:, bins]
        Z = np.fft.rfft(tips[m][seg].reshape(n_per, P, 2), axis=1)[:, bins, :]
        Hi = Z / W[:, :, None]
        spread = np.std(Hi, axis=0, ddof=1) / math.sqrt(n_per) if n_per > 1 else np.full(Hi.shape[1:], np.inf)
        rel_se[:, :, m] = spread / np.maximum(np.abs(frd.H_yr[:, :, m]), 1e-300)
    return freqs, H_yuw[:, :4, :], frd.H_yr, H_yuw[:, 4:, :], frd.periods, rel_se


def _fit_tip_measured_input(A, B, C, freqs, H_yw, H_zw, H_uw, Ts):
    """B_w and C_w with the measured currents in place of the controller (eq. 2.20 with u measured).

    y = P_22 u + C (zI - A)^{-1} B_w w gives the open-loop ``P_21 = H_yw - P_22 H_uw``, fitted like
    eq. 2.22 without a loop; z = C_w (zI - A)^{-1} (B H_uw + B_w) is linear in C_w (eq. 2.24).
    """
    n = A.shape[0]
    z = np.exp(2j * np.pi * freqs * Ts)
    eye = np.eye(n)
    R = np.linalg.solve(z[:, None, None] * eye - A, np.broadcast_to(np.hstack([B]), (z.size,) + B.shape))
    P22 = C @ R
    P21 = H_yw - P22 @ H_uw
    Bw = fit_tip_input_matrix(A, B, C, freqs, P21, Ts)
    X = np.linalg.solve(z[:, None, None] * eye - A, B @ H_uw + Bw)  # (nf, n, 2)
    Xt = np.swapaxes(X, 1, 2).reshape(-1, n)
    Gt = np.swapaxes(H_zw, 1, 2).reshape(-1, H_zw.shape[1])
    Cw = real_lstsq(Xt, Gt).T
    Hy = P22 @ H_uw + C @ np.linalg.solve(z[:, None, None] * eye - A, np.broadcast_to(Bw, (z.size,) + Bw.shape))
    Hz = Cw @ X
    return Bw, Cw, Hy, Hz


def fit_tip(model: control.StateSpace, records: Sequence[ExcitationRecord], band_hz) -> TipResult:
    """B_w, C_w of eq. 2.18 from the hammer records with the identified A, B, C (eq. 2.22-2.24)."""
    freqs, H_yw, H_zw, H_uw, periods, rel_se = hammer_responses(records, band_hz)
    A, B, C = (np.asarray(m, float) for m in (model.A, model.B, model.C))
    Ts = float(model.dt)
    K = records[0].controller
    if K is not None:
        Bw = fit_tip_input_matrix(A, B, C, freqs, H_yw, Ts, controller=K)
        Cw = fit_tip_output_matrix(A, B, C, Bw, freqs, H_zw, Ts, controller=K)
        Hy, Hz = tip_responses(A, B, C, Bw, Cw, freqs, Ts, controller=K)
        method = "closed_loop"
    else:
        Bw, Cw, Hy, Hz = _fit_tip_measured_input(A, B, C, freqs, H_yw, H_zw, H_uw, Ts)
        method = "measured_input"
    return TipResult(freqs, H_yw, H_zw, H_uw, Bw, Cw, Hy, Hz, method, periods, rel_se)
