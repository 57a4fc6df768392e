"""The checks a controller passes before it goes live (issue #7), on files and in process: the
stabilizer's robust loader (eq. 2.36 against W_r, under the writer's seal), the add-on's recorded
robust peak (eq. 3.8) and its pairing with the stabilizer's LQGi, seals over recorded figures,
parameter refusals that name the parameter, and what a switch event reports."""

from __future__ import annotations

import json
from dataclasses import replace

import control
import pytest

from amb_control.addon_file import (AddonDesign, AddonFileError, load_addon_design, require_controller_pairing,
                                    require_robust_model, save_addon_design)
from amb_control.analysis import analyze_loop, controller_from_2dof
from amb_control.addons.plug_in_repetitive import design_addon
from amb_control.cli.design import design_from_file
from amb_control.controller_file import load_controller, robust_figures, save_controller
from amb_control.errors import ControllerFileError
from amb_control.lqgi import LQGiDesignParams, design_lqgi, save_design
from amb_control.stabilizer import (file_sha256, load_controller_checked, load_controller_robust,
                                    lqgi_controller_matrices)
from amb_driver.framework.arguments import UsageError
from amb_ident.model_file import load_model, read_npz, save_model, write_npz
from lqgi_test_plants import TS, not_robust_reason, toy_amb_plant


def _edit_metadata(src, dst, edit):
    """Copy a design file with its JSON metadata changed by ``edit`` and the arrays untouched."""
    arrays, meta = read_npz(src, ControllerFileError)
    edit(meta)
    return write_npz(dst, arrays, meta)


@pytest.fixture(scope="module")
def unsafe_controllers(controller_file, tmp_path_factory):
    """Well-formed LQGi files, each written by the normal writer, that must not go live: the design
    without input weighting (its T exceeds W_r's bound above the bending modes, fig. 2.29) and the
    commissioning LQGi with K of the wrong sign (consistent eq. 2.33, unstable in closed loop)."""
    d = tmp_path_factory.mktemp("unsafe_controllers")
    model = controller_file.with_name("model.npz")
    unweighted = design_from_file(model, d / "unweighted.npz", LQGiDesignParams().without_weighting())
    cf = load_controller(controller_file)
    Ac, Bc, Cc = lqgi_controller_matrices(cf.plant, cf.weighting, -cf.K, cf.L)
    save_controller(d / "unstable.npz", replace(cf, Ac=Ac, Bc=Bc, Cc=Cc, K=-cf.K))
    return {"unweighted": d / "unweighted.npz", "unweighted_figures": unweighted, "unstable": d / "unstable.npz"}


# --- the stabilizer's controller files ---------------------------------------------------------------


def test_the_writer_records_the_robust_peak_and_the_loader_accepts_a_robust_lqgi(controller_file):
    """The recorded robust peak is the one of eq. 2.36 computed from the file's arrays (equal to
    1e-12: the same computation on the same float64 arrays) and the commissioning LQGi is robust."""
    cf = load_controller_robust(controller_file, expected_Ts=1e-4)
    peak, hz = cf.recorded_robust_peak()
    again = robust_figures(load_controller(controller_file))
    assert again["robust_peak"] == pytest.approx(peak, abs=1e-12)
    assert again["robust_peak_hz"] == hz
    model = load_model(controller_file.with_name("model.npz"))
    loop = analyze_loop(model.plant, controller_from_2dof(control.ss(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts)),
                        model.error_bound)
    assert loop.robust_peak == pytest.approx(peak, abs=1e-12)
    assert peak < 1.0 and cf.seal_error is None


def test_controller_files_that_must_not_go_live_are_refused_with_the_reason(controller_file, unsafe_controllers,
                                                                           tmp_path):
    toy = save_design(tmp_path / "toy.npz", design_lqgi(toy_amb_plant(), LQGiDesignParams(position_weight=1e-3)))
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(controller_file.read_bytes()[:5000])
    forged = _edit_metadata(unsafe_controllers["unweighted"], tmp_path / "forged.npz",
                            lambda m: m["design_figures"].update(robust_peak=0.5))
    unsealed = _edit_metadata(controller_file, tmp_path / "unsealed.npz", lambda m: m.pop("seal_sha256"))
    arrays, meta = read_npz(controller_file, ControllerFileError)
    arrays["current_limit_a"] = arrays["current_limit_a"] * 2  # structurally fine, eq. 2.33 untouched
    edited = write_npz(tmp_path / "edited.npz", arrays, meta)
    cases = [
        (unsafe_controllers["unweighted"], not_robust_reason(unsafe_controllers["unweighted"])),
        (unsafe_controllers["unstable"], "does not stabilize its nominal model"),
        (forged, "do not match the checksum written with them (file edited or damaged)"),
        (edited, "do not match the checksum written with them (file edited or damaged)"),
        (unsealed, "carries no checksum sealing its arrays and recorded robust peak"),
        (toy, "holds no W_r (eq. 2.14), so robustness against the model error (eq. 2.36) cannot be checked"),
        (truncated, "not a readable .npz archive"),
        (tmp_path / "missing.npz", "no such file"),
    ]
    for path, fragment in cases:
        with pytest.raises(ControllerFileError) as err:
            load_controller_robust(path, expected_Ts=TS)
        assert fragment in str(err.value), (path.name, str(err.value))
    # Only the safety check fails: each of the first three is a valid, nominally checked file
    # (the unstable one fails exactly that check), and the toy design runs offline as before.
    load_controller_checked(unsafe_controllers["unweighted"])
    load_controller_checked(forged)
    load_controller_checked(toy, expected_Ts=TS)
    assert unsafe_controllers["unweighted_figures"]["nominal_spectral_radius"] < 1.0


# --- the add-on's design files -----------------------------------------------------------------------


def test_an_addon_file_seals_its_recorded_figures(addon_file, tmp_path):
    """Editing a figure a node relies on (a robust peak, a small-gain norm, the preview) is detected
    like an edited array; a format-1 file (arrays sealed, figures not) is refused with the reason."""
    edits = [("robust_peak", lambda m: m["models"]["repetitive"].update(robust_peak=0.2)),
             ("stability_norm", lambda m: m["models"]["peak"].update(stability_norm=0.1)),
             ("preview", lambda m: m["models"]["peak"].update(preview=11))]
    for name, edit in edits:
        path = _edit_metadata(addon_file["path"], tmp_path / f"edited_{name}.npz", edit)
        with pytest.raises(AddonFileError, match=r"do not match the checksum .*\(file edited or damaged\)"):
            load_addon_design(path)
    old = _edit_metadata(addon_file["path"], tmp_path / "v1.npz", lambda m: m.update(format_version=1))
    with pytest.raises(AddonFileError, match="format_version 1 seals the arrays but not the recorded figures"):
        load_addon_design(old)


def test_only_a_robust_model_may_go_live(addon_file, commissioning_addon_file):
    """The recorded robust peak (eq. 3.8, computed at design time by analyze_addon) decides. The
    commissioning model's W_r carries the gyroscopic change to 350 Hz and exceeds 1 near the first
    bending mode, where the repetitive add-on's T_rep tends to W_r: refused, although its small-gain
    norm is below 1."""
    design = load_addon_design(addon_file["path"])
    for kind in design.models:
        require_robust_model(design, kind, addon_file["path"])
    fig = commissioning_addon_file["figures"]
    assert fig["stability_norm"] < 1.0 < fig["robust_peak"]
    unsafe = load_addon_design(commissioning_addon_file["path"])  # a valid, sealed file
    with pytest.raises(AddonFileError) as err:
        require_robust_model(unsafe, "repetitive", commissioning_addon_file["path"])
    assert (f"the repetitive design is not robust against W_r (eq. 3.8): robust peak {fig['robust_peak']:.3g} "
            f"at {fig['robust_peak_hz']:.4g} Hz, must be below 1") in str(err.value)


def test_a_model_without_a_recorded_robust_peak_is_refused(addon_file, tmp_path):
    design = load_addon_design(addon_file["path"])
    meta = json.loads(json.dumps(design.metadata))
    info = meta["models"]["peak"]
    for name in ("robust_peak", "robust_peak_hz"):
        info.pop(name)
    meta["models"] = {"peak": info}
    path = save_addon_design(tmp_path / "no_peak.npz",
                             AddonDesign(design.F, design.G, {"peak": design.models["peak"]}, meta))
    loaded = load_addon_design(path)  # sealed as written: None is what was recorded
    with pytest.raises(AddonFileError, match=r"records no finite robust peak against W_r \(eq. 3.8\)"):
        require_robust_model(loaded, "peak", path)


def test_an_addon_is_paired_with_the_lqgi_it_was_designed_for(addon_file, controller_file):
    design = load_addon_design(addon_file["path"])
    own = file_sha256(addon_file["controller"])
    require_controller_pairing(design, addon_file["path"], own, str(addon_file["controller"]))
    other = file_sha256(controller_file)
    with pytest.raises(AddonFileError) as err:
        require_controller_pairing(design, addon_file["path"], other, str(controller_file))
    assert f"designed for controller {own[:12]}, the stabilizer runs {other[:12]} ({controller_file})" \
        in str(err.value)


def test_design_addon_needs_a_model_with_w_r(addon_file, tmp_path):
    """Without W_r the robust peak it would record is not the condition of eq. 3.8: refused before
    any design work."""
    model = load_model(addon_file["model"])
    save_model(tmp_path / "no_wr.npz", model.plant, provenance={"source": "test: W_r dropped"})
    design_from_file(tmp_path / "no_wr.npz", tmp_path / "lqgi.npz", LQGiDesignParams())
    with pytest.raises(UsageError, match=r"holds no W_r \(eq. 2.14\)"):
        design_addon("peak", str(tmp_path / "no_wr.npz"), str(tmp_path / "lqgi.npz"), str(tmp_path / "a.npz"))


# --- parameters and switch events --------------------------------------------------------------------


@pytest.mark.ros
def test_parameter_refusals_name_the_parameter_and_change_nothing():
    """Declared from ParameterSpec: a wrong type is refused by the spec with the parameter's name (not
    by rclpy, whose reason names neither parameter nor range), the descriptor keeps its type, the
    ``rejected`` hook hears every refusal, an integer for a float is stored as that float, and the
    boolean `ros2 param set /amb_addon mode off` sends (YAML 1.1 reads off as false) means "off"."""
    import rclpy
    from rclpy.parameter import Parameter

    from amb_driver.framework.ros_parameters import declare_specs
    from amb_driver.framework.parameter_spec import ParameterSpec

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("test_parameter_refusals", context=context)
        applied, refused = [], []
        declare_specs(node, [ParameterSpec("mode", str, "off", "m", choices=("off", "peak")),
                             ParameterSpec("timeout_s", float, 0.5, "t", lo=1e-3, hi=60.0)],
                      applied.append, lambda changes, reason: refused.append((changes, reason)))
        (res,) = node.set_parameters([Parameter("mode", value=5)])
        assert not res.successful and res.reason.startswith("mode: got 5 (int); accepted: one of 'off', 'peak'")
        assert node.get_parameter("mode").value == "off"
        assert node.describe_parameter("mode").type == Parameter.Type.STRING.value
        (res,) = node.set_parameters([Parameter("timeout_s", value=100.0)])
        assert not res.successful and res.reason == "timeout_s: got 100.0; accepted: a number in [0.001, 60]"
        (res,) = node.set_parameters([Parameter("timeout_s", value=2)])
        assert res.successful and node.get_parameter("timeout_s").type_ == Parameter.Type.DOUBLE
        assert node.get_parameter("timeout_s").value == 2.0
        assert node.set_parameters([Parameter("mode", value="peak")])[0].successful
        (res,) = node.set_parameters([Parameter("mode", value=False)])
        assert res.successful and node.get_parameter("mode").value == "off"
        (res,) = node.set_parameters([Parameter("mode", value=True)])
        assert not res.successful and res.reason.startswith("mode: got True (bool)")
        assert applied == [{"timeout_s": 2.0}, {"mode": "peak"}, {"mode": "off"}]
        assert [c for c, _ in refused] == [{"mode": 5}, {"timeout_s": 100.0}, {"mode": True}]
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_a_switch_request_takes_its_reason_from_the_same_call_only():
    from amb_control.nodes.switch_events import SwitchRequest

    current = {"mode": "repetitive", "design_file": "/d/a.npz"}
    req = SwitchRequest.of({"mode": "off", "change_reason": "fault_monitor: residual"}, current)
    assert (req.parameters, req.old_values, req.new_values, req.reason) == \
        (("mode",), ("repetitive",), ("off",), "fault_monitor: residual")
    later = SwitchRequest.of({"mode": "peak", "design_file": "/d/b.npz"}, current)
    assert later.reason == "parameter request" and later.parameters == ("mode", "design_file")
    assert later.old_values == ("repetitive", "/d/a.npz") and later.new_values == ("peak", "/d/b.npz")
