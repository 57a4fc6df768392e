"""The single-phase DQ frame (eq. 8.5, fig. 8.5), the DQ model (eq. 8.6-8.7), its equilibrium and
boost condition (eq. 8.8-8.9) and its linearization (eq. 8.10).

Conventions: the source is ``v_s = V cos(theta)``. The alpha signal is the measured quantity and the
beta signal is alpha delayed by a quarter of the source period (fig. 8.5), so for a sinusoid
``alpha = X cos(theta + phi)`` the pair is ``(X cos(theta + phi), X sin(theta + phi))`` and eq. 8.5
gives the constants ``d = X cos(phi)``, ``q = X sin(phi)``: d is the amplitude in phase with the
source, q the amplitude leading it. Hence ``V_d`` is the source's peak amplitude and ``V_q = 0``.

Two misprints of the dissertation are corrected here (both follow from eq. 8.7 by one line of
algebra): eq. 8.8 is printed with V_d and V_c swapped (as printed it has real roots for every
setpoint and could not give eq. 8.9), and the (2, 3) entry of eq. 8.10 is -D_q/L, not -D_d/L. The
"E" of eq. 8.9 is the load resistance R.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import optimize

from rectifier_control.circuit import CircuitSpec
from rectifier_control.errors import SetpointError

if TYPE_CHECKING:  # imported where a model is built (linearize): the runtime transform needs none
    import control

TWO_PI = 2.0 * math.pi


# ---------------------------------------------------------------------------------------------
# The transformation (eq. 8.5)
# ---------------------------------------------------------------------------------------------

def alpha_beta_to_dq(alpha, beta, theta):
    """Eq. 8.5: [d, q] = [[cos, sin], [-sin, cos]] [alpha, beta] (arrays broadcast)."""
    c, s = np.cos(theta), np.sin(theta)
    return c * alpha + s * beta, -s * alpha + c * beta


def dq_to_alpha_beta(d, q, theta):
    """The inverse of eq. 8.5: [alpha, beta] = [[cos, -sin], [sin, cos]] [d, q]."""
    c, s = np.cos(theta), np.sin(theta)
    return c * d - s * q, s * d + c * q


def inverse_dq(d: float, q: float, theta: float) -> float:
    """The alpha component of the inverse transformation: the single-phase signal (e.g. the duty)."""
    return math.cos(theta) * d - math.sin(theta) * q


class DQTransform:
    """Eq. 8.5 at run time for one single-phase signal (fig. 8.5).

    Holds the last quarter period of samples; the beta signal is the sample taken ``quarter``
    samples ago (zero until the buffer has filled, or ``fill``). ``update(alpha, theta)`` pushes the
    present sample and returns (d, q).
    """

    def __init__(self, quarter: int, fill: float = 0.0) -> None:
        quarter = int(quarter)
        if quarter < 1:
            raise ValueError(f"quarter must be at least one sample, got {quarter}")
        self.quarter = quarter
        self.reset(fill)

    @classmethod
    def for_circuit(cls, circuit: CircuitSpec) -> DQTransform:
        """A quarter source period at the circuit's sampling rate (50 samples at 50 Hz, 10 kHz)."""
        return cls(quarter_period_samples(circuit))

    def reset(self, fill: float = 0.0) -> None:
        self._buf = [float(fill)] * self.quarter
        self._idx = 0
        self.beta = float(fill)

    def update(self, alpha: float, theta: float) -> tuple[float, float]:
        idx = self._idx
        beta = self._buf[idx]
        self._buf[idx] = alpha
        self._idx = idx + 1 if idx + 1 < self.quarter else 0
        self.beta = beta
        c, s = math.cos(theta), math.sin(theta)
        return c * alpha + s * beta, -s * alpha + c * beta

    def state(self) -> list[float]:
        """The buffered samples, oldest first (the next beta first)."""
        return self._buf[self._idx:] + self._buf[:self._idx]

    def load_state(self, samples) -> None:
        samples = [float(x) for x in samples]
        if len(samples) != self.quarter:
            raise ValueError(f"expected {self.quarter} samples, got {len(samples)}")
        self._buf = samples
        self._idx = 0


def quarter_period_samples(circuit: CircuitSpec) -> int:
    """Samples in a quarter of the source period (rounded)."""
    return max(1, int(round(circuit.carrier_hz / (4.0 * circuit.source_frequency_hz))))


# ---------------------------------------------------------------------------------------------
# Models (eq. 8.6-8.7)
# ---------------------------------------------------------------------------------------------

def alpha_beta_model(x, u, v_ab, circuit: CircuitSpec) -> np.ndarray:
    """Eq. 8.6: d/dt [I_alpha, I_beta, V_c] for duties [D_alpha, D_beta] and voltages [V_alpha, V_beta]."""
    L, C, R, r = circuit.inductance_h, circuit.capacitance_f, circuit.load_ohm, circuit.r_esr_ohm
    ia, ib, vc = x
    da, db = u
    va, vb = v_ab
    return np.array([(-r * ia + va - da * vc) / L,
                     (-r * ib + vb - db * vc) / L,
                     (da * ia + db * ib) / (2.0 * C) - vc / (R * C)])


def dq_model(x, u, v_dq, circuit: CircuitSpec, omega: float | None = None) -> np.ndarray:
    """Eq. 8.7: d/dt [I_d, I_q, V_c] for duties [D_d, D_q] and source [V_d, V_q] in the rotating frame."""
    L, C, R, r = circuit.inductance_h, circuit.capacitance_f, circuit.load_ohm, circuit.r_esr_ohm
    w = circuit.omega if omega is None else omega
    i_d, i_q, vc = x
    d_d, d_q = u
    v_d, v_q = v_dq
    return np.array([-r / L * i_d + w * i_q - d_d * vc / L + v_d / L,
                     -w * i_d - r / L * i_q - d_q * vc / L + v_q / L,
                     (d_d * i_d + d_q * i_q) / (2.0 * C) - vc / (R * C)])


# ---------------------------------------------------------------------------------------------
# Equilibrium and boost condition (eq. 8.8-8.9)
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Equilibrium:
    """An equilibrium of eq. 8.7 with I_q = 0 and V_q = 0 (sec. 8.3.2)."""

    v_d: float
    v_c: float
    i_d: float
    i_q: float
    d_d: float
    d_q: float

    @property
    def x(self) -> np.ndarray:
        """[I_d, I_q, V_c]"""
        return np.array([self.i_d, self.i_q, self.v_c])

    @property
    def u(self) -> np.ndarray:
        """[D_d, D_q]"""
        return np.array([self.d_d, self.d_q])

    @property
    def duty_amplitude(self) -> float:
        """Peak of the single-phase duty D(t) = D_d cos(theta) - D_q sin(theta)."""
        return math.hypot(self.d_d, self.d_q)


def boost_voltage_limit(circuit: CircuitSpec, v_d: float | None = None) -> float:
    """Eq. 8.9: the largest V_c with a real D_d, ``V_d sqrt(R / (8 R_esr))`` (inf when R_esr = 0)."""
    v_d = circuit.source_peak_v if v_d is None else v_d
    r = circuit.r_esr_ohm
    return math.inf if r == 0.0 else v_d * math.sqrt(circuit.load_ohm / (8.0 * r))


def _roots(circuit: CircuitSpec, v_c: float, v_d: float) -> tuple[float, float] | None:
    """Both real roots D_d of eq. 8.8, V_c D^2 - V_d D + 2 R_esr V_c / R = 0, or None if complex."""
    r, R = circuit.r_esr_ohm, circuit.load_ohm
    disc = v_d * v_d - 8.0 * r * v_c * v_c / R
    if disc < 0.0:
        return None
    sq = math.sqrt(disc)
    return (v_d - sq) / (2.0 * v_c), (v_d + sq) / (2.0 * v_c)


def equilibrium(circuit: CircuitSpec, v_dc: float | None = None, v_d: float | None = None) -> Equilibrium:
    """The equilibrium of eq. 8.7 at V_c = v_dc (default: the circuit's setpoint), I_q = V_q = 0.

    From eq. 8.7 with the derivatives zero: D_d I_d = 2 V_c / R (power balance), D_q = -omega L I_d / V_c,
    and eq. 8.8 for D_d. Of the two roots the larger D_d (the smaller current) is the operating point;
    the other one burns nearly all the source voltage in R_esr. No check of |D| <= 1 here
    (:func:`check_setpoint` does that); a complex root raises SetpointError.
    """
    v_c = circuit.v_dc_setpoint_v if v_dc is None else float(v_dc)
    v_d = circuit.source_peak_v if v_d is None else float(v_d)
    if not (math.isfinite(v_c) and v_c > 0.0):
        raise SetpointError(f"v_dc_setpoint must be a finite positive voltage, got {v_dc!r}")
    roots = _roots(circuit, v_c, v_d)
    if roots is None:
        raise SetpointError(_too_high(circuit, v_c, v_d))
    d_d = roots[1]
    i_d = 2.0 * v_c / (circuit.load_ohm * d_d)
    d_q = -circuit.omega * circuit.inductance_h * i_d / v_c
    return Equilibrium(v_d=v_d, v_c=v_c, i_d=i_d, i_q=0.0, d_d=d_d, d_q=d_q)


def setpoint_limits(circuit: CircuitSpec, v_d: float | None = None) -> tuple[float, float]:
    """(lowest, highest) V_c with an equilibrium the PWM can realize.

    The highest is eq. 8.9. The lowest is where the equilibrium's duty amplitude reaches 1: below it
    the bridge cannot oppose the source (the output is no longer boosted above what the source
    drives through L and R_esr).
    """
    v_d = circuit.source_peak_v if v_d is None else float(v_d)
    v_max = boost_voltage_limit(circuit, v_d)
    upper = v_max if math.isfinite(v_max) else 1e3 * v_d

    def excess(v: float) -> float:
        return equilibrium(circuit, v, v_d).duty_amplitude - 1.0

    best = optimize.minimize_scalar(excess, bounds=(1e-3 * v_d, upper * (1.0 - 1e-9)), method="bounded")
    if best.fun >= 0.0:
        return math.nan, v_max
    v_min = optimize.brentq(excess, 1e-3 * v_d, best.x, xtol=1e-10)
    return v_min, v_max


def _too_high(circuit: CircuitSpec, v_c: float, v_d: float) -> str:
    v_max = boost_voltage_limit(circuit, v_d)
    return (f"v_dc_setpoint {v_c:g} V violates the boost condition (eq. 8.9, V_c^2 < V_d^2 R / (8 R_esr)): "
            f"it must stay below {v_max:.2f} V (V_d = {v_d:g} V, R = {circuit.load_ohm:g} ohm, "
            f"R_esr = {circuit.r_esr_ohm:g} ohm)")


def check_setpoint(circuit: CircuitSpec, v_dc: float, v_d: float | None = None) -> Equilibrium:
    """The equilibrium at ``v_dc`` if the setpoint is feasible, else SetpointError quoting the limit.

    Feasible: eq. 8.9 holds (D_d real) and the equilibrium's duty amplitude is at most 1.
    """
    try:
        v = float(v_dc)
    except (TypeError, ValueError):
        raise SetpointError(f"v_dc_setpoint must be a number of volts, got {v_dc!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise SetpointError(f"v_dc_setpoint must be a finite positive voltage, got {v_dc!r}")
    v_d = circuit.source_peak_v if v_d is None else float(v_d)
    eq = equilibrium(circuit, v, v_d)  # raises the eq. 8.9 message above the limit
    if eq.duty_amplitude > 1.0:
        v_min, v_max = setpoint_limits(circuit, v_d)
        raise SetpointError(
            f"v_dc_setpoint {v:g} V is below the boost limit: its equilibrium (eq. 8.8) needs a duty "
            f"amplitude |D| = {eq.duty_amplitude:.3f} > 1; it must exceed {v_min:.2f} V "
            f"(and stay below {v_max:.2f} V, eq. 8.9)")
    return eq


# ---------------------------------------------------------------------------------------------
# Linearization (eq. 8.10)
# ---------------------------------------------------------------------------------------------

STATES = ("dI_d", "dI_q", "dV_c")
INPUTS = ("dD_d", "dD_q")


def linearization_matrices(circuit: CircuitSpec, eq: Equilibrium, omega: float | None = None):
    """(A, B) of eq. 8.10 (with the (2, 3) entry -D_q / L): the Jacobians of eq. 8.7 at ``eq``."""
    L, C, R, r = circuit.inductance_h, circuit.capacitance_f, circuit.load_ohm, circuit.r_esr_ohm
    w = circuit.omega if omega is None else omega
    A = np.array([[-r / L, w, -eq.d_d / L],
                  [-w, -r / L, -eq.d_q / L],
                  [eq.d_d / (2.0 * C), eq.d_q / (2.0 * C), -1.0 / (R * C)]])
    B = np.array([[-eq.v_c / L, 0.0],
                  [0.0, -eq.v_c / L],
                  [eq.i_d / (2.0 * C), eq.i_q / (2.0 * C)]])
    return A, B


def linearize(circuit: CircuitSpec, v_dc: float | None = None, *, dt: float | None = None) -> control.StateSpace:
    """Eq. 8.10 at the equilibrium for ``v_dc`` (default: the setpoint) as a StateSpace.

    States [dI_d, dI_q, dV_c], inputs [dD_d, dD_q], outputs = states. Continuous by default; with
    ``dt`` (e.g. ``circuit.Ts`` = 1e-4 s) discretized with a zero-order hold on the duty.
    """
    import control

    eq = check_setpoint(circuit, circuit.v_dc_setpoint_v if v_dc is None else v_dc)
    A, B = linearization_matrices(circuit, eq)
    sys = control.ss(A, B, np.eye(3), np.zeros((3, 2)), states=list(STATES), inputs=list(INPUTS),
                     outputs=["I_d", "I_q", "V_c"])
    if dt is None:
        return sys
    return control.sample_system(sys, dt, method="zoh")
