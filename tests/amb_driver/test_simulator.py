"""The simulated rig against its own linearization and against the dissertation's spindle (ch. 2-3).

The acceptance facts of the default rig are checked here with their tolerances: 4 unstable poles,
bending modes at 1.1 and 2.0 kHz, the speed split of the modes, the mode-shape facts of sec. 2.3.5
and fig. 2.20, touchdown without control, and the closed-loop error levels of tables 3.1-3.2 under a
plain ~50 Hz LQG (designed here, in the test, from ``linearize(0)``).
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from amb_driver.errors import CommandError, SettingError
from amb_driver.fault_injection import InjectedFault
from amb_driver.rig import load_rig
from amb_driver.rotor import rigid_body_properties
from amb_driver.simulator import SensorSample, Simulator

SOURCES = ("unbalance", "runout", "hum", "broadband", "current_noise")


@pytest.fixture(scope="module")
def rig():
    return load_rig()


@pytest.fixture(scope="module")
def sim(rig):
    return Simulator(rig, seed=0)


def quiet(rig, seed: int = 0) -> Simulator:
    s = Simulator(rig, seed=seed)
    for name in SOURCES:
        s.set_disturbance(name, enabled=False)
    return s


def probe_outputs(s: Simulator) -> np.ndarray:
    """The six probe front-end states (before noise and ADC): what the linear model's C picks."""
    return s.state[s.plant.sim_layout.sens]


def pair_split(modes, near_hz: float) -> float:
    """Forward minus backward frequency of the whirl pair closest to near_hz."""
    fwd = min((m for m in modes if m.whirl == "forward"), key=lambda m: abs(m.freq_hz - near_hz))
    bwd = min((m for m in modes if m.whirl == "backward"), key=lambda m: abs(m.freq_hz - near_hz))
    return fwd.freq_hz - bwd.freq_hz


# -- API -------------------------------------------------------------------------------------------

def test_sample_fields_and_indexing(sim):
    sim.reset()
    s0 = sim.measure()
    assert isinstance(s0, SensorSample) and s0.k == 0 == sim.k
    assert sim.Ts == pytest.approx(1e-4)
    sim.step(np.zeros(4))
    s1 = sim.measure()
    assert s1.k == 1 and s1 is not s0 and s1 is sim.measure()
    assert 0.0 <= s1.encoder_angle < 2 * math.pi and s1.spin_hz == 0.0 and s1.touchdown is False


@pytest.mark.parametrize("bad, message", [
    (np.zeros(3), r"expected 4 control currents"),
    ([0.0, 0.0, 0.0, 0.0, 0.0], r"expected 4 control currents"),
    (np.zeros((2, 2)), r"expected 4 control currents"),
    (np.array([0.0, np.nan, 0.0, 0.0]), r"every value must be finite"),
    ([0.0, 0.0, math.inf, 0.0], r"every value must be finite"),
    (["a", 0, 0, 0], r"expected 4 numbers in A"),
    (np.array([1j, 0, 0, 0]), r"expected 4 numbers in A"),
    (np.zeros((4, 1)), r"expected 4 control currents"),
    (None, r"expected a sequence of 4 numbers"),
    (3.0, r"expected a sequence of 4 numbers"),
])
def test_step_refuses_bad_commands_and_keeps_its_state(rig, bad, message):
    s = quiet(rig)
    s.step(np.array([0.1, 0.0, 0.0, 0.0]))
    before = s.state
    with pytest.raises(CommandError, match=message):
        s.step(bad)
    assert isinstance(CommandError("x"), ValueError)
    assert s.k == 1
    np.testing.assert_array_equal(s.state, before)
    s.step([0, 0, 0, 0])  # plain lists and ints are fine
    assert s.k == 2


def test_one_sample_of_computation_delay(rig):
    # A command given at sample 5 may only change the probes from sample 7 on: it drives the
    # amplifiers over [t_6, t_7], and the state at t_6 is already fixed when it arrives.
    a, b = quiet(rig), quiet(rig)
    ya, yb = [], []
    for k in range(10):
        ya.append(probe_outputs(a))
        yb.append(probe_outputs(b))
        a.step(np.zeros(4))
        b.step(np.array([0.5, 0.0, 0.0, 0.0]) if k == 5 else np.zeros(4))
    ya, yb = np.array(ya), np.array(yb)
    np.testing.assert_array_equal(ya[:7], yb[:7])
    assert np.all(np.abs(ya[7:] - yb[7:]).max(axis=1) > 0)


def test_same_seed_same_run_and_reset(rig):
    runs = []
    for seed in (5, 5, 6):
        s = Simulator(rig, seed=seed)
        s.set_spin(100.0, math.inf)
        ys = []
        for k in range(300):
            ys.append(s.measure().positions)
            s.step(np.full(4, 1e-3 * math.sin(k / 7)))
        runs.append(np.array(ys))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    s = Simulator(rig, seed=5)
    s.set_spin(100.0, math.inf)
    for _ in range(50):
        s.measure()
        s.step(np.zeros(4))
    s.reset()
    s.set_spin(100.0, math.inf)
    assert s.k == 0 and s.measure().k == 0
    np.testing.assert_array_equal(s.measure().positions, runs[0][0])


# -- the linear truth -----------------------------------------------------------------------------

def linear_response(model: control.StateSpace, u: np.ndarray) -> np.ndarray:
    a, b, c = (np.asarray(m) for m in (model.A, model.B, model.C))
    x = np.zeros(a.shape[0])
    out = []
    for uk in u:
        out.append(c @ x)
        x = a @ x + b @ uk
    return np.array(out)


@pytest.mark.parametrize("spin_hz", [0.0, 300.0])
def test_small_signal_nonlinear_response_matches_linearize(rig, spin_hz):
    # Current pulses of 1 mA on every axis and a 0.1 N tip force step, 150 samples open loop (the
    # unstable modes grow about 30x). The nonlinear plant's probe outputs agree with linearize()
    # to 1e-4 of their peak: the deviation of eq. 2.1 from its linearization is second order.
    s = quiet(rig)
    s.set_spin(spin_hz, math.inf)
    model = s.linearize(spin_hz)
    assert model.dt == pytest.approx(s.Ts) and model.ninputs == 6 and model.noutputs == 6
    n = 150
    rng = np.random.default_rng(0)
    u = np.zeros((n, 6))
    u[:20, :4] = 1e-3 * rng.choice([-1.0, 1.0], size=(20, 4))
    u[30:, 4] = 0.1
    u[60:, 5] = -0.05
    lin = linear_response(model, u)
    non = []
    for k in range(n):
        non.append(probe_outputs(s))
        s.set_tip_force(u[k, 4:])
        s.step(u[k, :4])
    non = np.array(non)
    peak = np.abs(lin).max(axis=0)
    assert np.all(peak > 0)
    np.testing.assert_allclose(non, lin, rtol=0, atol=1e-4 * peak.max())


def test_nonlinear_deviation_is_third_order(rig):
    # With opposing coils at I_b +/- i, eq. 2.1 is odd in (x, i) about the centre: no second-order
    # term, so doubling a small excitation multiplies the deviation from linearize() by 8 (+/- 5 %).
    devs = []
    for scale in (0.01, 0.02):
        s = quiet(rig)
        model = s.linearize(0.0)
        u = np.zeros((100, 6))
        u[:10, 0] = scale
        lin = linear_response(model, u)
        non = []
        for k in range(100):
            non.append(probe_outputs(s))
            s.step(u[k, :4])
        devs.append(np.abs(np.array(non) - lin).max())
    assert devs[1] / devs[0] == pytest.approx(8.0, rel=0.05)


def test_linearize_structure(sim):
    model = sim.linearize(0.0)
    d = np.asarray(model.D)
    np.testing.assert_array_equal(d, 0.0)
    # the currents act through the delay: no response in y after one sample, some after two
    a, b, c = (np.asarray(m) for m in (model.A, model.B, model.C))
    assert np.abs(c @ b[:, :4]).max() == 0.0
    assert np.abs(c @ a @ b[:, :4]).max() > 0.0
    assert np.abs(c @ b[:, 4:]).max() > 0.0  # the tip force has no computation delay
    with pytest.raises(SettingError, match=r"spin_hz: .*\[0, 833\] Hz"):
        sim.linearize(-1.0)


# -- the dissertation's spindle -----------------------------------------------------------------------------

def test_exactly_four_unstable_poles_at_standstill(sim, rig):
    # Negative bearing stiffness on the rigid-body modes (V and W translation and tilt). Their
    # values are those of the rigid rotor on k_s with the housing (within 5 %: shaft flexibility).
    poles = sim.continuous_open_loop_poles(0.0)
    unstable = np.sort(poles[poles.real > 0].real)
    assert unstable.size == 4
    np.testing.assert_allclose(poles[poles.real > 0].imag, 0.0, atol=1e-6)
    props = rigid_body_properties(sim.plant.model)
    m, zc, j = props.mass_kg, props.cg_position_m, props.diametral_inertia_cg_kg_m2
    ks = [sim.plant.gains["front"].negative_stiffness_n_m, sim.plant.gains["rear"].negative_stiffness_n_m]
    z = [rig.bearings.front.position_m - zc, rig.bearings.rear.position_m - zc]
    # relative coordinates rotor - housing: the housing mass adds to the rotor's in translation
    mh = rig.housing.mass_kg
    kh = mh * (2 * math.pi * rig.housing.natural_frequency_hz) ** 2
    mass = np.diag([m, j, mh])
    stiff = np.zeros((3, 3))
    for k_, z_ in zip(ks, z):
        r = np.array([1.0, z_, -1.0])
        stiff -= k_ * np.outer(r, r)
    stiff[2, 2] += kh
    lam = np.linalg.eigvals(np.linalg.solve(mass, stiff))
    expected = np.sort(np.sqrt(-lam[lam.real < 0].real))
    np.testing.assert_allclose(unstable[::2], expected, rtol=0.05)
    np.testing.assert_allclose(unstable[1::2], expected, rtol=0.05)


def test_first_two_bending_modes_at_1_1_and_2_0_khz(sim):
    # Sec. 2.3.5: resonances at 1.1 kHz and 2 kHz at standstill, within 3 %.
    modes = sim.flexible_modes(0.0)
    assert [m.whirl for m in modes] == ["none"] * len(modes)
    assert modes[0].freq_hz == pytest.approx(1100.0, rel=0.03)
    assert modes[1].freq_hz == pytest.approx(2000.0, rel=0.03)
    assert all(m.multiplicity == 2 for m in modes)
    assert all(m.freq_hz < 5000.0 for m in modes)
    assert all(0.0 < m.damping_ratio < 0.02 for m in modes)  # lightly damped


def test_gyroscopic_split_is_larger_for_the_second_mode(sim):
    # Figs. 2.13-2.15: each mode splits into a backward (down) and forward (up) whirl; at 700 Hz
    # the second mode's split is at least twice the first's, and both grow with speed.
    f0 = [m.freq_hz for m in sim.flexible_modes(0.0)]
    at700 = sim.flexible_modes(700.0)
    at300 = sim.flexible_modes(300.0)
    s1, s2 = pair_split(at700, f0[0]), pair_split(at700, f0[1])
    assert s1 > 0 and s2 >= 2.0 * s1
    assert 0 < pair_split(at300, f0[0]) < s1 and 0 < pair_split(at300, f0[1]) < s2
    for f in f0[:2]:
        fwd = min((m for m in at700 if m.whirl == "forward"), key=lambda m: abs(m.freq_hz - f))
        bwd = min((m for m in at700 if m.whirl == "backward"), key=lambda m: abs(m.freq_hz - f))
        assert bwd.freq_hz < f < fwd.freq_hz
    assert [m.freq_hz for m in at700] == sorted(m.freq_hz for m in at700)


def test_first_mode_shape_facts_of_sec_2_3_5(sim):
    # Fig. 2.11-2.12: the first mode's node lies between the front sensor and the front actuator
    # (opposite signs), and the rear sensors see more of the mode than the front ones.
    shape = sim.flexible_modes(0.0)[0].shape
    assert np.sign(shape["front_sensor"]) != np.sign(shape["front_actuator"])
    assert abs(shape["rear_sensor"]) > abs(shape["front_sensor"])
    # Fig. 2.20: the tip moves far more than any feedback sensor (we ask for 3x)
    assert abs(shape["tip"]) >= 3.0 * max(abs(shape["front_sensor"]), abs(shape["rear_sensor"]))
    for m in sim.flexible_modes(0.0)[:2]:
        assert max(abs(v) for v in m.shape.values()) <= 1.0 + 1e-12


def test_tip_responds_far_more_than_the_sensors_at_the_first_mode(sim):
    # The frequency response from the tip force at the first mode's peak: |tip| / |sensors| >= 3.
    model = sim.linearize(0.0)
    f1 = sim.flexible_modes(0.0)[0].freq_hz
    a, b, c = (np.asarray(m) for m in (model.A, model.B, model.C))
    z = np.exp(2j * math.pi * f1 * sim.Ts)
    g = c @ np.linalg.solve(z * np.eye(a.shape[0]) - a, b[:, 4])
    assert abs(g[4]) >= 3.0 * np.abs(g[:4]).max()


def test_whirl_labels_agree_with_the_response_to_rotating_forces(sim):
    # At 700 Hz spin a tip force rotating in the spin sense (V -> W, like the unbalance) resonates
    # at the forward frequency of a mode pair and hardly at the backward one; a force rotating the
    # other way does the opposite (factor 5 asked for, 12-16 found).
    model = sim.linearize(700.0)
    a, b, c = (np.asarray(m) for m in (model.A, model.B, model.C))
    modes = sim.flexible_modes(700.0)
    f0 = sim.flexible_modes(0.0)[1].freq_hz
    fwd = min((m for m in modes if m.whirl == "forward"), key=lambda m: abs(m.freq_hz - f0))
    bwd = min((m for m in modes if m.whirl == "backward"), key=lambda m: abs(m.freq_hz - f0))

    def tip_response(f_hz: float, sense: float) -> float:
        # F = (cos wt, sense sin wt) = Re((1, -j sense) e^{jwt}); response amplitude at the tip
        z = np.exp(2j * math.pi * f_hz * sim.Ts)
        g = c @ np.linalg.solve(z * np.eye(a.shape[0]) - a, b[:, 4] - 1j * sense * b[:, 5])
        return float(np.hypot(abs(g[4]), abs(g[5])))

    assert tip_response(fwd.freq_hz, +1) > 5 * tip_response(bwd.freq_hz, +1)
    assert tip_response(bwd.freq_hz, -1) > 5 * tip_response(fwd.freq_hz, -1)


# -- touchdown ---------------------------------------------------------------------------------------

def test_without_control_current_the_rotor_touches_down_and_stays_finite(rig):
    # Bias only: the negative stiffness pulls the rotor off the centre until a backup bearing
    # stops it. The touchdown is latched with its sample index; the state never turns NaN and the
    # rotor rests within a few um (contact stiffness) beyond the clearance.
    s = Simulator(rig, seed=0)
    s.set_spin(200.0, math.inf)
    first = None
    for _ in range(10000):
        sample = s.measure()
        if sample.touchdown and first is None:
            first = sample.k
        s.step(np.zeros(4))
    assert s.touchdown and s.touchdown_sample is not None and first == s.touchdown_sample
    assert s.touchdown_sample < 3000  # within 0.3 s
    assert s.touchdown_axes.any()
    assert np.all(np.isfinite(s.state))
    clearance = rig.backup_bearings.front.clearance_m
    for station in ("front_backup", "rear_backup"):
        r = np.hypot(*s.displacement(station))
        assert r < clearance + 20e-6
    assert max(np.hypot(*s.displacement(st)) for st in ("front_backup", "rear_backup")) > 0.9 * clearance
    s.reset()
    assert not s.touchdown and s.touchdown_sample is None and not s.touchdown_axes.any()


# -- settings ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("currents", [[10.0, 0.0, 0.0, 0.0], [-100.0, 100.0, -100.0, 100.0]])
def test_full_current_into_the_backup_bearings_stays_finite_and_the_contact_holds(rig, currents):
    """Spinning at 200 Hz and driven beyond I_max into the backups for 0.5 s: the state stays
    finite, and the rotor comes to rest where the contact's spring balances at most the bearings'
    saturated forces, F = sqrt(2) (F_front + F_rear), d = F / k_c (56 um) beyond the clearance c.
    The impact overshoots by no more than the work F does from the centre, 1/2 k_c d^2 = F (c + d)
    (227 um, the stator's gap is 450 um): the contact is the backup bearing, not a clip."""
    from amb_driver.bearing import load_capacity_n

    s = Simulator(rig, seed=0)
    s.set_spin(200.0, math.inf)
    bound = math.sqrt(2.0) * (load_capacity_n(rig.bearings.front) + load_capacity_n(rig.bearings.rear)) \
        / rig.backup_bearings.contact_stiffness_n_m
    worst = 0.0
    for _ in range(5000):
        m = s.measure()
        assert np.all(np.isfinite(m.positions)) and np.all(np.isfinite(s.state))
        s.step(np.array(currents))
        worst = max(worst, *(np.hypot(*s.displacement(st)) for st in ("front_backup", "rear_backup")))
    assert s.touchdown
    clearance = rig.backup_bearings.front.clearance_m
    final = [np.hypot(*s.displacement(st)) - clearance for st in ("front_backup", "rear_backup")]
    impact = bound + math.sqrt(bound ** 2 + 2 * bound * clearance)
    assert max(final) < bound and worst - clearance < impact, (final, worst, bound, impact)


def test_spin_follows_its_ramp_and_the_encoder_turns(rig):
    s = quiet(rig)
    s.set_spin(100.0, ramp_hz_per_s=1000.0)
    speeds, angles = [], []
    for _ in range(1500):
        m = s.measure()
        speeds.append(m.spin_hz)
        angles.append(s.angle_rad)
        s.step(np.zeros(4))
    speeds = np.array(speeds)
    t = np.arange(1500) * s.Ts
    np.testing.assert_allclose(speeds, np.minimum(1000.0 * t, 100.0), atol=1e-9)
    # the angle integrates the speed exactly (trapezoid of a piecewise-linear speed)
    expected = 2 * math.pi * np.where(t <= 0.1, 500.0 * t ** 2, 5.0 + 100.0 * (t - 0.1))
    np.testing.assert_allclose(angles, expected, atol=1e-9)
    s.set_spin(0.0)  # back down at the rig's default ramp
    s.step(np.zeros(4))
    assert s.spin_hz == pytest.approx(100.0 - rig.spin.default_ramp_hz_per_s * s.Ts)


LATE_COMMANDS = {
    "spin ramp": lambda s: s.set_spin(150.0, 2000.0),
    "spin step": lambda s: s.set_spin(150.0, math.inf),
    "sine on the outputs": lambda s: s.set_disturbance("sine", enabled=True, target="output", amplitude=3e-6,
                                                       frequency_hz=250.0),
    "sine on the currents": lambda s: s.set_disturbance("sine", enabled=True, target="current", amplitude=0.1,
                                                        frequency_hz=250.0),
    "unbalance doubled": lambda s: s.set_disturbance("unbalance", scale=2.0),
    "actuator fault cleared": lambda s: s.clear_faults(),
}


def spinning_with_a_fault(rig) -> Simulator:
    """A simulator spinning at 100 Hz with V13's actuator at half gain: every kind of setting acts."""
    s = Simulator(rig, seed=3)
    s.set_spin(100.0, math.inf)
    s.inject_fault(InjectedFault("actuator_gain", 0, "V13", gain=0.5))
    return s


@pytest.mark.parametrize("command", LATE_COMMANDS)
def test_a_command_after_the_measurement_takes_effect_from_the_next_sample(rig, command):
    """The node graph's timeline delivers a command for sample 20 to the driver either before or
    after it stepped past sample 19, which it has measured and published; both must give the same
    run, bit for bit (the graph's tables equal the offline ones). The offline runner gives it
    before sample 20 is measured."""
    def run(command_at: str) -> np.ndarray:
        s = spinning_with_a_fault(rig)
        readings = []
        for k in range(40):
            if k == 20 and command_at == "before measuring 20":
                LATE_COMMANDS[command](s)
            m = s.measure()
            readings.append([*m.positions, m.spin_hz, *s.state])
            if k == 19 and command_at == "after measuring 19":
                LATE_COMMANDS[command](s)
            s.step(np.full(4, 0.01 * math.sin(0.3 * k)))
        return np.array(readings)

    late, on_time, untouched = run("after measuring 19"), run("before measuring 20"), run("never")
    np.testing.assert_array_equal(late, on_time)  # exact: the same arithmetic, in the same order
    np.testing.assert_array_equal(late[:20], untouched[:20])  # nothing acted before sample 20 ...
    assert not np.array_equal(late[20:], untouched[20:])  # ... and the command did act


@pytest.mark.parametrize("command", [None, *LATE_COMMANDS])
def test_advance_then_step_is_step(rig, command):
    """A real-time target integrates each interval while its host computes the command
    (``advance``, then ``step`` with the command): the run must be the one ``step`` alone gives,
    bit for bit, with a setting given between the two, and through a touchdown (sub-stepped
    contact), which the command of 3 A on W13 from sample 25 on causes."""
    def run(split: bool) -> np.ndarray:
        s = spinning_with_a_fault(rig)
        readings = []
        for k in range(120):
            m = s.measure()
            readings.append([*m.positions, m.spin_hz, *s.coil_currents])
            if split:
                s.advance()
                s.advance()  # a second call integrates nothing more
            if k == 19 and command is not None:
                LATE_COMMANDS[command](s)
            u = np.full(4, 0.01 * math.sin(0.3 * k))
            if k >= 25:
                u[1] = 3.0
            s.step(u)
        assert s.touchdown
        return np.concatenate([np.ravel(readings), s.state])

    np.testing.assert_array_equal(run(True), run(False))  # exact: the same arithmetic, in the same order


def test_late_disturbance_changes_are_checked_at_once_and_act_as_one(rig):
    """A change waiting for the next sample is refused at the call (naming the field) and leaves
    what waits untouched; two changes to one source within a sample act as their sum."""
    def run(*calls) -> np.ndarray:
        s = Simulator(rig, seed=3)
        for k in range(30):
            s.measure()
            if k == 9:
                for name, levels in calls:
                    s.set_disturbance(name, **levels)
                with pytest.raises(SettingError, match=r"disturbances\.sine\.frequency_hz"):
                    s.set_disturbance("sine", frequency_hz=1e6)
            s.step(np.zeros(4))
        return s.state

    together = run(("sine", {"enabled": True, "amplitude": 3e-6, "frequency_hz": 250.0}))
    apart = run(("sine", {"enabled": True, "amplitude": 3e-6}), ("sine", {"frequency_hz": 250.0}))
    np.testing.assert_array_equal(together, apart)


@pytest.mark.parametrize("args, message", [
    ((-5.0,), r"spin\.setpoint_hz: -5\.0 is outside the accepted range \[0, 833\] Hz"),
    ((900.0,), r"spin\.setpoint_hz: 900\.0 is outside"),
    ((100.0, 0.0), r"spin\.ramp_hz_per_s: 0\.0 is outside the accepted range \(0, 1e\+06\]"),
    ((100.0, math.nan), r"spin\.ramp_hz_per_s: must be finite"),
    (("fast",), r"spin\.setpoint_hz: expected a number"),
])
def test_spin_settings_are_validated(sim, args, message):
    with pytest.raises(SettingError, match=message):
        sim.set_spin(*args)


def test_tip_force_is_validated_and_held(rig):
    s = quiet(rig)
    for bad, message in [([1.0], r"tip_force: expected 2 values"), ([math.nan, 0], r"tip_force: each value must be finite"),
                         ([1e6, 0], r"\[-10000, 10000\] N")]:
        with pytest.raises(SettingError, match=message):
            s.set_tip_force(bad)
    s.set_tip_force([5.0, 0.0])
    for _ in range(20):
        s.step(np.zeros(4))
    v, w = s.displacement("tip")
    assert v > 0 and abs(w) < 1e-18


def test_disturbance_settings_are_validated_and_applied(rig):
    s = Simulator(rig)
    with pytest.raises(SettingError, match=r"disturbances\.broadband\.rms_m: .*\[0, 0\.0001\] m"):
        s.set_disturbance("broadband", rms_m=1.0)
    with pytest.raises(SettingError, match=r"unknown disturbance 'wind'"):
        s.set_disturbance("wind", enabled=True)
    s.set_disturbance("hum", enabled=False)
    assert s.disturbance("hum").enabled is False


# -- closed loop under a plain LQG (tables 3.1-3.2) -------------------------------------------------

class LQG:
    """Plain discrete LQG with a current estimator (test helper, not part of the package)."""

    def __init__(self, model: control.StateSpace, r_u: float = 1e3, w_in: float = 1e-4, v_meas: float = 4e-4):
        # Outputs scaled to um so that the Riccati equations are well conditioned.
        a = np.asarray(model.A)
        b = np.asarray(model.B)[:, :4]
        c = np.asarray(model.C)[:4] * 1e6
        n = a.shape[0]
        k, _, _ = control.dlqr(a, b, c.T @ c + 1e-9 * np.eye(n), r_u * np.eye(4), method="scipy")
        _, p, _ = control.dlqe(a, b, c, w_in * np.eye(4), v_meas * np.eye(4), method="scipy")
        m = p @ c.T @ np.linalg.inv(c @ p @ c.T + v_meas * np.eye(4))
        self.a, self.b, self.c = a, b, c
        self.k, self.m = np.asarray(k), m
        self.xp = np.zeros(n)

    def step(self, y: np.ndarray) -> np.ndarray:
        xf = self.xp + self.m @ (1e6 * y - self.c @ self.xp)
        u = -self.k @ xf
        self.xp = self.a @ xf + self.b @ u
        return u

    def sensitivity_bandwidth_hz(self, model: control.StateSpace, ts: float) -> float:
        """Lowest frequency where the largest singular value of S = (I - P K)^-1 reaches -3 dB."""
        a, b, c = self.a, self.b, np.asarray(model.C)[:4]
        n = a.shape[0]
        eye = np.eye(n)
        ac = (a - b @ self.k) @ (eye - self.m @ self.c)
        bc = (a - b @ self.k) @ self.m * 1e6
        cc = -self.k @ (eye - self.m @ self.c)
        dc = -self.k @ self.m * 1e6
        for f in np.arange(2.0, 500.0, 1.0):
            z = np.exp(2j * math.pi * f * ts)
            p = c @ np.linalg.solve(z * eye - a, b)
            kz = cc @ np.linalg.solve(z * eye - ac, bc) + dc
            if np.linalg.svd(np.linalg.inv(np.eye(4) - p @ kz), compute_uv=False)[0] >= 1 / math.sqrt(2):
                return float(f)
        return math.inf


@pytest.fixture(scope="module")
def lqg_design(sim):
    model = sim.linearize(0.0)
    return model, LQG(model)


def closed_loop_rms_um(rig, model, spin_hz: float, seconds: float = 0.5, seed: int = 0) -> tuple[np.ndarray, bool]:
    s = Simulator(rig, seed=seed)
    s.set_spin(spin_hz, math.inf)
    ctl = LQG.__new__(LQG)
    ctl.__dict__.update(model[1].__dict__)
    ctl.xp = np.zeros_like(ctl.xp)
    n = int(seconds / s.Ts)
    y = np.zeros((n, 4))
    for k in range(n):
        y[k] = s.measure().positions
        s.step(ctl.step(y[k]))
    settle = int(0.1 / s.Ts)
    # RMS about the mean: the LQGi of sec. 2.5 has integrators that remove the static part; this
    # plain LQG has none, so the static runout offset at standstill is left out.
    return y[settle:].std(axis=0) * 1e6, s.touchdown


def test_lqg_helper_has_about_50_hz_bandwidth(sim, lqg_design):
    model, ctl = lqg_design
    assert 35.0 <= ctl.sensitivity_bandwidth_hz(model, sim.Ts) <= 70.0


def test_levitation_error_like_table_3_1(rig, lqg_design):
    # Table 3.1/3.2 col. 1: 0.41-0.48 um RMS per axis. Accepted 0.3-0.65 um (a different controller,
    # and 0.4 s of a low-pass disturbance estimate its RMS to about +/- 10 %).
    rms, touchdown = closed_loop_rms_um(rig, lqg_design, 0.0)
    assert not touchdown
    assert np.all(rms >= 0.3) and np.all(rms <= 0.65), rms


def test_spinning_at_200_hz_leaves_several_um_like_table_3_2(rig, lqg_design):
    # Table 3.2 col. 3 (LQGi alone, 200 Hz spin): 4.0-5.8 um RMS. Accepted: at least 3 um on the
    # front axes (the add-ons' problem) and at most 10 um on every axis.
    rms, touchdown = closed_loop_rms_um(rig, lqg_design, 200.0)
    assert not touchdown
    assert np.all(rms[:2] >= 3.0), rms
    assert np.all(rms <= 10.0), rms
