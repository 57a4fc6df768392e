"""Time one ``LQGiController.step()`` (issue 4: at most 15 us median) and one repetitive add-on
``RepetitiveAddon.step()`` (issue 6: at most 20 us), and the full repetitive design (issue 6: within
60 s).

The controller is the default LQGi designed from the rig's linearization at 0 Hz reduced to 20
states (the same path as ``design reduce-rig`` + ``design lqgi``, without fitting W_r, which does
not change the controller), or a controller file given with ``--controller``. It runs in closed
loop with the rig's full-order linear model at 0 Hz plus sensor noise, so the inputs are what the
node sees; only the ``step()`` call is timed. The add-on is the classical repetitive add-on of
``design repetitive`` (inversion filter by gamma iteration, 100 Hz internal model) designed for the
same controller, or the one in ``--addon FILE``; its design is timed from the controller to the
runtime object. Beside them, the fault monitor's per-sample work (issue 7: it must keep up with
the 10 kHz loop): one ``ResidualDetector.step()`` (low-gain observer, S filter, revolution
comparison) for the same controller, and one AFC step (ch. 5, issue 25: no slower than the
repetitive add-on's) with two frequencies (1x and 2x) on u, at a steady 200 Hz spin and during a
run-up (the spin changes every sample, so T is interpolated at every step), and one adaptive
internal model step (ch. 6, issue 26: at most 40 us) with two frequencies, estimator included (the
observer, two lattice notches and the coefficient update of both notches every sample), on the
band-limited F of eq. 6.5 designed for the same controller (look-ahead 10) and the observer on the
controller's model; and the ch. 7 add-ons (issue 27: the lattice's update, 4 channels of order 3,
at most 30 us; the whole RHAC or decoupling step at most 60 us): one ``MultichannelLattice.update``
and one step of each runtime with its defaults (RHAC h = 30, the robust decoupling inverse). The
last line printed
is one JSON object with ``lqgi_step_us_median``, ``repetitive_step_us_median``,
``afc_step_us_median``, ``afc_ramp_step_us_median``, ``afc_to_repetitive_ratio``,
``repetitive_design_s``, ``residual_step_us_median``, ``adaptive_im_step_us_median``,
``lattice_step_us_median``, ``rhac_step_us_median`` and ``decoupling_step_us_median``; with a designed add-on also ``hinf_s`` against ``hinf_discrete_ab13dd_s``:
the H-infinity norm of eq. 3.2 for the designed F as the design computes it (AB13DD on the
bilinear image) and, side by side, AB13DD on the discrete system (with both norms).

Usage: ``python benchmarks/controller_step.py [--controller FILE] [--addon FILE] [--samples N]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def _default_controller():
    from amb_control.analysis import current_to_sensor_block, rig_truth
    from amb_control.lqgi import design_lqgi
    from amb_control.stabilizer import LQGiController
    from amb_ident.reduction import balanced_truncation

    full = current_to_sensor_block(rig_truth()(0.0))
    reduced = balanced_truncation(full, 20)
    cf = design_lqgi(reduced).to_controller_file()
    return LQGiController(cf), full, cf


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", help="controller design file (.npz); default: design one")
    ap.add_argument("--addon", help="add-on design file (.npz) for the controller; default: design one")
    ap.add_argument("--samples", type=int, default=50_000, help="timed steps (default 50000)")
    args = ap.parse_args(argv)

    from amb_control.analysis import current_to_sensor_block, rig_truth
    from amb_control.stabilizer import LQGiController

    from amb_control.controller_file import load_controller

    if args.controller:
        ctrl = LQGiController.from_file(args.controller)
        plant = current_to_sensor_block(rig_truth()(0.0))
        cf = load_controller(args.controller)
    else:
        ctrl, plant, cf = _default_controller()

    from amb_control.addon_analysis import lqgi_closed_loop
    from amb_control.addon_runtime import RepetitiveAddon
    from amb_control.addons.repetitive import classical_internal_model
    from amb_control.inversion import design_inversion, hinf_norm, stability_system

    t_design = time.perf_counter()
    if args.addon:
        from amb_control.addon_file import load_addon_design
        design = load_addon_design(args.addon, check_stability=False)
        addon = RepetitiveAddon(design.F, design.models["repetitive"])
        design_s = float("nan")
        hinf = {}
    else:
        G = lqgi_closed_loop(cf)
        inversion = design_inversion(G)
        model = classical_internal_model(100, inversion.preview, inversion.settings.q_order, cf.Ts)
        addon = RepetitiveAddon(inversion.F, model)
        design_s = time.perf_counter() - t_design
        # The norm the design rests on (eq. 3.2), as hinf_norm computes it (AB13DD on the bilinear
        # image) and, the peer, AB13DD on the discrete system itself: timed side by side.
        import control

        system = stability_system(G, inversion.F, model.preview, model.weight())
        t0 = time.perf_counter()
        norm = hinf_norm(system)
        t1 = time.perf_counter()
        peer_norm = float(control.linfnorm(system, tol=1e-8)[0])
        t2 = time.perf_counter()
        hinf = {"hinf_states": int(system.nstates), "hinf_norm": norm, "hinf_norm_discrete_ab13dd": peer_norm,
                "hinf_s": t1 - t0, "hinf_discrete_ab13dd_s": t2 - t1, "hinf_speedup": (t2 - t1) / (t1 - t0)}

    from amb_control.fault_detection import ResidualDesign, ResidualDetector, ResidualSettings

    detector = ResidualDetector(ResidualDesign.from_controller_file(cf), ResidualSettings(), cf.Ts)

    from amb_control.afc import AdaptiveFeedforward, AfcSettings, CorrectionLoop, TransferGrid
    from amb_driver.closed_loop import LoopSample

    grid = TransferGrid.of_loop(CorrectionLoop.of_controller(cf), "u", 1.0, 1300.0)
    afc_settings = AfcSettings("u", (1, 2), 50.0, "mimo", (30.0, 520.0))
    afc_steady = AdaptiveFeedforward(grid, afc_settings, cf.Ts)
    afc_ramp = AdaptiveFeedforward(grid, afc_settings, cf.Ts)
    c_afc = np.zeros(cf.Cc.shape[0])
    afc_times = np.empty(args.samples)

    import control

    from amb_control.adaptive_im import AdaptiveImSettings, AdaptiveInternalModel, BandInversionSettings, band_weights
    from amb_control.addons.adaptive_im import PROCESS_NOISE
    from amb_control.frequency_estimation import DisturbanceObserver
    from amb_control.inversion import hinf_model_matching, model_matching_plant

    G_cl = lqgi_closed_loop(cf)
    W, Wu = band_weights(BandInversionSettings(), cf.Ts)
    F_band, _ = hinf_model_matching(model_matching_plant(G_cl, 10, Wu, W, BandInversionSettings().floor),
                                    G_cl.noutputs, 0.05)
    model_plant = current_to_sensor_block(control.ss(cf.plant.A, cf.plant.B, cf.plant.C, cf.plant.D, cf.Ts))
    observer = DisturbanceObserver.design(model_plant.A, model_plant.B, model_plant.C, PROCESS_NOISE)
    im = AdaptiveInternalModel(F_band, 10, observer, AdaptiveImSettings(frequencies=2, initial_hz=(150.0, 80.0),
                                                                          encoder_harmonics=(1, 0)), cf.Ts)
    c_im = np.zeros(cf.Cc.shape[0])
    im_times = np.empty(args.samples)

    from amb_control.addons.decoupling import PRESETS
    from amb_control.addons.rhac import DEFAULTS as RHAC_DEFAULTS
    from amb_control.decoupling import DecouplingAddon, design_inverse
    from amb_control.lattice_rls import MultichannelLattice
    from amb_control.rhac import RecedingHorizonAddon, rhac_gains
    from amb_ident.model_file import SystemMatrices
    from amb_control.addons.adaptive_prediction import DEFAULT_LATTICE

    G_m = SystemMatrices.of(G_cl)
    rhac = RecedingHorizonAddon(G_m, rhac_gains(G_m.A, G_m.B, G_m.C, RHAC_DEFAULTS), DEFAULT_LATTICE)
    F_dec, _ = design_inverse(G_cl, PRESETS["robust"])
    decoupling = DecouplingAddon(G_m, F_dec, PRESETS["robust"].delay, DEFAULT_LATTICE)
    lattice = MultichannelLattice(DEFAULT_LATTICE)
    y_before = np.zeros(cf.Cc.shape[0])
    c_rhac, c_dec = np.zeros(cf.Cc.shape[0]), np.zeros(cf.Cc.shape[0])
    lattice_times, rhac_times, dec_times = (np.empty(args.samples) for _ in range(3))
    afc_ramp_times = np.empty(args.samples)
    A, B, C = (np.asarray(m, float) for m in (plant.A, plant.B, plant.C))
    x = np.zeros(A.shape[0])
    rng = np.random.default_rng(0)
    noise = 0.05e-6 * rng.standard_normal((args.samples + 1000, C.shape[0]))
    r = np.zeros(C.shape[0])
    u = np.zeros(B.shape[1])
    times = np.empty(args.samples)
    addon_times = np.empty(args.samples)
    residual_times = np.empty(args.samples)
    c = np.zeros(C.shape[0])
    clock = time.perf_counter_ns
    for k in range(args.samples + 1000):
        y = C @ x + noise[k]
        t0 = clock()
        ctrl.step(y, r + c, u)
        t1 = clock()
        addon.step(y, r, out=c)
        t2 = clock()
        detector.step(y, u, 200.0)
        t3 = clock()
        angle = (2 * np.pi * 200.0 * k * cf.Ts) % (2 * np.pi)
        steady = LoopSample(k, angle, 200.0, u)
        ramping = LoopSample(k, angle, 100.0 + 1e-3 * k, u)  # 10 Hz/s: a new spin every sample
        t4 = clock()
        afc_steady.step(y, r, out=c_afc, sample=steady)
        t5 = clock()
        afc_ramp.step(y, r, out=c_afc, sample=ramping)
        t6 = clock()
        im.step(y, r, out=c_im, sample=steady)
        t7 = clock()
        lattice.update(y_before, y)
        t8 = clock()
        rhac.step(y, r, out=c_rhac)
        t9 = clock()
        decoupling.step(y, r, out=c_dec)
        t10 = clock()
        y_before = y
        x = A @ x + B @ u
        if k >= 1000:  # warm-up excluded
            times[k - 1000] = t1 - t0
            addon_times[k - 1000] = t2 - t1
            residual_times[k - 1000] = t3 - t2
            afc_times[k - 1000] = t5 - t4
            afc_ramp_times[k - 1000] = t6 - t5
            im_times[k - 1000] = t7 - t6
            lattice_times[k - 1000] = t8 - t7
            rhac_times[k - 1000] = t9 - t8
            dec_times[k - 1000] = t10 - t9
    us = times / 1e3
    addon_us = addon_times / 1e3
    result = {
        "lqgi_step_us_median": float(np.median(us)),
        "lqgi_step_us_p90": float(np.percentile(us, 90)),
        "lqgi_step_us_p99": float(np.percentile(us, 99)),
        "controller_states": ctrl.n_states,
        "repetitive_step_us_median": float(np.median(addon_us)),
        "repetitive_step_us_p99": float(np.percentile(addon_us, 99)),
        "repetitive_design_s": design_s,
        "inversion_states": int(addon._nF),
        "residual_step_us_median": float(np.median(residual_times / 1e3)),
        "afc_step_us_median": float(np.median(afc_times / 1e3)),
        "afc_ramp_step_us_median": float(np.median(afc_ramp_times / 1e3)),
        "afc_to_repetitive_ratio": float(np.median(afc_times) / np.median(addon_times)),
        "adaptive_im_step_us_median": float(np.median(im_times / 1e3)),
        "adaptive_im_step_us_p99": float(np.percentile(im_times / 1e3, 99)),
        "lattice_step_us_median": float(np.median(lattice_times / 1e3)),
        "rhac_step_us_median": float(np.median(rhac_times / 1e3)),
        "decoupling_step_us_median": float(np.median(dec_times / 1e3)),
        "residual_states": int(detector.design.plant.nstates + detector.design.S.nstates),
        "samples": int(args.samples),
        "saturated_samples": int(ctrl.saturated_samples),
        "max_abs_position_um": float(np.max(np.abs(C @ x)) * 1e6),
        **hinf,
    }
    print(f"LQGi step: median {result['lqgi_step_us_median']:.2f} us, "
          f"p99 {result['lqgi_step_us_p99']:.2f} us ({ctrl.n_states} states)", file=sys.stderr)
    print(f"repetitive add-on step: median {result['repetitive_step_us_median']:.2f} us, p99 "
          f"{result['repetitive_step_us_p99']:.2f} us (F: {addon._nF} states); design "
          f"{design_s:.1f} s", file=sys.stderr)
    print(f"AFC step (1x and 2x on u): median {result['afc_step_us_median']:.2f} us at a steady spin, "
          f"{result['afc_ramp_step_us_median']:.2f} us on a run-up; {result['afc_to_repetitive_ratio']:.2f} "
          "times the repetitive step", file=sys.stderr)
    print(f"adaptive internal model step (two frequencies, estimator included): median "
          f"{result['adaptive_im_step_us_median']:.2f} us, p99 {result['adaptive_im_step_us_p99']:.2f} us",
          file=sys.stderr)
    print(f"ch. 7: lattice update (4 channels, order 3) median {result['lattice_step_us_median']:.1f} us, "
          f"RHAC step {result['rhac_step_us_median']:.1f} us, decoupling step "
          f"{result['decoupling_step_us_median']:.1f} us (estimate, lattice update and filter, correction)")
    print(f"fault monitor residual step: median {result['residual_step_us_median']:.2f} us "
          f"({result['residual_states']} states)", file=sys.stderr)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
