"""What ``pipeline.identify`` returns (``IdentificationResult``): every intermediate the plots need
(figs. 2.4, 2.7, 2.9, 2.10, 2.21-2.24), the figures of the identified model (unstable rates,
bending modes, the error against the frequency response), and the model file it writes."""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import control
import numpy as np

from amb_ident.error_bound import ErrorBoundFit
from amb_ident.frd import ClosedLoopFrd
from amb_ident.tip import TipResult
from amb_ident.hoarx import HoarxModel
from amb_ident.identification_settings import IdentificationSettings
from amb_ident.prefilter import Prefilter


def unstable_rates(sys: control.StateSpace) -> np.ndarray:
    """Unstable poles as continuous rates ``ln|z| / Ts`` (1/s) with their frequency, sorted."""
    z = np.linalg.eigvals(np.asarray(sys.A, float))
    s = np.log(z[np.abs(z) >= 1.0].astype(complex)) / float(sys.dt)
    return np.sort_complex(s)


def bending_modes_hz(sys: control.StateSpace, band_hz=(500.0, 2500.0), max_damping: float = 0.05) -> np.ndarray:
    """Frequencies (Hz) of the lightly damped poles of a model in a band, one per conjugate pair,
    sorted (the V and W planes of a symmetric rotor give each bending mode twice)."""
    z = np.linalg.eigvals(np.asarray(sys.A, float))
    s = np.log(z.astype(complex)) / float(sys.dt)
    f = np.abs(s) / (2 * np.pi)
    zeta = -s.real / np.maximum(np.abs(s), 1e-300)
    sel = (s.imag > 0) & (f >= band_hz[0]) & (f <= band_hz[1]) & (zeta < max_damping) & (zeta > -max_damping)
    return np.sort(f[sel])


@dataclass(eq=False)
class IdentificationResult:
    """Everything ``identify`` found, for the model file and the plots.

    Attributes:
        settings: the settings used.
        arx: the high-order ARX model (eq. 2.7).
        prefilter: the slow-mode prefilter (None if not used or no slow mode was found).
        high_order: its observer-form realization (eq. 2.8), spurious unstable poles reflected.
        hsv: Hankel singular values of the realization, unstable ones as inf first (fig. 2.4).
        weighted_hsv: the weighted Hankel singular values of its stable part (weighted reduction).
        removed_unstable: unstable poles reflected as artefacts (z-plane).
        reduced: the reduced model (currents A -> sensors m), unstable states first.
        frd: closed-loop responses (eq. 2.10-2.11); H_yu: the open-loop FRD (eq. 2.12).
        frd_freqs_hz: the FRD's lines.
        error_frd: largest singular value of eq. 2.13, reduced model against the FRD.
        error_frd_high: the same for the high-order model (fig. 2.7).
        W_r, wr_fit: the bound of eq. 2.14 (4x4) and its scalar fit's figures (fig. 2.9), fitted
            over ``error_frd`` held flat above the band up to Nyquist (``bound_data``).
        tip: the tip fit (None without hammer records).
        arx_samples: regression rows of the ARX fit; record_samples: samples per record name.
        timings_s: seconds per stage.
    """

    settings: IdentificationSettings
    arx: HoarxModel
    prefilter: Prefilter | None
    high_order: control.StateSpace
    hsv: np.ndarray
    weighted_hsv: np.ndarray | None
    removed_unstable: np.ndarray
    reduced: control.StateSpace
    frd: ClosedLoopFrd | None
    H_yu: np.ndarray | None
    frd_freqs_hz: np.ndarray | None
    error_frd: np.ndarray | None
    error_frd_high: np.ndarray | None
    W_r: control.StateSpace | None
    wr_fit: ErrorBoundFit | None
    tip: TipResult | None
    arx_samples: int
    record_samples: dict[str, int]
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def Ts(self) -> float:
        return float(self.reduced.dt)

    @property
    def unstable_poles(self) -> np.ndarray:
        """Unstable poles of the reduced model as continuous rates (1/s, complex), sorted."""
        return unstable_rates(self.reduced)

    def bending_modes_hz(self, band_hz=(500.0, 2500.0)) -> np.ndarray:
        return bending_modes_hz(self.reduced, band_hz)

    def max_error(self, band_hz=None) -> float:
        """Largest multiplicative error against the FRD over ``band_hz`` (default ``error_band_hz``)."""
        if self.error_frd is None:
            return float("nan")
        lo, hi = self.settings.error_band_hz if band_hz is None else band_hz
        sel = (self.frd_freqs_hz >= lo) & (self.frd_freqs_hz <= hi)
        return float(np.max(self.error_frd[sel])) if np.any(sel) else float("nan")

    def summary(self) -> dict[str, Any]:
        """The figures of the identification as plain JSON-able values."""
        un = self.unstable_poles
        out: dict[str, Any] = {
            "hoarx_order": self.arx.order,
            "high_order_states": int(self.high_order.nstates),
            "reduced_order": int(self.reduced.nstates),
            "arx_samples": self.arx_samples,
            "record_samples": dict(self.record_samples),
            "total_samples": int(sum(self.record_samples.values())),
            "unstable_poles_per_s": [float(v.real) for v in un],
            "removed_unstable_poles": int(self.removed_unstable.size),
            "bending_modes_hz": [float(f) for f in self.bending_modes_hz()],
            "prefilter_modes_hz": [] if self.prefilter is None else [float(f) for f in self.prefilter.frequencies_hz],
            "prefilter_damping": [] if self.prefilter is None else [float(z) for z in self.prefilter.damping_ratios],
            "max_error_vs_frd": self.max_error(),
            "max_error_vs_frd_band_hz": list(self.settings.error_band_hz),
            "timings_s": {k: round(v, 3) for k, v in self.timings_s.items()},
        }
        if self.wr_fit is not None:
            out["w_r_states_per_channel"] = int(self.wr_fit.w_r.nstates)
            out["w_r_mean_excess_db"] = float(self.wr_fit.mean_excess_db)
        if self.tip is not None:
            out["tip_method"] = self.tip.method
            modes = self.bending_modes_hz((500.0, float(self.tip.freqs_hz[-1])))
            out["tip_comparison"] = self.tip.comparison(distinct_frequencies(modes)[:2])
        return out

    def save(self, path: str | os.PathLike, *, provenance: dict[str, Any] | None = None,
             extra_metadata: dict[str, Any] | None = None) -> Path:
        """Write the model file (``amb_ident.model_file``): plant, B_w, C_w, W_r and metadata."""
        from amb_ident.model_file import save_model

        hsv = [float(h) if math.isfinite(h) else None for h in self.hsv[:40]]
        prov = {
            "source": "closed-loop identification: high-order ARX (eq. 2.7-2.8), balanced truncation, "
                      "FRD (eq. 2.10-2.12), W_r (eq. 2.13-2.14), tip fit (eq. 2.22-2.24)",
            "tool": "amb_ident.pipeline.identify",
            "settings": self.settings.to_mapping(),
            "records": dict(self.record_samples),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        prov.update(provenance or {})
        meta = {
            "hoarx_order": self.arx.order,
            "reduced_order": int(self.reduced.nstates),
            "samples": int(sum(self.record_samples.values())),
            "arx_samples": self.arx_samples,
            "unstable_poles_per_s": [float(v.real) for v in self.unstable_poles],
            "hankel_singular_values": hsv,
            "max_error_vs_frd": _finite_or_none(self.max_error()),
            "tip_method": None if self.tip is None else self.tip.method,
        }
        meta.update(extra_metadata or {})
        return save_model(path, self.reduced,
                          tip_input=None if self.tip is None else self.tip.Bw,
                          tip_output=None if self.tip is None else self.tip.Cw,
                          error_bound=self.W_r, provenance=prov, extra_metadata=meta)


def _finite_or_none(v: float):
    return float(v) if math.isfinite(v) else None


def distinct_frequencies(freqs: np.ndarray, rel: float = 0.02) -> list[float]:
    """One frequency per cluster (the V and W copies of a mode), in order."""
    out: list[float] = []
    for f in sorted(freqs):
        if not out or f > out[-1] * (1 + rel):
            out.append(float(f))
    return out
