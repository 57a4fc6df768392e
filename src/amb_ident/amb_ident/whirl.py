"""Forward and backward whirl of a bending mode from frequency responses measured at several spin
speeds (sec. 2.3.6, figs. 2.13-2.15).

The experiment is the frequency-response one of sec. 2.3.4 (a multisine per reference channel, eq.
2.9-2.12), narrowed to a band around the mode with a fine line spacing so that the gyroscopic split
is resolved; its shape and per-line amplitude are the default plan's there, so the loop sees what the
identification already proved safe.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np

from amb_ident.errors import IdentificationError
from amb_ident.excitation import excitation_signal
from amb_ident.experiment_plan import ExperimentPlan, default_plan
from amb_ident.mode_shapes import WhirlPair, whirl_frequencies

DEFAULT_MODE_HZ = 1100.0   # the first bending mode the identification finds on the built-in rig
DEFAULT_HALF_BAND_HZ = 200.0
LINES = 160
PERIOD_S = 0.5             # 2 Hz between lines


def whirl_plan(mode_hz: float = DEFAULT_MODE_HZ, half_band_hz: float = DEFAULT_HALF_BAND_HZ,
               Ts: float = 1e-4) -> ExperimentPlan:
    """One multisine per reference channel over ``mode_hz +- half_band_hz``, with the default plan's
    spectral shape and its per-line amplitude there."""
    lo, hi = mode_hz - half_band_hz, mode_hz + half_band_hz
    if not 0 < lo < hi < 0.5 / Ts:
        raise IdentificationError(f"mode_hz +- half_band_hz = [{lo:g}, {hi:g}] Hz must lie in (0, "
                                  f"{0.5 / Ts:g}) Hz")
    base = next(s for s in default_plan().experiments if s.signal == "multisine")
    ref = next(p for p in replace(default_plan(), experiments=(base,), Ts=Ts).expanded() if p.settings)
    design = excitation_signal(ref.settings).design
    near = (design.freqs_hz >= lo) & (design.freqs_hz <= hi)
    if not np.any(near):
        raise IdentificationError(f"the default multisine has no line in [{lo:g}, {hi:g}] Hz")
    # The new lines' amplitudes follow the default's (same shape): their RMS sets amplitude_m.
    lines = np.linspace(lo, hi, LINES)
    amplitudes = np.interp(lines, design.freqs_hz, design.amplitudes)
    spec = replace(base, name="whirl", band_hz=(lo, hi), lines=LINES, period_s=PERIOD_S,
                   periods=2, discard_periods=1, avoid_hz=(),
                   amplitude_m=float(np.sqrt(np.sum(amplitudes ** 2) / 2.0)))
    return ExperimentPlan(experiments=(spec,), Ts=Ts)


def whirl_pairs(records_by_speed: Mapping[float, Sequence], mode_hz: float = DEFAULT_MODE_HZ,
                half_band_hz: float = DEFAULT_HALF_BAND_HZ) -> tuple[list[WhirlPair], np.ndarray, dict]:
    """Backward and forward whirl per spin speed from that speed's four multisine records.

    Returns the pairs (sorted by speed), the lines (Hz) and the open-loop responses by speed
    (eq. 2.12), for figs. 2.13-2.15.
    """
    from amb_ident.frd import multisine_frd

    band = (mode_hz - half_band_hz, mode_hz + half_band_hz)
    responses, freqs = {}, None
    for spin, records in records_by_speed.items():
        cl, H = multisine_frd(list(records), band)
        freqs = cl.freqs_hz if freqs is None else freqs
        responses[float(spin)] = H
    if freqs is None:
        raise IdentificationError("records_by_speed: no spin speed given")
    return whirl_frequencies(freqs, responses, mode_hz, half_band_hz), np.asarray(freqs), responses


def plot_whirl(pairs: Sequence[WhirlPair], freqs_hz: np.ndarray, responses: Mapping[float, np.ndarray],
               out) -> list:
    """Fig. 2.13-2.14 (largest singular value near the mode per speed) and fig. 2.15 (whirl map)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    for spin, H in sorted(responses.items()):
        sv = np.linalg.svd(H, compute_uv=False)[:, 0]
        a.semilogy(freqs_hz, sv * 1e3, label=f"{spin:g} Hz spin")
    a.set_xlabel("Hz")
    a.set_ylabel("largest singular value, mm/A")
    a.set_title("Open-loop response near the first bending mode (figs. 2.13-2.14)")
    a.legend(fontsize=8)
    spins = [p.spin_hz for p in pairs]
    b.plot(spins, [p.backward_hz for p in pairs], "o-", label="backward whirl")
    b.plot(spins, [p.forward_hz for p in pairs], "s-", label="forward whirl")
    b.set_xlabel("spin speed, Hz")
    b.set_ylabel("mode frequency, Hz")
    b.set_title("Gyroscopic splitting (fig. 2.15)")
    b.legend()
    fig.tight_layout()
    path = out / "whirl.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]
