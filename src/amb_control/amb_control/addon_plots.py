"""Figures of the add-on analysis: sigma_max of S (eq. 3.6) and T (eq. 3.8) beside the LQGi alone
(figs. 3.4-3.5, 3.8-3.9, 3.11-3.12)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from amb_control.addon_analysis import AddonAnalysis


def plot_addon_analysis(analysis: AddonAnalysis, path: str | Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    f = analysis.freqs_hz
    db = lambda x: 20 * np.log10(np.maximum(x, 1e-12))  # noqa: E731
    fig, (ax_s, ax_t) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    ax_s.semilogx(f, db(analysis.lqgi_sensitivity), label="LQGi alone")
    ax_s.semilogx(f, db(analysis.sensitivity), label=f"LQGi + {analysis.kind}")
    ax_s.set_ylabel("sigma_max(S) [dB]")
    ax_s.set_title(f"{analysis.kind}: sensitivity (eq. 3.6) and robustness against W_r (eq. 3.8)")
    ax_t.semilogx(f, db(analysis.lqgi_robustness), label="LQGi alone")
    ax_t.semilogx(f, db(analysis.robustness), label=f"LQGi + {analysis.kind}")
    ax_t.axhline(0.0, color="k", lw=0.8, ls="--")
    ax_t.set_ylabel("sigma_max(T W_r) [dB]")
    ax_t.set_xlabel("frequency [Hz]")
    for ax in (ax_s, ax_t):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
