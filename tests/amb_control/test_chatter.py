"""Chatter (sec. 4.2-4.3): the detector of ``amb_control.chatter`` on signals of known content, and
the turning cutter's lobes (``stability_lobes``, tool="rotating") against the simulated rig cutting
in closed loop with the LQGi, offline (the same simulator and controller objects as the graph)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_control.chatter import ChatterDetector, ChatterSettings
from amb_control.errors import ChatterSettingsError

TS = 1e-4


def readings(detector: ChatterDetector, z: np.ndarray, spin_hz: float) -> list:
    out = []
    for k, v in enumerate(z):
        r = detector.step(k, (v.real, v.imag), spin_hz)
        if r is not None:
            out.append(r)
    return out


def test_synchronous_motion_is_not_chatter_and_a_whirl_between_harmonics_is_with_its_frequency():
    """A 50 um synchronous orbit with four harmonics and an offset gives an RMS below 1 % of the
    threshold (what a whole-revolution Hann window leaks); a 12 um backward whirl at 172.3 Hz on top
    is found at 12 um (RMS of a circular whirl is its radius; within 5 %, the window's loss next to
    the removed harmonic bins) and at its frequency within 0.5 Hz (parabolic interpolation on a
    5 Hz bin of the 0.2 s window)."""
    spin, n = 100.0, 6000
    t = np.arange(n) * TS
    sync = 3e-6 + sum(50e-6 / h * np.exp(1j * (2 * math.pi * h * spin * t + h)) for h in range(1, 5))
    quiet = readings(ChatterDetector(ChatterSettings(), TS), sync, spin)
    assert quiet and max(r.rms_m for r in quiet) < 0.01 * ChatterSettings().threshold_m
    assert not any(r.chatter for r in quiet)
    whirl = 12e-6 * np.exp(-2j * math.pi * 172.3 * t)
    loud = readings(ChatterDetector(ChatterSettings(), TS), sync + whirl, spin)
    last = loud[-1]
    assert last.chatter and last.whirl == "backward"
    assert last.rms_m == pytest.approx(12e-6, rel=0.05)
    assert last.frequency_hz == pytest.approx(172.3, abs=0.5)


def test_the_detector_waits_for_a_full_window_and_says_nothing_below_its_slowest_spin():
    d = ChatterDetector(ChatterSettings(window_s=0.04), TS)
    z = np.zeros(10_000, dtype=complex)
    assert readings(d, z, 10.0) == []                      # below min_spin_hz (20 Hz)
    first = readings(ChatterDetector(ChatterSettings(window_s=0.04), TS), z, 100.0)[0]
    assert first.sample == 399                             # 4 revolutions of 100 samples
    at_150 = readings(ChatterDetector(ChatterSettings(window_s=0.04), TS), z, 150.0)[0]
    assert at_150.sample == 399                            # 6 revolutions of 66.7 samples span 0.04 s


def test_settings_out_of_range_are_refused_with_the_range():
    with pytest.raises(ChatterSettingsError, match=r"^window_s: 0.01 is outside the accepted range \[0.02, 1\] s"):
        ChatterSettings(window_s=0.01)
    with pytest.raises(ChatterSettingsError, match="^threshold_m"):
        ChatterSettings(threshold_m=-1.0)


@pytest.fixture(scope="module")
def lqgi(controller_file):
    from amb_control.analysis import controller_from_2dof
    from amb_control.stabilizer import load_controller_checked
    from amb_ident.model_file import SystemMatrices

    cf = load_controller_checked(controller_file)
    return controller_file, controller_from_2dof(SystemMatrices(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts))


def cut_offline(controller_file, spin_hz: float, k_cl: float, seconds: float = 1.0):
    """The rig levitated at spin for 0.3 s by the LQGi, then cutting at K_cl (the feed that gives it
    at K_c 5700 N/mm^2, 20 um deep, engaging over 20 revolutions): the chatter readings of the cut."""
    from amb_control.stabilizer import LQGiController
    from amb_driver.closed_loop import simulate_closed_loop
    from amb_driver.cutting import CuttingProcess, CuttingSettings
    from amb_driver.rig import load_rig
    from amb_driver.simulator import Simulator

    sim = Simulator(load_rig())
    sim.set_spin(spin_hz, math.inf)
    controller = LQGiController.from_file(controller_file)
    simulate_closed_loop(sim, controller, 3000)
    feed = k_cl * spin_hz / 5700e6 * 1e3
    sim.set_cut(CuttingProcess(CuttingSettings(stiffness_n_per_mm2=5700.0, feed_mm_per_s=feed)))
    run = simulate_closed_loop(sim, controller, int(seconds / TS))
    return readings(ChatterDetector(ChatterSettings(), TS), run.tip[:, 0] + 1j * run.tip[:, 1], spin_hz)


def test_the_turning_cutter_chatters_past_its_lobe_and_not_below_it(lqgi):
    """At 100 Hz the rig's true linearization gives the turning cutter's lobe (1.11 N/um with the
    commissioning LQGi: the forward and backward images of the 168 Hz rigid mode each at half height,
    so 1.85 times the printed eq. 4.13's 0.60 N/um). Cutting offline at 0.8 of it stays well below
    the detector's threshold (measured 1.4 um RMS against 10); at 1.25 it chatters (settling at 18
    um, the tool leaving the cut) at the lobe's predicted frequency within 5 % (measured 170.3 Hz
    against 168.5 at the first reading past the threshold, backward whirl as predicted); and at 1.25
    of the printed lobe, 0.68 of the turning cutter's, it does not chatter (1.1 um), though the
    printed form calls it unstable."""
    from amb_control.stability_lobes import lobe_frequencies, stability_lobe, tip_compliance_of_plant
    from amb_driver.rig import load_rig
    from amb_driver.simulator import Simulator

    path, K = lqgi
    spin = 100.0
    true = tip_compliance_of_plant(Simulator(load_rig()).linearize(spin), K, lobe_frequencies())
    lobe, printed = stability_lobe(true, spin), stability_lobe(true, spin, tool="stationary")
    assert lobe.stiffness_n_per_m > 1.5 * printed.stiffness_n_per_m
    below = cut_offline(path, spin, 0.8 * lobe.stiffness_n_per_m)
    assert not any(r.chatter for r in below), max(r.rms_m for r in below)
    printed_above = cut_offline(path, spin, 1.25 * printed.stiffness_n_per_m)
    assert not any(r.chatter for r in printed_above), max(r.rms_m for r in printed_above)
    above = cut_offline(path, spin, 1.25 * lobe.stiffness_n_per_m)
    first = next(r for r in above if r.chatter)
    assert first.frequency_hz == pytest.approx(lobe.chatter_hz, rel=0.05)
    assert first.whirl == lobe.whirl


def test_the_cuts_roots_sit_on_the_axis_at_the_lobe_and_name_the_simulated_chatter_past_it(lqgi):
    """The characteristic roots (``chatter_roots``, Newton from each lobe crossing on the closed
    loop's state space at complex s): the state space gives the grid's compliance (to 1e-6 of its
    peak, a Schur form against LU solves); at the lobe's own stiffness a root sits on the imaginary
    axis at the lobe's frequency (|growth| under 0.5 /s, within 0.5 Hz); and at 1.25 of the lobe,
    cutting offline at 100 Hz, the chatter the detector resolves is at the fastest root's frequency
    within 1 % (measured 170.2 against 171.1 Hz; the lobe's crossing is at 168.5 Hz)."""
    from amb_control.stability_lobes import (chatter_roots, lobe_frequencies, stability_lobe,
                                             tip_compliance_of_plant, tip_loop_of_plant)
    from amb_driver.rig import load_rig
    from amb_driver.simulator import Simulator

    path, K = lqgi
    spin = 100.0
    plant = Simulator(load_rig()).linearize(spin)
    f = lobe_frequencies(step_hz=1.0)
    grid, loop = tip_compliance_of_plant(plant, K, f), tip_loop_of_plant(plant, K)
    state_space = loop.compliance(f[::50])
    assert np.abs(state_space.G - grid.G[::50]).max() < 1e-6 * np.abs(grid.G).max()
    lobe = stability_lobe(grid, spin)
    at_lobe = chatter_roots(loop, grid, spin, lobe.stiffness_n_per_m)[0]
    assert abs(at_lobe.growth_per_s) < 0.5 and at_lobe.chatter_hz == pytest.approx(lobe.chatter_hz, abs=0.5)
    fastest = chatter_roots(loop, grid, spin, 1.25 * lobe.stiffness_n_per_m)[0]
    assert fastest.growth_per_s > 0.0 and fastest.whirl == lobe.whirl
    seen = [r for r in cut_offline(path, spin, 1.25 * lobe.stiffness_n_per_m, seconds=0.4) if r.chatter]
    assert seen and all(r.frequency_hz == pytest.approx(fastest.chatter_hz, rel=0.01) for r in seen)
    assert seen[0].whirl == fastest.whirl
