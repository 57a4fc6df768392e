"""The loop with a plug-in add-on, analysed against the LQGi alone (sec. 3.1.2, 3.2.1, 3.3.1):
G of eq. 2.34, ``K_rep`` of eq. 3.7, and S and T of eq. 3.6-3.8 on a frequency grid."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from amb_control.analysis import controller_from_2dof
from amb_control.controller_file import ControllerFile
from amb_control.internal_model import InternalModel
from amb_control.inversion import InversionFilter, stability_norm
from amb_control.lqgi import reference_closed_loop

if TYPE_CHECKING:
    import control


def _freq_response(sys: control.StateSpace, freqs_hz) -> np.ndarray:
    """``sys(e^{j 2 pi f Ts})`` as ``(nf, p, m)``."""
    from amb_ident.error_bound import frequency_response
    return frequency_response(sys, freqs_hz)


def lqgi_closed_loop(cf: ControllerFile) -> control.StateSpace:
    """G(z) of eq. 2.34 for a controller file."""
    return reference_closed_loop(cf.plant, cf.weighting, cf.K)


def addon_feedback_controller(cf: ControllerFile, F: control.StateSpace,
                              model: InternalModel) -> control.StateSpace:
    """``K_rep`` of eq. 3.7 with ``u = -K_rep y`` at ``r = 0``: the LQGi with ``c = F D (-y)`` added
    to its reference (the two share the LQGi's states, so this is one interconnection)."""
    import control

    p = cf.plant.noutputs
    ctrl = control.ss(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts)
    FD = control.series(model.state_space(p), F)                       # y -> F D y
    eye = control.ss([], [], [], np.eye(p), cf.Ts)
    # inputs of the 2-DOF controller: [y; r - y] with r = c = -F D y
    pre = control.ss([], [], [], np.vstack([np.eye(p), -np.eye(p)]), cf.Ts)
    lower = control.ss([], [], [], np.vstack([np.zeros((p, p)), -np.eye(p)]), cf.Ts)
    to_inputs = control.parallel(control.series(eye, pre), control.series(FD, lower))
    return -control.series(to_inputs, ctrl)


def addon_controller_response(cf: ControllerFile, F: control.StateSpace, model: InternalModel,
                              freqs_hz) -> np.ndarray:
    """``K_rep(e^{jw}) = K_lq + C_1 F D`` (eq. 3.7), ``(nf, m, p)``; C_1 is the LQGi's reference path."""
    import control

    p = cf.plant.noutputs
    ctrl = control.ss(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts)
    K_lq = _freq_response(controller_from_2dof(ctrl), freqs_hz)
    C1 = _freq_response(control.ss(cf.Ac, np.asarray(cf.Bc)[:, p:], cf.Cc, np.asarray(cf.Dc)[:, p:], cf.Ts),
                        freqs_hz)
    Fr = _freq_response(F, freqs_hz)
    d = model.response(freqs_hz)
    return K_lq + (C1 @ Fr) * d[:, None, None]


def loop_responses(P: np.ndarray, K: np.ndarray, W_r: np.ndarray | None):
    """``S = (I + P K)^-1`` (eq. 3.6) and ``T = -K (I + P K)^-1 P W_r`` (eq. 3.8) from responses."""
    eye = np.eye(P.shape[1])
    S = np.linalg.inv(eye + P @ K)
    T = -K @ S @ P
    if W_r is not None:
        T = T @ W_r
    return S, T


@dataclass
class AddonAnalysis:
    """Eq. 3.2/3.11 on the nominal model, and S, T of eq. 3.6-3.8 beside the LQGi alone."""

    kind: str
    stability_norm: float
    robust_peak: float
    lqgi_robust_peak: float
    freqs_hz: np.ndarray
    sensitivity: np.ndarray        # sigma_max(S_rep) per frequency
    robustness: np.ndarray         # sigma_max(T_rep)
    lqgi_sensitivity: np.ndarray
    lqgi_robustness: np.ndarray

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, "stability_norm": self.stability_norm, "robust_peak": self.robust_peak,
                "lqgi_robust_peak": self.lqgi_robust_peak, "robustly_stable": self.robust_peak < 1.0}


def analysis_grid(Ts: float, model: InternalModel | None = None) -> np.ndarray:
    """The loop-analysis grid plus points beside every internal-model peak (where S dips and T rises)."""
    from amb_control.analysis import default_frequency_grid
    grid = [default_frequency_grid(Ts)]
    nyq = 0.5 / Ts
    if model is not None:
        if "base_hz" in model.parameters:
            base = model.parameters["base_hz"]
            centres = base * np.arange(1, int(min(3000.0, nyq) / base))
        else:
            centres = np.asarray(model.parameters.get("targets_hz", []), float)
        for c in centres:
            grid.append(c + np.array([-3.0, -1.0, -0.3, 0.3, 1.0, 3.0]))
    g = np.unique(np.concatenate(grid))
    return g[(g > 0) & (g < nyq)]


def analyze_addon(cf: ControllerFile, inversion: InversionFilter, model: InternalModel,
                  freqs_hz=None) -> AddonAnalysis:
    """The figures of sec. 3.1.2 for one internal model, against the controller file's nominal model."""
    import control

    G = lqgi_closed_loop(cf)
    norm = stability_norm(G, inversion.F, model.preview, model.weight())
    f = analysis_grid(cf.Ts, model) if freqs_hz is None else np.asarray(freqs_hz, float)
    P = _freq_response(cf.plant, f)
    W = _freq_response(cf.error_bound, f) if cf.error_bound is not None else None
    ctrl = control.ss(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts)
    S0, T0 = loop_responses(P, _freq_response(controller_from_2dof(ctrl), f), W)
    S, T = loop_responses(P, addon_controller_response(cf, inversion.F, model, f), W)
    sv = lambda M: np.linalg.svd(M, compute_uv=False)[:, 0]  # noqa: E731
    t, t0 = sv(T), sv(T0)
    return AddonAnalysis(model.kind, norm, float(t.max()), float(t0.max()), f, sv(S), t, sv(S0), t0)

