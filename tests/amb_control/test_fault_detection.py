"""The fault detector of sec. 4.4 (fig. 4.14): low-gain observer, sensitivity filter, revolution
comparison, watchdogs, the latch, and the bumpless add-on handover it relies on; then the whole
scheme offline on the rig with every fault class of the simulator."""

import math

import control
import numpy as np
import pytest

from amb_control.addon_file import load_addon_design
from amb_control.analysis import controller_from_2dof, sensitivity_response
from amb_control.fault_calibration import Condition, calibrate_threshold, monitored_run
from amb_control.fault_detection import (FAULT, OBSERVER_SETTLE_S, OK, WARN, FaultLatch, ResidualDesign,
                                         ResidualDetector, ResidualSettings, Verdict, Watchdogs, WatchdogSettings,
                                         low_gain_observer_gain)
from amb_control.stabilizer import LQGiController, load_controller_checked
from amb_control.orbits import OrbitReference, OrbitSettings
from amb_control.addon_runtime import AddonHandover, RepetitiveAddon
from amb_bringup.cli.experiment import fault_cases
from amb_bringup.scenario_run import orbit, table3_conditions
from amb_driver.fault_injection import InjectedFault
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator


@pytest.fixture(scope="module")
def cf(controller_file):
    return load_controller_checked(controller_file)


def test_low_gain_observer_mirrors_the_unstable_poles_and_keeps_the_stable_ones(cf):
    A, C = np.asarray(cf.plant.A), np.asarray(cf.plant.C)
    L = low_gain_observer_gain(cf.plant)
    open_loop = np.linalg.eigvals(A)
    observer = np.linalg.eigvals(A - L @ C)
    unstable = open_loop[np.abs(open_loop) > 1]
    assert len(unstable) == 4  # the rigid-body modes of the AMB
    # The minimum-energy stabilizing gain (no process noise) moves each unstable pole to 1/conj(p)
    # and leaves the stable ones: tolerance 1e-6 on the pole locations (Riccati solution rounding).
    expected = np.concatenate([1 / np.conj(unstable), open_loop[np.abs(open_loop) <= 1]])
    for p in expected:
        assert np.min(np.abs(observer - p)) < 1e-6
    assert np.max(np.abs(observer)) < 1


def test_sensitivity_filter_is_eq_2_35(cf):
    design = ResidualDesign.from_controller_file(cf)
    f = np.array([1.0, 50.0, 200.0, 1000.0, 3000.0])
    ctrl = control.ss(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts)
    S_ref = sensitivity_response(cf.plant, controller_from_2dof(ctrl), f)
    S = np.stack([design.S.ss()(np.exp(2j * np.pi * fi * cf.Ts)) for fi in f])
    # Same transfer matrix: 1e-5 of |S|'s largest entry, the rounding of an 80-state realization
    # evaluated near z = 1, where the integrators make I + P K large and S small.
    assert np.max(np.abs(S - S_ref)) < 1e-5 * np.max(np.abs(S_ref))


def linear_loop(cf, n, output_disturbance):
    """The nominal model under its LQGi with an output disturbance d_k added to y."""
    P = cf.plant
    A, B, C = (np.asarray(m) for m in (P.A, P.B, P.C))
    ctl = LQGiController(cf)
    x = np.zeros(A.shape[0])
    for k in range(n):
        y = C @ x + output_disturbance(k)
        u = ctl.step(y, np.zeros(4)).copy()
        yield y, u
        x = A @ x + B @ u


def test_residual_of_the_model_itself_vanishes_and_a_periodic_disturbance_is_compared_away(cf):
    design = ResidualDesign.from_controller_file(cf)
    settings = ResidualSettings(arm_samples=2000)
    spin = 200.0
    det = ResidualDetector(design, settings, cf.Ts)
    # 5 um at the spin frequency and 1 um at its 3rd harmonic: runout-like, periodic in the angle.
    d = lambda k: np.array([5e-6, 0, 0, 0]) * math.sin(2 * math.pi * spin * k * cf.Ts) \
        + np.array([0, 1e-6, 0, 0]) * math.cos(6 * math.pi * spin * k * cf.Ts)  # noqa: E731
    values = [det.step(y, u, spin) for y, u in linear_loop(cf, 6000, d)]
    # The residual itself carries the disturbance (that is what it is for)...
    assert np.max(np.abs(det.filtered)) > 1e-6
    # ...but compared over one revolution it is gone once armed: below 1 nm against 5 um (the
    # comb is exact for a whole number of samples per revolution; what is left is rounding).
    assert det.armed and max(values[3000:]) < 1e-9
    det0 = ResidualDetector(design, settings, cf.Ts)
    values0 = [det0.step(y, u, 0.0) for y, u in linear_loop(cf, 3000, lambda k: np.zeros(4))]
    assert max(values0) < 1e-15  # model = plant, no disturbance: nothing to see


def test_a_controller_swap_restarts_s_and_restarts_the_observer_only_for_a_new_model(cf, addon_file):
    # The monitor follows the stabilizer's swaps with change_design: S (eq. 2.35) belongs to the
    # controller that answers. Checked exactly (same arithmetic, tolerance 0) against detectors
    # that start where the swapped one should stand.
    # arm_samples above the revolution ring's length (0.2 s for min_spin_hz 5), so it alone decides.
    settings = ResidualSettings(arm_samples=2500)
    design = ResidualDesign.from_controller_file(cf)
    rng = np.random.default_rng(11)
    swap = 3000
    data = list(linear_loop(cf, swap + round(OBSERVER_SETTLE_S / cf.Ts) + 500, lambda k: 1e-7 * rng.standard_normal(4)))
    # The same model (a design file swapped for one with the same nominal model): the observer goes
    # on, only S and the revolution ring restart, and the detector re-arms after arm_samples.
    det, ref = ResidualDetector(design, settings, cf.Ts), ResidualDetector(design, settings, cf.Ts)
    for y, u in data[:swap]:
        det.step(y, u, 0.0), ref.step(y, u, 0.0)
    assert det.armed and det.change_design(design) is True and not det.armed
    armed = []
    for y, u in data[swap:]:
        det.step(y, u, 0.0), ref.step(y, u, 0.0)
        np.testing.assert_array_equal(det.eps, ref.eps)  # the observer was kept
        armed.append(det.armed)
    assert armed.index(True) == settings.arm_samples  # judged again from the 2501st sample after the swap
    # A new model (the stabilizer swapped to the 32-state LQGi): the observer restarts from rest and
    # the detector re-arms as after a late join, OBSERVER_SETTLE_S later.
    other = ResidualDesign.from_controller_file(load_controller_checked(addon_file["controller"]))
    det = ResidualDetector(design, settings, cf.Ts)
    for y, u in data[:swap]:
        det.step(y, u, 0.0)
    fresh = ResidualDetector(other, settings, cf.Ts)
    fresh.restart()
    assert det.change_design(other) is False and det.design is other
    values, armed = [], []
    for y, u in data[swap:]:
        values.append((det.step(y, u, 0.0), fresh.step(y, u, 0.0)))
        armed.append((det.armed, fresh.armed))
    assert all(a == b for a, b in values) and all(a == b for a, b in armed)
    assert [a for a, _ in armed].index(True) == round(OBSERVER_SETTLE_S / cf.Ts)


def test_watchdogs_and_latch():
    w = Watchdogs(WatchdogSettings(current_limit_a=8.0, saturation_time_s=0.001), 1e-4)
    y, ok_u, sat_u = np.zeros(4), np.zeros(4), np.array([8.0, 0, 0, 0])
    assert w.step(0, y, ok_u, False) == []
    levels = [max((v.level for v in w.step(k, y, sat_u, False)), default=OK) for k in range(1, 13)]
    assert levels[:10] == [WARN] * 10 and levels[10:] == [FAULT] * 2  # > 1 ms = 10 samples saturated
    assert w.step(20, y, ok_u, False) == []  # saturation over: the timer starts again
    codes = {v.code for v in w.step(21, np.array([np.nan, 0, 0, 0]), np.array([np.inf, 0, 0, 0]), True)}
    assert codes == {"touchdown", "non_finite_sensor", "non_finite_command"}
    latch = FaultLatch()
    assert latch.update(1, [Verdict("residual", WARN, 1, 2, "")]) is None and latch.level == WARN
    first = latch.update(2, [Verdict("residual", FAULT, 3, 2, "")])
    assert first is not None and latch.level == FAULT and latch.fault_sample == 2
    assert latch.update(3, []) is None and latch.level == FAULT  # latched
    latch.reset()
    assert latch.level == OK and latch.first_fault is None


def test_handover_fades_the_outgoing_addon_and_starts_the_new_one_from_rest(addon_file):
    design = load_addon_design(addon_file["path"])
    rng = np.random.default_rng(0)
    ref = RepetitiveAddon(design.F, design.models["repetitive"])
    h = AddonHandover(RepetitiveAddon(design.F, design.models["repetitive"]), fade_samples=50)
    ys = rng.normal(0, 1e-6, (400, 4))
    for y in ys[:300]:
        assert np.array_equal(h.step(y, np.zeros(4)), ref.step(y, np.zeros(4)))
    h.switch(None)
    out = [h.step(y, np.zeros(4)).copy() for y in ys[300:]]
    raw = [ref.step(y, np.zeros(4)).copy() for y in ys[300:]]
    weights = 0.5 * (1 + np.cos(np.pi * np.arange(1, 51) / 50))
    for i in range(50):  # raised cosine over 50 samples, then exactly zero
        assert np.allclose(out[i], weights[i] * raw[i], rtol=1e-12, atol=0)
    assert all(not np.any(c) for c in out[50:]) and not h.fading


@pytest.fixture(scope="module")
def rig_pair(addon_file):
    rig = load_rig()
    cf = load_controller_checked(addon_file["controller"])
    design = ResidualDesign.from_controller_file(cf)
    return rig, cf, design, load_addon_design(addon_file["path"])


def test_every_fault_class_is_caught_within_20_ms_offline_and_the_lqgi_keeps_levitating(addon_file, rig_pair):
    """The scheme of fig. 4.14 offline (the node runs the same objects): threshold from clean
    calibration runs, then each fault of `experiment faults` while spinning at 200 Hz and tracking
    with the repetitive add-on; on detection the add-on is faded out and the LQGi carries on."""
    rig, cf, design, addon = rig_pair
    settings = ResidualSettings()
    conditions = [Condition(label, spin, orb) for label, spin, orb in table3_conditions()]
    cal = calibrate_threshold(rig, str(addon_file["controller"]), design, settings, conditions,
                              duration_s=0.3, seed=1, addon=addon, mode="repetitive")
    assert 1e-7 < cal.threshold_m < 1e-5  # a sensor-noise-to-micrometre band: sanity of the calibration
    at, n = 8000, 8000 + 1500
    clearance = rig.backup_bearings.front.clearance_m
    for kind, values in fault_cases().items():
        sim = Simulator(rig, seed=0)
        sim.set_spin(200.0, math.inf)
        fields = {k: v for k, v in values.items() if k != "kind"}
        if "duration_s" not in fields:
            fields["duration_s"] = math.inf
        sim.inject_fault(InjectedFault(kind, at, **fields))
        handover = AddonHandover(RepetitiveAddon(addon.F, addon.models["repetitive"]))
        run = monitored_run(sim, LQGiController.from_file(addon_file["controller"]), n,
                            ResidualDetector(design, settings, cf.Ts), cal.threshold_m, handover,
                            OrbitReference(OrbitSettings.from_mapping(orbit(200.0, 200.0)), cf.Ts))
        assert run.detected_sample is not None and run.detected_sample >= at, f"{kind}: not detected"
        latency_ms = (run.detected_sample - at) * cf.Ts * 1e3
        assert latency_ms <= 20.0, f"{kind}: detected after {latency_ms:.1f} ms"
        assert not run.touchdown
        # levitating: the criterion, peak |r - y| below a quarter of the backup clearance
        assert np.max(np.abs(run.errors[at:])) < 0.25 * clearance, kind
