"""The stability lobes of an identified model and its controller, against the rig's (sec. 4.2.2,
figs. 4.4-4.5): what ``design lobes`` computes, writes and plots.

The tip compliance G of the augmented model (eq. 2.18: the identified A, B, C with the hammer
test's B_w, C_w) closed by the LQGi, or by the LQGi with an add-on (K_rep, eq. 3.7), gives at each
spin the limiting cutting stiffness of the turning cutter and of the printed, stationary form
(``stability_lobes``), and the speed-independent critical stiffness of eq. 4.14. The same from the
rig's true linearization at standstill (where the identification ran) is the comparison. The
lobes file is npz arrays with JSON metadata, like the model and controller files.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from amb_control.errors import AnalysisError
from amb_control.stability_lobes import (ChatterRoot, Lobe, TipCompliance, TipLoop, chatter_roots,
                                         critical_stiffness, cutter_compliance, lobe_frequencies, stability_lobe,
                                         stability_lobes, tip_compliance, tip_compliance_of_plant, tip_loop_of_plant)

LOBES_FORMAT_VERSION = 1


@dataclass(frozen=True)
class LobesResult:
    """Lobes per speed (N/m) and chatter frequencies (Hz, as the probes see them) from the model
    and from the rig, for the turning cutter and the printed form, and both critical stiffnesses."""

    speeds_hz: np.ndarray
    k_lobe: np.ndarray               # model, turning cutter
    k_lobe_true: np.ndarray          # rig, turning cutter
    k_lobe_printed: np.ndarray       # model, eq. 4.13 as printed (a stationary tool)
    k_lobe_printed_true: np.ndarray
    chatter_hz: np.ndarray
    chatter_hz_true: np.ndarray
    k_crit: float                    # eq. 4.14 from the model, N/m
    k_crit_true: float
    k_crit_chatter_hz: float
    coupling: float                  # off-diagonal peak over diagonal peak of the model's G
    anisotropy: float                # the largest 2 Omega-periodic part over the speeds (model)
    controller: str

    def summary(self) -> dict:
        """What ``design lobes --json`` prints."""
        return {"k_crit_n_per_um": self.k_crit * 1e-6, "k_crit_true_n_per_um": self.k_crit_true * 1e-6,
                "k_crit_chatter_hz": self.k_crit_chatter_hz, "controller": self.controller,
                "coupling": self.coupling, "anisotropy": self.anisotropy,
                "speeds_hz": self.speeds_hz.tolist(),
                "k_lobe_n_per_um": (self.k_lobe * 1e-6).tolist(),
                "k_lobe_true_n_per_um": (self.k_lobe_true * 1e-6).tolist(),
                "k_lobe_printed_n_per_um": (self.k_lobe_printed * 1e-6).tolist(),
                "chatter_hz": self.chatter_hz.tolist(), "chatter_hz_true": self.chatter_hz_true.tolist()}


def lobes_of(model: TipCompliance, truth: TipCompliance, speeds_hz: Sequence[float], controller: str) -> LobesResult:
    """The lobes and critical stiffnesses of the model's and the rig's compliance at ``speeds_hz``."""
    speeds = np.asarray(speeds_hz, dtype=float)
    if speeds.size == 0 or not np.all(speeds > 0.0):
        raise AnalysisError(f"speeds_hz: got {speeds.tolist()}; accepted: spin speeds above 0 Hz")
    turning, turning_true = stability_lobes(model, speeds), stability_lobes(truth, speeds)
    printed, printed_true = stability_lobes(model, speeds, "stationary"), stability_lobes(truth, speeds, "stationary")
    crit, crit_true = critical_stiffness(model), critical_stiffness(truth)
    anisotropy = max(cutter_compliance(model, s).anisotropy for s in speeds)
    arr = lambda lobes, key: np.array([getattr(lb, key) for lb in lobes])  # noqa: E731
    return LobesResult(speeds, arr(turning, "stiffness_n_per_m"), arr(turning_true, "stiffness_n_per_m"),
                       arr(printed, "stiffness_n_per_m"), arr(printed_true, "stiffness_n_per_m"),
                       arr(turning, "chatter_hz"), arr(turning_true, "chatter_hz"),
                       crit.stiffness_n_per_m, crit_true.stiffness_n_per_m, crit.chatter_hz,
                       model.coupling, float(anisotropy), controller)


def loop_system(controller_file: str | Path, addon_file: str | Path | None = None, addon_mode: str | None = None,
                expected_Ts: float | None = None):
    """The tip's loop controller as a system, ``u = -K y``: the LQGi's K_lq, or with an add-on K_rep of
    eq. 3.7 with its internal model ``addon_mode`` (the file's first by default); with the controller
    file, the add-on design (or None) and the model's kind."""
    from amb_control.addon_analysis import addon_feedback_controller
    from amb_control.addon_file import load_addon_design
    from amb_control.analysis import controller_from_2dof
    from amb_control.stabilizer import load_controller_checked
    from amb_ident.model_file import SystemMatrices

    cf = load_controller_checked(controller_file, expected_Ts=expected_Ts)
    if addon_file is None:
        return controller_from_2dof(SystemMatrices(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts)), cf, None, None
    addon = load_addon_design(addon_file)
    kind = addon_mode or next(iter(addon.models))
    if kind not in addon.models:
        raise AnalysisError(f"addon mode: got {kind!r}; accepted: one of {', '.join(addon.models)} "
                            f"(the internal models of {addon_file})")
    return addon_feedback_controller(cf, addon.F, addon.models[kind]), cf, addon, kind


def loop_controller(controller_file: str | Path, freqs_hz: np.ndarray, addon_file: str | Path | None = None,
                    addon_mode: str | None = None, expected_Ts: float | None = None):
    """The tip's loop controller on ``freqs_hz``: the LQGi's K_lq (a system) or, with an add-on, K_rep
    of eq. 3.7 on the grid (``addon_controller_response``: from responses, cheaper than K_rep's
    states); and a label."""
    from amb_control.addon_analysis import addon_controller_response

    label = Path(controller_file).name
    if addon_file is None:
        return loop_system(controller_file, expected_Ts=expected_Ts)[0], label
    _, cf, addon, kind = loop_system(controller_file, addon_file, addon_mode, expected_Ts)
    return (addon_controller_response(cf, addon.F, addon.models[kind], freqs_hz),
            f"{label} + {kind} ({Path(addon_file).name})")


def design_lobes(model_file: str | Path, controller_file: str | Path, speeds_hz: Sequence[float],
                 addon_file: str | Path | None = None, addon_mode: str | None = None,
                 rig_file: str | None = None) -> LobesResult:
    """``lobes_of`` the identified model in ``model_file`` (it must carry the tip's B_w, C_w) with
    the LQGi of ``controller_file``, or with it and the add-on's internal model ``addon_mode`` of
    ``addon_file`` (its only or first one by default), against the rig's linearization at 0 Hz."""
    from amb_driver.rig import load_rig
    from amb_driver.simulator import Simulator
    from amb_ident.model_file import load_model

    model = load_model(model_file)
    if model.tip_input is None or model.tip_output is None:
        raise AnalysisError(f"model {model_file}: it has no tip matrices (B_w, C_w of eq. 2.18); identify it "
                            "with the hammer test (`identify run`) to predict chatter")
    f = lobe_frequencies()
    K, label = loop_controller(controller_file, f, addon_file, addon_mode, expected_Ts=model.Ts)
    P = model.plant
    ident = tip_compliance(P.A, P.B, P.C, model.tip_input, model.tip_output, K, f, model.Ts)
    truth = tip_compliance_of_plant(Simulator(load_rig(rig_file)).linearize(0.0), K, f)
    return lobes_of(ident, truth, speeds_hz, label)


#: The grid of the cutting experiment's lobes: 1 Hz, within 0.5 % of ``lobe_frequencies``' default
#: at 100 and 150 Hz spin (the crossings are interpolated between grid points).
RIG_LOBE_STEP_HZ = 1.0


@dataclass(frozen=True)
class RigCut:
    """The cut at one spin on the rig's true linearization with the loop's controller: its
    turning cutter's lobe, and the loop that gives the cut's roots at any K_cl."""

    lobe: Lobe
    loop: TipLoop
    compliance: TipCompliance

    def roots(self, k_cl: float) -> list[ChatterRoot]:
        """The cut's roots at ``k_cl`` (N/m), fastest-growing first (``chatter_roots``)."""
        return chatter_roots(self.loop, self.compliance, self.lobe.spin_hz, k_cl)


def rig_cuts(controller_file: str | Path, speeds_hz: Sequence[float], addon_file: str | Path | None = None,
             addon_mode: str | None = None, rig_file: str | None = None) -> list[RigCut]:
    """The turning cutter's lobes and roots at ``speeds_hz`` from the rig's true linearization at each
    speed (gyroscopics included) with the LQGi, or LQGi plus add-on (K_rep's states): what the
    cutting experiment cuts by."""
    from amb_driver.rig import load_rig
    from amb_driver.simulator import Simulator

    f = lobe_frequencies(step_hz=RIG_LOBE_STEP_HZ)
    K = loop_system(controller_file, addon_file, addon_mode)[0]
    sim = Simulator(load_rig(rig_file))
    cuts = []
    for s in speeds_hz:
        loop = tip_loop_of_plant(sim.linearize(s), K)
        compliance = loop.compliance(f)
        cuts.append(RigCut(stability_lobe(compliance, s), loop, compliance))
    return cuts


def save_lobes(path: str | Path, result: LobesResult) -> Path:
    """The lobes file: the per-speed arrays and the summary as JSON metadata."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"format_version": LOBES_FORMAT_VERSION, "kind": "stability_lobes", "units": "N/m, Hz",
            **{k: v for k, v in result.summary().items() if not isinstance(v, list)}}
    with open(path, "wb") as fh:
        np.savez(fh, speeds_hz=result.speeds_hz, k_lobe=result.k_lobe, k_lobe_true=result.k_lobe_true,
                 k_lobe_printed=result.k_lobe_printed, k_lobe_printed_true=result.k_lobe_printed_true,
                 chatter_hz=result.chatter_hz, chatter_hz_true=result.chatter_hz_true,
                 metadata=np.array(json.dumps(meta)))
    return path


def plot_lobes(result: LobesResult, path: str | Path) -> Path:
    """Figs. 4.4-4.5: the lobes against spin (model and rig, turning cutter and printed form, with
    K_crit) and the predicted chatter frequency against spin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.speeds_hz
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    a.plot(s, result.k_lobe * 1e-6, label="turning cutter, identified model")
    a.plot(s, result.k_lobe_true * 1e-6, "--", label="turning cutter, rig")
    a.plot(s, result.k_lobe_printed * 1e-6, label="eq. 4.13 as printed, identified model")
    a.plot(s, result.k_lobe_printed_true * 1e-6, ":", label="eq. 4.13 as printed, rig")
    a.axhline(result.k_crit * 1e-6, color="k", lw=0.8, label=f"K_crit (eq. 4.14) {result.k_crit * 1e-6:.2f} N/um")
    finite = np.concatenate([v[np.isfinite(v)] for v in (result.k_lobe, result.k_lobe_true)])
    if finite.size:
        a.set_ylim(0.0, min(3.0 * float(np.median(finite)), float(finite.max())) * 1.1e-6)
    a.set_ylabel("limiting K_cl, N/um")
    a.set_title(f"Stability lobes: {result.controller}")
    a.legend(fontsize=8)
    b.plot(s, result.chatter_hz, ".", ms=3, label="identified model")
    b.plot(s, result.chatter_hz_true, "x", ms=3, label="rig")
    b.set_xlabel("spin, Hz")
    b.set_ylabel("chatter frequency, Hz")
    b.legend(fontsize=8)
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

