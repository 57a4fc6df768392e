"""The tip dynamics from the hammer records (sec. 2.4.3): the hammer responses of the sensors, the
tip and the currents over the hits, and B_w, C_w fitted to them by the least squares of
eq. 2.22-2.24 with the identified A, B, C, in closed loop with the stabilizer that ran the test."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from amb_ident.errors import IdentificationError
from amb_ident.excitation_record import ExcitationRecord
from amb_ident.frd import closed_loop_frd
from amb_ident.tip import fit_tip_input_matrix, fit_tip_output_matrix, real_lstsq, tip_responses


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
