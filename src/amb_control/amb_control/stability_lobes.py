"""Chatter prediction: the tip's closed-loop compliance and the stability lobes (sec. 4.2.1-4.2.2).

With the stabilizer closing the loop at r = 0, the tip force w reaches the tip displacement z through

    G(z) = lft(P(z), K(z))                                                   (eq. 4.10)

of the augmented plant (eq. 2.18: A, B, C with the tip input B_w and output C_w) and the feedback
``u = -K_lq y``. Its two axes are nearly independent, G ~ g(z) I (eq. 4.11); ``TipCompliance``
reports how far off the diagonal G is, so the SISO reduction is measured, not assumed.

The regenerative cut closes a second loop around g: the tool pushes back with K_cl (r_c(t) -
r_c(t - tau)) (``amb_driver.cutting``, eq. 4.6-4.12), so the cut is stable while

    1 + K_cl g(e^{j w Ts}) (1 - e^{-j w tau}) != 0,   tau = 1 / Omega.

At a spin speed the limit is the gain margin of L = g (1 - e^{-j w tau}): 1/|L| at the leftmost
crossing of the negative real axis (eq. 4.13; the delay is taken at the exact revolution time, so N =
1 / (Omega Ts) need not be whole). At such a crossing K_cl = -1 / (2 Re g(w)) whatever the speed, so
the limit over all speeds, the critical stiffness below which no speed chatters, is 1 / (2 max(-Re
g)) (the worst case e^{-j w tau} = -1 of eq. 4.14; eq. 4.14 as printed evaluates |g| at g's phase
crossover instead, which ``critical_stiffness`` reports too: it bounds the true critical value from
above). The frequency where the limit is met is the predicted chatter frequency.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import control
import numpy as np

from amb_control.errors import AnalysisError
from amb_ident.identification_settings import IdentificationSettings
from amb_ident.tip import tip_responses

N_CURRENTS = 4  # the plant's first four inputs are the coil currents, its first four outputs the sensors


def lobe_frequencies(band_hz: tuple[float, float] | None = None, step_hz: float = 0.25) -> np.ndarray:
    """The grid the lobes are computed on: by default the identification's ``tip_band_hz`` (50 Hz-2.2
    kHz), the band in which B_w and C_w are fitted to the hammer test (eq. 2.22-2.24). Outside it
    the identified g is not measured: below it the fit's static error made Re g of a demo model
    strongly negative at 22 Hz, a spurious lobe at a hundredth of the true critical stiffness."""
    lo, hi = IdentificationSettings().tip_band_hz if band_hz is None else band_hz
    if not 0.0 < lo < hi or not step_hz > 0.0:
        raise AnalysisError(f"band_hz: got {band_hz!r} with step {step_hz!r}; accepted: 0 < low < high, step > 0")
    return np.arange(lo, hi + 0.5 * step_hz, step_hz)


@dataclass(frozen=True)
class TipCompliance:
    """G(e^{j w Ts}) from tip force (V, W) to tip displacement (V, W), m/N, on ``freqs_hz``."""

    freqs_hz: np.ndarray
    G: np.ndarray  # (len(freqs_hz), 2, 2)

    @property
    def g(self) -> np.ndarray:
        """The SISO compliance of eq. 4.11: the mean of G's two diagonal terms."""
        return 0.5 * (self.G[:, 0, 0] + self.G[:, 1, 1])

    @property
    def coupling(self) -> float:
        """The peak of G's off-diagonal terms over the peak of its diagonal terms on the grid: how
        well G = g I holds (0 for two independent axes). Peaks, not a ratio per frequency, which an
        antiresonance of the diagonal would make large where neither term matters."""
        off = max(np.abs(self.G[:, 0, 1]).max(), np.abs(self.G[:, 1, 0]).max())
        return float(off / max(np.abs(self.G[:, 0, 0]).max(), np.abs(self.G[:, 1, 1]).max()))


def tip_compliance(A, B, C, Bw, Cw, K: control.StateSpace | np.ndarray, freqs_hz, Ts: float) -> TipCompliance:
    """G of eq. 4.10 for the plant ``A, B, C`` with the tip's ``Bw, Cw`` (eq. 2.18) under ``u = -K y``:
    ``K`` the LQGi's ``K_lq`` (a system), or its response on ``freqs_hz``, ``(nf, 4, 4)``, such as
    ``K_rep`` of an add-on loop (``addon_analysis.addon_controller_response``, eq. 3.7)."""
    freqs = np.asarray(freqs_hz, dtype=float)
    _, Hz = tip_responses(A, B, C, Bw, Cw, freqs, Ts, controller=K)
    if Hz.shape[1:] != (2, 2):
        raise AnalysisError(f"the tip has {Hz.shape[1]} outputs and {Hz.shape[2]} inputs; expected 2 and 2 (V, W)")
    return TipCompliance(freqs, Hz)


def tip_compliance_of_plant(plant: control.StateSpace, K: control.StateSpace | np.ndarray, freqs_hz) -> TipCompliance:
    """``tip_compliance`` of a 6x6 plant whose last two inputs are the tip forces and last two
    outputs the tip displacements (``Simulator.linearize``, the rig's true linearization)."""
    A, B, C, D = (np.asarray(m, dtype=float) for m in (plant.A, plant.B, plant.C, plant.D))
    if B.shape[1] != N_CURRENTS + 2 or C.shape[0] != N_CURRENTS + 2:
        raise AnalysisError(f"a plant with tips has 6 inputs and 6 outputs, got {B.shape[1]} and {C.shape[0]}")
    if np.any(D):
        raise AnalysisError("the plant with tips must be strictly proper (D = 0), as the rig's linearization is")
    return tip_compliance(A, B[:, :N_CURRENTS], C[:N_CURRENTS], B[:, N_CURRENTS:], C[N_CURRENTS:], K,
                          freqs_hz, float(plant.dt))


@dataclass(frozen=True)
class Lobe:
    """The stability limit at one spin speed (eq. 4.13): the largest stable K_cl (N/m; inf if the
    cut is stable at any stiffness there) and the frequency it chatters at past it (Hz)."""

    spin_hz: float
    stiffness_n_per_m: float
    chatter_hz: float


def _negative_real_crossings(freqs: np.ndarray, L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where L crosses the negative real axis between grid points (linear interpolation): the
    crossing frequencies and the real parts there."""
    im = L.imag
    i = np.nonzero(np.signbit(im[:-1]) != np.signbit(im[1:]))[0]
    t = im[i] / (im[i] - im[i + 1])
    re = L.real[i] + t * (L.real[i + 1] - L.real[i])
    f = freqs[i] + t * (freqs[i + 1] - freqs[i])
    keep = re < 0.0
    return f[keep], re[keep]


def stability_lobe(compliance: TipCompliance, spin_hz: float) -> Lobe:
    """The limiting linear cutting stiffness at ``spin_hz`` (eq. 4.13)."""
    if not spin_hz > 0.0:
        raise AnalysisError(f"spin_hz: a lobe needs the spindle turning; got {spin_hz!r}")
    f = compliance.freqs_hz
    L = compliance.g * (1.0 - np.exp(-2j * math.pi * f / spin_hz))
    fc, re = _negative_real_crossings(f, L)
    if fc.size == 0:
        return Lobe(float(spin_hz), math.inf, math.nan)
    worst = int(np.argmin(re))  # the leftmost crossing: the smallest gain margin
    return Lobe(float(spin_hz), float(-1.0 / re[worst]), float(fc[worst]))


def stability_lobes(compliance: TipCompliance, speeds_hz: Sequence[float]) -> list[Lobe]:
    """``stability_lobe`` at every speed (figs. 4.4-4.5)."""
    return [stability_lobe(compliance, s) for s in speeds_hz]


@dataclass(frozen=True)
class CriticalStiffness:
    """Below ``stiffness_n_per_m`` no spin speed chatters (1 / (2 max(-Re g)), at ``chatter_hz``);
    ``eq_4_14_n_per_m`` is eq. 4.14 as printed, 1 / |2 g| at g's phase crossover (``phase_crossover_hz``)."""

    stiffness_n_per_m: float
    chatter_hz: float
    eq_4_14_n_per_m: float
    phase_crossover_hz: float


def critical_stiffness(compliance: TipCompliance) -> CriticalStiffness:
    """The speed-independent critical stiffness of the cut (module docstring, eq. 4.14)."""
    g = compliance.g
    i = int(np.argmin(g.real))
    if not g.real[i] < 0.0:
        raise AnalysisError("the tip compliance has no negative real part on the grid: no regenerative limit")
    fc, re = _negative_real_crossings(compliance.freqs_hz, g)
    printed, f_cp = (math.inf, math.nan) if fc.size == 0 else (float(-0.5 / re.min()), float(fc[np.argmin(re)]))
    return CriticalStiffness(float(-0.5 / g.real[i]), float(compliance.freqs_hz[i]), printed, f_cp)
