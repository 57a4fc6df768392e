"""The ``design`` and ``analyze`` tools on the real rig: the acceptance figures of issue 4.

From the rig's linearization at 0 Hz reduced by balanced truncation to 20 states (4x4, tip
channels dropped), with W_r fitted to the multiplicative error against the full-order truth at
spin speeds 0-350 Hz (the experiments' range), the default LQGi must have a
40-60 Hz bandwidth, a sensitivity peak in ISO 14839-3 zone A, a robust peak below 1, and a stable
loop with the true rig at 0-700 Hz in 50 Hz steps; the unweighted design must violate the
robustness bound above the second bending mode (fig. 2.29).

Spin-speed robustness is checked by that stability sweep, not through W_r: the gyroscopic change
alone exceeds a 100 % multiplicative error at low frequency
(``test_gyroscopic_change_is_checked_by_the_speed_sweep_not_by_w_r``).
"""

from __future__ import annotations

import contextlib
import io
import json

import control
import numpy as np
import pytest

from amb_control.analysis import (
    controller_from_2dof,
    current_to_sensor_block,
    default_frequency_grid,
    largest_singular_value,
    rig_truth,
    robust_response,
)
from amb_control.cli import analyze as analyze_cli
from amb_control.cli import design as design_cli
from amb_control.stabilizer import load_controller_checked
from amb_ident.model_file import load_model
from amb_ident.error_bound import frequency_response, multiplicative_error

SECOND_BENDING_HZ = 2000.0

pytestmark = pytest.mark.slow


def _run(main, argv):
    """Run a tool's main(); return (exit code, stdout lines)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(argv)
    return code, buf.getvalue().strip().splitlines()


@pytest.fixture(scope="module")
def rig():
    return rig_truth()


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("design_cli")


@pytest.fixture(scope="module")
def model_file(workdir):
    path = workdir / "model.npz"
    code, lines = _run(design_cli.main, ["reduce-rig", "--out", str(path), "--json"])
    assert code == 0 and json.loads(lines[-1])["order"] == 20
    return path


@pytest.fixture(scope="module")
def designs(model_file, workdir):
    """name -> (figures printed by ``design lqgi --json``, controller file)."""
    out = {}
    for name, extra in (("weighted", []), ("unweighted", ["--no-weighting"])):
        ctrl = workdir / f"{name}.npz"
        code, lines = _run(design_cli.main, ["lqgi", "--model", str(model_file), "--out",
                                             str(ctrl), "--json", *extra])
        assert code == 0
        assert len(lines) == 1  # exactly one JSON object on stdout
        out[name] = (json.loads(lines[0]), ctrl)
    return out


@pytest.fixture(scope="module")
def robust_sv(designs, model_file):
    """name -> sigma_max(T W_r) of eq. 2.36 on the analysis grid, recomputed from the files."""
    m = load_model(model_file)
    f = default_frequency_grid(m.Ts)
    out = {"freqs_hz": f}
    for name, (_, path) in designs.items():
        cf = load_controller_checked(path)
        K = controller_from_2dof(control.ss(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts))
        out[name] = largest_singular_value(robust_response(m.plant, K, m.error_bound, f))
    return out


def test_reduced_model_is_20_states_with_the_rigs_unstable_poles(model_file, rig):
    # The unstable Schur block is carried over, so the poles agree to rounding: 1e-9 absolute.
    m = load_model(model_file, expected_Ts=1e-4)
    assert m.plant.nstates == 20 and m.plant.ninputs == 4 and m.plant.noutputs == 4
    # The tip's B_w and C_w, fitted to the rig's own tip responses (eq. 2.22-2.24, open loop): the
    # model's tip force to sensors and to tip within 5 % of the rig's peak response from 10 Hz to
    # 2.5 kHz (measured 1.1 % and 1.7 % with 20 states; what the truncated states cannot carry).
    assert m.tip_input.shape == (20, 2) and m.tip_output.shape == (2, 20)
    from amb_ident.error_bound import frequency_response
    from amb_ident.tip import tip_responses

    f = np.arange(10.0, 2500.0, 10.0)
    H = frequency_response(rig(0.0), f)
    Hyw, Hzw = tip_responses(m.plant.A, m.plant.B, m.plant.C, m.tip_input, m.tip_output, f, 1e-4)
    assert np.abs(Hyw - H[:, :4, 4:6]).max() < 0.05 * np.abs(H[:, :4, 4:6]).max()
    assert np.abs(Hzw - H[:, 4:6, 4:6]).max() < 0.05 * np.abs(H[:, 4:6, 4:6]).max()
    truth = current_to_sensor_block(rig(0.0))
    pt, pm = control.poles(truth), control.poles(m.plant)
    ut = np.sort_complex(pt[np.abs(pt) > 1])
    um = np.sort_complex(pm[np.abs(pm) > 1])
    assert ut.size == 4 and um.size == 4
    np.testing.assert_allclose(um, ut, atol=1e-9)
    assert m.error_bound is not None and np.max(np.abs(control.poles(m.error_bound))) < 1
    assert m.metadata["provenance"]["error_bound"]["speeds_hz"] == [50.0 * i for i in range(8)]


def test_the_reduced_models_tip_closed_by_its_lqgi_is_the_rigs(model_file, designs, rig):
    """What chatter prediction needs of the design model (sec. 4.2, eq. 4.10): the tip compliance
    closed by the LQGi designed on it. C_w is fitted to the tip's response to the currents too
    (P_12), so the model's closed loop is within 15 % of the rig's peak (measured 9.9 % with 20
    states, 1e-4 with 32) and its critical stiffness within 15 % of the rig's with the same
    controller (0.49 against 0.46 N/um). Fitted to P_11 alone, the 32-state model's closed-loop tip
    was 15 times the rig's at 75 Hz and K_crit 0.008 N/um."""
    from amb_control.stability_lobes import critical_stiffness, lobe_frequencies, tip_compliance, tip_compliance_of_plant

    m = load_model(model_file, expected_Ts=1e-4)
    cf = load_controller_checked(designs["weighted"][1])
    K = controller_from_2dof(control.ss(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts))
    f = lobe_frequencies(step_hz=1.0)
    model = tip_compliance(m.plant.A, m.plant.B, m.plant.C, m.tip_input, m.tip_output, K, f, 1e-4)
    truth = tip_compliance_of_plant(rig(0.0), K, f)
    assert np.abs(model.G - truth.G).max() < 0.15 * np.abs(truth.G).max()
    assert critical_stiffness(model).stiffness_n_per_m == pytest.approx(critical_stiffness(truth).stiffness_n_per_m,
                                                                        rel=0.15)


def test_error_bound_is_honest(model_file, rig):
    # Recompute the multiplicative error of eq. 2.13 against the full-order truth independently
    # at speeds of the fitting set (the ends and the middle) on the analysis grid: |w_r| must
    # cover it at every frequency (ratio >= 1 - 1e-9, rounding only).
    m = load_model(model_file)
    f = default_frequency_grid(m.Ts)
    w = np.abs(frequency_response(m.error_bound, f)[:, 0, 0])
    for speed in (0.0, 200.0, 350.0):
        err = multiplicative_error(current_to_sensor_block(rig(speed)), m.plant, f)
        assert np.min(w / err) >= 1 - 1e-9, speed


def test_default_design_bandwidth_and_sensitivity_zone(designs):
    fig, _ = designs["weighted"]
    assert set(fig) >= {"bandwidth_hz", "sensitivity_peak", "iso_14839_zone", "robust_peak"}
    assert 40.0 <= fig["bandwidth_hz"] <= 60.0
    assert fig["iso_14839_zone"] == "A" and fig["sensitivity_peak"] <= 3.0


def test_robust_peak_below_one(designs):
    assert designs["weighted"][0]["robust_peak"] < 1.0


def test_gyroscopic_change_is_checked_by_the_speed_sweep_not_by_w_r(rig):
    # Why W_r is fitted over 0-350 Hz and not to 700 Hz: the truth at 700 Hz differs from the truth at
    # 0 Hz by a multiplicative error above 1 between 10 and 100 Hz, where the loop must hold the
    # rotor against its 30-45 Hz unstable poles (T about 1). No standstill model can carry that in
    # W_r and meet sigma_max(T W_r) < 1; the sweep below checks the speeds directly instead.
    f = np.linspace(10.0, 100.0, 91)
    gyro = multiplicative_error(current_to_sensor_block(rig(700.0)),
                                current_to_sensor_block(rig(0.0)), f)
    assert gyro.max() > 1.0


def test_default_design_is_stable_with_the_true_rig_0_to_700_hz(designs):
    _, ctrl = designs["weighted"]
    code, lines = _run(analyze_cli.main, [str(ctrl), "--speeds", "0:700:50", "--json"])
    report = json.loads(lines[-1])
    assert [r["speed_hz"] for r in report["speeds"]] == [50.0 * i for i in range(15)]
    assert all(r["stable"] and r["spectral_radius"] < 1 for r in report["speeds"]), report["speeds"]
    assert report["all_stable"] and code == 0


def test_fig_2_29_weighting_buys_robustness_at_and_above_the_second_bending_mode(robust_sv, designs):
    # Same W_r and grid for both designs. From the second mode's backward whirl at 700 Hz spin
    # (about 1.9 kHz) upwards, the weighted design stays below the bound and the unweighted one
    # exceeds it above 2 kHz, by an order of magnitude.
    f = robust_sv["freqs_hz"]
    band = f >= 0.95 * SECOND_BENDING_HZ
    above = f > SECOND_BENDING_HZ
    assert robust_sv["weighted"][band].max() < 1.0
    assert robust_sv["unweighted"][above].max() > 1.0
    assert designs["unweighted"][0]["robust_peak"] > designs["weighted"][0]["robust_peak"]


def test_bad_arguments_exit_2_with_a_message(tmp_path, model_file, capsys):
    bad_params = tmp_path / "p.yaml"
    bad_params.write_text("position_weight: -3\n")
    cases = [
        (design_cli.main, ["lqgi", "--out", str(tmp_path / "c.npz")], "--model"),
        (design_cli.main, ["lqgi", "--model", str(tmp_path / "none.npz"), "--out",
                           str(tmp_path / "c.npz")], "no such file"),
        (design_cli.main, ["frobnicate"], "invalid choice"),
        (design_cli.main, ["lqgi", "--model", str(model_file), "--out", str(tmp_path / "c.npz"),
                           "--params", str(bad_params)], "position_weight"),
        (design_cli.main, ["reduce-rig", "--out", str(tmp_path / "m.npz"), "--order", "2"],
         "at least 4"),
        (design_cli.main, ["reduce-rig", "--out", str(tmp_path / "m.npz"), "--bound-speeds",
                           "9:1:1"], "bound-speeds"),
        (analyze_cli.main, [str(tmp_path / "none.npz")], "no such file"),
        (analyze_cli.main, [str(model_file), "--speeds", "x"], "speeds"),
        (analyze_cli.main, [str(model_file)], "kind"),  # a model file is not a controller file
    ]
    for main, argv, fragment in cases:
        assert main(argv) == 2, argv
        captured = capsys.readouterr()
        assert fragment in captured.err, (argv, captured.err)
