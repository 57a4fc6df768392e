"""Eddy-current probes (non-collocated, bandwidth, noise, ADC), the encoder, and the housing accelerometer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_driver.rig import EncoderSpec, load_rig
from amb_driver.sensors import Digitizer, encoder_angle, first_order_response, quantize
from amb_driver.simulator import Simulator

QUIET = ("unbalance", "runout", "hum", "broadband", "current_noise")


@pytest.fixture(scope="module")
def rig():
    return load_rig()


def quiet_sim(rig, seed: int = 0) -> Simulator:
    sim = Simulator(rig, seed=seed)
    for name in QUIET:
        sim.set_disturbance(name, enabled=False)
    return sim


def test_default_probes_are_physically_sensible(rig):
    for s in (rig.sensors.front, rig.sensors.rear):
        assert 5e3 <= s.bandwidth_hz <= 10e3
        assert 5e-9 <= s.noise_rms_m <= 1e-7  # tens of nm
        assert s.adc_bits == 16
        assert s.lsb_m == pytest.approx(2 * s.range_m / 65536)
        assert s.range_m > rig.backup_bearings.front.clearance_m  # a touchdown stays on scale


def test_quantize_is_mid_tread_and_saturates_at_the_end_codes():
    lsb = 1e-8
    assert quantize(0.4e-8, lsb, 16) == 0.0
    assert quantize(0.6e-8, lsb, 16) == pytest.approx(1e-8)
    assert quantize(-2.6e-8, lsb, 16) == pytest.approx(-3e-8)
    assert quantize(1.0, lsb, 16) == pytest.approx(32767 * lsb)
    assert quantize(-1.0, lsb, 16) == pytest.approx(-32768 * lsb)


def test_digitizer_matches_the_scalar_converter(rig):
    probes = [rig.sensors.front] * 2 + [rig.sensors.rear] * 2 + [rig.sensors.tip] * 2
    dig = Digitizer.for_channels(probes, rig.accelerometer)
    values = np.array([1.234e-6, -3.3e-7, 6e-4, -6e-4, 2.5e-6, 1e-3, 0.5, -80.0])
    codes = dig.convert(values.copy())
    specs = probes
    for i, s in enumerate(specs):
        assert codes[i] == pytest.approx(quantize(values[i], s.lsb_m, s.adc_bits), abs=1e-15)
    acc = rig.accelerometer
    assert codes[6] == pytest.approx(quantize(0.5, acc.lsb_m_s2, acc.adc_bits))
    assert codes[7] == pytest.approx(-acc.range_m_s2)  # saturated at the lowest code


def test_encoder_angle_is_quantized_and_wrapped():
    spec = EncoderSpec(counts_per_rev=8192)
    step = 2 * math.pi / 8192
    assert encoder_angle(0.0, spec) == 0.0
    assert encoder_angle(1.5 * step, spec) == pytest.approx(step)
    assert encoder_angle(2 * math.pi * 7 + 3.2 * step, spec) == pytest.approx(3 * step)
    assert encoder_angle(-0.5 * step, spec) == pytest.approx(2 * math.pi - step)
    for a in np.linspace(-20, 20, 101):
        assert 0.0 <= encoder_angle(float(a), spec) < 2 * math.pi


def test_probe_noise_and_quantization_level(rig):
    # Rotor held at the centre (no disturbance acts on it, so it stays there): the readings are
    # noise plus ADC, RMS sqrt(sigma^2 + lsb^2 / 12) within 5 % over 4000 samples.
    sim = quiet_sim(rig)
    y = []
    for _ in range(4000):
        s = sim.measure()
        y.append(np.r_[s.positions, s.tip])
        sim.step(np.zeros(4))
    y = np.array(y)
    specs = [rig.sensors.front] * 2 + [rig.sensors.rear] * 2 + [rig.sensors.tip] * 2
    expected = np.array([math.hypot(s.noise_rms_m, s.lsb_m / math.sqrt(12)) for s in specs])
    np.testing.assert_allclose(y.std(axis=0), expected, rtol=0.05)
    assert np.all(np.abs(y.mean(axis=0)) < 3 * expected / math.sqrt(4000) + 1e-12)
    codes = y / np.array([s.lsb_m for s in specs])
    np.testing.assert_allclose(codes, np.round(codes), atol=1e-6)  # every reading is an ADC code


def test_probe_bandwidth_is_first_order(rig):
    # From the tip force to a probe, the reading equals the true relative displacement at the
    # probe times 1 / (1 + j f / f_c): checked on the continuous model at three frequencies (1e-9).
    sim = quiet_sim(rig)
    plant = sim.plant
    lay = plant.lin_layout
    a, b, c = plant.linear_matrices(0.0)
    true_rows = plant.station_rows(lay, [("front_sensor", 0), ("rear_sensor", 0), ("tip", 0)])
    probe_rows = c[[0, 2, 4]]
    bandwidths = [rig.sensors.front.bandwidth_hz, rig.sensors.rear.bandwidth_hz, rig.sensors.tip.bandwidth_hz]
    for f in (300.0, 1500.0, 4000.0):
        s = 2j * math.pi * f
        x = np.linalg.solve(s * np.eye(a.shape[0]) - a, b[:, 4])
        for true, probe, fc in zip(true_rows @ x, probe_rows @ x, bandwidths):
            assert probe / true == pytest.approx(first_order_response(f, fc), rel=1e-9)


def test_probes_are_not_collocated_and_read_relative_to_the_housing(rig):
    sim = quiet_sim(rig)
    plant = sim.plant
    st = rig.stations()
    assert abs(st["front_sensor"] - st["front_actuator"]) > 0.02
    assert not np.allclose(plant.shape["front_sensor"], plant.shape["front_actuator"])
    # the probe's input row: rotor modal displacement at the sensor station minus the housing
    lay = plant.lin_layout
    row = plant.station_rows(lay, [("front_sensor", 0)])[0]
    assert row[lay.h.start] == -1.0


def test_accelerometer_reads_the_housing_acceleration_through_its_bandwidth(rig):
    # On the simulator's form: accelerometer / housing displacement = -(2 pi f)^2 / (1 + j f / f_a).
    sim = quiet_sim(rig)
    lay = sim.plant.sim_layout
    a, b = sim.plant.sim_matrices(0.0)
    col = lay.w_res.start  # a force on the front bearing reacts on the housing
    for f in (50.0, 400.0, 3000.0):
        s = 2j * math.pi * f
        x = np.linalg.solve(s * np.eye(a.shape[0]) - a, b[:, col])
        ratio = x[lay.acc.start] / x[lay.h.start]
        assert ratio == pytest.approx(s * s * first_order_response(f, rig.accelerometer.bandwidth_hz), rel=1e-9)


def test_measurement_is_idempotent_within_a_sample_and_types(rig):
    sim = quiet_sim(rig)
    s1 = sim.measure()
    assert sim.measure() is s1
    assert s1.k == 0 and s1.positions.shape == (4,) and s1.tip.shape == (2,) and s1.housing_accel.shape == (2,)
    assert isinstance(s1.encoder_angle, float) and isinstance(s1.touchdown, bool)
    with pytest.raises(AttributeError):
        s1.k = 3
