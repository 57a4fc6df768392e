"""The offline identification pipeline (sec. 2.3-2.4): closed-loop records in, a model file out.

``identify(records, settings)`` takes plain arrays (``ExcitationRecord``; the bag adapter and the
offline generator ``offline_experiments.simulate_identification_experiments`` both produce them)
and runs:

1. High-order ARX (eq. 2.7) on the broadband records (``prbs``/``noise``) with the one-sample
   input delay imposed, on data filtered by the slow-mode prefilter (``prefilter``), its
   observer-form realization (eq. 2.8) and Hankel singular values (fig. 2.4).
2. Balanced truncation keeping the unstable part (sec. 2.3.4), frequency weighted
   (``reduction.weighted_balanced_truncation``), after reflecting spurious unstable poles.
3. The closed-loop frequency response from the multisine records (eq. 2.10-2.11) and the open-loop
   one by point-wise inversion (eq. 2.12, ``frd.multisine_frd``); the multiplicative error of the
   reduced model against it (eq. 2.13) and the bound W_r fitted over it (eq. 2.14).
4. The tip dynamics from the hammer records (``tip.fit_tip``): B_w and C_w by the least squares
   of eq. 2.22-2.24 with the identified A, B, C, in closed loop with the stabilizer that ran the test.

``IdentificationResult`` (``identification_result``) carries everything the plots need and writes
the model file; ``order_study.order_and_length_study`` gives the error against data length, ARX
order and reduced order (figs. 2.5, 2.6, 2.8). What the dissertation's recipe needed on the
simulated spindle, and the figures it was measured with, are in docs/architecture.md
("Identification: what the recipe needed").

Pure core: numpy, scipy and control; no rclpy.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import control
import numpy as np

from amb_ident.error_bound import bound_data, fit_error_bound_details, frequency_response, multiplicative_error
from amb_ident.errors import AmbIdentError, IdentificationError
from amb_ident.excitation import ARX_SIGNALS
from amb_ident.excitation_record import ExcitationRecord
from amb_ident.frd import multisine_frd
from amb_ident.tip import fit_tip
from amb_ident.hoarx import HoarxModel, arx_frequency_response, fit_hoarx
from amb_ident.identification_result import IdentificationResult
from amb_ident.identification_settings import IdentificationSettings
from amb_ident.prefilter import Prefilter, slow_mode_prefilter
from amb_ident.reduction import (balanced_truncation, hankel_singular_values, reduction_weight,
                                 reflect_spurious_unstable, weighted_balanced_truncation)

#: ``progress(stage, fraction)``: called as each stage starts (0.0) and ends (1.0).
Progress = Callable[[str, float], None]


def no_progress(stage: str, fraction: float) -> None:
    return None


def high_order_error(reference, arx: HoarxModel, high: control.StateSpace, removed: np.ndarray,
                      freqs: np.ndarray) -> np.ndarray:
    """Eq. 2.13 of the high-order model (polynomial evaluation unless poles were reflected)."""
    if removed.size:
        return multiplicative_error(reference, high, freqs)
    H = reference if isinstance(reference, np.ndarray) else frequency_response(reference, freqs)
    return _mult_err_arrays(np.asarray(H, dtype=complex), arx_frequency_response(arx, freqs))


def _mult_err_arrays(H: np.ndarray, Pm: np.ndarray) -> np.ndarray:
    """Largest singular value of ``Pm^{-1} (H - Pm)`` per frequency (eq. 2.13 on arrays)."""
    return np.linalg.svd(np.linalg.solve(Pm, H - Pm), compute_uv=False)[:, 0]


def check_records(records: Sequence[ExcitationRecord]) -> float:
    if not isinstance(records, (list, tuple)) or not records:
        raise IdentificationError("records: need a non-empty list of ExcitationRecord")
    Ts = None
    for rec in records:
        if not isinstance(rec, ExcitationRecord):
            raise IdentificationError(f"records: expected ExcitationRecord entries, got {type(rec).__name__}")
        rec.validate()
        if Ts is None:
            Ts = float(rec.Ts)
        elif not math.isclose(rec.Ts, Ts, rel_tol=1e-9):
            raise IdentificationError(f"record {rec.name!r}: Ts = {rec.Ts} differs from {Ts}")
    if not any(rec.kind in ARX_SIGNALS for rec in records):
        raise IdentificationError("records: at least one broadband record (prbs or noise) is needed for "
                                  "the high-order ARX of eq. 2.7")
    return float(Ts)


def fit_high_order(records: Sequence[ExcitationRecord], settings: IdentificationSettings,
                   order: int | None = None, n_samples: int | None = None,
                   progress: Progress = no_progress) -> tuple[HoarxModel, Prefilter | None, control.StateSpace,
                                                               np.ndarray]:
    """Step 1 of ``identify``: prefilter, high-order ARX, realization, spurious unstable poles reflected.

    ``order`` overrides ``hoarx_order``; ``n_samples`` keeps only the first samples of each
    broadband record (the data-length study). Returns ``(arx, prefilter, realization, reflected
    poles)``.
    """
    arx_recs = [r for r in records if r.kind in ARX_SIGNALS]
    Ts = float(arx_recs[0].Ts)
    ys = [np.asarray(r.y, float)[:n_samples] for r in arx_recs]
    us = [np.asarray(r.u, float)[:n_samples] for r in arx_recs]
    pre = None
    if settings.prefilter:
        progress("prefilter", 0.0)
        pre = slow_mode_prefilter(ys, us, Ts, settings)
        if pre is not None:
            if min(y.shape[0] for y in ys) - pre.discard <= 2 * (order or settings.hoarx_order):
                pre = None
            else:
                ys = [pre.apply(y) for y in ys]
                us = [pre.apply(u) for u in us]
        progress("prefilter", 1.0)
    progress("hoarx", 0.0)
    try:
        arx = fit_hoarx(ys, us, Ts, order=order or settings.hoarx_order, input_delay=settings.input_delay)
    except AmbIdentError as exc:
        raise IdentificationError(f"high-order ARX (eq. 2.7): {exc}") from exc
    progress("hoarx", 1.0)
    high, removed = reflect_spurious_unstable(arx.realization(), settings.unstable_limit_hz,
                                              settings.unstable_min_rate)
    return arx, pre, high, removed


def reduce_model(high: control.StateSpace, settings: IdentificationSettings, order: int | None = None
                 ) -> tuple[control.StateSpace, np.ndarray | None]:
    """Step 2 of ``identify``: the reduced model (and the weighted Hankel singular values)."""
    order = settings.reduced_order if order is None else order
    if settings.reduction == "plain":
        try:
            return balanced_truncation(high, order), None
        except AmbIdentError as exc:
            raise IdentificationError(f"balanced truncation: {exc}") from exc
    return weighted_balanced_truncation(high, order, reduction_weight(settings, float(high.dt)))


def identify(records: Sequence[ExcitationRecord], settings: IdentificationSettings | None = None,
             progress: Progress | None = None) -> IdentificationResult:
    """The identification pipeline of sec. 2.3-2.4 on closed-loop records (the steps in the module docstring).

    ``progress(stage, fraction)`` is called as each stage starts (0.0) and ends (1.0); stages:
    prefilter, hoarx, hankel, reduction, frd, error_bound, tip.
    """
    settings = IdentificationSettings() if settings is None else settings
    progress = progress or no_progress
    Ts = check_records(records)
    settings.validate(Ts)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()

    arx, pre, high, removed = fit_high_order(records, settings, progress=progress)
    timings["hoarx"] = time.perf_counter() - t0

    t = time.perf_counter()
    progress("hankel", 0.0)
    hsv = hankel_singular_values(high)
    progress("hankel", 1.0)
    progress("reduction", 0.0)
    reduced, whsv = reduce_model(high, settings)
    progress("reduction", 1.0)
    timings["reduction"] = time.perf_counter() - t

    frd = H_yu = freqs = err = err_high = W_r = wr_fit = None
    ms = [r for r in records if r.kind == "multisine"]
    if ms:
        t = time.perf_counter()
        progress("frd", 0.0)
        try:
            frd, H_yu = multisine_frd(ms, settings.frequency_band_hz)
        except AmbIdentError as exc:
            raise IdentificationError(f"frequency response (eq. 2.10-2.12): {exc}") from exc
        freqs = frd.freqs_hz
        err = multiplicative_error(H_yu, reduced, freqs)
        err_high = high_order_error(H_yu, arx, high, removed, freqs)
        progress("frd", 1.0)
        progress("error_bound", 0.0)
        f_fit, e_fit = bound_data(freqs, err, Ts)
        try:
            W_r, wr_fit = fit_error_bound_details(f_fit, e_fit, Ts, n_real=settings.wr_n_real,
                                                  n_resonant=settings.wr_n_resonant,
                                                  underbound_penalty=settings.wr_underbound_penalty)
        except AmbIdentError as exc:
            raise IdentificationError(f"W_r fit (eq. 2.14): {exc}") from exc
        progress("error_bound", 1.0)
        timings["frd_and_error_bound"] = time.perf_counter() - t

    tip = None
    hammers = [r for r in records if r.kind == "hammer"]
    if hammers:
        t = time.perf_counter()
        progress("tip", 0.0)
        try:
            tip = fit_tip(reduced, hammers, settings.tip_band_hz)
        except AmbIdentError as exc:
            raise IdentificationError(f"tip dynamics (eq. 2.22-2.24): {exc}") from exc
        progress("tip", 1.0)
        timings["tip"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    return IdentificationResult(
        settings=settings, arx=arx, prefilter=pre, high_order=high, hsv=hsv, weighted_hsv=whsv,
        removed_unstable=removed, reduced=reduced, frd=frd, H_yu=H_yu, frd_freqs_hz=freqs,
        error_frd=err, error_frd_high=err_high, W_r=W_r, wr_fit=wr_fit, tip=tip,
        arx_samples=arx.n_samples,
        record_samples={(r.name or f"{r.kind}_{i}"): r.n_samples for i, r in enumerate(records)},
        timings_s=timings)
