"""Loading and validating rig files: the default spindle, and every kind of bad value named by its field."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import yaml

from amb_driver.errors import RigConfigError
from amb_driver.rig import Rig, RigYamlLoader, default_rig_path, load_rig, rig_from_mapping


@pytest.fixture(scope="module")
def base() -> dict:
    return yaml.load(default_rig_path().read_text(), Loader=RigYamlLoader)


def write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def with_value(base: dict, dotted: str, value):
    data = copy.deepcopy(base)
    node = data
    keys = dotted.split(".")
    for key in keys[:-1]:
        node = node[int(key)] if isinstance(node, list) else node[key]
    last = keys[-1]
    if value is _DELETE:
        del node[last]
    elif isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return data


_DELETE = object()


def test_default_rig_loads_with_the_dissertations_numbers():
    rig = load_rig()
    assert isinstance(rig, Rig)
    assert rig.sampling.rate_hz == 10_000.0 and rig.Ts == pytest.approx(1e-4)
    assert {d.name for d in rig.rotor.disks} >= {"motor", "tool_holder"}
    assert rig.source == str(default_rig_path())
    st = rig.stations()
    # sensors beside, not on, the actuators (sec. 2.3)
    assert st["front_sensor"] != st["front_actuator"] and st["rear_sensor"] != st["rear_actuator"]
    assert rig.backup_bearings.front.clearance_m == pytest.approx(0.5 * rig.bearings.front.nominal_gap_m)


def test_exponents_without_sign_or_dot_read_as_numbers(tmp_path, base):
    text = default_rig_path().read_text().replace("youngs_modulus_pa: 2.1e11", "youngs_modulus_pa: 21e10")
    path = tmp_path / "r.yaml"
    path.write_text(text)
    assert load_rig(path).rotor.material.youngs_modulus_pa == 2.1e11


@pytest.mark.parametrize("field, value, message", [
    ("bearings.front.bias_current_a", -1.0, r"bearings\.front\.bias_current_a: -1\.0 is outside the accepted range \(0, 50\] A"),
    ("bearings.front.bias_current_a", 0.0, r"\(0, 50\] A"),
    ("bearings.rear.nominal_gap_m", 0.1, r"bearings\.rear\.nominal_gap_m: .*\[1e-05, 0\.005\] m"),
    ("amplifier.bandwidth_hz", "fast", r"amplifier\.bandwidth_hz: expected a number in \[10, 100000\] Hz"),
    ("sensors.front.adc_bits", 12.5, r"sensors\.front\.adc_bits: expected an integer"),
    ("sensors.tip.noise_rms_m", math.nan, r"sensors\.tip\.noise_rms_m: must be finite"),
    ("rotor.material.poisson_ratio", 0.5, r"rotor\.material\.poisson_ratio: .*\[0, 0\.5\)"),
    ("rotor.beam_theory", "string_theory", r"rotor\.beam_theory: 'string_theory' is not one of timoshenko"),
    ("rotor.segments.0.outer_diameter_m", 0.0, r"rotor\.segments\[0\]\.outer_diameter_m: .*\(0, 0\.5\] m"),
    ("housing.damping_ratio", True, r"housing\.damping_ratio: expected a number"),
    ("disturbances.hum.enabled", "yes please", r"disturbances\.hum\.enabled: expected true or false"),
    ("disturbances.runout.front.amplitude_m", [1e-6, 0.0], r"disturbances\.runout\.front\.amplitude_m: expected a list of exactly 6"),
    ("disturbances.sine.target", "tip", r"disturbances\.sine\.target: 'tip' is not one of current, output"),
    ("format_version", 2, r"format_version: 2 is outside the accepted range \[1, 1\]"),
])
def test_bad_values_name_the_field_and_the_accepted_range(base, field, value, message):
    with pytest.raises(RigConfigError, match=message) as err:
        rig_from_mapping(with_value(base, field, value))
    assert err.value.field.replace("[", ".").replace("]", "") == field


def test_unknown_keys_are_rejected_with_their_path(base):
    data = copy.deepcopy(base)
    data["bearings"]["front"]["bias_curent_a"] = 2.0
    with pytest.raises(RigConfigError, match=r"bearings\.front\.bias_curent_a: unknown key; accepted keys here: "
                                             r".*bias_current_a"):
        rig_from_mapping(data)
    data = copy.deepcopy(base)
    data["extra"] = 1
    with pytest.raises(RigConfigError, match=r"^extra: unknown key"):
        rig_from_mapping(data)


def test_missing_required_field(base):
    with pytest.raises(RigConfigError, match=r"bearings\.rear\.force_constant_n_m2_per_a2: missing required field"):
        rig_from_mapping(with_value(base, "bearings.rear.force_constant_n_m2_per_a2", _DELETE))


@pytest.mark.parametrize("field, value, message", [
    ("bearings.front.bias_current_a", 12.0, r"bearings\.front\.bias_current_a: .*max_coil_current_a = 10"),
    ("backup_bearings.rear.clearance_m", 0.00045, r"backup_bearings\.rear\.clearance_m: .*smaller than the air gap"),
    ("sensors.rear.position_m", 0.9, r"sensors\.rear\.position_m: 0\.9 m is outside the rotor, accepted range \[0, 0\.5\] m"),
    ("rotor.disks.motor.position_m", 0.75, r"rotor\.disks\.motor\.position_m: .*outside the rotor"),
    ("bearings.rear.position_m", 0.1, r"bearings\.rear\.position_m: must lie behind the front bearing"),
    ("spin.max_speed_hz", 4000.0, None),
])
def test_cross_field_checks(base, field, value, message):
    data = with_value(base, field, value)
    if message is None:  # accepted: still below the Nyquist frequency
        rig_from_mapping(data)
        return
    with pytest.raises(RigConfigError, match=message):
        rig_from_mapping(data)


def test_frequencies_must_stay_below_the_nyquist_frequency_of_the_rig(base):
    data = with_value(base, "sampling.rate_hz", 4000.0)
    with pytest.raises(RigConfigError, match=r"disturbances\.chirp\.stop_hz: accepted range \[0, 2000\) Hz"):
        rig_from_mapping(data)
    data["disturbances"]["chirp"]["stop_hz"] = 1500.0
    data["disturbances"]["broadband"]["cutoff_hz"] = 2500.0
    with pytest.raises(RigConfigError, match=r"disturbances\.broadband\.cutoff_hz: accepted range \[1, 2000\) Hz"):
        rig_from_mapping(data)


def test_unbalance_must_name_an_existing_disk(base):
    data = copy.deepcopy(base)
    data["disturbances"]["unbalance"]["masses"][0]["disk"] = "flywheel"
    with pytest.raises(RigConfigError, match=r"disturbances\.unbalance\.masses\[0\]\.disk: 'flywheel' is not a disk"):
        rig_from_mapping(data)


def test_hollow_segment_needs_a_smaller_bore(base):
    data = copy.deepcopy(base)
    data["rotor"]["segments"][1]["inner_diameter_m"] = data["rotor"]["segments"][1]["outer_diameter_m"]
    with pytest.raises(RigConfigError, match=r"rotor\.segments\[1\]\.inner_diameter_m: must be smaller"):
        rig_from_mapping(data)


def test_file_level_errors(tmp_path):
    with pytest.raises(RigConfigError, match=r"<file>: cannot read"):
        load_rig(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("rotor: [unclosed\n")
    with pytest.raises(RigConfigError, match=r"<file>: .* is not valid YAML"):
        load_rig(bad)
    bad.write_text("- just\n- a list\n")
    with pytest.raises(RigConfigError, match=r"<rig>: expected a mapping"):
        load_rig(bad)


def test_round_trip_through_a_written_file(tmp_path, base):
    rig = load_rig(write(tmp_path, base))
    assert rig.bearings == load_rig().bearings
    assert rig.disturbances == load_rig().disturbances


def test_errors_from_a_file_name_its_line(tmp_path):
    """A bad value, a cross-field conflict and an unknown key in a file are reported at the line of
    their key: the default spindle's text with one line edited each time."""
    lines = default_rig_path().read_text().splitlines()

    def edited(key: str, new: str) -> tuple[Path, int]:
        out = list(lines)
        i = next(n for n, line in enumerate(out) if line.strip().startswith(key + ":"))
        out[i] = out[i].split(":")[0] + ": " + new
        path = tmp_path / "rig.yaml"
        path.write_text("\n".join(out) + "\n")
        return path, i + 1

    path, line = edited("rate_hz", "-5")
    with pytest.raises(RigConfigError, match=rf"^{path}:{line}: sampling\.rate_hz: -5 is outside") as err:
        load_rig(path)
    assert err.value.where == f"{path}:{line}" and err.value.field == "sampling.rate_hz"
    path, line = edited("spin", "{max_speed_hz: 5000.0, default_ramp_hz_per_s: 20.0}")  # at Nyquist
    with pytest.raises(RigConfigError, match=rf"^{path}:{line}: spin\.max_speed_hz: accepted range"):
        load_rig(path)
    path, line = edited("mode_cutoff_hz", "5000.0\n  mode_cutof_hz: 1.0")
    with pytest.raises(RigConfigError, match=rf"^{path}:{line + 1}: rotor\.mode_cutof_hz: unknown key"):
        load_rig(path)
