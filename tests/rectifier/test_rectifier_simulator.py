"""The switched (eq. 8.3) and averaged (eq. 8.4) rectifier plants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rectifier_control.circuit import CircuitSpec
from rectifier_control.closed_loop import run_rectifier
from rectifier_control.controller import RectifierController
from rectifier_control.controller_design import design_controller
from rectifier_control.simulator import AveragedRectifier, SwitchedRectifier

C = CircuitSpec()


def _brute_force(c: CircuitSpec, i, v, theta, duties, n=20000):
    """Euler on 20,000 steps per carrier period of eq. 8.3 with PWM, dead time and the drop law."""
    L, Cap, R, r, T, td = c.inductance_h, c.capacitance_f, c.load_ohm, c.r_esr_ohm, c.Ts, c.dead_time_s
    h = T / n
    out = []
    for d in duties:
        a = 0.25 * (1 - d) * T
        b = T - a
        for j in range(n):
            t = (j + 0.5) * h
            dead = a <= t < a + td or b <= t < b + td
            s = (1 if i > 0 else -1 if i < 0 else 0) if dead else (1 if a <= t < b else -1)
            vs = c.source_peak_v * math.cos(theta + c.omega * t)
            di = 0.0 if s == 0 else (vs - r * i - s * v - c.bridge_drop_v * math.tanh(i / c.knee_current_a)) / L
            dv = s * i / Cap - v / (R * Cap)
            i_new = i + h * di
            if dead and s != 0 and (i_new > 0) != (i > 0):
                i_new = 0.0
            i, v = i_new, v + h * dv
        theta += c.omega * T
        out.append((i, v))
    return out


def test_switched_step_matches_a_brute_force_integration():
    """Five periods across the current's zero crossing (duties of both signs).

    The reference is first-order accurate with 5 ns steps; the simulator holds the drop at each piece's
    start (<= 5 us). Both errors are below 1e-4 A on a 0.3 A current and 1e-5 V on 14 V.
    """
    duties = [0.5, 0.3, -0.2, 0.9, 0.05]
    p = SwitchedRectifier(C)
    p.reset(dc_voltage=14.0, current=0.02)
    ref = _brute_force(C, 0.02, 14.0, 0.0, duties)
    for d, (ri, rv) in zip(duties, ref):
        p.step(d)
        i, v = p.state
        assert abs(i - ri) < 1e-4 and abs(v - rv) < 1e-5


def test_sample_at_the_carrier_peak_is_the_ripple_average():
    """Sec. 8.2.1: synchronized sampling reads the period average. Tolerance 10 % of the ripple's
    peak-to-peak (about 6 mA here); an unsynchronized sample is off by up to half of it."""
    d = design_controller(C)
    p = SwitchedRectifier(C)
    p.reset(dc_voltage=15.0)
    ctl = RectifierController(d, "pi")
    run_rectifier(p, ctl, 4000)
    p.record_ripple = True
    for _ in range(200):
        m = p.measure()
        p.step(ctl.step(m))
        t, i, _v = np.array(p.last_period).T
        avg = np.trapezoid(i, t) / C.Ts
        assert abs(avg - 0.5 * (m.input_current + p.state[0])) < 0.1 * np.ptp(i)
        assert np.ptp(i) > 0.02  # the ripple is resolved (tens of mA at 10 mH, 15 V, 10 kHz)


def test_averaged_model_reaches_the_dc_operating_point_of_eq_8_4():
    """Constant duty and a DC source: x -> -A^-1 B V (to 1e-9, after 40 time constants)."""
    p = AveragedRectifier(C)
    p.set_source(0.0, 0.0, offset=12.0)
    d = 0.5
    for _ in range(40000):
        p.step(d)
    L, Cap, R, r = C.inductance_h, C.capacitance_f, C.load_ohm, C.r_esr_ohm
    A = np.array([[-r / L, -d / L], [d / Cap, -1 / (R * Cap)]])
    x = -np.linalg.solve(A, [12.0 / L, 0.0])
    assert np.allclose(p.state, x, rtol=1e-9)


@pytest.mark.parametrize("cls", [SwitchedRectifier, AveragedRectifier])
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), "half", None])
def test_non_finite_duty_is_refused(cls, bad):
    p = cls(C)
    before = (p.sample, p.state)
    with pytest.raises(ValueError, match="finite"):
        p.step(bad)
    assert (p.sample, p.state) == before


@pytest.mark.parametrize("cls", [SwitchedRectifier, AveragedRectifier])
def test_interface_clip_time_angle_reset(cls):
    p = cls(C)
    p.reset(dc_voltage=15.0)
    q = cls(C)
    q.reset(dc_voltage=15.0)
    for _ in range(3):
        p.step(7.0)
        q.step(1.0)  # duty is clipped to [-1, 1]
    assert p.state == q.state
    m = p.measure()
    assert (m.k, p.sample) == (3, 3) and m.time == pytest.approx(3e-4) == p.time
    assert 0.0 <= m.source_angle < 2 * math.pi
    assert m.source_voltage == pytest.approx(12.0 * math.cos(m.source_angle))
    for _ in range(250):
        p.step(0.3)
        assert 0.0 <= p.measure().source_angle < 2 * math.pi
    p.reset()
    assert (p.sample, p.state, p.measure().source_angle) == (0, (0.0, 0.0), 0.0)


def test_set_source_validates_and_keeps_the_angle_continuous():
    p = SwitchedRectifier(C)
    for _ in range(10):
        p.step(0.0)
    th = p.measure().source_angle
    p.set_source(5.0, 200.0)
    assert p.measure().source_angle == th and p.source == (5.0, 200.0, 0.0)
    p.step(0.0)
    assert p.measure().source_angle == pytest.approx(th + 2 * math.pi * 200.0 * C.Ts)
    with pytest.raises(ValueError, match="frequency"):
        p.set_source(1.0, float("nan"))
    with pytest.raises(ValueError, match="amplitude"):
        p.set_source(-1.0, 50.0)


@pytest.mark.parametrize("cls", [SwitchedRectifier, AveragedRectifier])
def test_gates_off_blocks_above_the_source_peak(cls):
    """All gates off with V_C above the source peak: the diodes never conduct, the current stays
    exactly zero and the capacitor discharges into the load as exp(-t / RC) (to 1e-9 relative:
    the exact exponential of each piece, rounding only)."""
    c = CircuitSpec()
    plant = cls(c)
    plant.reset(dc_voltage=15.0)
    n = 400
    for _ in range(n):
        plant.step_gates_off()
    i, v = plant.state
    assert i == 0.0
    assert v == pytest.approx(15.0 * math.exp(-n * c.Ts / (c.load_ohm * c.capacitance_f)), rel=1e-9)


@pytest.mark.parametrize("cls", [SwitchedRectifier, AveragedRectifier])
def test_gates_off_is_a_diode_rectifier(cls):
    """From an empty capacitor the bridge with every gate off rectifies: it charges towards the
    source peak less the drops, the current flows only in one direction per half wave and in short
    pulses near the peaks, far below the 3.8 A amplitude that a zero duty (zero average bridge
    voltage) would drive through the inductor."""
    c = CircuitSpec()
    plant = cls(c)
    plant.reset(dc_voltage=0.0)
    n = int(round(1.0 / c.Ts))  # 1 s: many RC time constants of the charging, 50 source periods
    currents, sources = np.empty(n), np.empty(n)
    for k in range(n):
        s = plant.measure()
        currents[k], sources[k] = s.input_current, s.source_voltage
        plant.step_gates_off()
    v = plant.state[1]
    assert 0.6 * c.source_peak_v < v < c.source_peak_v - c.bridge_drop_v  # 8.5 V switched, 9.9 averaged
    tail = slice(n // 2, n)
    assert np.all(currents[tail] * sources[tail] >= -1e-9)  # never against the source
    assert np.sqrt(np.mean(currents[tail] ** 2)) < 0.5  # about 0.2 A RMS
    assert np.mean(currents[tail] == 0.0) > 0.3  # blocked for much of each period


@pytest.mark.parametrize("cls", [SwitchedRectifier, AveragedRectifier])
def test_current_sensor_noise_is_white_seeded_and_only_in_the_measurement(cls):
    """``measure()`` is the sensor: i_L plus white Gaussian noise of ``current_noise_a``, one draw per
    sample, repeated by the same seed and by ``reset``; the circuit's state does not see it."""
    ideal, noisy = cls(C), cls(CircuitSpec(current_noise_a=5e-3, noise_seed=3))
    ideal.reset(dc_voltage=15.0)
    noisy.reset(dc_voltage=15.0)
    n = 20000
    e = np.empty(n)
    for k in range(n):
        assert ideal.measure().input_current == ideal.state[0]  # the default sensor is ideal: exact
        m = noisy.measure()
        assert m.input_current == noisy.measure().input_current  # one draw per sample
        e[k] = m.input_current - noisy.state[0]
        ideal.step(0.76 * math.cos(m.source_angle))
        noisy.step(0.76 * math.cos(m.source_angle))
    assert noisy.state == ideal.state  # the noise is in the reading only (open loop: same duties)
    # Tolerances: 6 standard errors of each estimate over 20,000 samples (std: 5e-3 / sqrt(2 n) = 0.5 %
    # of it; mean: 5e-3 / sqrt(n); lag-1 correlation: 1 / sqrt(n)).
    assert abs(e.std() / 5e-3 - 1.0) < 0.03
    assert abs(e.mean()) < 6 * 5e-3 / math.sqrt(n)
    assert abs(np.corrcoef(e[:-1], e[1:])[0, 1]) < 6 / math.sqrt(n)

    def readings(p, n: int = 50) -> list[float]:
        p.reset()
        out = []
        for _ in range(n):
            out.append(p.measure().input_current)
            p.step(0.0)
        return out

    seq = readings(noisy)
    assert readings(noisy) == seq  # reset restarts the noise: a run repeats
    assert readings(cls(CircuitSpec(current_noise_a=5e-3, noise_seed=3))) == seq
    assert readings(cls(CircuitSpec(current_noise_a=5e-3, noise_seed=4))) != seq
