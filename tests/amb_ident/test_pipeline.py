"""The identification pipeline (sec. 2.3-2.4) on the simulated spindle, from closed-loop data only.

One module fixture runs the default experiment plan once offline (15.6 s of 10 kHz samples in
closed loop with the commissioning LQGi) and the pipeline on its records; the rig's true
linearization is used here only to score. The issue's targets ("What it must show") are asserted
with the tolerances it states; the figures measured on seeds 0-5 are in each test's comment.
"""

from __future__ import annotations

import dataclasses

import control
import numpy as np
import pytest
import scipy.linalg as sla

from amb_control.analysis import (
    analyze_loop,
    current_to_sensor_block,
    parse_speeds,
    stability_over_speeds,
)
from amb_control.cli.design import reduce_rig
from amb_control.lqgi import LQGiDesignParams, design_lqgi
from amb_control.stabilizer import LQGiController
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator
from amb_ident.error_bound import frequency_response, multiplicative_error
from amb_ident.errors import AmbIdentError
from amb_ident.excitation import reference_block
from amb_ident.experiment_plan import ExperimentPlan, ExperimentSpec, default_plan
from amb_ident.model_file import load_model
from amb_ident.errors import IdentificationError
from amb_ident.hoarx import arx_frequency_response
from amb_ident.identification_settings import DEFAULT_REDUCED_ORDER, IdentificationSettings
from amb_ident.offline_experiments import simulate_identification_experiments
from amb_ident.order_study import order_and_length_study
from amb_ident.pipeline import identify
from amb_ident.reduction import reflect_spurious_unstable, weighted_balanced_truncation

TS = 1e-4
BAND = (10.0, 1000.0)


@pytest.fixture(scope="module")
def rig():
    return load_rig()


@pytest.fixture(scope="module")
def truth(rig):
    """The rig's true linearization at standstill, currents to sensors (scoring only)."""
    return current_to_sensor_block(Simulator(rig).linearize(0.0))


@pytest.fixture(scope="module")
def identified(rig, tmp_path_factory):
    """The default plan run once offline, the pipeline on its records, the model file written."""
    d = tmp_path_factory.mktemp("ident")
    design = design_lqgi(load_model(reduce_rig(d / "commissioning.npz")["model_file"]), LQGiDesignParams())
    stages = []
    records = simulate_identification_experiments(rig, LQGiController.from_design(design), seed=0,
                                                  feedback=design.feedback_controller())
    result = identify(records, progress=lambda stage, f: stages.append((stage, f)))
    path = result.save(d / "identified.npz", provenance={"test": "test_pipeline"})
    return {"records": records, "result": result, "path": path, "stages": stages,
            "stabilizer": design.feedback_controller()}


def _grid() -> np.ndarray:
    return np.unique(np.r_[np.geomspace(*BAND, 400), np.arange(300.0, BAND[1], 2.0)])


def _unstable_rates(sys) -> np.ndarray:
    z = np.linalg.eigvals(np.asarray(sys.A))
    return np.sort(np.log(np.abs(z[np.abs(z) > 1.0])) / TS)


# -- the experiments ----------------------------------------------------------------------------------


def test_experiments_follow_the_plan(identified):
    # The records are the plan's, in order, with the excitation the recorder node would publish
    # (the plan's generator from the record's first sample) and no touchdown.
    records = identified["records"]
    planned = default_plan().expanded(0)
    assert [r.name for r in records] == [p.name for p in planned]
    assert [r.kind for r in records] == ["noise"] + ["multisine"] * 4 + ["hammer"] * 2
    for rec, p in zip(records, planned):
        assert rec.n_samples == p.n_samples and rec.y.shape == (p.n_samples, 4)
        np.testing.assert_array_equal(rec.x, reference_block(p.excitation(), p.n_samples))
        assert np.max(np.abs(rec.y)) < 100e-6  # far from the 225 um backup clearance
    hammer = records[-2]
    starts = np.flatnonzero((hammer.tip_force[:, 0] > 0) & (np.r_[0.0, hammer.tip_force[:-1, 0]] == 0))
    assert np.all(np.diff(starts) == hammer.period) and starts.size == 7
    assert np.all(hammer.tip_force[:, 1] == 0) and hammer.controller is not None
    # 15.6 s in all: about a minute on the ROS graph at ~3000 samples/s.
    assert sum(r.n_samples for r in records) == 151_162


# -- what it must show ---------------------------------------------------------------------------------


def test_reduced_model_has_exactly_the_rigs_four_unstable_poles(identified, truth):
    # The issue asks for the 4 unstable poles (189 and 279 1/s, each twice) within 10 %; measured
    # 0.2-1.2 % over seeds 0-5 (0.7 % here), so 10 % is the figure with ample margin.
    res = identified["result"]
    got, want = _unstable_rates(res.reduced), _unstable_rates(truth)
    assert want.size == 4 and got.size == 4
    np.testing.assert_allclose(got, want, rtol=0.10)
    assert res.removed_unstable.size == 0  # no spurious unstable pole had to be reflected


def test_first_bending_mode_within_two_percent(identified, rig):
    # Issue: 2 %. Measured within 0.01 % on seeds 0-5: the 1.1 kHz mode is lightly damped (0.5 %)
    # and well excited, so its frequency is the best-determined figure of the model.
    true_hz = Simulator(rig).flexible_modes(0.0)[0].freq_hz
    modes = identified["result"].bending_modes_hz()
    assert modes.size >= 2
    assert modes[0] == pytest.approx(true_hz, rel=0.02)


def test_multiplicative_error_against_the_truth_within_target(identified, truth):
    # Eq. 2.13 of the reduced model against the rig's true linearization, largest singular value,
    # 10 Hz-1 kHz: issue target 0.2. Measured 0.10-0.134 on seeds 0-5 (0.125 here) with the
    # default 32 states; 20 states give 1.06 and even the true 38-state model truncated to 20
    # gives 0.91 (the 1.1 kHz mode cannot be kept), hence the default order.
    res = identified["result"]
    assert res.reduced.nstates == DEFAULT_REDUCED_ORDER == 32
    err = multiplicative_error(truth, res.reduced, _grid())
    assert np.max(err) <= 0.2
    # The housing mode (22.8 Hz, 4.8 % damping) is what the slow-mode prefilter is for: without
    # it the error there is 0.4-0.7 at any record length; with it 0.03-0.04.
    housing = (_grid() > 19) & (_grid() < 27)
    assert np.max(err[housing]) < 0.1  # measured 0.03-0.04
    pre = res.prefilter
    assert pre is not None and pre.frequencies_hz == pytest.approx([22.8, 22.8], rel=0.01)


def test_lqgi_from_the_identified_model_stabilizes_the_true_rig_in_zone_a(identified, rig, truth):
    # design_lqgi(load_model(file)) with the default weights: stable against the rig's true
    # linearization at every speed 0-700 Hz in 50 Hz steps, sensitivity peak in ISO 14839-3
    # zone A (< 3). Measured peaks 2.39-2.42 (nominal) and 2.39-2.59 (true plant) on seeds 0-5.
    model = load_model(identified["path"])
    design = design_lqgi(model, LQGiDesignParams())
    K = design.feedback_controller()
    stability = stability_over_speeds(K, Simulator(rig).linearize, parse_speeds("0:700:50"))
    assert len(stability) == 15 and all(s.stable for s in stability)
    summary = analyze_loop(model.plant, K, model.error_bound).summary()
    assert summary["iso_14839_zone"] == "A"
    assert analyze_loop(truth, K).summary()["iso_14839_zone"] == "A"
    # Robust stability against the model's own W_r (sigma_max(T W_r) < 1, eq. 2.36): measured
    # 0.18-0.23; W_r is held flat above the 2.5 kHz data (bound_data), else it runs away there.
    assert summary["robust_peak"] < 1.0


def test_tip_response_matches_the_hammer_test(identified):
    # Augmented model (identified A, B, C with the fitted B_w, C_w) in closed loop with the
    # stabilizer that ran the hammer test (eq. 2.20-2.24), tip force to tip displacement, against
    # the hammer response: within 3 dB at the peaks of the first two bending modes (measured
    # 0.4-0.6 dB on seeds 0-5) and within 6 dB elsewhere from 50 Hz to 2.2 kHz (measured 2.6-4.6
    # dB) wherever the hammer data mean something. At the response's two deep anti-resonances
    # (~600 Hz and ~1.65 kHz, 300-4000 times below its peak) the measured response is sensor
    # noise; those lines (relative standard error between hits > 0.25) are left out: 52-87 of 896.
    res = identified["result"]
    tip = res.tip
    assert tip is not None and tip.method == "closed_loop"
    assert tip.Bw.shape == (32, 2) and tip.Cw.shape == (2, 32)
    modes = res.summary()["tip_comparison"]
    assert [round(p["mode_hz"], -2) for p in modes["peak_error_db"]] == [1100.0] * 2 + [2000.0] * 2
    assert modes["max_peak_error_db"] <= 3.0
    assert modes["max_error_db"] <= 6.0
    assert modes["excluded"] <= 0.12 * modes["lines"]
    f = tip.freqs_hz
    excluded = tip.H_zw_rel_se[:, [0, 1], [0, 1]].max(axis=1) >= 0.25
    meas = np.abs(tip.H_zw[:, [0, 1], [0, 1]])
    assert np.all(meas[excluded].min(axis=1) < 0.02 * meas.max())  # only deep notches left out
    assert f[0] >= 50.0 and f[-1] <= 2200.0


def test_the_identified_tip_predicts_the_true_rigs_chatter_limit(identified, rig):
    """Chatter prediction from the identified model (sec. 4.2, eq. 4.10-4.14) against the same
    prediction from the rig's true linearization, with an LQGi designed on the identified model:
    the critical cutting stiffness within 15 % (the issue's target; measured 0.45 against 0.45 N/um,
    0.2 %), the chatter frequency at the first bending mode (1104 Hz both), the two axes' coupling
    below 10 % (5.0 % and 3.6 %), and the lobes of eq. 4.13 as printed at 100, 150 and 200 Hz spin
    within 15 % of the true ones (0.79, 1.14, 0.62 against 0.82, 1.16, 0.62 N/um; the 100 Hz lobe chatters at 174 Hz, a
    rigid-body mode, as fig. 4.5 finds at some speeds)."""
    from amb_control.stability_lobes import (critical_stiffness, lobe_frequencies, stability_lobes,
                                             tip_compliance, tip_compliance_of_plant)

    model = load_model(identified["path"])
    K = design_lqgi(model, LQGiDesignParams()).feedback_controller()
    f = lobe_frequencies()
    P = model.plant
    ident = tip_compliance(P.A, P.B, P.C, model.tip_input, model.tip_output, K, f, TS)
    true = tip_compliance_of_plant(Simulator(rig).linearize(0.0), K, f)
    k_id, k_true = critical_stiffness(ident), critical_stiffness(true)
    assert k_id.stiffness_n_per_m == pytest.approx(k_true.stiffness_n_per_m, rel=0.15)
    assert abs(k_id.chatter_hz - 1100.0) < 50.0 and abs(k_true.chatter_hz - 1100.0) < 50.0
    assert ident.coupling < 0.1 and true.coupling < 0.1
    speeds = [100.0, 150.0, 200.0]
    for a, b in zip(stability_lobes(ident, speeds, "stationary"), stability_lobes(true, speeds, "stationary")):
        assert a.stiffness_n_per_m == pytest.approx(b.stiffness_n_per_m, rel=0.15), (a, b)


def test_the_repetitive_addon_lowers_the_chatter_limit_and_the_identified_model_predicts_it(identified, rig,
                                                                                           tmp_path):
    """With the repetitive add-on of ch. 3 in the loop (K_rep of eq. 3.7, designed on the identified
    model and its LQGi, as `make demo` does), the critical stiffness falls below the LQGi's, as
    performance costs robustness (sec. 4.2.2: 0.15 against 0.2 N/um on the real rig; measured here
    0.40 against 0.45 N/um, by 5 % asked), and the identified model still predicts the true rig's
    within 15 % (0.40 against 0.39 N/um, 1.3 %; both chatter at 168 Hz, next to the add-on's
    harmonics, where the LQGi alone chatters at the first bending mode)."""
    from amb_control.addon_analysis import addon_controller_response
    from amb_control.addon_file import load_addon_design
    from amb_control.analysis import controller_from_2dof
    from amb_ident.model_file import SystemMatrices
    from amb_control.addons.plug_in_repetitive import design_addon
    from amb_control.cli.design import design_from_file
    from amb_control.stabilizer import load_controller_checked
    from amb_control.stability_lobes import (critical_stiffness, lobe_frequencies, tip_compliance,
                                             tip_compliance_of_plant)

    controller = tmp_path / "lqgi.npz"
    design_from_file(identified["path"], controller, LQGiDesignParams())
    design_addon("repetitive", str(identified["path"]), str(controller), str(tmp_path / "addon.npz"))
    cf, addon = load_controller_checked(controller), load_addon_design(tmp_path / "addon.npz")
    model, f = load_model(identified["path"]), lobe_frequencies()
    K_lq = controller_from_2dof(SystemMatrices(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts))
    K_rep = addon_controller_response(cf, addon.F, addon.models["repetitive"], f)
    P, truth = model.plant, Simulator(rig).linearize(0.0)
    lqgi = critical_stiffness(tip_compliance(P.A, P.B, P.C, model.tip_input, model.tip_output, K_lq, f, TS))
    ident = critical_stiffness(tip_compliance(P.A, P.B, P.C, model.tip_input, model.tip_output, K_rep, f, TS))
    true = critical_stiffness(tip_compliance_of_plant(truth, K_rep, f))
    assert ident.stiffness_n_per_m < 0.95 * lqgi.stiffness_n_per_m, (ident, lqgi)
    assert ident.stiffness_n_per_m == pytest.approx(true.stiffness_n_per_m, rel=0.15), (ident, true)


# -- the result and the model file ---------------------------------------------------------------------


def test_model_file_carries_the_tip_matrices_the_bound_and_the_provenance(identified):
    res, model = identified["result"], load_model(identified["path"])
    assert model.plant.nstates == 32 and model.Ts == TS
    np.testing.assert_array_equal(model.tip_input, res.tip.Bw)
    np.testing.assert_array_equal(model.tip_output, res.tip.Cw)
    assert model.error_bound is not None and model.error_bound.ninputs == 4
    # W_r covers the error against the frequency-response data at every line (eq. 2.14).
    wr = np.abs(frequency_response(model.error_bound, res.frd_freqs_hz)[:, 0, 0])
    assert np.all(wr >= res.error_frd * (1 - 1e-9))
    meta = model.metadata
    assert meta["hoarx_order"] == 120 and meta["reduced_order"] == 32
    assert meta["samples"] == 151_162 and len(meta["unstable_poles_per_s"]) == 4
    assert meta["provenance"]["test"] == "test_pipeline"
    assert meta["provenance"]["settings"]["reduced_order"] == 32


def test_result_holds_what_the_plots_need(identified, truth):
    res = identified["result"]
    assert res.high_order.nstates == 480 and np.sum(np.isinf(res.hsv)) == 4  # fig. 2.4
    assert res.H_yu.shape == (res.frd_freqs_hz.size, 4, 4) and res.frd_freqs_hz.size > 150
    assert res.error_frd.shape == res.error_frd_high.shape == res.frd_freqs_hz.shape  # fig. 2.7
    # The frequency response (eq. 2.12) itself is within 0.12 of the truth to 1 kHz (measured
    # 0.114): what the error against it (0.16 here) measures is mostly the model.
    sel = res.frd_freqs_hz <= BAND[1]
    assert np.max(multiplicative_error(res.H_yu[sel], truth, res.frd_freqs_hz[sel])) < 0.15
    assert res.max_error() < 0.25
    s = res.summary()
    assert s["reduced_order"] == 32 and s["total_samples"] == 151_162 and s["removed_unstable_poles"] == 0
    stages = [st for st, f in identified["stages"] if f == 0.0]
    assert stages == ["prefilter", "hoarx", "hankel", "reduction", "frd", "error_bound", "tip"]
    # The polynomial evaluation of eq. 2.7 is the realization of eq. 2.8.
    f = res.frd_freqs_hz[:10]
    np.testing.assert_allclose(arx_frequency_response(res.arx, f), frequency_response(res.high_order, f),
                               rtol=1e-8, atol=1e-8 * np.abs(frequency_response(res.high_order, f)).max())


def test_order_and_length_study_points_the_way_of_figs_2_5_to_2_8(identified, truth):
    # Longer data and the full order help; the weighted truncation needs ~32 states (fig. 2.8).
    # Two lengths, one low order and three reduced orders keep this to about ten seconds.
    study = order_and_length_study(identified["records"], reference=truth, lengths=(20_000, 40_000),
                                   orders=(40,), reduced_orders=(20, 28, 32), freqs_hz=_grid())
    assert study.length_error[1] < study.length_error[0]
    assert study.order_error[0] > study.length_error[1]  # 40 lags against 120 on the same data
    assert study.reduced_error[0] > 0.5 > 0.2 > study.reduced_error[2]
    assert set(study.curves) == {("length", 20_000), ("length", 40_000), ("order", 40), ("reduced", 20),
                                 ("reduced", 28), ("reduced", 32)}


# -- the reduction pieces on small known systems -----------------------------------------------------


def test_weighted_truncation_keeps_the_unstable_part_and_stays_stable():
    np.random.seed(4)
    st = control.drss(12, 2, 2, dt=TS)
    A = sla.block_diag(np.asarray(st.A), np.diag([1.02, 1.03]))
    rng = np.random.default_rng(1)
    B = np.vstack([np.asarray(st.B), rng.standard_normal((2, 2))])
    C = np.hstack([np.asarray(st.C), rng.standard_normal((2, 2))])
    sys = control.ss(A, B, C, np.zeros((2, 2)), TS)
    weight = control.ss(control.tf([1.0, -0.5], [1.0, -0.9], TS))
    red, hsv = weighted_balanced_truncation(sys, 6, weight)
    z = np.linalg.eigvals(np.asarray(red.A))
    np.testing.assert_allclose(np.sort(z[np.abs(z) > 1].real), [1.02, 1.03], rtol=1e-10)
    assert np.sum(np.abs(z) < 1) == 4 and np.all(np.diff(hsv) <= 1e-12)
    with pytest.raises(IdentificationError, match="at least 2"):
        weighted_balanced_truncation(sys, 1, weight)


def test_spurious_unstable_poles_are_reflected_with_their_magnitude_response():
    # One physical unstable pole (rate 200 1/s), one nearly cancelled pair that drifted to
    # |z| = 1 + 1e-5 (a growth rate of 0.1 1/s) and a fast unstable pair at 4 kHz.
    def pair(f_hz, r):
        th = 2 * np.pi * f_hz * TS
        return r * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    A = sla.block_diag([[np.exp(200 * TS)]], pair(22.6, 1 + 1e-5), pair(4000.0, 1.01), [[0.5]])
    rng = np.random.default_rng(3)
    B, C = rng.standard_normal((6, 2)), rng.standard_normal((2, 6))
    sys = control.ss(A, B, C, np.zeros((2, 2)), TS)
    out, removed = reflect_spurious_unstable(sys, limit_hz=500.0, min_rate=5.0)
    assert removed.size == 4 and out.nstates == 6
    z = np.linalg.eigvals(np.asarray(out.A))
    assert np.sum(np.abs(z) > 1) == 1 and np.max(np.abs(z)) == pytest.approx(np.exp(200 * TS), rel=1e-12)
    f = np.linspace(5.0, 4900.0, 997)
    # per-mode magnitude is kept on the unit circle; the sum differs only by the modes' phases
    g0, g1 = frequency_response(sys, f), frequency_response(out, f)
    far = np.abs(f - 22.6) > 5.0
    assert np.max(np.abs(np.abs(g1[far]) - np.abs(g0[far])) / np.abs(g0[far]).max()) < 0.05


# -- input checks ----------------------------------------------------------------------------------


def test_settings_validate_with_the_field_and_its_range(tmp_path):
    IdentificationSettings().validate(TS)
    for change, match in ((dict(hoarx_order=0), r"hoarx_order: 0 is outside the accepted range \[1, 1000\]"),
                          (dict(reduced_order=2.5), "reduced_order"),
                          (dict(reduction="optimal"), "reduction: 'optimal' is not one of weighted, plain"),
                          (dict(frequency_band_hz=(10.0, 6000.0)), "frequency_band_hz.*Nyquist"),
                          (dict(error_band_hz=(5.0, 1000.0)), "error_band_hz.*within"),
                          (dict(weight_lowpass_hz=-1.0), r"weight_lowpass_hz: -1.0 is outside the accepted range \(0, inf\) Hz"),
                          (dict(prefilter="yes"), "prefilter: expected true or false, got 'yes'"),
                          (dict(wr_n_real=0, wr_n_resonant=0), "at least one section")):
        with pytest.raises(IdentificationError, match=match):
            dataclasses.replace(IdentificationSettings(), **change).validate(TS)
    with pytest.raises(IdentificationError, match=r"^order: unknown key; accepted keys here: error_band_hz"):
        IdentificationSettings.from_mapping({"order": 60})
    path = tmp_path / "ident.yaml"
    path.write_text("identification:\n  hoarx_order: 60\n  tip_band_hz: [100, 2000]\n")
    s = IdentificationSettings.from_yaml(path)
    assert s.hoarx_order == 60 and s.tip_band_hz == (100.0, 2000.0)
    assert IdentificationSettings.from_mapping(s.to_mapping()) == s
    path.write_text("hoarx_order: 5000\n")
    with pytest.raises(IdentificationError, match=r"ident.yaml:1: hoarx_order: 5000 is outside the accepted range \[1, 1000\]"):
        IdentificationSettings.from_yaml(path)


def test_records_are_checked_before_anything_runs(identified):
    rec = identified["records"][0]
    with pytest.raises(IdentificationError, match=r"record 'noise': u has shape \(10, 4\)"):
        identify([dataclasses.replace(rec, u=rec.u[:10])])
    bad = rec.y.copy()
    bad[5, 1] = np.nan
    with pytest.raises(IdentificationError, match="y contains NaN"):
        identify([dataclasses.replace(rec, y=bad)])
    with pytest.raises(IdentificationError, match="kind = 'chirp'"):
        identify([dataclasses.replace(rec, kind="chirp")])
    with pytest.raises(IdentificationError, match="at least one broadband record"):
        identify([r for r in identified["records"] if r.kind == "multisine"])
    with pytest.raises(IdentificationError, match="exactly one reference channel"):
        identify([rec, dataclasses.replace(identified["records"][1], channels=(0, 1))])
    with pytest.raises(IdentificationError, match="one per reference channel"):
        identify(identified["records"][:3], IdentificationSettings(prefilter=False, hoarx_order=20))
    with pytest.raises(IdentificationError, match="non-empty list"):
        identify([])
    assert issubclass(IdentificationError, AmbIdentError)


def test_simulation_refuses_a_plan_for_another_sample_time(rig, identified):
    plan = ExperimentPlan(experiments=(ExperimentSpec(name="p", signal="prbs", duration_s=0.1),), Ts=2e-4)
    with pytest.raises(IdentificationError, match="plan.Ts"):
        simulate_identification_experiments(rig, object(), plan=plan)


def test_design_lobes_predicts_from_the_identified_model_what_the_rig_gives(identified, tmp_path, capsys):
    """``design lobes`` on the identified model and an LQGi designed on it: K_crit within 15 % of the
    rig's (the issue's bound; measured 0.2 %, as in the test above), the turning cutter's lobes at
    each speed within 15 % of the rig's (at standstill, where both were linearized), chatter
    predicted at the speeds' lobe frequencies, the lobes file and the figure written. A model without
    the tip's matrices is refused with the reason (exit 2)."""
    import json

    from amb_control.cli import design as design_cli
    from amb_control.cli.design import design_from_file

    controller = tmp_path / "lqgi.npz"
    design_from_file(identified["path"], controller, LQGiDesignParams())
    out, plot = tmp_path / "lobes.npz", tmp_path / "lobes.png"
    code = design_cli.main(["lobes", "--model", str(identified["path"]), "--controller", str(controller),
                            "--speeds", "100,150,200", "--out", str(out), "--plot", str(plot), "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["k_crit_n_per_um"] == pytest.approx(result["k_crit_true_n_per_um"], rel=0.15)
    for a, b in zip(result["k_lobe_n_per_um"], result["k_lobe_true_n_per_um"]):
        assert a == pytest.approx(b, rel=0.15)
    assert all(a > b for a, b in zip(result["k_lobe_n_per_um"], result["k_lobe_printed_n_per_um"]))
    assert len(result["chatter_hz"]) == 3 and all(c > 0 for c in result["chatter_hz"])
    assert out.is_file() and plot.stat().st_size > 10_000
    with np.load(out) as f:
        assert f["k_lobe"].shape == (3,) and json.loads(str(f["metadata"]))["kind"] == "stability_lobes"
    from amb_ident.model_file import save_model

    bare = save_model(tmp_path / "bare.npz", load_model(identified["path"]).plant)  # no tip matrices
    code = design_cli.main(["lobes", "--model", str(bare), "--controller", str(controller), "--out",
                            str(tmp_path / "x.npz")])
    assert code == 2 and "it has no tip matrices (B_w, C_w of eq. 2.18)" in capsys.readouterr().err
