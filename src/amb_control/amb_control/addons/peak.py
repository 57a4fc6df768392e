"""The peak-filter add-on (sec. 3.2): ``X = z^(-N+m) L(z)`` with ``L = (1 - A) / 2`` (eq. 3.9-3.12),
exactly 1 at the chosen harmonics of fs/N and about 0 elsewhere, so the internal model's gain is
infinite there only. Its small-gain condition is eq. 3.11 (``|X0| = |L|``)."""

from __future__ import annotations

import argparse
from typing import Any

from amb_control.addons.plug_in_repetitive import (InternalModelPlugin, add_period_argument, frequency_list,
                                                   period_option)
from amb_control.errors import DesignError
from amb_control.internal_model import InternalModel, check_period

DEFAULT_PEAKS_HZ = (100.0, 200.0, 300.0, 400.0)


def peak_internal_model(period_samples: int, preview: int, peaks_hz, bandwidth_hz: float,
                        Ts: float) -> InternalModel:
    """Eq. 3.9 with the preview: ``X = z^(-N+m) L``; the peaks must be harmonics of fs/N."""
    from amb_control.allpass import design_peak_filter

    check_period(period_samples, preview, 0, "peak")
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


class PeakPlugin(InternalModelPlugin):
    kind = "peak"
    summary = "repetitive control with the peak-filter internal model (sec. 3.2)"

    def internal_model(self, preview: int, q_order: int, Ts: float, *, period_samples: int = 100,
                       peaks_hz=DEFAULT_PEAKS_HZ, peak_bandwidth_hz: float = 20.0) -> InternalModel:
        return peak_internal_model(period_samples, preview, peaks_hz, peak_bandwidth_hz, Ts)

    def add_model_arguments(self, parser: argparse.ArgumentParser) -> None:
        add_period_argument(parser)
        parser.add_argument("--peaks-hz", default=",".join(f"{f:g}" for f in DEFAULT_PEAKS_HZ),
                            help="peak-filter harmonics, Hz")
        parser.add_argument("--peak-bandwidth-hz", type=float, default=20.0)

    def model_options(self, args: argparse.Namespace) -> dict[str, Any]:
        return {"period_samples": period_option(args), "peaks_hz": frequency_list(args.peaks_hz, "--peaks-hz"),
                "peak_bandwidth_hz": args.peak_bandwidth_hz}


PLUGIN = PeakPlugin()
