"""Adaptive feedforward (ch. 5) offline: the LTI equivalent against the law it stands for, the
SISO/MIMO analysis of sec. 5.4.1 on the identified model and on the rig, the refusal of a SISO
setting earned by its divergence, and the steady-state reductions of sec. 5.5 on the simulated rig.

The model is the add-on pair's (the rig reduced to 32 states at standstill, as an identification
at 0 Hz gives it) with its LQGi; every run uses the simulator with its noise, quantization and
gyroscopics, so the AFC runs on a plant its T does not describe exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_control.addons.afc import PLUGIN, design_afc, load_afc_design, settings_of
from amb_control.afc import (AdaptiveFeedforward, AfcSettings, CorrectionLoop, TransferGrid, convergence,
                             decay_rate, equivalent_loop, lock_in)
from amb_control.errors import DesignError
from amb_control.stabilizer import LQGiController
from amb_driver.closed_loop import LoopSample, simulate_closed_loop
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator

#: Spins of the design's analysis: both sides of every verdict change of this rig's T.
SPEEDS = (5.0, 10.0, 15.0, 20.0, 50.0, 100.0, 150.0, 200.0, 250.0, 500.0)


@pytest.fixture(scope="module")
def afc(addon_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("afc") / "afc.npz"
    figures = design_afc(str(addon_file["model"]), str(addon_file["controller"]), str(out), speeds_hz=SPEEDS)
    return {"path": out, "figures": figures, "design": load_afc_design(out), "controller": addon_file["controller"]}


def _run(afc, spin_hz: float, values: dict | None, n: int, settle: int = 3000, seed: int = 1):
    """The rig at a constant spin under the LQGi (and the AFC with ``values`` from sample 0 of the
    recorded ``n``), with each sample's encoder angle and housing acceleration."""
    sim = Simulator(load_rig(), seed=seed)
    sim.set_spin(spin_hz, math.inf)
    controller = LQGiController.from_file(afc["controller"])
    simulate_closed_loop(sim, controller, settle)
    addon = None if values is None else PLUGIN.runtime(afc["design"], {**PLUGIN.default_values(), **values})
    angle, accel = np.empty(n), np.empty((n, 2))
    measure = sim.measure

    def recorded():
        s = measure()
        angle[s.k - settle], accel[s.k - settle] = s.encoder_angle, s.housing_accel
        return s

    sim.measure = recorded
    run = simulate_closed_loop(sim, controller, n, addon=addon)
    return run, angle, accel, addon


def _db(x, ref):
    return 20.0 * np.log10(np.asarray(x) / np.asarray(ref))


def test_the_lti_equivalent_is_the_discretized_law():
    """At a constant spin the law of eq. 5.11/5.21 is exactly the LTI system of eq. 5.18-5.19 in
    discrete time (``equivalent_loop``): on a random stable loop, stepping the runtime and stepping
    the equivalent's state matrix give the same corrections to rounding (1e-12 of their size)."""
    rng = np.random.default_rng(0)
    p, n, Ts = 2, 6, 1e-3
    A = np.diag(rng.uniform(0.3, 0.9, n))
    loop = CorrectionLoop(A, rng.normal(size=(n, p)), rng.normal(size=(p, n)), rng.normal(size=(p, n)), Ts)
    grid = TransferGrid.of_loop(loop, "y", 1.0, 400.0)
    settings = AfcSettings("y", (1, 3), 40.0, "mimo", (10.0, 100.0))
    spin = 37.0
    law = AdaptiveFeedforward(grid, settings, Ts)
    big = equivalent_loop(loop, grid, settings, spin)
    x_loop = rng.normal(size=n)
    x_big = np.concatenate([x_loop, np.zeros(big.shape[0] - n)])
    c_law, theta = np.zeros(p), 0.3
    for k in range(400):
        y = loop.C_y @ x_loop
        c_next = law.step(y, sample=LoopSample(k, theta, spin, np.zeros(p)))
        x_loop = loop.A @ x_loop + loop.B @ c_law
        c_law, theta = c_next, theta + 2 * math.pi * spin * Ts
        x_big = big @ x_big
        np.testing.assert_allclose(x_big[:n], x_loop, atol=1e-12 * max(1.0, np.abs(x_loop).max()))


def test_the_siso_afc_is_unstable_for_every_gain_at_low_spin_where_the_mimo_is_stable(afc):
    """Sec. 5.4.1 on this rig: SISO AFC on u has no stable gain at 5-15 Hz (as the dissertation's
    below 100 Hz) while the MIMO AFC has, on the model and on the rig's gyroscopic truth; unlike the
    dissertation's rig it fails above 200 Hz too. The verdict follows the sign of the smallest real
    part of T's eigenvalues (a SISO law is the averaged C' = -mu T C / 2), so each unstable spin
    has Re eig T < 0 and each stable one > 0."""
    f = afc["figures"]
    siso, mimo = f["max_stable_gain"]["siso"], f["max_stable_gain"]["mimo"]
    low = [s for s in SPEEDS if s < 100.0]
    unstable_low = [s for s in low if siso[f"{s:g}"] == 0.0]
    assert unstable_low == [5.0, 10.0, 15.0], siso
    assert all(mimo[f"{s:g}"] > 0.0 for s in SPEEDS), mimo
    assert {s for s in SPEEDS if siso[f"{s:g}"] == 0.0} == {5.0, 10.0, 15.0, 200.0, 250.0, 500.0}, siso
    for s in SPEEDS:
        assert (siso[f"{s:g}"] == 0.0) == (f["min_real_eig_T"][f"{s:g}"] < 0.0), s
    true = f["max_stable_gain_true"]
    for s in SPEEDS:  # the rig agrees on every verdict, and on the MIMO bound within 30 %
        assert (true["siso"][f"{s:g}"] == 0.0) == (siso[f"{s:g}"] == 0.0), s
        assert true["mimo"][f"{s:g}"] == pytest.approx(mimo[f"{s:g}"], rel=0.3), s
    assert f["interpolation_error"]["u"] < 0.05  # 1 Hz grid: 4.3 % at the sharpest resonance


def test_a_siso_setting_is_refused_and_diverges_offline(afc):
    """The node's check refuses SISO AFC over 5-20 Hz at any gain, naming the spin; offline the
    setting at 300 1/s (built past the check) diverges at 10 Hz: its correction grows until the
    rotor lands on its backup bearings within 2 s (or by more than 10 times from 0.5 s to 2 s),
    while MIMO at 20 1/s, which the check accepts, settles (within 2 times, levitated). Tolerance:
    10 times is a growth no transient of a stable loop shows."""
    band = {"band_low_hz": 5.0, "band_high_hz": 20.0}
    for gain in (1.0, 30.0, 300.0):
        with pytest.raises(DesignError, match=r"siso on u .* unstable at 5 Hz spin"):
            PLUGIN.runtime(afc["design"], {**PLUGIN.default_values(), **band, "coupling": "siso", "gain": gain})
    PLUGIN.runtime(afc["design"], {**PLUGIN.default_values(), **band, "coupling": "mimo", "gain": 20.0})
    design = afc["design"]
    grown = {}
    for coupling, gain in (("siso", 300.0), ("mimo", 20.0)):
        s = settings_of({**PLUGIN.default_values(), **band, "coupling": coupling, "gain": gain})
        law = AdaptiveFeedforward(design.grids["u"], s, design.Ts)
        sim = Simulator(load_rig(), seed=2)
        sim.set_spin(10.0, math.inf)
        controller = LQGiController.from_file(afc["controller"])
        simulate_closed_loop(sim, controller, 2000)
        run = simulate_closed_loop(sim, controller, 20000, addon=law)
        c = np.abs(run.corrections).max(axis=1)
        grown[coupling] = (c[-1000:].max() / c[4000:5000].max(), run.touchdown)
    assert grown["siso"][1] or grown["siso"][0] > 10.0, grown
    assert not grown["mimo"][1] and grown["mimo"][0] < 2.0, grown


def test_steady_500_hz_the_synchronous_current_and_housing_vibration_fall(afc):
    """Sec. 5.5.2: at 500 Hz, MIMO AFC on u (band 450-550 Hz, 300 1/s) lowers the synchronous
    current by at least 60 dB on every axis and the housing acceleration at the spin by at least
    30 dB, over the last 0.5 s of 1 s (the dissertation: 100 and 35 dB). Measured here 69-86 and
    35 dB; the floor is the sensor noise's share of the 0.5 s lock-in."""
    values = {"gain": 300.0, "band_low_hz": 450.0, "band_high_hz": 550.0}
    off, a0, h0, _ = _run(afc, 500.0, None, 10000)
    on, a1, h1, _ = _run(afc, 500.0, values, 10000)
    last = slice(5000, None)
    current = _db(lock_in(on.currents[last], a1[last]), lock_in(off.currents[last], a0[last]))
    housing = _db(lock_in(h1[last], a1[last]), lock_in(h0[last], a0[last]))
    assert current.max() <= -60.0 and housing.max() <= -30.0, (current, housing)


def test_two_frequencies_and_centering_at_250_hz(afc):
    """Sec. 5.5.3: at 250 Hz, 1x and 2x on u each at least 40 dB down in u; with e = y the
    synchronous position error at least 40 dB down (last 0.5 s of 1 s)."""
    off, a0, _, _ = _run(afc, 250.0, None, 10000)
    two, a2, _, _ = _run(afc, 250.0, {"harmonics": "1,2", "gain": 100.0, "band_low_hz": 200.0,
                                      "band_high_hz": 300.0}, 10000)
    y, ay, _, _ = _run(afc, 250.0, {"objective": "y", "gain": 100.0, "band_low_hz": 200.0,
                                    "band_high_hz": 300.0}, 10000)
    last = slice(5000, None)
    for h in (1, 2):
        down = _db(lock_in(two.currents[last], a2[last], h), lock_in(off.currents[last], a0[last], h))
        assert down.max() <= -40.0, (h, down)
    centred = _db(lock_in(y.positions[last], ay[last]), lock_in(off.positions[last], a0[last]))
    assert centred.max() <= -40.0, centred


def test_the_convergence_time_at_200_hz_is_the_lti_equivalents(afc):
    """Sec. 5.2.1: switched on at 200 Hz with 50 1/s, the synchronous current decays at the rate of
    the slowest AFC pole of the LTI equivalent: the measured convergence time (ln 20 over the
    fitted decay rate of the per-revolution lock-in) within 25 % of ln 20 over that pole's rate."""
    design = afc["design"]
    values = {"gain": 50.0}
    predicted = convergence(design.loop, design.grids["u"], settings_of({**PLUGIN.default_values(), **values}),
                            200.0)
    run, angle, _, _ = _run(afc, 200.0, values, 6000)
    rate = decay_rate(run.currents, angle, rev_samples=50, Ts=design.Ts)
    measured = math.log(20.0) / rate
    assert measured == pytest.approx(predicted.time_s, rel=0.25), (measured, predicted)


def test_at_55_hz_the_negative_stiffness_bounds_the_housing_reduction(afc):
    """Why the run-up's housing is not 20 dB down from 50 Hz: at a steady 55 Hz, converged (1.5 s
    of 2 s), MIMO AFC lowers the synchronous current by more than 25 dB (measured 29-43) yet the
    housing acceleration by less than 20 dB (measured 16): with the control current gone, the
    bearings' negative stiffness still passes k_s x of the unbalance response, which m Omega^2
    only outweighs by about 7 times at 55 Hz."""
    values = {"gain": 90.0, "band_low_hz": 40.0}
    off, a0, h0, _ = _run(afc, 55.0, None, 20000)
    on, a1, h1, _ = _run(afc, 55.0, values, 20000)
    last = slice(15000, None)
    current = _db(lock_in(on.currents[last], a1[last]), lock_in(off.currents[last], a0[last]))
    housing = _db(lock_in(h1[last], a1[last]), lock_in(h0[last], a0[last]))
    print(f"55 Hz: current {np.round(current, 1)} dB, housing {np.round(housing, 1)} dB")
    assert current.max() <= -25.0 and -20.0 < housing.max() < -10.0, (current, housing)


def test_the_analysis_figure_is_drawn(afc, tmp_path):
    """``design afc --plot``: fig. 5.3 as this rig has it, from the design's figures (the gaps where
    no gain is stable are NaN, not zeros on a log axis)."""
    from amb_control.addon_plots import plot_afc_analysis

    path = plot_afc_analysis(afc["figures"], tmp_path / "afc.png")
    assert path.stat().st_size > 20_000


def test_the_fault_monitor_sees_the_afc_loop_as_clean_as_the_lqgi_alone(afc, addon_file):
    """The monitor's residual (sec. 4.4) on a clean run at 500 Hz peaks no higher with the AFC on
    (its default setting) than with the LQGi alone, within 10 %: the monitor's calibrated
    threshold holds with the AFC, so its fallback is not set off by the AFC itself (measured:
    2.51 against 2.50 um)."""
    from amb_control.controller_file import load_controller
    from amb_control.fault_calibration import Condition, clean_peak
    from amb_control.fault_detection import ResidualDesign, ResidualSettings

    controller = str(afc["controller"])
    design = ResidualDesign.from_controller_file(load_controller(controller))
    condition = Condition("spin", 500.0)
    alone = clean_peak(load_rig(), controller, design, ResidualSettings(), condition, 10000, 5)
    with_afc = clean_peak(load_rig(), controller, design, ResidualSettings(), condition, 10000, 5,
                          afc["design"], "afc")
    assert with_afc <= 1.1 * alone, (with_afc, alone)

