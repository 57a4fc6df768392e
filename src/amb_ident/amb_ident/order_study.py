"""The error of the identified model against data length, ARX order and reduced order (figs. 2.5,
2.6, 2.8): the pipeline's first two steps repeated over a grid, scored against a reference
response (the rig's true linearization, or the multisine records' frequency response)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from amb_ident.error_bound import frequency_response, multiplicative_error
from amb_ident.errors import IdentificationError
from amb_ident.excitation import ARX_SIGNALS
from amb_ident.excitation_record import ExcitationRecord
from amb_ident.frd import multisine_frd
from amb_ident.identification_settings import IdentificationSettings
from amb_ident.pipeline import Progress, check_records, fit_high_order, high_order_error, no_progress, reduce_model


@dataclass(frozen=True, eq=False)
class OrderLengthStudy:
    """Largest multiplicative error (eq. 2.13) over ``band_hz`` against ``reference``.

    ``lengths``/``length_error``: broadband samples per record and the high-order model's error
    (fig. 2.5); ``orders``/``order_error``: ARX orders (fig. 2.6); ``reduced_orders``/
    ``reduced_error``: reduced orders of the full-data model (fig. 2.8). ``curves`` holds the
    error over ``freqs_hz`` for each point, keyed ``("length", n)``, ``("order", N)``,
    ``("reduced", r)``.
    """

    freqs_hz: np.ndarray
    band_hz: tuple[float, float]
    lengths: tuple[int, ...]
    length_error: tuple[float, ...]
    orders: tuple[int, ...]
    order_error: tuple[float, ...]
    reduced_orders: tuple[int, ...]
    reduced_error: tuple[float, ...]
    curves: dict[tuple[str, int], np.ndarray]

    def to_mapping(self) -> dict[str, Any]:
        return {"band_hz": list(self.band_hz),
                "length": dict(zip(map(str, self.lengths), self.length_error)),
                "order": dict(zip(map(str, self.orders), self.order_error)),
                "reduced_order": dict(zip(map(str, self.reduced_orders), self.reduced_error))}


def order_and_length_study(records: Sequence[ExcitationRecord], settings: IdentificationSettings | None = None,
                           *, lengths: Sequence[int] | None = None, orders: Sequence[int] | None = None,
                           reduced_orders: Sequence[int] | None = None, reference=None,
                           freqs_hz=None, progress: Progress | None = None) -> OrderLengthStudy:
    """Error against data length, ARX order and reduced order (figs. 2.5, 2.6, 2.8); costly.

    ``reference`` is what the models are compared with: by default the open-loop FRD of the
    multisine records (as in the dissertation); a response array (nf, 4, 4) on ``freqs_hz`` (e.g.
    ``IdentificationResult.H_yu``); or any discrete LTI system (e.g. the rig's true linearization
    in a benchmark) evaluated on ``freqs_hz`` (default: a grid over ``error_band_hz``). Each point
    is a full refit (prefilter included).
    """
    settings = IdentificationSettings() if settings is None else settings
    progress = progress or no_progress
    Ts = check_records(records)
    settings.validate(Ts)
    band = settings.error_band_hz
    if reference is None:
        ms = [r for r in records if r.kind == "multisine"]
        if not ms:
            raise IdentificationError("order_and_length_study: without multisine records pass a reference system")
        frd, H = multisine_frd(ms, settings.frequency_band_hz)
        freqs = frd.freqs_hz
        ref = H
    elif isinstance(reference, np.ndarray):
        if freqs_hz is None:
            raise IdentificationError("order_and_length_study: a reference response array needs its freqs_hz")
        freqs = np.asarray(freqs_hz, float).ravel()
        ref = np.asarray(reference, dtype=complex)
        if ref.ndim != 3 or ref.shape[0] != freqs.size:
            raise IdentificationError(f"order_and_length_study: reference has shape {ref.shape}; expected "
                                      f"({freqs.size}, 4, 4) on freqs_hz")
    else:
        freqs = (np.asarray(freqs_hz, float) if freqs_hz is not None
                 else np.unique(np.r_[np.geomspace(band[0], band[1], 300), np.arange(300.0, band[1], 2.0)]))
        ref = frequency_response(reference, freqs)
    sel = (freqs >= band[0]) & (freqs <= band[1])
    n_arx = min(r.n_samples for r in records if r.kind in ARX_SIGNALS)
    lengths = tuple(int(n) for n in (lengths or [n_arx // 4, n_arx // 2, 3 * n_arx // 4, n_arx]))
    orders = tuple(int(o) for o in (orders or [20, 40, 80, 120]))
    reduced_orders = tuple(int(o) for o in (reduced_orders or [16, 20, 24, 28, 32, 36, 40]))
    curves: dict[tuple[str, int], np.ndarray] = {}
    total = len(lengths) + len(orders) + 1
    done = 0

    def err_of(sys):
        e = multiplicative_error(ref, sys, freqs)
        return e, float(np.max(e[sel]))

    def err_high(arx, high, removed):
        e = high_order_error(ref, arx, high, removed, freqs)
        return e, float(np.max(e[sel]))

    length_error = []
    for n in lengths:
        arx, _, high, removed = fit_high_order(records, settings, n_samples=n)
        e, m = err_high(arx, high, removed)
        curves[("length", n)] = e
        length_error.append(m)
        done += 1
        progress("study", done / total)
    order_error = []
    full_high = None
    for o in orders:
        arx, _, high, removed = fit_high_order(records, settings, order=o)
        if o == settings.hoarx_order:
            full_high = high
        e, m = err_high(arx, high, removed)
        curves[("order", o)] = e
        order_error.append(m)
        done += 1
        progress("study", done / total)
    if full_high is None:
        _, _, full_high, _ = fit_high_order(records, settings)
    reduced_error = []
    for ro in reduced_orders:
        red, _ = reduce_model(full_high, settings, ro)
        e, m = err_of(red)
        curves[("reduced", ro)] = e
        reduced_error.append(m)
    progress("study", 1.0)
    return OrderLengthStudy(freqs, tuple(band), lengths, tuple(length_error), orders, tuple(order_error),
                            reduced_orders, tuple(reduced_error), curves)
