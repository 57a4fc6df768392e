"""Fault injection in the simulator (sec. 4.4): each class does exactly what it says, from its sample on."""

import math

import numpy as np
import pytest

from amb_driver.errors import SettingError
from amb_driver.fault_injection import InjectedFault
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator

PUSH_A = np.array([0.4, 0.0, 0.0, 0.0])  # open loop: pushes the rotor a few um along V13 in 40 samples


@pytest.fixture(scope="module")
def rig():
    return load_rig()


def pushed(rig, fault=None, n=40, command=PUSH_A):
    """Readings of an open-loop run under a constant command (few samples: the rotor drifts a few um)."""
    sim = Simulator(rig, seed=3)
    if fault is not None:
        sim.inject_fault(fault)
    out = []
    for _ in range(n):
        out.append(sim.measure())
        sim.step(command)
    return sim, out


def test_sensor_gain_scales_one_probe_from_its_sample(rig):
    _, clean = pushed(rig)
    _, faulty = pushed(rig, InjectedFault("sensor_gain", 30, "V13", gain=0.5))
    lsb = rig.sensors.front.range_m / 2 ** rig.sensors.front.adc_bits
    for k in range(30):
        assert np.array_equal(faulty[k].positions, clean[k].positions)
    assert abs(clean[35].positions[0]) > 100 * lsb  # the push moved the rotor well above the LSB
    for k in range(30, 40):
        # The state is the same (sensor faults do not act on the rotor); the reading halves, to one LSB.
        assert faulty[k].positions[0] == pytest.approx(0.5 * clean[k].positions[0], abs=1.5 * lsb)
        assert np.array_equal(faulty[k].positions[1:], clean[k].positions[1:])


def test_sensor_dropout_reads_zero_for_its_duration(rig):
    _, clean = pushed(rig)
    _, faulty = pushed(rig, InjectedFault("sensor_dropout", 20, "W24", duration_s=10 * rig.Ts))
    for k in range(40):
        if 20 <= k < 30:
            assert faulty[k].positions[3] == 0.0
        else:
            assert faulty[k].positions[3] == clean[k].positions[3]


def test_actuator_gain_is_the_scaled_command(rig):
    # Tolerance: bitwise - the fault multiplies the command before the amplifier, nothing else.
    fault_sim, _ = pushed(rig, InjectedFault("actuator_gain", 0, "V13", gain=0.7))
    same_sim, _ = pushed(rig, command=0.7 * PUSH_A)
    assert np.array_equal(fault_sim.state, same_sim.state)


def test_amplifier_saturation_clips_the_control_current(rig):
    fault_sim, _ = pushed(rig, InjectedFault("amplifier_saturation", 0, "V13", limit_a=0.15))
    same_sim, _ = pushed(rig, command=np.array([0.15, 0.0, 0.0, 0.0]))
    assert np.array_equal(fault_sim.state, same_sim.state)


def test_plant_change_is_a_tip_spring_the_dynamometer_does_not_read(rig):
    """The spring ties the tip to the ground elsewhere than through the tool's dynamometer (a rub, a
    crash), so the load cell reads nothing of it: the fault monitor's observer, which takes the
    load cell's force as a known input, must see it as the plant change it is."""
    k_tip = 2e6
    sim, samples = pushed(rig, InjectedFault("plant_change", 10, tip_stiffness_n_per_m=k_tip), n=30)
    assert all(s.tip_force == (0.0, 0.0) for s in samples)
    # Replay to read the true tip displacement at each faulty sample: f = -k x_tip(t_k).
    replay = Simulator(rig, seed=3)
    rows = replay.plant.station_rows(replay._lay, [("tip", 0), ("tip", 1)])
    for k in range(30):
        if k >= 10:
            x_tip = rows @ replay.state  # the state of t_k, before sample k is read
            replay.set_tip_force(-k_tip * x_tip)
        replay.measure()
        replay.step(PUSH_A)
    # Same forces through the external tip-force input give the same trajectory (to rounding).
    assert np.allclose(replay.state, sim.state, rtol=1e-9, atol=1e-15)


def test_lasting_and_timed_faults_end_where_they_should():
    f = InjectedFault("sensor_dropout", 100, duration_s=0.005)
    assert f.end_sample(1e-4) == 150 and f.active(149, 1e-4) and not f.active(150, 1e-4)
    assert math.isinf(InjectedFault("sensor_gain", 5, gain=0.5).end_sample(1e-4))


@pytest.mark.parametrize("settings, field", [
    ({"kind": "sensor_noise", "at_sample": 0}, "fault.kind"),
    ({"kind": "sensor_gain", "at_sample": -3}, "fault.at_sample"),
    ({"kind": "sensor_gain", "at_sample": 0, "axis": "X1"}, "fault.axis"),
    ({"kind": "sensor_gain", "at_sample": 0, "gain": 2.5}, "fault.gain"),
    ({"kind": "amplifier_saturation", "at_sample": 0, "limit_a": -1.0}, "fault.limit_a"),
    ({"kind": "plant_change", "at_sample": 0, "tip_stiffness_n_per_m": float("nan")}, "fault.tip_stiffness_n_per_m"),
    ({"kind": "sensor_dropout", "at_sample": 0, "duration_s": 0.0}, "fault.duration_s"),
])
def test_malformed_faults_are_refused_naming_the_field(settings, field):
    with pytest.raises(SettingError) as err:
        InjectedFault(**settings)
    assert err.value.field == field


def test_a_fault_in_the_past_is_refused_and_nothing_changes(rig):
    sim = Simulator(rig, seed=0)
    for _ in range(5):
        sim.measure()
        sim.step(np.zeros(4))
    sim.measure()  # sample 5 read: the first sample a fault can start at is 6
    with pytest.raises(SettingError, match="first sample a fault can start at is 6"):
        sim.inject_fault(InjectedFault("sensor_gain", 5, gain=0.5))
    assert not sim.faults
