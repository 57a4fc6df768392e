"""A fourth add-on, written only here, registered through real entry-point discovery: the add-on
node, the scenario validator and ``design <kind>`` take it without a change to any of them.

The add-on is a fixed notch on the tracking error, ``c_{k+1} = g N(z) e_k`` on every axis (``N`` a
second-order notch with unit gain at DC, ``g`` the kind's node parameter ``error_notch.gain``). This
module is its plug-in: ``PLUGIN`` below. The tests write a ``.dist-info`` directory whose
``entry_points.txt`` names it in the ``amb_control.addons`` group and put that directory and this
one on ``sys.path`` (for the registry in this process) and on ``PYTHONPATH`` (for the node processes
the graph starts), exactly as an installed distribution would be found.

This module is imported by the add-on node when it loads the plug-in, so at module level it imports
only what a node may (numpy, the plug-in interface; no python-control, no rclpy-using test helpers).
"""

from __future__ import annotations

import argparse
import cmath
import json
import math
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from amb_control.addon_file import AddonFileError
from amb_control.addons.plugin import AddonPlugin, DesignOutcome, Progress
from amb_driver.framework.arguments import UsageError
from amb_driver.framework.parameter_spec import ParameterSpec

KIND = "error_notch"
FILE_KIND = "addon_error_notch"
FILE_VERSION = 1
N_AXES = 4


def notch_coefficients(notch_hz: float, radius: float, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``N(z) = b(z) / a(z)``: zeros on the unit circle at the notch, poles at ``radius`` inside it,
    ``b`` scaled so that ``N(1) = 1``."""
    w = 2.0 * math.pi * notch_hz * Ts
    b = np.array([1.0, -2.0 * math.cos(w), 1.0])
    a = np.array([1.0, -2.0 * radius * math.cos(w), radius * radius])
    return b * (a.sum() / b.sum()), a


def notch_peak(b: np.ndarray, a: np.ndarray, n: int = 4096) -> float:
    """``max |N(e^{jw})|`` on a grid of ``n`` frequencies up to Nyquist."""
    z = np.exp(-1j * np.linspace(0.0, math.pi, n))
    return float(np.max(np.abs(np.polyval(b[::-1], z) / np.polyval(a[::-1], z))))


class ErrorNotch:
    """``c_{k+1} = g N(z) e_k`` per axis, direct form II transposed; the runtime protocol."""

    def __init__(self, b: np.ndarray, a: np.ndarray, gain: float, n: int = N_AXES) -> None:
        self.b, self.a, self.gain = np.asarray(b, float), np.asarray(a, float), float(gain)
        self._z1, self._z2 = np.zeros(n), np.zeros(n)

    def reset(self) -> None:
        self._z1[:] = 0.0
        self._z2[:] = 0.0

    def step(self, y, r=None, out: np.ndarray | None = None, sample=None) -> np.ndarray:
        e = -np.asarray(y, float) if r is None else np.asarray(r, float) - np.asarray(y, float)
        b0, b1, b2 = self.b
        _, a1, a2 = self.a
        v = b0 * e + self._z1
        self._z1 = b1 * e - a1 * v + self._z2
        self._z2 = b2 * e - a2 * v
        c = self.gain * v
        if out is None:
            return c
        out[:] = c
        return out


@dataclass(frozen=True)
class NotchDesign:
    b: np.ndarray
    a: np.ndarray
    Ts: float
    metadata: dict[str, Any] = field(default_factory=dict)


class ErrorNotchPlugin(AddonPlugin):
    kind = KIND
    summary = "a fixed notch on the tracking error (a test's own add-on)"
    parameters = (ParameterSpec("gain", float, 0.2, "the notch's gain on the error", lo=0.0, hi=0.5),)

    def add_design_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--controller", required=True, help="the LQGi controller file it is for")
        parser.add_argument("--notch-hz", type=float, default=200.0)
        parser.add_argument("--radius", type=float, default=0.98)

    def design(self, args: argparse.Namespace, log: Progress) -> DesignOutcome:
        from amb_control.stabilizer import file_sha256, load_controller_checked

        Ts = load_controller_checked(args.controller).Ts
        if not 0.0 < args.notch_hz < 0.5 / Ts:
            raise UsageError(f"--notch-hz {args.notch_hz}: must be in (0, {0.5 / Ts:g}) Hz")
        if not 0.0 < args.radius < 1.0:
            raise UsageError(f"--radius {args.radius}: must be in (0, 1)")
        b, a = notch_coefficients(args.notch_hz, args.radius, Ts)
        meta = {"notch_hz": args.notch_hz, "radius": args.radius, "peak_gain": notch_peak(b, a),
                "provenance": {"tool": f"design {KIND}", "controller_file": str(args.controller),
                               "controller_sha256": file_sha256(args.controller)}}
        path = self.save(args.out, NotchDesign(b, a, Ts, meta))
        log(f"{KIND} written to {path}")
        figures = {"addon_file": str(path), "notch_hz": args.notch_hz, "peak_gain": meta["peak_gain"]}
        return DesignOutcome(figures, f"{KIND} add-on written to {path}")

    def save(self, path, design: NotchDesign) -> Path:
        from amb_ident.model_file import write_npz

        meta = {**design.metadata, "kind": FILE_KIND, "format_version": FILE_VERSION, "sample_time_s": design.Ts}
        return write_npz(path, {"Ts": np.array(design.Ts), "b": design.b, "a": design.a}, meta)

    def load(self, path, expected_Ts: float | None = None) -> NotchDesign:
        from amb_ident.model_file import check_format, expect_sample_time, read_npz, sample_time_field

        arrays, meta = read_npz(path, AddonFileError)
        check_format(meta, FILE_KIND, FILE_VERSION, path, AddonFileError)
        Ts = sample_time_field(arrays, meta, path, AddonFileError)
        expect_sample_time(Ts, expected_Ts, path, AddonFileError)
        b, a = arrays.get("b"), arrays.get("a")
        if b is None or a is None or b.shape != (3,) or a.shape != (3,) or a[0] != 1.0:
            raise AddonFileError(f"{path}: 'b' and 'a' must be 3 coefficients each, a[0] = 1")
        if np.max(np.abs(np.roots(a))) >= 1.0:
            raise AddonFileError(f"{path}: the notch must be stable (a pole on or outside |z| = 1)")
        return NotchDesign(b, a, Ts, meta)

    def require_live(self, design: NotchDesign, path) -> None:
        # small gain on the loop: |g N| * |G| < 1 with |G| <= 1.5 taken as the LQGi loop's bound
        worst = self.parameters[0].hi * notch_peak(design.b, design.a)
        if not worst * 1.5 < 1.0:
            raise AddonFileError(f"{path}: the notch's peak gain {worst:.3g} at the largest gain is too large")

    def runtime(self, design: NotchDesign, values: Mapping[str, Any]) -> ErrorNotch:
        return ErrorNotch(design.b, design.a, values["gain"])


PLUGIN = ErrorNotchPlugin()


# --- registration -----------------------------------------------------------------------------


@pytest.fixture
def notch_registered(tmp_path, monkeypatch):
    """A distribution declaring this module's plug-in, on sys.path and PYTHONPATH (module docstring)."""
    root = tmp_path / "site"
    info = root / "amb_test_error_notch-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: amb-test-error-notch\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text(f"[amb_control.addons]\n{KIND} = {__name__}:PLUGIN\n")
    here = str(Path(__file__).parent)
    monkeypatch.syspath_prepend(here)
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(root), here, os.environ.get("PYTHONPATH", "")]))
    return root


def test_the_registry_finds_the_kind_through_its_entry_point(notch_registered):
    """Found by name (not imported to be listed), loaded as the same object this module defines,
    and its parameter is the node's ``error_notch.gain``."""
    from amb_control.addons.registry import addon_kinds, addon_plugin
    from amb_control.nodes.addon_node import addon_parameters

    assert addon_kinds() == ("adaptive_im", "afc", "decoupling", "peak", "phase_comp", "repetitive", "rhac", KIND)  # amb_control's first
    assert addon_plugin(KIND) is PLUGIN
    spec = next(s for s in addon_parameters() if s.name == f"{KIND}.gain")
    assert (spec.default, spec.lo, spec.hi) == (0.2, 0.0, 0.5)
    mode = next(s for s in addon_parameters() if s.name == "mode")
    assert mode.choices == ("off", "adaptive_im", "afc", "decoupling", "peak", "phase_comp", "repetitive", "rhac", KIND)


def test_without_the_distribution_the_kind_is_unknown():
    from amb_control.addons.registry import addon_kinds, addon_plugin
    from amb_control.errors import AddonPluginError

    assert KIND not in addon_kinds()
    with pytest.raises(AddonPluginError, match=r"add-on kind 'error_notch' is not registered; registered "
                                               r"\(amb_control.addons entry points\): adaptive_im, afc, decoupling, peak, "
                                               r"phase_comp, repetitive, rhac"):
        addon_plugin(KIND)


def test_loading_the_plugins_in_a_node_process_does_not_import_python_control(notch_registered):
    """The add-on node loads every plug-in at start (their parameters); none may pull in
    python-control (a second of a node's start)."""
    import subprocess

    code = ("import sys; from amb_control.nodes.addon_node import addon_parameters; addon_parameters(); "
            "print(sorted(m for m in ('control', 'slycot', 'scipy.signal') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_a_scenario_with_the_new_mode_parses(notch_registered):
    from amb_bringup.scenario import ScenarioError, parse_scenario

    text = f"""\
scenario: notch
metrics: [rms_um]
controller: addon_pair
runs:
  - name: notch/spin
    monitor: {{}}
    spin_hz: 200.0
    addon: {{mode: {KIND}, design_file: notch.npz, {KIND}.gain: 0.1}}
monitor_calibration: {{mode: {KIND}}}
"""
    scenario = parse_scenario(text, "notch.yaml")
    assert scenario.runs[0].addon == {"mode": KIND, "design_file": "notch.npz", f"{KIND}.gain": 0.1}
    assert scenario.monitor_calibration.mode == KIND
    with pytest.raises(ScenarioError, match=r"notch.yaml:8: runs\[0\].addon.mode: got 'lms'; accepted: one of "
                                            r"'off', 'adaptive_im', 'afc', 'decoupling', 'peak', 'phase_comp', "
                                            r"'repetitive', 'rhac', 'error_notch'"):
        parse_scenario(text.replace(f"mode: {KIND}, design", "mode: lms, design"), "notch.yaml")


@pytest.fixture
def notch_file(notch_registered, addon_file, tmp_path):
    """``design error_notch`` in-process, through ``design``'s own main: its file and JSON result."""
    import contextlib
    import io

    from amb_control.cli import design as design_cli

    out = tmp_path / "notch.npz"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = design_cli.main([KIND, "--controller", str(addon_file["controller"]), "--notch-hz", "200",
                                "--out", str(out), "--json"])
    assert code == 0
    return out, json.loads(buf.getvalue().strip().splitlines()[-1])


def test_design_writes_the_kinds_file(notch_file, addon_file):
    """The file ``design error_notch`` wrote loads through the registry's plug-in, with the notch's
    zero exactly at 200 Hz (|N| below 1e-12 there: float64 rounding of the coefficients) and unit
    gain at DC (to 1e-12, the same), and the provenance the pairing check reads."""
    from amb_control.addons.registry import addon_plugin
    from amb_control.stabilizer import file_sha256

    path, result = notch_file
    assert result["addon_file"] == str(path) and result["notch_hz"] == 200.0
    design = addon_plugin(KIND).load(path, expected_Ts=1e-4)
    N = lambda f: np.polyval(design.b[::-1], cmath.exp(-2j * math.pi * f * 1e-4)) / \
        np.polyval(design.a[::-1], cmath.exp(-2j * math.pi * f * 1e-4))  # noqa: E731
    assert abs(N(200.0)) < 1e-12 and abs(N(0.0) - 1.0) < 1e-12
    assert design.metadata["provenance"]["controller_sha256"] == file_sha256(addon_file["controller"])


# --- on the graph -----------------------------------------------------------------------------


def _replay(b, a, gain, ys: dict[int, np.ndarray], first: int, last: int) -> dict[int, np.ndarray]:
    """The runtime object offline, from rest at correction ``first`` to ``last``: c_{k+1} from y_k (r = 0)."""
    notch = ErrorNotch(b, a, gain)
    return {k + 1: notch.step(ys[k], np.zeros(N_AXES)).copy() for k in range(first - 1, last)}


@pytest.mark.ros
@pytest.mark.timeout(600)
def test_the_node_runs_the_new_kind_at_start_up_and_after_a_runtime_switch(notch_file, addon_file, tmp_path):
    """Driver, stabilizer and add-on in lockstep, the add-on started in ``error_notch`` with the
    file ``design`` wrote: it pairs with the stabilizer and goes live from the first correction;
    then switched off and, at run time, back to ``error_notch`` with another gain in one call.
    Both live stretches equal the same runtime object run offline on the sensor samples the graph
    published, to 1e-9 m (the same float64 operations in the same order; the corrections are of
    the order of 1e-7 m, so 1e-9 would show a one-sample shift or a wrong gain at once)."""
    from amb_msgs.msg import BearingSensors, ControllerSwitch, ReferenceCorrection
    from diagnostic_msgs.msg import DiagnosticArray

    from amb_control.addons.registry import addon_plugin
    from amb_driver.framework.diagnostics import DIAGNOSTICS_QOS
    from amb_driver.framework.node_processes import NodeGraph, NodeProcess
    from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS
    from amb_driver.framework.wire import unpack_correction, unpack_sensors
    from graph_probe import GraphProbe

    path, _ = notch_file
    n = 50000
    probe = GraphProbe("test_notch_probe")
    ys: dict[int, np.ndarray] = {}
    corrections: dict[int, tuple[np.ndarray, str]] = {}
    events: list = []
    status: dict[str, dict] = {}

    def on_sensors(raw):
        k, y = unpack_sensors(raw)
        ys[k] = np.array(y)

    def on_correction(raw):
        k, c, mode = unpack_correction(raw)
        corrections[k] = (np.array(c), mode)

    live_from: list[int] = []  # each go-live's first live correction, as the diagnostics report it

    def on_diagnostics(m):
        for s in m.status:
            if s.hardware_id == "amb_addon":
                status["amb_addon"] = values = {kv.key: kv.value for kv in s.values}
                if values["live"] == "true" and int(values["live_from_sample"]) not in live_from:
                    live_from.append(int(values["live_from_sample"]))

    node = probe.node
    node.create_subscription(BearingSensors, "/amb/sensors", on_sensors, MONITOR_QOS, raw=True)
    node.create_subscription(ReferenceCorrection, "/amb/addon/correction", on_correction, MONITOR_QOS, raw=True)
    node.create_subscription(ControllerSwitch, "/amb/switch", events.append, EVENT_QOS)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, DIAGNOSTICS_QOS)
    graph = NodeGraph([
        NodeProcess("amb_driver", "amb_driver_node", {"max_samples": n, "wait_for_subscribers": 3,
                                                      "command_timeout_s": 10.0}),
        NodeProcess("amb_control", "amb_stabilizer_node", {
            "controller_file": str(addon_file["controller"]), "correction_lockstep": True,
            "input_timeout_s": 5.0, "use_sim_time": True}),
        NodeProcess("amb_control", "amb_addon_node", {
            "mode": KIND, "design_file": str(path), f"{KIND}.gain": 0.2, "input_timeout_s": 2.5,
            "use_sim_time": True}),
    ], log_dir=tmp_path / "logs")

    def addon_events(kind):
        return [e for e in events if e.node == "amb_addon" and e.event == kind]

    def wait(done, what, timeout_s=120.0):
        assert probe.spin_until(lambda: done() or not all(p.running() for p in graph.nodes[1:]), timeout_s), what
        assert done(), f"{what}\n" + "\n".join(p.log_text()[-3000:] for p in graph.nodes)

    try:
        with graph:
            wait(lambda: len(corrections) > 3000 and status.get("amb_addon", {}).get("stabilizer_pairing")
                 == "paired", "the paired add-on's first 3000 corrections")
            (off,) = probe.set_parameters("amb_addon", {"mode": "off"})
            assert off.successful, off.reason
            wait(lambda: len(addon_events("applied")) == 1, "off applied")
            # after the fade (fade_s = 20 ms, 200 samples) the loop runs without an add-on
            wait(lambda: max(corrections) > addon_events("applied")[0].sample + 400, "the fade")
            (on,) = probe.set_parameters("amb_addon", {"mode": KIND, f"{KIND}.gain": 0.1}, atomically=True)
            assert on.successful, on.reason
            wait(lambda: len(addon_events("applied")) == 2, "error_notch applied again")
            wait(lambda: max(corrections) > addon_events("applied")[1].sample + 2000, "its corrections")
    finally:
        probe.close()

    (started,) = addon_events("started")
    assert started.active == f"{KIND} from {path}"
    assert not addon_events("rejected")
    first_off, back_on = (e.sample for e in addon_events("applied"))
    assert [list(e.new_values) for e in addon_events("accepted")] == [["off"], [KIND, "0.1"]]
    design = addon_plugin(KIND).load(path)
    # Live from the first correction (the first sample waited for the pairing), and from the
    # applied sample after the runtime switch.
    assert live_from == [1, back_on]
    expected = _replay(design.b, design.a, 0.2, ys, 1, first_off - 1)
    for k, c in expected.items():
        np.testing.assert_allclose(corrections[k][0], c, rtol=0, atol=1e-9)
        assert corrections[k][1] == KIND
    assert max(abs(c).max() for c in expected.values()) > 1e-8  # a real correction, not zeros
    last = min(max(corrections), max(ys) + 1)
    expected = _replay(design.b, design.a, 0.1, ys, back_on, last)
    for k, c in expected.items():
        np.testing.assert_allclose(corrections[k][0], c, rtol=0, atol=1e-9)
    assert max(abs(c).max() for c in expected.values()) > 1e-8
