"""Decoupling adaptive disturbance rejection (sec. 7.5): an offline delayed inverse G_delta^-1 of
the LQGi's closed loop G (weighted H-infinity, eq. 7.27), which decouples the loop
(G G_delta^-1 ~ z^-d I, eq. 7.28), and a d-step-ahead adaptive predictor of the disturbance on the
decoupled loop (eq. 7.29), the multichannel lattice of ``amb_control.lattice_rls``.

**The inverse.** Eq. 7.27 is the model matching of ch. 3 with other weights:
``inversion.model_matching_plant`` with the delay d as its look-ahead, a second-order Butterworth
low-pass W1 on the matching error (the inverse inverts below its corner) and W2 = alpha + g HP on
the inverse (a second-order high-pass from ``rolloff_hz`` rising to g: the inverse rolls off where
the model is not known), solved by ``inversion.hinf_model_matching``. Two presets compare as
figs. 7.22-7.24 do: ``aggressive`` (W1 to 1 kHz, no roll-off) and ``robust`` (W1 to 450 Hz,
rolling off from 1.5 kHz), the default.

**The checks.** Eq. 7.30, sigma_max(z^-d I - G G_delta^-1), is the decoupled loop's sensitivity
with a perfect predictor; eq. 7.31, sigma_max(G_delta^-1 G W_r), bounds the loop's gain against
the model error W_r (eq. 2.14), and the condition of eq. 7.25 asks its peak below 1 (the
predictor's ideal gain is 1: a pure advance). A design whose peak is not below 1 is refused.

**The runtime.** The disturbance estimate is the RHAC's (G's state driven by the corrections,
``amb_control.rhac``): w^_k = (y_k - r_k) - C x^_k. The add-on answers y_k with c_{k+1} =
G_delta^-1 applied to s_{k+1} = -w^_{k+1+d}: then G c ~ z^-d s = -w. So the predictor looks
d + 1 samples past the newest estimate: the lattice adapts on (regressor from w^_{k-d-1}, target
w^_k) and ``filter`` applies it to the regressor from w^_k.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amb_control.addon_runtime import InversionStage, deliver
from amb_control.disturbance_prediction import DisturbancePrediction, PredictiveAddon
from amb_control.errors import DesignError
from amb_control.lattice_rls import LatticeSettings


@dataclass(frozen=True)
class InverseWeights:
    """The weights of eq. 7.27 (module docstring): the delay d (samples), W1's corner (Hz), W2's
    constant ``alpha`` and its high-pass roll-off (corner ``rolloff_hz``, gain ``rolloff_gain``;
    0: none), and the unweighted ``floor`` that keeps the inverse small where W1 is."""

    delay: int = 10
    error_lowpass_hz: float = 450.0
    alpha: float = 1e-5
    rolloff_hz: float = 1500.0
    rolloff_gain: float = 1e-4
    floor: float = 1e-3

    def __post_init__(self) -> None:
        if not isinstance(self.delay, int) or isinstance(self.delay, bool) or not 1 <= self.delay <= 100:
            raise DesignError(f"InverseWeights.delay: {self.delay!r}; accepted: an integer in [1, 100] samples")
        for name, lo, hi in (("error_lowpass_hz", 1.0, 5000.0), ("alpha", 1e-9, 1e3), ("rolloff_hz", 1.0, 5000.0),
                             ("rolloff_gain", 0.0, 1e3), ("floor", 1e-6, 10.0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and lo <= value <= hi):
                raise DesignError(f"InverseWeights.{name}: {value!r}; accepted: [{lo:g}, {hi:g}]")


PRESETS = {
    "robust": InverseWeights(),
    "aggressive": InverseWeights(error_lowpass_hz=600.0, alpha=1e-6, rolloff_hz=2000.0, rolloff_gain=3e-6),
}


def inverse_weights(weights: InverseWeights, Ts: float):
    """(W1, W2) as SISO state spaces."""
    from amb_control.inversion import butterworth_weight, rolloff_weight

    fs = 1.0 / Ts
    for name in ("error_lowpass_hz", "rolloff_hz"):
        if not getattr(weights, name) < 0.5 * fs:
            raise DesignError(f"InverseWeights.{name}: {getattr(weights, name):g} Hz; accepted: below the "
                              f"Nyquist frequency {0.5 * fs:g} Hz")
    W1 = butterworth_weight(weights.error_lowpass_hz, "lowpass", Ts)
    return W1, rolloff_weight(weights.alpha, weights.rolloff_hz, weights.rolloff_gain, Ts)


def design_inverse(G, weights: InverseWeights, log=lambda s: None):
    """G_delta^-1 of eq. 7.27 for G: (F, the achieved weighted norm)."""
    from amb_control.inversion import hinf_model_matching, model_matching_plant

    W1, W2 = inverse_weights(weights, G.dt)
    return hinf_model_matching(model_matching_plant(G, weights.delay, W2, W1, weights.floor), G.noutputs, 0.02, log)


def matching_error(G, F, delay: int, freqs_hz) -> np.ndarray:
    """sigma_max(z^-d I - G G_delta^-1) of eq. 7.30 on ``freqs_hz``."""
    from amb_control.adaptive_im import matching_error_sigma

    return matching_error_sigma(G, F, delay, freqs_hz)


def robustness(G, F, W_r, freqs_hz) -> np.ndarray:
    """sigma_max(G_delta^-1 G W_r) of eq. 7.31 on ``freqs_hz`` (eq. 7.25 asks it below 1)."""
    from amb_ident.error_bound import frequency_response

    FG = frequency_response(F, freqs_hz) @ frequency_response(G, freqs_hz)
    if W_r is not None:
        FG = FG @ frequency_response(W_r, freqs_hz)
    return np.linalg.norm(FG, ord=2, axis=(1, 2))


def require_robust(peak: float, at_hz: float, path="the design") -> None:
    """Eq. 7.25: refuse (``DesignError``) a peak of eq. 7.31 that is not below 1, with the margin."""
    if not peak < 1.0:
        raise DesignError(f"{path}: the decoupling inverse breaks eq. 7.25 against W_r: sigma_max(G_delta^-1 G W_r) "
                          f"peaks at {peak:.3f} at {at_hz:.4g} Hz, margin {1.0 - peak:+.3f} (must be positive)")


class DecouplingAddon(PredictiveAddon):
    """The decoupling add-on's runtime (module docstring): ``step(y_k, r_k)`` returns c_{k+1}; the
    estimate, the lattice and the in-place switch of adaptation are ``DisturbancePrediction``'s."""

    def __init__(self, G, F, delay: int, lattice: LatticeSettings, adapting: bool = True) -> None:
        if lattice.outputs != lattice.channels:
            raise DesignError(f"decoupling: the lattice predicts its input: outputs {lattice.outputs} "
                              f"must equal channels {lattice.channels}")
        self.prediction = DisturbancePrediction(G, delay + 1, lattice, adapting)
        self._F = InversionStage(F)
        self.delay = delay
        self._c = np.zeros(lattice.channels)

    def reset(self) -> None:
        self.prediction.reset()
        self._F.reset()
        self._c[:] = 0.0

    def step(self, y, r=None, out: np.ndarray | None = None, sample=None) -> np.ndarray:
        """Take y_k and r_k (m); return c_{k+1} (m). ``sample`` is not needed (no encoder)."""
        pred = self.prediction
        window = pred.estimate(y, r)                       # w^_{k-d-1} .. w^_k
        s_next = -pred.predict(window, window[-1])         # -w^_{k+d+1}
        pred.advance(self._c)
        c = self._F.step(s_next)
        self._c[:] = c
        return deliver(c, out)
