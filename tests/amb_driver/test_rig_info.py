"""The rig_info command line: JSON description, text description, model export and bad arguments."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
import yaml

from amb_driver.cli.rig_info import main
from amb_driver.rig import RigYamlLoader, default_rig_path, load_rig
from amb_driver.simulator import Simulator

STATIONS = ("front_sensor", "front_actuator", "rear_sensor", "rear_actuator", "tip")


@pytest.fixture(scope="module")
def info():
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["--json", "--speeds", "0,700"])
    assert code == 0
    lines = buf.getvalue().strip().splitlines()
    assert len(lines) == 1  # one JSON object
    return json.loads(lines[0])


def test_json_has_the_interface_fields(info):
    assert info["sample_rate_hz"] == 10_000.0
    assert [m["speed_hz"] for m in info["modes"]] == [0.0, 700.0]
    for entry in info["modes"]:
        freqs = [m["freq_hz"] for m in entry["flexible"]]
        assert freqs == sorted(freqs)
        assert all(m["whirl"] in ("forward", "backward", "none") for m in entry["flexible"])
    assert len(info["mode_shapes"]) == 2
    for shape in info["mode_shapes"]:
        assert set(STATIONS) <= set(shape)
        assert max(abs(shape[s]) for s in STATIONS) <= 1.0 + 1e-12


def test_json_shows_the_dissertations_spindle(info):
    # 4 unstable real poles (rad/s) at standstill; bending modes at 1.1 and 2.0 kHz (3 %); at
    # 700 Hz the second mode splits at least twice as much as the first.
    poles = info["unstable_poles"]
    assert len(poles) == 4 and all(re > 0 and im == 0.0 for re, im in poles)  # real: rigid-body modes
    standstill = info["modes"][0]["flexible"]
    assert all(m["whirl"] == "none" for m in standstill)
    assert standstill[0]["freq_hz"] == pytest.approx(1100.0, rel=0.03)
    assert standstill[1]["freq_hz"] == pytest.approx(2000.0, rel=0.03)
    spinning = info["modes"][1]["flexible"]

    def split(f0):
        fwd = min((m["freq_hz"] for m in spinning if m["whirl"] == "forward"), key=lambda f: abs(f - f0))
        bwd = min((m["freq_hz"] for m in spinning if m["whirl"] == "backward"), key=lambda f: abs(f - f0))
        return fwd - bwd

    assert split(standstill[1]["freq_hz"]) >= 2 * split(standstill[0]["freq_hz"]) > 0
    first = info["mode_shapes"][0]
    assert np.sign(first["front_sensor"]) != np.sign(first["front_actuator"])
    assert abs(first["rear_sensor"]) > abs(first["front_sensor"])
    assert abs(first["tip"]) >= 3 * max(abs(first["front_sensor"]), abs(first["rear_sensor"]))


def test_text_description(capsys):
    assert main(["--speeds", "0,300"]) == 0
    out = capsys.readouterr().out
    assert "open-loop unstable poles at standstill (4)" in out
    assert "bending modes at 300 Hz spin" in out and "forward" in out and "backward" in out


def test_export_model_writes_the_discrete_truth(tmp_path, capsys):
    path = tmp_path / "truth.npz"
    assert main(["--export-model", str(path), "--speed", "200"]) == 0
    assert "wrote" in capsys.readouterr().out
    data = np.load(path)
    model = Simulator(load_rig()).linearize(200.0)
    for key in ("A", "B", "C", "D"):
        np.testing.assert_allclose(data[key], np.asarray(getattr(model, key)), rtol=1e-12, atol=0)
    assert float(data["Ts"]) == pytest.approx(1e-4)
    assert data["B"].shape[1] == 6 and data["C"].shape[0] == 6
    meta = json.loads(str(data["metadata"]))
    assert meta["inputs"][:4] == ["i_V13", "i_W13", "i_V24", "i_W24"] and meta["spin_hz"] == 200.0
    assert meta["outputs"][4:] == ["z_tipV", "z_tipW"]


def test_other_rig_file(tmp_path, capsys):
    data = yaml.load(default_rig_path().read_text(), Loader=RigYamlLoader)
    data["bearings"]["front"]["bias_current_a"] = 3.0
    path = tmp_path / "stiffer.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["--json", "--rig", str(path), "--speeds", "0"]) == 0
    other = json.loads(capsys.readouterr().out)
    assert other["rig_file"] == str(path)
    assert len(other["unstable_poles"]) == 4


@pytest.mark.parametrize("argv, message", [
    (["--speeds", "0,fast"], "--speeds: 'fast' is not a number"),
    (["--speeds", "-5"], "--speeds: '-5' must be a finite speed >= 0 Hz"),
    (["--speeds", "0,2000"], "above the rig's max_speed_hz"),
    (["--export-model", "m.npz"], "--export-model needs --speed"),
    (["--speed", "100"], "--speed only applies to --export-model"),
    (["--export-model", "m.txt", "--speed", "1"], "must end in .npz"),
    (["--export-model", "m.npz", "--speed", "nan"], "must be a finite speed"),
    (["--rig", "/nonexistent/rig.yaml"], "cannot read"),
    (["--bogus"], "unrecognized arguments: --bogus"),
])
def test_bad_arguments_exit_2_with_a_message(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.startswith("rig_info: error:")


def test_malformed_rig_file_exits_2_naming_the_field(tmp_path, capsys):
    data = yaml.load(default_rig_path().read_text(), Loader=RigYamlLoader)
    data["bearings"]["front"]["bias_current_a"] = -2.0
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["--rig", str(path)]) == 2
    assert "bearings.front.bias_current_a" in capsys.readouterr().err


def test_help_exits_0(capsys):
    assert main(["--help"]) == 0
    assert "--export-model" in capsys.readouterr().out
