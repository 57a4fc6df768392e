"""Each disturbance source on its own: level, frequency content, switching and seeding."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from amb_driver.disturbances import (
    DisturbanceSet,
    butterworth_lowpass,
    chirp_phase,
    half_sine_pulse_samples,
    runout_harmonics,
    sos_noise_gain,
    unbalance_force,
)
from amb_driver.errors import SettingError
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator

SOURCES = ("unbalance", "runout", "hum", "broadband", "current_noise")
FS = 10_000.0


@pytest.fixture(scope="module")
def rig():
    return load_rig()


def only(rig, keep: tuple[str, ...], seed: int = 0) -> DisturbanceSet:
    """A disturbance set of the default rig with only the named sources on and no measurement noise."""
    d = DisturbanceSet(rig.disturbances, FS, [x.name for x in rig.rotor.disks], np.random.SeedSequence(seed))
    for name in SOURCES:
        if name not in keep:
            d.set(name, 0, enabled=False)
    return d


def spectrum_amplitude(x: np.ndarray, f: float, fs: float = FS) -> float:
    """Amplitude of the sinusoid at f (a whole number of periods in x) by a single DFT bin."""
    n = np.arange(x.size)
    return 2 * abs(np.mean(x * np.exp(-2j * math.pi * f / fs * n)))


def test_unbalance_force_grows_with_speed_squared_and_turns_with_the_rotor():
    # F = U Omega^2 at the angle theta + phase (and U alpha tangentially while accelerating), exact.
    u, ph = 3e-5, math.radians(30)
    for omega in (100.0, 400.0, 1600.0):
        fv, fw = unbalance_force(u, ph, omega, 0.0, 0.7)
        assert math.hypot(fv, fw) == pytest.approx(u * omega ** 2, rel=1e-12)
        assert math.atan2(fw, fv) == pytest.approx(0.7 + ph)
    f1 = np.hypot(*unbalance_force(u, ph, 500.0, 0.0, 0.0))
    f2 = np.hypot(*unbalance_force(u, ph, 1000.0, 0.0, 0.0))
    assert f2 / f1 == pytest.approx(4.0, rel=1e-12)
    fv, fw = unbalance_force(u, 0.0, 0.0, 1000.0, 0.0)  # pure angular acceleration: tangential
    assert fv == 0.0 and fw == pytest.approx(u * 1000.0)


def test_unbalance_on_the_disks_of_the_rig(rig):
    d = only(rig, ("unbalance",))
    names = [x.name for x in rig.rotor.disks]
    forces = np.array(d.unbalance_forces(2 * math.pi * 200, 0.0, 0.0)).reshape(-1, 2)
    for m in rig.disturbances.unbalance.masses:
        fv, fw = forces[names.index(m.disk)]
        assert math.hypot(fv, fw) == pytest.approx(m.kg_m * (2 * math.pi * 200) ** 2, rel=1e-12)
    d.set("unbalance", 0, scale=2.0)
    doubled = np.array(d.unbalance_forces(2 * math.pi * 200, 0.0, 0.0)).reshape(-1, 2)
    np.testing.assert_allclose(doubled, 2 * forces)


def test_unbalance_in_the_simulator_scales_with_speed_squared(rig):
    # The force the simulator holds over a sample is the rotating force averaged over that sample:
    # magnitude U Omega^2 sinc(Omega Ts / 2); the ratio between 200 and 400 Hz is 4 to 1e-3.
    mags = []
    for spin in (200.0, 400.0):
        sim = Simulator(rig)
        for name in SOURCES:
            if name != "unbalance":
                sim.set_disturbance(name, enabled=False)
        sim.set_spin(spin, math.inf)
        sim.step(np.zeros(4))
        w = sim._w[sim.plant.sim_layout.w_disk].reshape(-1, 2)
        mags.append(np.hypot(w[:, 0], w[:, 1]).sum())
    ratio = mags[1] / mags[0]
    sinc = lambda f: math.sin(math.pi * f * 1e-4) / (math.pi * f * 1e-4)  # noqa: E731
    assert ratio == pytest.approx(4.0 * sinc(400) / sinc(200), rel=1e-9)
    assert ratio == pytest.approx(4.0, rel=2e-3)


def test_runout_harmonics_appear_at_one_to_six_times_the_spin(rig):
    # Spinning at 100 Hz with only runout on: the probes read the target profile, with its
    # harmonics at 100..600 Hz at the rig's amplitudes (to 1 %: ADC steps and the angle table),
    # and nothing at 50 Hz or 700 Hz.
    sim = Simulator(rig)
    for name in SOURCES:
        if name != "runout":
            sim.set_disturbance(name, enabled=False)
    sim.set_spin(100.0, math.inf)
    ys = []
    for _ in range(2000):  # 0.2 s = 20 turns
        ys.append(sim.measure().positions)
        sim.step(np.zeros(4))
    y = np.array(ys)
    noise = np.hypot(rig.sensors.front.noise_rms_m, rig.sensors.front.lsb_m)
    for n in range(1, 7):
        for ch, prof in ((0, rig.disturbances.runout.front), (1, rig.disturbances.runout.front),
                         (2, rig.disturbances.runout.rear), (3, rig.disturbances.runout.rear)):
            assert spectrum_amplitude(y[:, ch], 100.0 * n) == pytest.approx(prof.amplitude_m[n - 1], rel=0.01,
                                                                          abs=3 * noise / math.sqrt(2000))
    for f in (50.0, 700.0):
        assert spectrum_amplitude(y[:, 0], f) < 5 * noise / math.sqrt(2000)


def test_runout_one_x_is_a_forward_circle():
    # the 1x term is an eccentricity: V = a cos(theta - phi), W = a sin(theta - phi)
    from amb_driver.rig import RunoutProfile
    prof = RunoutProfile(amplitude_m=(1e-6, 0, 0, 0, 0, 0), phase_deg=(20.0, 0, 0, 0, 0, 0))
    theta = np.linspace(0, 2 * math.pi, 50)
    v, w = runout_harmonics(prof, theta)
    np.testing.assert_allclose(v, 1e-6 * np.cos(theta - math.radians(20)), atol=1e-18)
    np.testing.assert_allclose(w, 1e-6 * np.sin(theta - math.radians(20)), atol=1e-18)


def test_hum_is_at_60_and_180_hz_on_the_feedback_probes_only(rig):
    d = only(rig, ("hum",))
    rows = np.array([d.measurement_row(k) for k in range(5000)])  # 0.5 s: whole periods of both
    h = rig.disturbances.hum
    for ch in range(4):
        assert spectrum_amplitude(rows[:, ch], 60.0) == pytest.approx(h.amplitude_60hz_m, rel=1e-6)
        assert spectrum_amplitude(rows[:, ch], 180.0) == pytest.approx(h.amplitude_180hz_m, rel=1e-6)
        assert spectrum_amplitude(rows[:, ch], 120.0) < 1e-12
    np.testing.assert_array_equal(rows[:, 4:], 0.0)  # no hum on the tip probes or accelerometer
    d.set("hum", 5000, scale=0.5)
    later = np.array([d.measurement_row(k) for k in range(5000, 10000)])
    assert spectrum_amplitude(later[:, 0], 60.0) == pytest.approx(0.5 * h.amplitude_60hz_m, rel=1e-6)


def test_broadband_is_white_noise_through_a_4th_order_butterworth(rig):
    # Sec. 7.3.4. Over 40 s: RMS within 3 % of the setting; the Welch spectrum follows
    # |H|^2 = 1 / (1 + (f/fc)^8) within 1 dB in the pass band and at fc (-3 dB), and lies
    # 24 dB down (+/- 2 dB) at 2 fc, the 4th-order slope.
    d = only(rig, ("broadband",))
    fc = rig.disturbances.broadband.cutoff_hz
    rms = rig.disturbances.broadband.rms_m
    x = np.array([d.measurement_row(k)[0] for k in range(400_000)])
    assert x.std() == pytest.approx(rms, rel=0.03)
    f, p = scipy.signal.welch(x, fs=FS, nperseg=4096)
    ref = np.mean(p[(f > 5) & (f < 0.3 * fc)])

    def db(f0):
        return 10 * np.log10(np.interp(f0, f, p) / ref)

    assert db(0.5 * fc) == pytest.approx(10 * np.log10(1 / (1 + 0.5 ** 8)), abs=1.0)
    assert db(fc) == pytest.approx(-3.0, abs=1.0)
    assert db(2 * fc) == pytest.approx(-10 * np.log10(1 + 2 ** 8), abs=2.0)


def test_butterworth_noise_gain_matches_a_long_simulation():
    sos = butterworth_lowpass(300.0, FS)
    rng = np.random.default_rng(1)
    y = scipy.signal.sosfilt(sos, rng.standard_normal(1_000_000))
    assert y[10_000:].std() == pytest.approx(sos_noise_gain(sos), rel=0.01)


def test_current_noise_level_and_independence(rig):
    d = only(rig, ("current_noise",))
    n = np.array([d.coil_noise(k) for k in range(20_000)])
    np.testing.assert_allclose(n.std(axis=0), rig.disturbances.current_noise.rms_a, rtol=0.03)
    corr = np.corrcoef(n.T)
    assert np.max(np.abs(corr - np.eye(8))) < 0.05
    d.set("current_noise", 20_000, enabled=False)
    assert d.coil_noise(20_001) is None


def test_sine_injection_on_currents(rig):
    d = only(rig, ())
    d.set("sine", 0, enabled=True, amplitude=0.2, frequency_hz=125.0, axes=[0.0, 1.0, 0.0, -0.5])
    u = []
    for k in range(4000):
        u.append(d.current_offsets(k, (0.0, 0.0, 0.0, 0.0)))
        d.advance(k)
    u = np.array(u)
    assert spectrum_amplitude(u[:, 1], 125.0) == pytest.approx(0.2, rel=1e-9)
    assert spectrum_amplitude(u[:, 3], 125.0) == pytest.approx(0.1, rel=1e-9)
    np.testing.assert_array_equal(u[:, 0], 0.0)
    assert u[0, 1] == 0.0  # the phase starts at zero when switched on


def test_chirp_sweeps_linearly_from_start_to_stop(rig):
    # Instantaneous frequency from the phase: f(t) = f0 + (f1 - f0) t / T, checked by finite
    # differences of chirp_phase (1e-6) and through the output injection's zero crossings (1 %).
    f0, f1, T = 50.0, 1050.0, 0.5
    for t in (0.01, 0.2, 0.45):
        h = 1e-7
        finst = (chirp_phase(t + h, f0, f1, T) - chirp_phase(t - h, f0, f1, T)) / (2 * h) / (2 * math.pi)
        assert finst == pytest.approx(f0 + (f1 - f0) * t / T, rel=1e-6)
    d = only(rig, ())
    d.set("chirp", 0, enabled=True, target="output", amplitude=1e-6, start_hz=f0, stop_hz=f1, duration_s=T,
          axes=[1.0, 0.0, 0.0, 0.0])
    y = np.array([d.output_injection(k)[0] for k in range(5000)])
    assert np.max(np.abs(y)) == pytest.approx(1e-6, rel=1e-3)
    crossings = np.nonzero(np.diff(np.signbit(y[1000:1600])))[0]  # t = 0.1 .. 0.16 s
    mean_f = 0.5 * (len(crossings) - 1) / ((crossings[-1] - crossings[0]) / FS)
    assert mean_f == pytest.approx(f0 + (f1 - f0) * 0.13 / T, rel=0.01)


def test_impulse_is_a_half_sine_hit_that_fires_once(rig):
    # The per-sample forces carry the exact impulse 2 F tau / pi of the half-sine, along direction_deg,
    # then the source switches itself off.
    d = only(rig, ())
    d.set("impulse", 10, enabled=True, peak_force_n=300.0, duration_s=0.00035, direction_deg=90.0)
    forces = []
    for k in range(10, 30):
        forces.append(d.impulse_force(k))
        d.advance(k)
    forces = np.array(forces)
    assert np.sum(forces[:, 1]) * 1e-4 == pytest.approx(2 * 300.0 * 0.00035 / math.pi, rel=1e-12)
    np.testing.assert_allclose(forces[:, 0], 0.0, atol=1e-12)
    assert np.count_nonzero(forces[:, 1]) == 4  # 0.35 ms spans four samples
    assert not d.spec.impulse.enabled
    pulse = half_sine_pulse_samples(100.0, 1e-3, 1e-4)
    assert pulse.max() <= 100.0 and pulse.size == 10


def test_a_hit_asked_for_ahead_lands_exactly_at_its_start_sample(rig):
    """A hammer armed at sample 10 for sample 50 (and every 3 ms after it) is quiet until 50, hits at
    50 and 80 exactly, and its start sample is spent: the next arming hits at once. A start that has
    passed is refused with the sample the rig is at, and nothing changes (exact: sample indices)."""
    d = only(rig, ())
    d.set("impulse", 10, enabled=True, peak_force_n=300.0, duration_s=0.00035, period_s=0.003, start_sample=50)
    hit = [k for k in range(10, 100) if d.impulse_force(k) != (0.0, 0.0)]
    assert hit[:4] == [50, 51, 52, 53] and hit[4] == 80, hit
    assert d.spec.impulse.start_sample == -1
    d.set("impulse", 100, enabled=False)
    with pytest.raises(SettingError, match=r"start_sample.*sample 99 has passed \(the rig is at sample 120\)"):
        d.set("impulse", 120, enabled=True, start_sample=99)
    assert not d.spec.impulse.enabled
    d.set("impulse", 120, enabled=True, period_s=0.0)
    assert d.impulse_force(120) != (0.0, 0.0)


def test_impulse_reaches_the_tip_in_the_simulator(rig):
    sim = Simulator(rig)
    for name in SOURCES:
        sim.set_disturbance(name, enabled=False)
    sim.set_disturbance("impulse", enabled=True, peak_force_n=200.0, duration_s=0.0003)
    read = []
    for _ in range(10):
        read.append(sim.measure().tip_force)
        sim.step(np.zeros(4))
    tip = sim.displacement("tip")
    assert tip[0] > 1e-8 and abs(tip[1]) < 1e-15
    # The load cell reads the force that acts over each sample: the whole hammer impulse
    # 2 F tau / pi (to rounding) on V, nothing on W; then a held force adds to it.
    read = np.array(read)
    assert np.sum(read[:, 0]) * 1e-4 == pytest.approx(2 * 200.0 * 0.0003 / math.pi, rel=1e-12)
    np.testing.assert_array_equal(read[:, 1], 0.0)
    sim.set_tip_force([0.0, 1.5])
    sim.step(np.zeros(4))
    assert sim.measure().tip_force == (0.0, 1.5)


def test_same_seed_same_noise_and_sources_do_not_share_streams(rig):
    a = only(rig, ("broadband", "current_noise"), seed=3)
    b = only(rig, ("broadband", "current_noise"), seed=3)
    c = only(rig, ("broadband",), seed=3)
    e = only(rig, ("broadband",), seed=4)
    ra = np.array([a.measurement_row(k)[:4] for k in range(3000)])
    rb = np.array([b.measurement_row(k)[:4] for k in range(3000)])
    rc = np.array([c.measurement_row(k)[:4] for k in range(3000)])
    re = np.array([e.measurement_row(k)[:4] for k in range(3000)])
    np.testing.assert_array_equal(ra, rb)
    np.testing.assert_array_equal(ra, rc)  # switching current noise off leaves the broadband alone
    assert not np.allclose(ra, re)


def test_runtime_changes_are_validated_with_field_and_range(rig):
    d = only(rig, ())
    with pytest.raises(SettingError, match=r"disturbances\.hum\.scale: -1 is outside the accepted range \[0, 100\]"):
        d.set("hum", 0, scale=-1)
    with pytest.raises(SettingError, match=r"disturbances\.broadband\.cutoff_hz: .*\[1, 4900\] Hz"):
        d.set("broadband", 0, cutoff_hz=0.0)
    with pytest.raises(SettingError, match=r"disturbances\.sine\.colour: unknown field"):
        d.set("sine", 0, colour="red")
    with pytest.raises(SettingError, match=r"disturbance: unknown disturbance 'earthquake'"):
        d.set("earthquake", 0, enabled=True)
    with pytest.raises(SettingError, match=r"disturbances\.unbalance\.masses\[0\]\.disk: 'rim' is not a disk"):
        d.set("unbalance", 0, masses=[{"disk": "rim", "kg_m": 1e-5, "phase_deg": 0.0}])
    with pytest.raises(SettingError, match=r"disturbances\.runout\.enabled: expected true or false"):
        d.set("runout", 0, enabled="on")
    # refused changes leave the settings as they were
    assert d.spec.hum.scale == rig.disturbances.hum.scale
    assert d.spec.unbalance.masses == rig.disturbances.unbalance.masses


def test_a_hit_asked_for_after_a_sample_was_read_starts_with_the_next(rig):
    # The driver publishes sample k, then a parameter call arms the hammer one field at a time (as
    # rclpy applies a SetParameters request). The load cell must read the whole hit, and the force
    # acting over each sample must be what was read at it: the same tip motion as a hit armed
    # before sample k + 1 was read.
    runs = []
    for late in (True, False):
        sim = Simulator(rig)
        for name in SOURCES:
            sim.set_disturbance(name, enabled=False)
        read, tip = [], []
        for k in range(12):
            if late and k == 3:
                sim.measure()
            if k == (3 if late else 4):
                for field, value in (("peak_force_n", 200.0), ("duration_s", 3e-4), ("period_s", 0.0)):
                    sim.set_disturbance("impulse", **{field: value})
                sim.set_disturbance("impulse", enabled=True)
            read.append(sim.measure().tip_force[0])
            sim.step(np.zeros(4))
            tip.append(sim.displacement("tip")[0])
        runs.append((np.array(read), np.array(tip)))
    (read_late, tip_late), (read_early, tip_early) = runs
    assert np.sum(read_late) * 1e-4 == pytest.approx(2 * 200.0 * 3e-4 / math.pi, rel=1e-12)
    assert read_late[3] == 0.0 and read_late[4] > 0.0
    np.testing.assert_array_equal(read_late, read_early)
    np.testing.assert_array_equal(tip_late, tip_early)
