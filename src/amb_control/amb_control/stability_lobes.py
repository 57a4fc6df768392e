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

The dissertation's reduction holds for a tool that stands still, as on a lathe. A boring tool turns
with the rotor: the chip is measured along the cutter's direction e(theta) = [cos theta, sin theta]
(eq. 4.8), and the force acts along it (eq. 4.9), so r_c = e' G (e F_c) with e turning at Omega. For
an isotropic G (G = [[a, b], [-b, a]], the symmetric rotor with gyroscopics) that is exactly linear
and time-invariant in the cutter's frame, with the compliance

    g_c(w) = 1/4 ([1, j] G(w + Omega) [1, -j]' + [1, -j] G(w - Omega) [1, j]')

(the forward whirl seen at w + Omega, the backward at w - Omega; for G = g I it is (g(w + Omega) +
g(w - Omega)) / 2): a sharp mode splits into two of half the height, so the turning tool tolerates
up to twice the stiffness the printed lobes allow. ``stability_lobe`` takes the turning tool by
default (``tool="rotating"``, what the simulated rig cuts with; a chatter at w in the cutter's frame
is seen by the stationary probes at the dominant image, w + Omega or |w - Omega|), and the printed
form with ``tool="stationary"``. What G has beyond the isotropic form makes the cut periodic in
2 Omega; ``CutterCompliance.anisotropy`` measures it, so that reduction too is measured.

A lobe says where the cut turns unstable, not how it chatters past that: at a K_cl above the lobe
more than one crossing may be passed. ``chatter_roots`` solves the characteristic equation above
for s off the imaginary axis (G on the closed loop's state space, ``TipLoop``), so each unstable
root comes with its growth rate and frequency.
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


def _plant_with_tips(plant: control.StateSpace) -> tuple[np.ndarray, ...]:
    """``A, B_u, C_y, B_w, C_w`` of a 6x6 plant whose last two inputs are the tip forces and last two
    outputs the tip displacements (``Simulator.linearize``, the rig's true linearization)."""
    A, B, C, D = (np.asarray(m, dtype=float) for m in (plant.A, plant.B, plant.C, plant.D))
    if B.shape[1] != N_CURRENTS + 2 or C.shape[0] != N_CURRENTS + 2:
        raise AnalysisError(f"a plant with tips has 6 inputs and 6 outputs, got {B.shape[1]} and {C.shape[0]}")
    if np.any(D):
        raise AnalysisError("the plant with tips must be strictly proper (D = 0), as the rig's linearization is")
    return A, B[:, :N_CURRENTS], C[:N_CURRENTS], B[:, N_CURRENTS:], C[N_CURRENTS:]


def tip_compliance_of_plant(plant: control.StateSpace, K: control.StateSpace | np.ndarray, freqs_hz) -> TipCompliance:
    """``tip_compliance`` of a 6x6 plant with tips (``_plant_with_tips``)."""
    A, Bu, Cy, Bw, Cz = _plant_with_tips(plant)
    return tip_compliance(A, Bu, Cy, Bw, Cz, K, freqs_hz, float(plant.dt))


TOOLS = ("rotating", "stationary")


@dataclass(frozen=True)
class CutterCompliance:
    """The chip-thickness loop's compliance in the turning cutter's frame at one spin (module
    docstring): ``g`` on ``freqs_hz`` (NaN where G is not known at both images), its forward and
    backward parts, and ``anisotropy``, the peak of the 2 Omega-periodic part over the peak of g."""

    spin_hz: float
    freqs_hz: np.ndarray
    g: np.ndarray
    forward: np.ndarray
    backward: np.ndarray
    anisotropy: float


def _G_at(compliance: TipCompliance, nu: np.ndarray) -> np.ndarray:
    """G at signed frequencies nu (Hz), interpolated on the grid (G(-w) = conj G(w)); NaN off it."""
    a = np.abs(nu)
    out = np.empty((nu.size, 2, 2), dtype=complex)
    f = compliance.freqs_hz
    for i in range(2):
        for j in range(2):
            gij = compliance.G[:, i, j]
            out[:, i, j] = (np.interp(a, f, gij.real, left=np.nan, right=np.nan)
                            + 1j * np.interp(a, f, gij.imag, left=np.nan, right=np.nan))
    out[nu < 0] = out[nu < 0].conj()
    return out


_P, _Q = np.array([1.0, 1.0j]), np.array([1.0, -1.0j])


def _images(plus: np.ndarray, minus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """g_c's forward and backward parts (module docstring) from G at w + Omega and at w - Omega
    (``(..., 2, 2)``): 1/4 [1, j] G(w + Omega) [1, -j]' and 1/4 [1, -j] G(w - Omega) [1, j]'."""
    return (0.25 * np.einsum("i,...ij,j->...", _P, plus, _Q), 0.25 * np.einsum("i,...ij,j->...", _Q, minus, _P))


def _seen_at(cutter_hz: float, forward: complex, backward: complex, spin_hz: float) -> tuple[float, str]:
    """The frequency the stationary probes see a chatter at ``cutter_hz`` in the cutter's frame at,
    and its whirl: the forward part whirls forward at w + Omega; the backward part whirls backward
    at w - Omega (forward at Omega - w when the cutter's frequency is below the spin)."""
    if abs(forward) >= abs(backward):
        return cutter_hz + spin_hz, "forward"
    return abs(cutter_hz - spin_hz), "backward" if cutter_hz > spin_hz else "forward"


def cutter_compliance(compliance: TipCompliance, spin_hz: float) -> CutterCompliance:
    """g_c of the turning cutter at ``spin_hz`` (module docstring), on the cutter's-frame frequencies
    from one grid step up to the grid's top, in the grid's step; NaN where an image w +- Omega is off
    the grid (G is not known there)."""
    f = compliance.freqs_hz
    step = float(f[1] - f[0]) if f.size > 1 else 1.0
    w = np.arange(step, f[-1] + 0.5 * step, step)
    plus, minus = _G_at(compliance, w + spin_hz), _G_at(compliance, w - spin_hz)
    forward, backward = _images(plus, minus)
    # the parts turning at +-2 Omega in the cutter's frame: zero for an isotropic G
    periodic = np.maximum(np.abs(0.25 * np.einsum("i,fij,j->f", _Q, plus, _Q)),
                          np.abs(0.25 * np.einsum("i,fij,j->f", _P, minus, _P)))
    g = forward + backward
    peak = np.nanmax(np.abs(g))
    return CutterCompliance(float(spin_hz), w, g, forward, backward, float(np.nanmax(periodic) / peak))


@dataclass(frozen=True)
class Lobe:
    """The stability limit at one spin speed (eq. 4.13): the largest stable K_cl (N/m; inf if the
    cut is stable at any stiffness there), the frequency the probes see it chatter at past it
    (``chatter_hz``, Hz, the stationary frame) and the chip thickness's (``cutter_hz``, the cutter's
    frame: the same for a stationary tool), and the chatter's ``whirl`` (forward or backward)."""

    spin_hz: float
    stiffness_n_per_m: float
    chatter_hz: float
    cutter_hz: float = math.nan
    whirl: str = ""


def _negative_real_crossings(freqs: np.ndarray, L: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where L crosses the negative real axis between grid points (linear interpolation; NaN
    points, where L is not known, break the curve): the crossing frequencies, the real parts there
    and the grid index before each."""
    im = L.imag
    i = np.nonzero((np.signbit(im[:-1]) != np.signbit(im[1:])) & np.isfinite(im[:-1]) & np.isfinite(im[1:]))[0]
    t = im[i] / (im[i] - im[i + 1])
    re = L.real[i] + t * (L.real[i + 1] - L.real[i])
    f = freqs[i] + t * (freqs[i + 1] - freqs[i])
    keep = re < 0.0
    return f[keep], re[keep], i[keep]


def _regenerative_crossings(freqs: np.ndarray, g: np.ndarray, spin_hz: float):
    """``_negative_real_crossings`` of L = g (1 - e^{-j w tau}), tau one revolution (eq. 4.13)."""
    return _negative_real_crossings(freqs, g * (1.0 - np.exp(-2j * math.pi * freqs / spin_hz)))


def stability_lobe(compliance: TipCompliance, spin_hz: float, tool: str = "rotating") -> Lobe:
    """The limiting linear cutting stiffness at ``spin_hz`` (eq. 4.13), for a cutter turning with the
    rotor (``rotating``, g_c of the module docstring) or standing still (``stationary``, g as printed)."""
    if not spin_hz > 0.0:
        raise AnalysisError(f"spin_hz: a lobe needs the spindle turning; got {spin_hz!r}")
    if tool not in TOOLS:
        raise AnalysisError(f"tool: got {tool!r}; accepted: one of {', '.join(TOOLS)}")
    cutter = cutter_compliance(compliance, spin_hz) if tool == "rotating" else None
    f = compliance.freqs_hz if cutter is None else cutter.freqs_hz
    g = compliance.g if cutter is None else cutter.g
    fc, re, before = _regenerative_crossings(f, g, spin_hz)
    if fc.size == 0:
        return Lobe(float(spin_hz), math.inf, math.nan)
    worst = int(np.argmin(re))  # the leftmost crossing: the smallest gain margin
    w = float(fc[worst])
    if cutter is None:
        return Lobe(float(spin_hz), float(-1.0 / re[worst]), w, w, "")
    i = before[worst]
    seen, whirl = _seen_at(w, cutter.forward[i], cutter.backward[i], spin_hz)
    return Lobe(float(spin_hz), float(-1.0 / re[worst]), seen, w, whirl)


def stability_lobes(compliance: TipCompliance, speeds_hz: Sequence[float], tool: str = "rotating") -> list[Lobe]:
    """``stability_lobe`` at every speed (figs. 4.4-4.5)."""
    return [stability_lobe(compliance, s, tool) for s in speeds_hz]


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
    fc, re, _ = _negative_real_crossings(compliance.freqs_hz, g)
    printed, f_cp = (math.inf, math.nan) if fc.size == 0 else (float(-0.5 / re.min()), float(fc[np.argmin(re)]))
    return CriticalStiffness(float(-0.5 / g.real[i]), float(compliance.freqs_hz[i]), printed, f_cp)


# -- the cut's characteristic roots past the lobe ------------------------------------------------------


class TipLoop:
    """The closed loop of eq. 4.10 as a state space, ``G(z) = C (zI - A)^-1 B`` (tip force to tip
    displacement, 2x2), to evaluate G off the unit circle where the cut's roots lie. A is kept in
    its complex Schur form A = U T U^H, so each evaluation is one triangular solve."""

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, Ts: float) -> None:
        import scipy.linalg

        self.Ts = float(Ts)
        self._T, U = scipy.linalg.schur(np.asarray(A, dtype=complex), output="complex")
        self._UB, self._CU = U.conj().T @ B, np.asarray(C) @ U
        self._eye = np.eye(self._T.shape[0])

    @property
    def order(self) -> int:
        return self._T.shape[0]

    def G(self, z: complex) -> np.ndarray:
        import scipy.linalg

        return self._CU @ scipy.linalg.solve_triangular(z * self._eye - self._T, self._UB)

    def compliance(self, freqs_hz) -> TipCompliance:
        """G on the unit circle at ``freqs_hz``: the same ``TipCompliance`` as ``tip_compliance`` of
        the open loop and controller (to rounding), for a loop whose controller is a large system."""
        f = np.asarray(freqs_hz, dtype=float)
        return TipCompliance(f, np.array([self.G(np.exp(2j * math.pi * fi * self.Ts)) for fi in f]))


def tip_loop_of_plant(plant: control.StateSpace, K: control.StateSpace) -> TipLoop:
    """Eq. 4.10 for a 6x6 plant with tips (``tip_compliance_of_plant``'s) under ``u = -K y``, ``K`` a
    system (the LQGi's K_lq, or K_rep of ``addon_analysis.addon_feedback_controller``, eq. 3.7):
    A = [[A_p - B_u D_k C_y, -B_u C_k], [B_k C_y, A_k]], B = [B_w; 0], C = [C_w, 0]."""
    A, Bu, Cy, Bw, Cz = _plant_with_tips(plant)
    if not np.isclose(float(K.dt), float(plant.dt), rtol=1e-9):
        raise AnalysisError(f"controller dt {K.dt!r} is not the plant's sample time {plant.dt!r}")
    Ak, Bk, Ck, Dk = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (K.A, K.B, K.C, K.D))
    nk = Ak.shape[0] if Ak.size else 0
    Acl = np.block([[A - Bu @ Dk @ Cy, -Bu @ Ck], [Bk @ Cy, Ak]]) if nk else A - Bu @ Dk @ Cy
    Bcl = np.vstack([Bw, np.zeros((nk, 2))])
    Ccl = np.hstack([Cz, np.zeros((2, nk))])
    return TipLoop(Acl, Bcl, Ccl, float(plant.dt))


@dataclass(frozen=True)
class ChatterRoot:
    """A root s = ``growth_per_s`` + j 2 pi ``cutter_hz`` of the turning cutter's characteristic
    equation at one K_cl (growing when ``growth_per_s`` > 0), with the frequency and whirl the
    probes see it at (``chatter_hz``, the dominant image, as for ``Lobe``)."""

    spin_hz: float
    stiffness_n_per_m: float
    growth_per_s: float
    cutter_hz: float
    chatter_hz: float
    whirl: str


def _cutter_parts(loop: TipLoop, s: complex, spin_hz: float) -> tuple[complex, complex]:
    """The forward and backward parts of g_c (module docstring) at a complex s (rad/s)."""
    w = 2.0 * math.pi * spin_hz
    forward, backward = _images(loop.G(np.exp((s + 1j * w) * loop.Ts)), loop.G(np.exp((s - 1j * w) * loop.Ts)))
    return complex(forward), complex(backward)


def _characteristic(loop: TipLoop, s: complex, spin_hz: float, k_cl: float) -> complex:
    forward, backward = _cutter_parts(loop, s, spin_hz)
    return 1.0 + k_cl * (forward + backward) * (1.0 - np.exp(-s / spin_hz))


def _newton(loop: TipLoop, s: complex, spin_hz: float, k_cl: float, iterations: int = 40) -> complex | None:
    """A root of the characteristic equation from ``s`` by Newton steps on a central difference (the
    equation is analytic in s), each at most 10 Hz long; None if it does not converge or leaves the
    band where the roots of a cut lie (|Re s| and Im s within the grid's reach)."""
    h, longest = 1e-3 * 2.0 * math.pi, 10.0 * 2.0 * math.pi
    for _ in range(iterations):
        try:
            f = _characteristic(loop, s, spin_hz, k_cl)
            df = (_characteristic(loop, s + h, spin_hz, k_cl) - _characteristic(loop, s - h, spin_hz, k_cl)) / (2 * h)
        except np.linalg.LinAlgError:
            return None
        step = f / df if df != 0 and np.isfinite(df) else complex(math.nan)
        if not np.isfinite(step):
            return None
        if abs(step) > longest:
            step *= longest / abs(step)
        s = s - step
        if abs(s.real) > longest * 50 or s.imag < 0.0:
            return None
        if abs(step) < 1e-6 * max(1.0, abs(s)):
            return s
    return None


def chatter_roots(loop: TipLoop, compliance: TipCompliance, spin_hz: float, k_cl: float,
                  continuation_steps: int = 4, reach: float = 2.0) -> list[ChatterRoot]:
    """The roots of 1 + K_cl g_c(s) (1 - e^{-s tau}) = 0 at ``k_cl`` (N/m) that cross the imaginary
    axis on ``compliance``'s grid, fastest-growing first: each from its lobe's crossing (where it is
    the root at that crossing's own stiffness, s = j w), followed in K to ``k_cl`` by Newton steps.

    Past the lowest lobe the cut chatters at the fastest-growing of these, which need not be the
    lowest lobe's: at 1.25 of it a second crossing may be passed too, and grow faster. Crossings whose
    own stiffness is over ``reach`` times ``k_cl`` are not followed (their roots are far from the axis)."""
    if not k_cl > 0.0:
        raise AnalysisError(f"k_cl: got {k_cl!r}; accepted: a cutting stiffness above 0 N/m")
    cutter = cutter_compliance(compliance, spin_hz)
    fc, re, _ = _regenerative_crossings(cutter.freqs_hz, cutter.g, spin_hz)
    roots: list[ChatterRoot] = []
    for f0, r0 in zip(fc, re):
        k0, s = -1.0 / r0, 2j * math.pi * f0
        if k0 > reach * k_cl:   # its root lies deep in the left half-plane at k_cl
            continue
        for k in np.geomspace(k0, k_cl, continuation_steps + 1)[1:]:
            s = _newton(loop, s, spin_hz, float(k))
            if s is None:
                break
        if s is None or any(abs(s - (r.growth_per_s + 2j * math.pi * r.cutter_hz)) < 2.0 * math.pi * 0.5 for r in roots):
            continue
        w = s.imag / (2.0 * math.pi)
        seen, whirl = _seen_at(w, *_cutter_parts(loop, 1j * s.imag, spin_hz), spin_hz)
        roots.append(ChatterRoot(float(spin_hz), float(k_cl), float(s.real), float(w), float(seen), whirl))
    return sorted(roots, key=lambda r: -r.growth_per_s)
