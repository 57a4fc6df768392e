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


def plot_afc_analysis(figures: dict, path: str | Path) -> Path:
    """Fig. 5.3 as this rig has it: the largest stable gain of the MIMO and the SISO AFC against the
    spin, on the identified model and on the rig (a gap: no stable gain), with the smallest real
    part of T's eigenvalues that decides the SISO verdict, and the convergence time at the design's
    gain (``design afc --plot``)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    spins = sorted(figures["max_stable_gain"]["mimo"], key=float)
    f = np.array([float(s) for s in spins])

    def series(table: dict) -> np.ndarray:
        v = np.array([table[s] if table[s] is not None else np.nan for s in spins], float)
        return np.where(v > 0, v, np.nan)   # 0: unstable for every gain, left as a gap

    fig, (ax_g, ax_e, ax_t) = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for coupling, style in (("mimo", "-"), ("siso", "--")):
        ax_g.semilogy(f, series(figures["max_stable_gain"][coupling]), style, label=f"{coupling.upper()}, model")
        ax_g.semilogy(f, series(figures["max_stable_gain_true"][coupling]), style, alpha=0.5,
                      label=f"{coupling.upper()}, rig")
    ax_g.set_ylabel("largest stable mu [1/s]")
    ax_g.set_title(f"AFC on {figures['objective']}: largest stable gain (gaps: none)", fontsize=9)
    ax_e.plot(f, [figures["T"][s]["min_real_eig_T"] for s in spins], label="model")
    ax_e.plot(f, [figures["T"][s]["min_real_eig_T_true"] for s in spins], alpha=0.5, label="rig")
    ax_e.axhline(0.0, color="k", lw=0.8, ls="--")
    ax_e.set_ylabel("min Re eig T")
    ax_e.set_title("the SISO law is stable for small gains only where this is positive", fontsize=9)
    ax_t.plot(f, [figures["convergence_time_s"][s] if figures["convergence_time_s"][s] is not None else np.nan
                  for s in spins])
    ax_t.set_ylabel("convergence time [s]")
    ax_t.set_title(f"MIMO at mu = {figures['gain']:g} 1/s (ln 20 over the slowest AFC pole's rate)", fontsize=9)
    ax_t.set_xlabel("spin [Hz]")
    for ax in (ax_g, ax_e, ax_t):
        ax.grid(True, which="both", alpha=0.3)
    ax_g.legend(fontsize=8)
    ax_e.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
