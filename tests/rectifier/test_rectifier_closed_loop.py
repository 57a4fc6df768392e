"""The composite controller, the offline closed loop and the experiment of fig. 8.11 / tables 8.2-8.3."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rectifier_control.circuit import CircuitSpec, default_config_path
from rectifier_control.closed_loop import run_experiment, run_rectifier, source_offset_run
from rectifier_control.controller import RectifierController, SourceSynchronism
from rectifier_control.controller_design import MODES, design_controller, load_controller_config
from rectifier_control.errors import ModeError, SetpointError
from rectifier_control.metrics import thd_db
from rectifier_control.simulator import AveragedRectifier


@pytest.fixture(scope="module")
def design():
    return design_controller(CircuitSpec())


@pytest.fixture(scope="module")
def experiment(design):
    """The headline run on the switched simulator with its zero-crossing non-linearity (hardware stand-in):
    1 s open loop, then PI, repetitive, resonator in turn, each 1.5 s settling + 10 periods measured."""
    return run_experiment(design=design, fidelity="switched")


def test_thd_improves_from_pi_to_repetitive_by_15_db(experiment):
    s = experiment.summary()
    assert s["repetitive"]["thd_db"] <= s["pi"]["thd_db"] - 15.0  # table 8.2: -31 -> -51 dB
    assert s["pi"]["thd_db"] < -25.0  # PI alone already well shaped (table 8.2: -31 dB)


def dq_frequency_hz(h: int, f1: float = 50.0) -> float:
    """Where the odd harmonic h of the input current lands in the delayed-beta DQ frame (eq. 8.5):
    h = 1 mod 4 is a positive sequence there, at (h - 1) f1; h = 3 mod 4 a negative one, at (h + 1) f1."""
    return (h - 1) * f1 if h % 4 == 1 else (h + 1) * f1


def test_repetitive_leaves_each_odd_harmonic_at_its_q_residual(experiment, design):
    """At a harmonic (z^-N = 1) with F H = I, eq. 8.11-8.16 leave e_rep = (1 - q) e_pi, q = cos(w/2)^(2 Nq) of
    eq. 8.15 at the harmonic's DQ frequency: -42 dB for the 3rd and 5th, -30 dB for the 7th and 9th, -23 dB
    for the 11th and 13th. 3 dB tolerance: the bridge is non-linear, so the harmonic source changes as the
    low harmonics are removed (the measured deviations are 0.3-2.2 dB up to the 13th, growing above)."""
    from rectifier_control.repetitive import q_response
    assert design.repetitive.small_gain < 1e-9  # F H = I on the nominal model: the premise above
    pi = np.array(experiment.modes["pi"].quality.harmonics_db)
    rep = np.array(experiment.modes["repetitive"].quality.harmonics_db)
    nq = design.config.repetitive.q_order
    for h in (3, 5, 7, 9, 11, 13):
        expected = 20.0 * np.log10(1.0 - q_response(nq, dq_frequency_hz(h), 1.0 / design.circuit.Ts))
        assert rep[h - 1] - pi[h - 1] == pytest.approx(expected, abs=3.0), h


def test_resonator_at_least_as_good_as_repetitive(experiment, design):
    """Table 8.2's ordering, with the default peaks at 200-1400 Hz where eq. 8.5's frame puts the odd
    harmonics 3-29: eq. 8.22 holds (small gain 0.44 measured), those harmonics go below -150 dB
    (measured -203 to -228 dB), and over 40 harmonics the resonator leads the repetitive: -61.3
    against -58.8 dB measured, asserted with a 1 dB lead (what is left are the 31st and up, -68 to
    -88 dB, and the even harmonics, -74 to -83 dB, which a change of integration moves by 1-2 dB
    each, their sum less)."""
    assert design.config.resonator.peaks_hz == (200.0, 400.0, 600.0, 800.0, 1000.0, 1200.0, 1400.0)
    assert design.resonator.small_gain < 0.6
    s = experiment.summary()
    assert s["resonator"]["thd_db"] <= s["repetitive"]["thd_db"] - 1.0, s
    h = np.array(experiment.modes["resonator"].quality.harmonics_db)
    assert np.all(h[np.arange(3, 30, 2) - 1] < -150.0)


@pytest.fixture(scope="module")
def dissertation_design():
    """The resonator with sec. 8.5.2.3's six peaks (50, 150, 200, 250, 300, 400 Hz), the shipped
    config/dissertation_peaks.yaml; everything else as the default design."""
    design = design_controller(CircuitSpec(), load_controller_config(
        default_config_path().parent / "dissertation_peaks.yaml"))  # beside config/rectifier.yaml
    assert design.config.resonator.peaks_hz == (50.0, 150.0, 200.0, 250.0, 300.0, 400.0)
    return design


def test_the_dissertation_peaks_remove_the_harmonics_they_reach_only(experiment, dissertation_design):
    """Why the default moved the peaks (issue #9). The six reach harmonics 2-9 in this frame: the 3rd,
    5th, 7th and 9th go below -80 dB (measured -112 to -127 dB, switched on alone after the open loop),
    and summed to the 9th (eq. 8.2) it leads the repetitive as in table 8.2: -71.4 against -66.6 dB
    measured, a 2 dB margin leaving room for a change of integration or non-linearity that moves
    single harmonics by 1-2 dB.
    The 11th to the 21st are not reduced at all (measured 0.5-9.7 dB above the PI loop's: the
    sensitivity's waterbed beside the peaks; 1 dB allowed), so over 40 harmonics it is at least 10 dB
    behind the repetitive (measured -41.4 against -58.8 dB)."""
    result = run_experiment(design=dissertation_design, fidelity="switched", modes=("resonator",))
    q = result.modes["resonator"].quality
    h = np.array(q.harmonics_db)
    pi = np.array(experiment.modes["pi"].quality.harmonics_db)
    assert np.all(h[[2, 4, 6, 8]] < -80.0)
    assert np.all(h[10:21:2] > pi[10:21:2] - 1.0), h[10:21:2] - pi[10:21:2]
    assert q.thd_db >= experiment.modes["repetitive"].quality.thd_db + 10.0

    def thd_to_9th_db(run):  # over the same measured periods as the quality figures
        return thd_db(run.current, run.samples_per_period, n_harmonics=9, periods=experiment.measure_periods)

    assert (thd_to_9th_db(result.modes["resonator"].run)
            <= thd_to_9th_db(experiment.modes["repetitive"].run) - 2.0)


@pytest.mark.parametrize("mode", MODES)
def test_phase_within_1_degree_and_dc_within_1_percent(experiment, mode):
    q = experiment.modes[mode].quality
    assert abs(q.phase_deg) < 1.0  # table 8.3: 0.65 deg
    assert abs(q.vdc_error_pct) < 1.0  # 15 V +- 0.15 V
    assert q.power_factor > 0.99


def test_experiment_series_is_fig_8_11(experiment):
    s = experiment.series("resonator")
    assert s.t[0] == 0.0 and s.mode[0] == "open_loop"
    assert s.t[-1] == pytest.approx(1.0 + 3 * (1.5 + 0.2) - 1e-4)
    # open loop: the drops and dead time leave the output below the setpoint; closed loop restores it
    assert experiment.open_loop.dc_voltage[-200:].mean() < 14.5
    assert abs(experiment.modes["pi"].run.dc_voltage[-2000:].mean() - 15.0) < 0.15


def test_all_modes_on_the_averaged_plant(design):
    """The fast fidelity: same figures; with no zero-crossing non-linearity only the ripple's 3rd harmonic
    is left, which both add-ons remove."""
    r = run_experiment(design=design, fidelity="averaged", settle_s=1.0, measure_periods=5)
    s = r.summary()
    for m in MODES:
        assert abs(s[m]["phase_deg"]) < 1.0 and abs(s[m]["vdc_error_pct"]) < 1.0
    assert s["repetitive"]["thd_db"] < s["pi"]["thd_db"] - 15.0


def test_unknown_mode_is_refused_with_the_accepted_modes(design):
    ctl = RectifierController(design)
    for bad in ("lqg", "", None, 3):
        with pytest.raises(ModeError, match="pi, repetitive, resonator"):
            ctl.set_mode(bad)
    assert ctl.mode == "pi"
    with pytest.raises(ModeError):
        RectifierController(design, mode="peak")


def test_setpoint_is_validated_by_the_boost_condition(design):
    ctl = RectifierController(design)
    with pytest.raises(SetpointError, match=r"33\.54 V"):
        ctl.v_dc_setpoint = 40.0
    with pytest.raises(SetpointError, match=r"11\.67 V"):
        ctl.v_dc_setpoint = 10.0
    assert ctl.v_dc_setpoint == 15.0
    ctl.v_dc_setpoint = 18.0
    assert ctl.v_dc_setpoint == 18.0


def test_new_setpoint_is_reached(design):
    p = AveragedRectifier(design.circuit)
    p.reset(dc_voltage=15.0)
    ctl = RectifierController(design, "repetitive")
    run_rectifier(p, ctl, 5000)
    ctl.v_dc_setpoint = 18.0
    r = run_rectifier(p, ctl, 20000)
    assert abs(r.dc_voltage[-2000:].mean() - 18.0) < 0.18  # within 1 %


def test_mode_switches_are_bumpless(design):
    """At every switch the duty moves no more than it does between ordinary samples (the 50 Hz duty of
    amplitude 0.77 changes by up to 0.025 per sample), and the correction in use is continuous."""
    p = AveragedRectifier(design.circuit)
    p.reset(dc_voltage=15.0)
    ctl = RectifierController(design, "pi")
    run_rectifier(p, ctl, 6000)
    for mode in ("repetitive", "resonator", "repetitive", "pi", "resonator", "pi"):
        before = run_rectifier(p, ctl, 3000)
        c_before = ctl.correction
        normal = np.max(np.abs(np.diff(before.duty[-400:])))
        ctl.set_mode(mode)
        assert ctl.mode == mode
        # the sample after the switch uses the same correction as without the switch, except for the
        # fading weight of an outgoing add-on (one step of a one-period ramp)
        assert np.hypot(*np.subtract(ctl.correction, c_before)) <= np.hypot(*c_before) / 200 + 1e-15
        after = run_rectifier(p, ctl, 3)
        jump = abs(after.duty[0] - before.duty[-1])
        assert jump <= 1.5 * normal
        assert np.max(np.abs(np.diff(after.duty))) <= 1.5 * normal


@pytest.mark.parametrize("mode", ["repetitive", "resonator"])
def test_an_addon_is_refused_while_the_source_is_out_of_synchronism(design, mode):
    p = AveragedRectifier(design.circuit)
    p.reset(dc_voltage=15.0)
    p.set_source(design.circuit.source_peak_v, 50.05)
    ctl = RectifierController(design, "pi")
    run_rectifier(p, ctl, 400)
    assert ctl.sync.frequency_hz == pytest.approx(50.05, abs=1e-9)  # the plant's angle is exact: rounding only
    with pytest.raises(ModeError, match=r"50\.05.*sec\. 8\.5\.1"):
        ctl.set_mode(mode)
    assert ctl.mode == "pi"
    p.set_source(design.circuit.source_peak_v, 50.0)
    run_rectifier(p, ctl, 400)
    ctl.set_mode(mode)  # synchronized again: accepted
    assert ctl.mode == mode


def test_losing_synchronism_fades_the_resonator_out_before_it_diverges(dissertation_design):
    """At +0.05 Hz the resonator with sec. 8.5.2.3's peaks left running drives the current past twice
    its synchronized 0.53 A peak within 3 s (after 2.7 s, to 2.2 A at 3 s: more than three times it):
    the loop diverges (sec. 8.5.1's synchronized sampling is what it relies on; its 50 Hz peak is what
    cannot take it, docs/architecture.md).
    With the check it is faded out from the first sample at the new frequency (one sample moves the
    period's average by 0.25 mHz, far past the 1 uHz tolerance), and the PI loops keep the peak below
    twice the synchronized one (the fade's transient included)."""
    design = dissertation_design
    checked = source_offset_run(design, "resonator", 50.05, 3.0)
    assert checked.mode_after == "pi" and "off the 50 Hz the add-ons were designed for" in checked.fallback_reason
    assert checked.run.mode.index("pi") == 1  # sample 1: the first whose angle advanced at 50.05 Hz
    assert checked.synchronized_peak_a == pytest.approx(0.53, abs=0.02)  # the experiment's loop (0.528 A), +-4 %
    assert checked.divergence_s() is None

    unchecked = source_offset_run(design, "resonator", 50.05, 3.0, checked=False)
    assert unchecked.mode_after == "resonator" and unchecked.fallback_reason is None
    assert unchecked.peak_a > 3.0 * unchecked.synchronized_peak_a and unchecked.divergence_s() < 3.0


def test_the_default_resonator_holds_its_peak_off_synchronism(design):
    """Without a peak at an odd multiple of 50 Hz, where the even harmonics and the loop's periodic
    time variation are, the default resonator left running at +0.05 Hz keeps its synchronized 0.53 A
    peak for 8 s (measured 0.5280 A against 0.5281 A; 2 % allowed), where the six peaks above pass
    twice it after 2.7 s and the repetitive after 7.5 s (docs/architecture.md). The check still fades
    it out: the design's period is what its peaks assume."""
    unchecked = source_offset_run(design, "resonator", 50.05, 8.0, checked=False)
    assert unchecked.mode_after == "resonator" and unchecked.divergence_s() is None
    assert unchecked.peak_a < 1.02 * unchecked.synchronized_peak_a
    assert unchecked.synchronized_peak_a == pytest.approx(0.53, abs=0.02)


def test_the_resonator_stands_an_inductor_30_percent_below_its_design(design):
    """A bench's choke may be well off its 10 mH (tolerance, the drop with current). Designed for
    10 mH and run on the averaged plant with 7 mH, the resonator settles as it does on the nominal
    plant: the current's peak stays the PI loop's 0.528 A (2 % allowed) and the harmonics it targets
    go (THD below -150 dB; measured -286 dB, the averaged plant has no bridge distortion). Eq. 8.22
    holds there at 0.63 (tests/rectifier/test_rectifier_control_design.py). With the FIR's peaks
    weighted 1000 instead of 300 it is 1.09, and the loop does not settle: 0.68 A peak, -48 dB."""
    plant = AveragedRectifier(dataclasses.replace(design.circuit, inductance_h=0.007))
    plant.reset(dc_voltage=15.0)
    ctl = RectifierController(design, "pi")
    run_rectifier(plant, ctl, 5000)
    pi_peak = np.max(np.abs(run_rectifier(plant, ctl, 2000).current))
    ctl.set_mode("resonator")
    current = np.asarray(run_rectifier(plant, ctl, 30000).current)
    assert np.max(np.abs(current)) < 1.02 * pi_peak
    assert thd_db(current[-2000:], design.circuit.samples_per_period, periods=10) < -150.0


def test_source_frequency_is_measured_over_one_period():
    s = SourceSynchronism(50.0, 1e-4, 200, 1e-6)
    for k in range(200):
        s.update((2 * np.pi * 49.99 * 1e-4 * k) % (2 * np.pi))
        assert s.frequency_hz is None and s.mismatch() is None  # not measured yet: no verdict
    s.update((2 * np.pi * 49.99 * 1e-4 * 200) % (2 * np.pi))
    assert s.frequency_hz == pytest.approx(49.99, abs=1e-9)
    assert "-0.01 Hz off the 50 Hz" in s.mismatch()


def test_a_noisy_current_sensor_reaches_the_current_through_the_repetitive_more_than_the_resonator():
    """Sensor noise the loop acts on lands in the true current where T is about 1: at every harmonic
    under the repetitive (eq. 8.12-8.15), only at the odd harmonics its peaks reach (3-29, eq.
    8.18-8.21) under the resonator. On the averaged plant (no bridge distortion, so the noise
    dominates) with 5 mA RMS on the measured i_L, over noise seeds 0-5 and 20 measured periods the
    repetitive's true-current THD is 6.3-7.7 dB above its measured one and the resonator's -0.2 to
    2.1 dB, 4.8-7.9 dB less. Asserted with a margin for the noise's own spread: at least 5 dB, at most
    3.5 dB, and 3 dB apart."""
    design = design_controller(CircuitSpec(current_noise_a=5e-3))
    s = run_experiment(design=design, fidelity="averaged", settle_s=1.0, measure_periods=20,
                       modes=("repetitive", "resonator")).summary()
    rep, res = (s[m]["true_thd_db"] - s[m]["thd_db"] for m in ("repetitive", "resonator"))
    assert rep >= 5.0 and abs(res) <= 3.5 and rep - res >= 3.0, s
