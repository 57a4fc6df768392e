"""Chatter prediction (amb_control.stability_lobes, sec. 4.2): the lobes of eq. 4.13 and the critical
stiffness of eq. 4.14 against the closed forms of a single mode. The rig's tip compliance (eq.
4.10-4.11) from an identified model against its true linearization is checked in
tests/amb_ident/test_pipeline.py, which identifies one."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from amb_control.errors import AnalysisError
from amb_control.stability_lobes import (TipCompliance, critical_stiffness, cutter_compliance, lobe_frequencies,
                                         stability_lobe, stability_lobes, tip_compliance_of_plant)

K, ZETA, FN = 2e7, 0.03, 1100.0   # N/m, damping ratio, Hz: one tip mode
FREQS = np.linspace(1.0, 4999.0, 50_000)


def single_mode() -> TipCompliance:
    """g = 1 / (k (1 - r^2 + 2 j zeta r)), r = f / f_n, on both axes, uncoupled."""
    r = FREQS / FN
    g = 1.0 / (K * (1.0 - r ** 2 + 2j * ZETA * r))
    G = np.zeros((FREQS.size, 2, 2), dtype=complex)
    G[:, 0, 0] = G[:, 1, 1] = g
    return TipCompliance(FREQS, G)


def test_the_critical_stiffness_of_one_mode_is_the_closed_form():
    """min Re g = -1 / (4 k zeta (1 + zeta)) at f_n sqrt(1 + 2 zeta): K_crit = 2 k zeta (1 + zeta)
    (Tlusty's limit). The grid spacing (0.1 Hz) bounds the error far below the 1e-5 asked."""
    crit = critical_stiffness(single_mode())
    assert crit.stiffness_n_per_m == pytest.approx(2 * K * ZETA * (1 + ZETA), rel=1e-5)
    assert crit.chatter_hz == pytest.approx(FN * math.sqrt(1 + 2 * ZETA), rel=1e-4)
    # eq. 4.14 as printed takes |g| at g's phase crossover, which one mode only approaches as f goes
    # to infinity: on the grid there is none, so it gives no finite limit (and never one below the true)
    assert crit.eq_4_14_n_per_m == math.inf and math.isnan(crit.phase_crossover_hz)


@pytest.mark.parametrize("spin_hz", [50.0, 100.0, 150.0, 173.3, 400.0])
def test_a_lobe_is_a_root_of_the_regenerative_loop_and_never_below_the_critical_stiffness(spin_hz):
    """At the lobe's K_cl and chatter frequency, 1 + K_cl g (1 - e^{-j w tau}) = 0 (eq. 4.13): checked
    to 1e-3 (g and the delay interpolated between grid points 0.1 Hz apart)."""
    c = single_mode()
    lobe = stability_lobe(c, spin_hz, tool="stationary")
    g = np.interp(lobe.chatter_hz, c.freqs_hz, c.g.real) + 1j * np.interp(lobe.chatter_hz, c.freqs_hz, c.g.imag)
    residual = 1.0 + lobe.stiffness_n_per_m * g * (1.0 - np.exp(-2j * math.pi * lobe.chatter_hz / spin_hz))
    assert abs(residual) < 1e-3
    assert lobe.stiffness_n_per_m >= critical_stiffness(c).stiffness_n_per_m * (1 - 1e-6)


def test_the_lobes_touch_the_critical_stiffness_somewhere_between_speeds():
    """Over a fine sweep of speeds the lowest lobe comes within 2 % of the critical stiffness (each
    lobe meets it where its chatter frequency is the one of max(-Re g))."""
    c = single_mode()
    lobes = stability_lobes(c, np.arange(50.0, 700.0, 1.0), tool="stationary")
    assert min(lb.stiffness_n_per_m for lb in lobes) == pytest.approx(critical_stiffness(c).stiffness_n_per_m,
                                                                     rel=0.02)


def g_one_mode(f):
    r = np.abs(f) / FN
    g = 1.0 / (K * (1.0 - r ** 2 + 2j * ZETA * r))
    return np.where(f < 0, g.conj(), g)


@pytest.mark.parametrize("spin_hz", [100.0, 150.0, 400.0])
def test_the_turning_cutter_sees_the_mode_split_into_its_two_whirls(spin_hz):
    """For G = g I the cutter's compliance is (g(w + Omega) + g(w - Omega)) / 2 (to 1e-4 of its
    peak: G interpolated between grid points 0.1 Hz apart), isotropic (anisotropy below 1e-12),
    and its lobe is a root of 1 + K_cl g_c (1 - e^{-j w tau}) whose chatter the probes see at the
    dominant image of the mode, w + Omega or |w - Omega|, just above f_n (where Re g < 0); split in two, the mode
    tolerates more than the printed form's stiffness."""
    c = single_mode()
    cut = cutter_compliance(c, spin_hz)
    ok = np.isfinite(cut.g)
    w = cut.freqs_hz[ok]
    expected = 0.5 * (g_one_mode(w + spin_hz) + g_one_mode(w - spin_hz))
    assert np.max(np.abs(cut.g[ok] - expected)) < 1e-4 * np.max(np.abs(expected))
    assert cut.anisotropy < 1e-12
    lobe = stability_lobe(c, spin_hz)
    g = np.interp(lobe.cutter_hz, w, cut.g[ok].real) + 1j * np.interp(lobe.cutter_hz, w, cut.g[ok].imag)
    residual = 1.0 + lobe.stiffness_n_per_m * g * (1.0 - np.exp(-2j * math.pi * lobe.cutter_hz / spin_hz))
    assert abs(residual) < 1e-3
    assert FN < lobe.chatter_hz < 1.1 * FN  # above f_n, where Re g < 0
    assert lobe.stiffness_n_per_m > stability_lobe(c, spin_hz, tool="stationary").stiffness_n_per_m


def test_an_anisotropic_tip_is_measured_not_assumed():
    """V twice as stiff as W: the cut turns periodic in 2 Omega, and the anisotropy says how much
    (for k_V = 2 k_W one third of the peak: |g_V - g_W| / 4 against (g_V + g_W) / 2 at the modes)."""
    c = single_mode()
    G = c.G.copy()
    G[:, 0, 0] *= 0.5
    cut = cutter_compliance(TipCompliance(c.freqs_hz, G), 100.0)
    assert 0.1 < cut.anisotropy < 0.5


def test_unusable_input_is_refused_with_the_reason():
    with pytest.raises(AnalysisError, match="6 inputs and 6 outputs, got 4 and 4"):
        tip_compliance_of_plant(control.ss(np.eye(2) * 0.5, np.ones((2, 4)), np.ones((4, 2)), 0, 1e-4),
                                control.ss([], [], [], np.zeros((4, 4)), 1e-4), [100.0])
    with pytest.raises(AnalysisError, match=r"^band_hz: got \(2200.0, 50.0\)"):
        lobe_frequencies((2200.0, 50.0))
    with pytest.raises(AnalysisError, match="^spin_hz: a lobe needs the spindle turning"):
        stability_lobe(single_mode(), 0.0)
    with pytest.raises(AnalysisError, match="^tool: got 'fixed'; accepted: one of rotating, stationary"):
        stability_lobe(single_mode(), 100.0, tool="fixed")
    assert lobe_frequencies()[[0, -1]].tolist() == [50.0, 2200.0]  # the identification's tip band
