"""Parameter specs reject malformed values with a reason naming the parameter and the range."""

import math

from amb_driver.framework.parameter_spec import ParameterSpec, check_parameters

SPIN = ParameterSpec("spin_setpoint_hz", float, 0.0, "spin", lo=0.0, hi=1000.0)
MODE = ParameterSpec("mode", str, "lockstep", "mode", choices=("lockstep", "realtime"), runtime=False)
SEED = ParameterSpec("seed", int, 0, "seed", lo=0, hi=100)
FLAG = ParameterSpec("disturbances.hum.enabled", bool, True, "hum")
SPECS = {s.name: s for s in (SPIN, MODE, SEED, FLAG)}


def test_values_in_range_pass():
    assert check_parameters(SPECS, {"spin_setpoint_hz": 200.0, "seed": 3, "mode": "realtime",
                                    "disturbances.hum.enabled": False}, started=False) is None


def test_integer_for_float_is_accepted():
    assert SPIN.check(200) is None


def test_out_of_range_names_field_and_range():
    reason = SPIN.check(1500.0)
    assert "spin_setpoint_hz" in reason and "[0, 1000]" in reason


def test_non_finite_rejected():
    assert "finite" in SPIN.check(math.nan)
    assert SPIN.check(math.inf) is not None


def test_wrong_type_rejected():
    assert "seed" in SEED.check(1.5)
    assert SEED.check(True) is not None  # a bool is not an integer here
    assert FLAG.check(1) is not None


def test_choices_listed_in_reason():
    reason = MODE.check("turbo")
    assert "'lockstep'" in reason and "'realtime'" in reason


def test_start_up_only_parameter_refused_after_start():
    assert check_parameters(SPECS, {"mode": "realtime"}, started=False) is None
    assert "restart" in check_parameters(SPECS, {"mode": "realtime"}, started=True)


def test_unknown_parameter_refused():
    assert "unknown" in check_parameters(SPECS, {"spin": 1.0}, started=True)
