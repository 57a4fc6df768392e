"""Circle and oval references (eq. 4.2, sec. 3.4.4): shape, motion, encoder and time sync, settings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_control.errors import OrbitError
from amb_control.orbits import OrbitReference, OrbitSettings

TS = 1e-4


def _orbit(**kw) -> OrbitReference:
    return OrbitReference(OrbitSettings(**kw), TS)


def _time_series(orbit: OrbitReference, n: int) -> np.ndarray:
    return np.array([orbit.reference(k, k * TS, 0.0, 0.0) for k in range(n)])


def test_circle_radius_is_the_amplitude_after_the_ramp():
    r = _time_series(_orbit(amplitude_m=1e-5, frequency_hz=130.0, ramp_s=0.01), 3000)
    radius = np.hypot(r[:, 0], r[:, 1])
    np.testing.assert_allclose(radius[100:], 1e-5, rtol=1e-12)  # t >= ramp_s
    np.testing.assert_allclose(radius[:100], 1e-5 * np.arange(100) * TS / 0.01, rtol=1e-9, atol=1e-20)


def test_oval_semi_axes():
    r = _time_series(_orbit(shape="oval", amplitude_m=8e-6, oval_ratio=0.25, frequency_hz=100.0,
                            ramp_s=0.0), 100)  # one period, theta = 2 pi k / 100
    assert np.max(np.abs(r[:, 0])) == pytest.approx(8e-6, rel=1e-12)
    assert np.max(np.abs(r[:, 1])) == pytest.approx(2e-6, rel=1e-12)
    np.testing.assert_allclose((r[:, 0] / 8e-6) ** 2 + (r[:, 1] / 2e-6) ** 2, 1.0, rtol=1e-12)


def test_rotational_holds_the_rear_and_translational_copies_the_front():
    rot = _time_series(_orbit(motion="rotational", ramp_s=0.0), 200)
    tra = _time_series(_orbit(motion="translational", ramp_s=0.0), 200)
    assert np.all(rot[:, 2:] == 0.0) and np.any(rot[:, :2] != 0.0)
    np.testing.assert_array_equal(tra[:, 2:], tra[:, :2])
    np.testing.assert_array_equal(tra[:, :2], rot[:, :2])


def test_encoder_sync_predicts_the_next_samples_angle():
    spin, phase0 = 97.3, 1.1  # 3rd harmonic; a spin whose angle wraps at no whole sample
    orbit = _orbit(sync="encoder", frequency_hz=3 * spin, amplitude_m=1e-4, phase_deg=30.0, ramp_s=0.02)
    for k in range(0, 5000, 7):
        angle_k = (phase0 + 2 * math.pi * spin * k * TS) % (2 * math.pi)
        true_next = (phase0 + 2 * math.pi * spin * (k + 1) * TS) % (2 * math.pi)
        got = orbit.next_reference(k, k * TS, angle_k, spin, TS)
        want = orbit.reference(k + 1, (k + 1) * TS, true_next, spin)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    # theta = 3 * encoder angle + phase: one revolution is three orbits.
    r = orbit.reference(0, 1.0, 0.5, spin)
    assert r[0] == pytest.approx(1e-4 * math.cos(1.5 + math.radians(30.0)), abs=1e-18)


def test_encoder_sync_needs_a_whole_harmonic_of_the_spin():
    orbit = _orbit(sync="encoder", frequency_hz=200.0)
    orbit.reference(0, 0.0, 0.0, 100.0 * (1 + 1e-9))  # within tolerance
    for spin in (0.0, -100.0, 75.0, 300.0, math.nan):
        with pytest.raises(OrbitError, match="frequency_hz = 200 Hz is not a whole multiple"):
            orbit.reference(0, 0.0, 0.0, spin)


def test_time_sync_period_is_one_over_the_frequency():
    f = 123.0
    orbit = _orbit(frequency_hz=f, ramp_s=0.0, shape="oval")
    for t in (0.0, 0.0137, 12.5):
        np.testing.assert_allclose(orbit.reference(0, t + 1 / f, 0, 0), orbit.reference(0, t, 0, 0),
                                   rtol=0, atol=1e-15)
        half = orbit.reference(0, t + 0.5 / f, 0, 0)
        np.testing.assert_allclose(half, -orbit.reference(0, t, 0, 0), rtol=0, atol=1e-15)


@pytest.mark.parametrize("field, value, accepted", [
    ("shape", "square", "'square' is not one of circle, oval"),
    ("motion", "tilting", "'tilting' is not one of rotational, translational"),
    ("sync", "clock", "'clock' is not one of encoder, time"),
    ("frequency_hz", 0.0, "0.0 is outside the accepted range (0, inf) Hz"),
    ("frequency_hz", 5000.0, "5000.0 is outside the accepted range (0, 5000) Hz, below the Nyquist frequency"),
    ("amplitude_m", -1.0, "-1.0 is outside the accepted range (0, 0.0001] m"),
    ("amplitude_m", 2e-4, "0.0002 is outside the accepted range (0, 0.0001] m"),
    ("amplitude_m", math.nan, "must be finite, in (0, 0.0001] m"),
    ("oval_ratio", 0.0, "0.0 is outside the accepted range (0, 10] (b / a)"),
    ("phase_deg", "0", "expected a number in [-360, 360] deg, got '0'"),
    ("ramp_s", -0.1, "-0.1 is outside the accepted range [0, 3600] s"),
])
def test_bad_settings_are_rejected_naming_the_field(field, value, accepted):
    with pytest.raises(OrbitError, match=f"^{field}: ") as err:
        OrbitSettings.from_mapping({field: value})
    assert accepted in str(err.value)
    assert isinstance(err.value, ValueError)
    with pytest.raises(OrbitError):
        OrbitReference(OrbitSettings(**{field: value}))


def test_from_mapping():
    s = OrbitSettings.from_mapping({"shape": "oval", "frequency_hz": 200, "amplitude_m": 1e-5})
    assert s == OrbitSettings(shape="oval", frequency_hz=200.0, amplitude_m=1e-5)
    with pytest.raises(OrbitError, match=r"^radius: unknown key; accepted keys here: amplitude_m, frequency_hz"):
        OrbitSettings.from_mapping({"radius": 1e-5})
    assert OrbitSettings.from_mapping({"frequency_hz": 4000.0}, Ts=1e-4).frequency_hz == 4000.0
    with pytest.raises(OrbitError, match="frequency_hz.*below the Nyquist frequency of Ts = 0.001 s"):
        OrbitSettings.from_mapping({"frequency_hz": 600.0}, Ts=1e-3)
