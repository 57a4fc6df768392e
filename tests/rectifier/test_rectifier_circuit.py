"""The circuit record and the YAML loaders: table 8.1 defaults and errors that name the field and range."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from rectifier_control.circuit import CircuitSpec, load_circuit
from rectifier_control.controller_design import ControllerConfig, load_controller_config
from rectifier_control.errors import CircuitConfigError, SetpointError


def _write(tmp_path, text: str):
    p = tmp_path / "rectifier.yaml"
    p.write_text(textwrap.dedent(text))
    return p


def test_defaults_are_table_8_1():
    c = CircuitSpec()
    assert (c.inductance_h, c.capacitance_f, c.load_ohm) == (10e-3, 6e-3, 75.0)
    assert (c.source_peak_v, c.source_frequency_hz, c.v_dc_setpoint_v, c.carrier_hz) == (12.0, 50.0, 15.0, 10e3)
    assert c.r_esr_ohm == pytest.approx(1.2)  # winding 0.2 + the 1 ohm shunt of sec. 8.5.1
    assert c.samples_per_period == 200 and c.Ts == pytest.approx(1e-4)


def test_package_yaml_is_the_defaults():
    assert load_circuit() == CircuitSpec()
    assert load_controller_config() == ControllerConfig()


@pytest.mark.parametrize("body, field, fragment", [
    ("circuit: {load_ohm: -3}", "circuit.load_ohm", "(0, 100000] ohm"),
    ("circuit: {inductance_h: abc}", "circuit.inductance_h", "(0, 1] H"),
    ("circuit: {dead_time_s: .nan}", "circuit.dead_time_s", "finite"),
    ("circuit: {substeps: 2.5}", "circuit.substeps", "integer"),
    ("circuit: {substeps: 1}", "circuit.substeps", "[4, 200]"),
    ("circuit: {lod_ohm: 3}", "circuit.lod_ohm", "accepted keys here: capacitance_f"),
    ("circuit: {current_noise_a: -0.001}", "circuit.current_noise_a", "[0, 1] A"),
    ("circuit: {noise_seed: 1.5}", "circuit.noise_seed", "integer"),
    ("circuit: {dead_time_s: 1.0e-5, carrier_hz: 50000}", "circuit.dead_time_s", "quarter carrier period"),
    ("format_version: 7", "format_version", "expected 1"),
])
def test_bad_circuit_field_is_named_with_its_range(tmp_path, body, field, fragment):
    with pytest.raises(CircuitConfigError) as info:
        load_circuit(_write(tmp_path, body))
    assert info.value.field == field
    assert fragment in str(info.value)


def test_errors_from_a_file_name_its_line(tmp_path):
    """Field and cross-field errors name the line of their key, nested sections included."""
    path = _write(tmp_path, """\
        circuit:
          load_ohm: 75.0
          dead_time_s: 1.0e-5
          carrier_hz: 50000
        controller:
          resonator:
            bandwidth_hz: 10.0
            peaks_hz: [200, 100]
        """)
    with pytest.raises(CircuitConfigError, match=rf"^{path}:3: circuit\.dead_time_s: .*quarter carrier period"):
        load_circuit(path)
    with pytest.raises(CircuitConfigError, match=rf"^{path}:8: controller\.resonator\.peaks_hz: .*increasing"):
        load_controller_config(path)


def test_infeasible_setpoint_in_the_file_quotes_the_boost_limit(tmp_path):
    with pytest.raises(SetpointError, match=r"33\.54 V"):
        load_circuit(_write(tmp_path, "circuit: {v_dc_setpoint_v: 40.0}"))


def test_missing_or_malformed_file(tmp_path):
    with pytest.raises(CircuitConfigError, match="cannot read"):
        load_circuit(tmp_path / "nope.yaml")
    with pytest.raises(CircuitConfigError, match="not valid YAML"):
        load_circuit(_write(tmp_path, "circuit: [1, 2\n"))


@pytest.mark.parametrize("body, field, fragment", [
    ("controller: {mode: lqg}", "controller.mode", "pi, repetitive, resonator"),
    ("controller: {repetitive: {q_order: -1}}", "controller.repetitive.q_order", "[0, 50]"),
    ("controller: {resonator: {peaks_hz: [200, 100]}}", "controller.resonator.peaks_hz", "increasing"),
    ("controller: {dq_loops: {voltage_crossover_hz: 40, pi_crossover_hz: 300}}",
     "controller.dq_loops.voltage_crossover_hz", "10x below"),
    ("controller: {gains: 1}", "controller.gains", "accepted keys here: dq_loops"),
])
def test_bad_controller_field_is_named(tmp_path, body, field, fragment):
    with pytest.raises(CircuitConfigError) as info:
        load_controller_config(_write(tmp_path, body))
    assert info.value.field == field
    assert fragment in str(info.value)


def test_pure_core_imports_without_ros():
    code = ("import sys\n"
            "import rectifier_control.circuit, rectifier_control.dq, rectifier_control.simulator, "
            "rectifier_control.pi_control, rectifier_control.repetitive, rectifier_control.resonator, "
            "rectifier_control.metrics, rectifier_control.closed_loop, rectifier_control.model_validation, "
            "rectifier_control.controller, rectifier_control.controller_design, rectifier_control.choke_tolerance\n"
            "assert 'rclpy' not in sys.modules, 'rclpy imported'\n")
    subprocess.run([sys.executable, "-c", code], check=True)
