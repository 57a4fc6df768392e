"""The identification's figures (sec. 2.3-2.4): Hankel singular values (fig. 2.4), model against the
frequency-response data and its multiplicative error (figs. 2.7, 2.10), the error bound W_r
(fig. 2.9), the tip fits (figs. 2.21-2.24) and, on request, the error against data length, ARX
order and reduced order (figs. 2.5, 2.6, 2.8)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from amb_ident.error_bound import frequency_response

AXES = ("V13", "W13", "V24", "W24")


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path


def plot_identification(result, out: Path, records=None, log: Callable[[str], None] = lambda m: None
                        ) -> list[Path]:
    """Write the figures of an ``IdentificationResult`` into ``out``; with ``records`` also the
    order and length study (slow: one ARX fit per point)."""
    plt = _pyplot()
    out.mkdir(parents=True, exist_ok=True)
    paths = []

    hsv = np.asarray(result.hsv, dtype=float)
    finite = hsv[np.isfinite(hsv)]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy(np.arange(1, finite.size + 1), finite / finite[0], ".", ms=4)
    ax.axvline(result.reduced.nstates - (hsv.size - finite.size) + 0.5, color="r", lw=0.8,
               label=f"kept: {result.reduced.nstates} states ({hsv.size - finite.size} unstable)")
    ax.set_xlabel("index")
    ax.set_ylabel("Hankel singular value / largest")
    ax.set_title(f"Hankel singular values of the {result.high_order.nstates}-state realization (fig. 2.4)")
    ax.legend()
    paths.append(_save(fig, out / "hankel_singular_values.png"))

    if result.frd_freqs_hz is not None:
        f = np.asarray(result.frd_freqs_hz)
        model = frequency_response(result.reduced, f)
        fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
        for i, ax in enumerate(axes.flat):
            ax.loglog(f, np.abs(result.H_yu[:, i, i]) * 1e3, ".", ms=3, label="frequency response (eq. 2.12)")
            ax.loglog(f, np.abs(model[:, i, i]) * 1e3, lw=1, label=f"{result.reduced.nstates}-state model")
            ax.set_title(f"{AXES[i]} current to {AXES[i]} sensor")
            ax.set_ylabel("mm/A")
        axes[1, 0].set_xlabel("Hz")
        axes[1, 1].set_xlabel("Hz")
        axes[0, 0].legend(fontsize=8)
        fig.suptitle("Identified model against the frequency-response data (fig. 2.10)")
        paths.append(_save(fig, out / "model_vs_frd.png"))

        fig, ax = plt.subplots(figsize=(8, 4))
        ax.loglog(f, result.error_frd, ".", ms=3, label=f"reduced model ({result.reduced.nstates} states)")
        if result.error_frd_high is not None:
            ax.loglog(f, result.error_frd_high, ".", ms=3, alpha=0.6,
                      label=f"high-order model ({result.high_order.nstates} states)")
        if result.W_r is not None:
            wr = frequency_response(result.W_r, f)
            ax.loglog(f, np.abs(wr[:, 0, 0]), "k-", lw=1, label="W_r (eq. 2.14)")
        lo, hi = result.settings.error_band_hz
        ax.axvspan(lo, hi, color="0.9", zorder=0)
        ax.set_xlabel("Hz")
        ax.set_ylabel("largest singular value of eq. 2.13")
        ax.set_title("Multiplicative error against the frequency response (figs. 2.7, 2.9)")
        ax.legend(fontsize=8)
        paths.append(_save(fig, out / "multiplicative_error.png"))

    tip = result.tip
    if tip is not None:
        f = tip.freqs_hz
        fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
        for ax, i, name in ((axes[0], 0, "V"), (axes[1], 1, "W")):
            ax.semilogy(f, np.abs(tip.H_zw[:, i, i]) * 1e6, ".", ms=3, label="hammer test")
            ax.semilogy(f, np.abs(tip.model_H_zw[:, i, i]) * 1e6, lw=1, label="augmented model (B_w, C_w)")
            ax.set_ylabel("um/N")
            ax.set_title(f"tip force {name} to tip displacement {name} ({tip.method})")
        axes[1].set_xlabel("Hz")
        axes[0].legend(fontsize=8)
        fig.suptitle("Tip dynamics: eq. 2.22-2.24 fit against the hammer test (figs. 2.21-2.24)")
        paths.append(_save(fig, out / "tip_fit.png"))

    if records is not None:
        from amb_ident.order_study import order_and_length_study

        log("order and data-length study (figs. 2.5, 2.6, 2.8)")
        study = order_and_length_study(records, result.settings, reference=result.H_yu,
                                       freqs_hz=result.frd_freqs_hz)
        fig, axes = plt.subplots(1, 3, figsize=(13, 4))
        axes[0].plot(np.array(study.lengths) * result.Ts, study.length_error, "o-")
        axes[0].set_xlabel("broadband data per record, s")
        axes[0].set_title("error against data length (fig. 2.5)")
        axes[1].plot(study.orders, study.order_error, "o-")
        axes[1].set_xlabel("ARX order N")
        axes[1].set_title("error against ARX order (fig. 2.6)")
        axes[2].plot(study.reduced_orders, study.reduced_error, "o-")
        axes[2].set_xlabel("reduced order")
        axes[2].set_title("error against reduced order (fig. 2.8)")
        for ax in axes:
            ax.set_ylabel("max error, eq. 2.13")
            ax.set_yscale("log")
        paths.append(_save(fig, out / "order_length_study.png"))
    return paths
