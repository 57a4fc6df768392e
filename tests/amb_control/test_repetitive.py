"""Ch. 3 designs: the small-gain conditions (eq. 3.2, 3.11), robustness against W_r (eq. 3.8), the
closed loop on the true rig, the runtime add-on against its transfer function, and sec. 3.4's
comparisons in the offline loop (which the graph reproduces bit for bit, test_addon_graph.py)."""

import math

import control
import numpy as np
import pytest

from amb_control.addon_runtime import RepetitiveAddon
from amb_control.addons.peak import peak_internal_model
from amb_control.addons.repetitive import classical_internal_model
from amb_control.inversion import InversionSettings, hinf_norm
from amb_control.addon_file import AddonFileError, load_addon_design, save_addon_design
from amb_control.allpass import design_peak_filter, design_phase_compensator
from amb_driver.closed_loop import simulate_closed_loop
from amb_control.errors import DesignError, DesignParamsError
from amb_control.stabilizer import LQGiController
from amb_control.orbits import OrbitReference, OrbitSettings
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator

FS = 1e4


def test_hinf_norm_through_the_cayley_image_is_ab13dds_norm_on_the_unit_circle():
    """The norm every small-gain condition of ch. 3 rests on (eq. 3.2, 3.5, 3.11), computed on the
    bilinear image, against AB13DD on the discrete system itself: random stable MIMO systems, the
    housing mode's lightly damped pair (|z| = 0.9996) with a 1.1 kHz bending mode, a pole next to
    z = -1 (left on the unit circle: the image would be ill-conditioned) and a static gain. The two
    agree to AB13DD's tolerance; 1e-6 relative leaves room for the rounding of either."""
    rng = np.random.default_rng(7)
    Ts = 1.0 / FS
    systems = []
    for n, p, m in ((6, 2, 2), (20, 4, 4), (40, 3, 5)):
        A = rng.standard_normal((n, n))
        A *= 0.97 / np.max(np.abs(np.linalg.eigvals(A)))  # spectral radius 0.97
        systems.append(control.ss(A, rng.standard_normal((n, m)), rng.standard_normal((p, n)),
                                  rng.standard_normal((p, m)), Ts))
    poles = [0.9996 * np.exp(1j * 2 * np.pi * 5.0 * Ts), 0.999 * np.exp(1j * 2 * np.pi * 1100.0 * Ts)]
    den = np.real(np.poly([*poles, *np.conj(poles)]))
    systems.append(control.ss(control.tf([0.01, -0.005, 0.002], den, Ts)))
    systems.append(control.ss([[-0.9999995]], [[1.0]], [[1e-3]], [[0.1]], Ts))
    systems.append(control.ss([], [], [], rng.standard_normal((3, 2)), Ts))
    for sys in systems:
        expected = control.linfnorm(sys, tol=1e-10)[0] if sys.nstates else np.linalg.norm(sys.D, 2)
        assert hinf_norm(sys) == pytest.approx(expected, rel=1e-6), sys
    assert hinf_norm(control.ss([[1.01]], [[1.0]], [[1.0]], [[0.0]], Ts)) == math.inf


def test_peak_filter_is_one_at_the_peaks_and_small_between():
    """Eq. 3.10-3.12: |L| = 1 with zero phase at each peak (to 1e-9: the phase conditions are met to
    1e-6 rad or better), small (< 0.2) between the 100 Hz harmonics and far above."""
    L = design_peak_filter([100.0, 200.0, 300.0, 400.0], 20.0, FS)
    at = L.response([100.0, 200.0, 300.0, 400.0])
    assert np.allclose(at, 1.0, atol=1e-6)
    assert np.all(np.abs(L.response([150.0, 250.0, 350.0, 2000.0])) < 0.2)  # 20 Hz wide peaks
    assert np.all(L.radius < 1.0)


def test_phase_compensator_supplies_the_phase_of_the_preview():
    """Eq. 3.14: AP = e^{j d w} at the targets (to 1e-6), |AP| = 1 everywhere, stable."""
    targets = [60.0, 180.0, 200.0, 300.0, 400.0]
    ap = design_phase_compensator(targets, 11, FS)
    w = 2 * math.pi * np.array(targets) / FS
    assert np.allclose(ap.response(targets), np.exp(1j * 11 * w), atol=1e-6)
    assert np.allclose(np.abs(ap.response(np.linspace(1, 4999, 200))), 1.0, atol=1e-12)
    assert np.all(ap.radius < 1.0)


def test_bad_internal_models_are_refused():
    with pytest.raises(DesignError, match="harmonics of the base frequency 100 Hz"):
        peak_internal_model(100, 10, [60.0, 200.0], 10.0, 1 / FS)
    with pytest.raises(DesignError, match="must exceed the preview"):
        classical_internal_model(12, 10, 5, 1 / FS)
    with pytest.raises(DesignParamsError, match=r"^alpha: -1.0 is outside the accepted range \[1e-09, 1000\]"):
        InversionSettings(alpha=-1.0)
    with pytest.raises(DesignParamsError, match="^gain: unknown key; accepted keys here: alpha, gamma_tolerance"):
        InversionSettings.from_mapping({"gain": 1})
    with pytest.raises(DesignParamsError, match="^max_preview: 8 is below preview = 10"):
        InversionSettings(max_preview=8)
    with pytest.raises(DesignParamsError, match=r"^q_order: expected an integer in \[0, 50\], got 2.5"):
        InversionSettings.from_mapping({"q_order": 2.5})


def test_every_design_meets_its_condition_and_is_stable_on_the_rig(addon_file):
    """Norm below 1 with the design model (eq. 3.2/3.11), robust against W_r (eq. 3.8: peak < 1),
    and the closed loop with the true rig stable at 0, 200 and 400 Hz (spectral radius < 1)."""
    for kind, fig in addon_file["figures"].items():
        assert fig["stability_norm"] < 1.0, kind
        assert fig["robust_peak"] < 1.0, kind
        assert fig["rig_stable"], (kind, fig["rig"])
    # the design file recomputes the condition on load and keeps all three models
    design = load_addon_design(addon_file["path"])
    assert sorted(design.models) == ["peak", "phase_comp", "repetitive"]
    assert all(v < 1.0 for v in design.stability_norms().values())


def test_a_design_file_that_fails_its_condition_is_refused(addon_file, tmp_path):
    design = load_addon_design(addon_file["path"])
    F = design.F
    bad = type(design)(control.ss(F.A, F.B, 3.0 * np.asarray(F.C), 3.0 * np.asarray(F.D), F.dt),
                       design.G, design.models, design.metadata)
    path = save_addon_design(tmp_path / "bad.npz", bad)  # the norm is computed from the arrays
    with pytest.raises(AddonFileError, match="small-gain condition"):
        load_addon_design(path)
    # arrays changed after writing (the metadata still says the old, good norms): refused too
    from amb_ident.model_file import read_npz, write_npz
    arrays, meta = read_npz(addon_file["path"], AddonFileError)
    arrays["F_C"] = 3.0 * arrays["F_C"]
    edited = write_npz(tmp_path / "edited.npz", arrays, meta)
    with pytest.raises(AddonFileError, match="checksum"):
        load_addon_design(edited)
    # recomputing from the arrays agrees with what the file records (to 1e-9: the same computation)
    good = load_addon_design(addon_file["path"])
    again = load_addon_design(addon_file["path"], recompute=True)
    for kind, norm in good.stability_norms().items():
        assert again.stability_norms()[kind] == pytest.approx(norm, abs=1e-9)
    (tmp_path / "corrupt.npz").write_bytes(b"not an npz")
    with pytest.raises(AddonFileError, match="not a readable"):
        load_addon_design(tmp_path / "corrupt.npz")


def test_runtime_addon_is_its_transfer_function(addon_file):
    """RepetitiveAddon's c_{k+1} equals z F D applied to e (one sample ahead): the runtime loop is the
    internal model of eq. 3.4/3.9/3.17 analysed above. Tolerance 1e-9 relative: rounding only."""
    design = load_addon_design(addon_file["path"], check_stability=False)
    rng = np.random.default_rng(1)
    e = rng.standard_normal((600, 4)) * 1e-6
    for kind, model in design.models.items():
        addon = RepetitiveAddon(design.F, model)
        c = np.array([addon.step(np.zeros(4), e[k]) for k in range(len(e))])  # c[k] is for k+1
        FD = control.series(model.state_space(), design.F)
        ref = control.forced_response(FD, U=e.T).outputs.T
        scale = np.max(np.abs(ref))
        assert np.max(np.abs(c[:-1] - ref[1:])) < 1e-9 * scale, kind
        assert np.allclose(ref[0], 0.0)  # strictly causal: nothing for the sample it sees


def _offline(cf_path, design, mode, spin, orbit, settle=10_000, n=5_000):
    sim = Simulator(load_rig(), seed=0)
    sim.set_spin(spin, math.inf)
    addon = RepetitiveAddon(design.F, design.models[mode]) if mode else None
    src = OrbitReference(OrbitSettings(**orbit)) if orbit else None
    run = simulate_closed_loop(sim, LQGiController.from_file(cf_path), settle + n, addon=addon,
                               reference_source=src)
    assert not run.touchdown
    return run, run.rms_um(settle)


def _circle(f, spin, **kw):
    return {"shape": "circle", "frequency_hz": f, "amplitude_m": 7.5e-6, "motion": "rotational",
            "sync": "encoder" if spin else "time", **kw}


def test_peak_beats_repetitive_and_phase_compensation_beats_peak_at_400_hz(addon_file):
    """Secs. 3.4.2-3.4.3 spinning at 400 Hz and tracking a 400 Hz circle (hum on, as on the rig):
    worst-axis RMS peak < classical repetitive, phase compensation < peak (the dissertation: 1.2,
    0.85, 0.73 um). Strict inequalities: the margins here are 0.1 um or more."""
    design = load_addon_design(addon_file["path"], check_stability=False)
    worst = {m: _offline(addon_file["controller"], design, m, 400.0, _circle(400.0, 400.0))[1].max()
             for m in ("repetitive", "peak", "phase_comp")}
    assert worst["peak"] < worst["repetitive"], worst
    assert worst["phase_comp"] < worst["peak"], worst


def test_rotational_circle_needs_less_effort_than_translational(addon_file):
    """Sec. 3.4.4 / fig. 3.21: regulating the rear while the front tracks takes less current."""
    design = load_addon_design(addon_file["path"], check_stability=False)
    effort = {}
    for motion in ("translational", "rotational"):
        run, rms = _offline(addon_file["controller"], design, "peak", 0.0, _circle(200.0, 0.0, motion=motion))
        assert rms.max() < 1.5, (motion, rms)  # it tracks
        effort[motion] = np.sqrt(np.sum(np.mean(run.currents[10_000:] ** 2, axis=0)))
    assert effort["rotational"] < effort["translational"], effort
