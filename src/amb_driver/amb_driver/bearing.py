"""Radial active magnetic bearing: opposing coil pairs with a software bias current (sec. 2.2).

Sign convention: on each axis the coil on the positive side carries I_b + i and the opposite one
I_b - i, so a positive control current pulls the rotor towards +. With x the rotor displacement
(relative to the stator) and g the nominal gap, one axis of the bearing exerts

    f = k [ (I_b + i)^2 / (g - x)^2 - (I_b - i)^2 / (g + x)^2 ]                          (eq. 2.1)

(the dissertation writes the same law with the opposite sign of i). Linearized about the centre,
f ~ k_i i + k_s x with

    k_i = df/di = 4 k I_b / g^2                                                          (eq. 2.2)
    k_s = df/dx = 4 k (I_b^2 + i^2) / g^3   (i = 0 at the operating point)               (eq. 2.3)

The dissertation's eq. 2.2-2.3 show the per-coil derivatives without the factor 2 k; k_s > 0 is the
negative (destabilizing) stiffness that makes the levitated rotor open-loop unstable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from amb_driver.rig import AmplifierSpec, BearingSpec

# The force law is singular where the rotor would touch the stator; the gap in eq. 2.1 is floored at
# this fraction of the nominal gap, which only a bearing without saturation (below) ever reaches.
MIN_GAP_FRACTION = 0.02

# Magnetic saturation: the iron carries at most the flux density it has with I_max across the
# nominal gap g_0, where the rig's load capacity is taken (B ~ i / g in the gap), so a coil's force
# is k (i / g)^2 with i / g at most I_max / g_0, never above the load capacity. Without it eq. 2.1's
# 1/g^2 outgrows the backup bearings: pressed in at full current, its negative stiffness at the
# backup clearance (2 F / g, 5e7 N/m at the front bearing) is the contact's own, and the rotor would
# push through them.


@dataclass(frozen=True)
class BearingGains:
    """Linearized gains of one bearing axis about the centre with the bias current (eq. 2.2-2.3)."""

    current_gain_n_a: float  # k_i
    negative_stiffness_n_m: float  # k_s (> 0 destabilizes)


def bearing_force(force_constant: float, gap: float, i_plus: float | np.ndarray,
                  i_minus: float | np.ndarray, x: float | np.ndarray,
                  max_current: float = math.inf) -> float | np.ndarray:
    """Net force of an opposing coil pair (eq. 2.1) for coil currents i_plus, i_minus at displacement
    x, each coil's i / g saturating at ``max_current`` / ``gap`` (module comment; inf: none)."""
    floor = MIN_GAP_FRACTION * gap
    limit = max_current / gap
    rp = np.minimum(i_plus / np.maximum(gap - x, floor), limit)
    rm = np.minimum(i_minus / np.maximum(gap + x, floor), limit)
    return force_constant * (rp * rp - rm * rm)


def linearized_gains(spec: BearingSpec, control_current_a: float = 0.0) -> BearingGains:
    """Current gain and negative stiffness at the centre (eq. 2.2-2.3), for a given static control current."""
    k, g, ib = spec.force_constant_n_m2_per_a2, spec.nominal_gap_m, spec.bias_current_a
    return BearingGains(current_gain_n_a=4.0 * k * ib / g ** 2,
                        negative_stiffness_n_m=4.0 * k * (ib ** 2 + control_current_a ** 2) / g ** 3)


def coil_references(control_current: float, bias: float, max_current: float) -> tuple[float, float]:
    """Map one axis's control current to its two coil references I_b +/- i, each limited to [0, I_max].

    The amplifiers can only drive a coil between zero and I_max; beyond that the command saturates,
    which is where the bearing stops being the linear actuator of eq. 2.2.
    """
    plus = bias + control_current
    minus = bias - control_current
    plus = 0.0 if plus < 0.0 else (max_current if plus > max_current else plus)
    minus = 0.0 if minus < 0.0 else (max_current if minus > max_current else minus)
    return plus, minus


def amplifier_pole_rad_s(spec: AmplifierSpec) -> float:
    """Pole of the first-order current loop, di/dt = w_a (i_ref - i), from the amplifier bandwidth."""
    return 2.0 * math.pi * spec.bandwidth_hz


def load_capacity_n(spec: BearingSpec) -> float:
    """Largest force at the centre: one coil at I_max, the opposite one off (eq. 2.1 with x = 0)."""
    return spec.force_constant_n_m2_per_a2 * spec.max_coil_current_a ** 2 / spec.nominal_gap_m ** 2
