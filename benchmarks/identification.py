"""Closed-loop identification of the simulated spindle: HOARX + balanced truncation against N4SID.

Runs the default identification plan (``amb_ident.experiment_plan.default_plan``) offline on the
default rig in closed loop with the commissioning stabilizer (the LQGi designed from
``design reduce-rig``), then the offline pipeline (``amb_ident.pipeline.identify``), and a peer
subspace method from an existing library, N4SID of the PyPI package ``nfoursid`` (PO-MOESP
instruments, Verhaegen and Verdult), on the same closed-loop data: inputs the four currents,
outputs the four sensors, the order of the reduced model, the channels scaled to unit RMS.

``nfoursid`` takes a full SVD of a (block rows x samples) matrix, whose right factor is
samples x samples: 40 000 samples need over 20 GB, so the peer gets the first ``--peer-samples``
samples of the same broadband record (16 000 by default: about 5 GB and half a minute). The
pipeline is scored on the full plan (``hoarx_bt_error``) and, like for like, on that same segment
alone (``hoarx_bt_error_same_samples``). A subspace method on closed-loop data is biased: the
noise is correlated with the input through the feedback; HOARX with the loop's delay is not.

Scores are against the rig's true linearization at standstill (used here only, never in the
pipeline): the largest singular value of the multiplicative error of eq. 2.13 from 10 Hz to
1 kHz. Also printed: the unstable poles, the first bending mode, the error against reduced
order (plain and frequency-weighted truncation, of the identified and of the true model), the
LQGi designed from the identified model file (ISO 14839-3 zone, stability with the true rig at
0-700 Hz) and the tip response against the hammer data. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import control
import numpy as np

try:
    from amb_driver.rig import load_rig
except ImportError:  # run from a checkout without the workspace sourced
    for pkg in ("amb_driver", "amb_ident", "amb_control"):
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src" / pkg))
    from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator  # noqa: E402

BAND_HZ = (10.0, 1000.0)


def log(msg: str) -> None:
    print(f"[identification {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def error_grid() -> np.ndarray:
    """10 Hz-1 kHz: log-spaced, plus a 2 Hz grid from 300 Hz (the bending mode's flank)."""
    return np.unique(np.r_[np.geomspace(*BAND_HZ, 400), np.arange(300.0, BAND_HZ[1], 2.0)])


def max_error(truth, model, freqs) -> float:
    from amb_ident.error_bound import multiplicative_error

    return float(np.max(multiplicative_error(truth, model, freqs)))


def commissioning_stabilizer(workdir: Path, rig_file: str | None):
    """The LQGi the rig is commissioned with (designed from the rig's reduced linearization)."""
    from amb_control.cli.design import reduce_rig
    from amb_control.lqgi import LQGiDesignParams, design_lqgi
    from amb_control.stabilizer import LQGiController
    from amb_ident.model_file import load_model

    path = reduce_rig(workdir / "commissioning_model.npz", rig_file=rig_file)["model_file"]
    design = design_lqgi(load_model(path), LQGiDesignParams())
    return LQGiController.from_design(design), design.feedback_controller()


def n4sid_peer(y: np.ndarray, u: np.ndarray, order: int, block_rows: int, Ts: float):
    """N4SID of ``nfoursid`` as a user would call it; returns the model in SI units."""
    import pandas as pd
    from nfoursid.nfoursid import NFourSID

    sy, su = y.std(axis=0), u.std(axis=0)
    ycols, ucols = [f"y{i}" for i in range(y.shape[1])], [f"u{i}" for i in range(u.shape[1])]
    frame = pd.DataFrame(np.hstack([y / sy, u / su]), columns=ycols + ucols)
    n4 = NFourSID(frame, output_columns=ycols, input_columns=ucols, num_block_rows=block_rows)
    n4.subspace_identification()
    ss, _ = n4.system_identification(rank=order)
    return control.ss(ss.a, ss.b / su[None, :], ss.c * sy[:, None], ss.d * sy[:, None] / su[None, :], Ts)


def unstable_rates(sys) -> np.ndarray:
    z = np.linalg.eigvals(np.asarray(sys.A, float))
    return np.sort(np.log(np.abs(z[np.abs(z) > 1.0])) / float(sys.dt))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rig", default=None)
    parser.add_argument("--peer-samples", type=int, default=16_000,
                        help="samples of the broadband record given to nfoursid (its memory is O(N^2))")
    parser.add_argument("--peer-block-rows", type=int, default=20)
    parser.add_argument("--orders", default="16,20,24,28,32,36,40,44",
                        help="reduced orders of the error-vs-order curve")
    parser.add_argument("--study", action="store_true",
                        help="also run order_and_length_study (figs. 2.5, 2.6; about a minute more)")
    parser.add_argument("--out", default=None, help="directory for the identified model file")
    args = parser.parse_args(argv)

    from amb_control.analysis import (
        analyze_loop,
        current_to_sensor_block,
        parse_speeds,
        stability_over_speeds,
    )
    from amb_control.lqgi import LQGiDesignParams, design_lqgi
    from amb_ident import pipeline
    from amb_ident.experiment_plan import default_plan
    from amb_ident.identification_result import distinct_frequencies
    from amb_ident.offline_experiments import simulate_identification_experiments
    from amb_ident.order_study import order_and_length_study
    from amb_ident.model_file import load_model

    timings: dict[str, float] = {}
    workdir = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="amb-ident-bench-"))
    workdir.mkdir(parents=True, exist_ok=True)
    rig = load_rig(args.rig)
    sim = Simulator(rig)
    truth = current_to_sensor_block(sim.linearize(0.0))
    Ts = float(truth.dt)
    freqs = error_grid()
    true_unstable = unstable_rates(truth)
    true_mode1 = sim.flexible_modes(0.0)[0].freq_hz

    t = time.perf_counter()
    controller, feedback = commissioning_stabilizer(workdir, args.rig)
    timings["commissioning_s"] = time.perf_counter() - t
    plan = default_plan()
    log(f"plan: {len(plan.expanded())} records, {plan.total_duration_s():.2f} s of 10 kHz samples "
        f"({plan.total_samples()} samples incl. settling)")
    t = time.perf_counter()
    records = simulate_identification_experiments(rig, controller, seed=args.seed, plan=plan,
                                                           feedback=feedback)
    timings["experiments_s"] = time.perf_counter() - t
    for r in records:
        log(f"  {r.name:14s} {r.n_samples:6d} samples, max |y| {np.max(np.abs(r.y)) * 1e6:6.1f} um, "
            f"max |u| {np.max(np.abs(r.u)):.2f} A")
    log(f"experiments simulated in {timings['experiments_s']:.1f} s")

    t = time.perf_counter()
    result = pipeline.identify(records, progress=lambda stage, f: log(f"  {stage} {f:.0%}") if f == 0 else None)
    timings["identify_s"] = time.perf_counter() - t
    settings = result.settings
    model_file = result.save(workdir / "identified_model.npz",
                             provenance={"benchmark": "benchmarks/identification.py", "seed": args.seed})
    hoarx_error = max_error(truth, result.reduced, freqs)
    high_error = max_error(truth, result.high_order, freqs)
    un = np.sort(result.unstable_poles.real)
    pole_err = [float(v) for v in 100 * (un / true_unstable - 1)] if un.size == true_unstable.size else []
    modes = distinct_frequencies(result.bending_modes_hz())
    mode1_err = 100 * (modes[0] / true_mode1 - 1) if modes else float("nan")
    log(f"identify: {timings['identify_s']:.1f} s; prefilter modes "
        f"{[] if result.prefilter is None else np.round(result.prefilter.frequencies_hz, 2).tolist()} Hz")
    log(f"HOARX({settings.hoarx_order}) + {settings.reduction} BT({result.reduced.nstates}): error "
        f"{hoarx_error:.3f} (high-order model {high_error:.3f}) over {BAND_HZ[0]:g} Hz-{BAND_HZ[1]:g} Hz")
    log(f"unstable poles {np.round(un, 1).tolist()} 1/s vs true {np.round(true_unstable, 1).tolist()} "
        f"(errors {np.round(pole_err, 2).tolist()} %)")
    log(f"first bending mode {modes[0] if modes else float('nan'):.2f} Hz vs true {true_mode1:.2f} Hz "
        f"({mode1_err:+.3f} %)")

    # error against reduced order
    t = time.perf_counter()
    orders = [int(o) for o in args.orders.split(",")]
    curve = {"identified_weighted": {}, "identified_plain": {}, "truth_weighted": {}, "truth_plain": {}}
    for o in orders:
        for name, sys_, red in (("identified", result.high_order, None), ("truth", truth, None)):
            for how in ("weighted", "plain"):
                try:
                    red, _ = pipeline.reduce_model(sys_, dataclasses.replace(settings, reduction=how), o)
                    curve[f"{name}_{how}"][str(o)] = round(max_error(truth, red, freqs), 4)
                except Exception as exc:  # noqa: BLE001 - an order above the truth's minimal order, etc.
                    curve[f"{name}_{how}"][str(o)] = None
                    log(f"  order {o} {name} {how}: {exc}")
    timings["order_curve_s"] = time.perf_counter() - t
    log("error vs reduced order (10 Hz-1 kHz, against the truth):")
    log("  order " + " ".join(f"{o:>6d}" for o in orders))
    for key, vals in curve.items():
        log(f"  {key:20s}" + " ".join(f"{vals[str(o)]:6.3f}" if vals[str(o)] is not None else "     -"
                                      for o in orders))

    # LQGi from the identified model file
    t = time.perf_counter()
    model = load_model(model_file)
    design = design_lqgi(model, LQGiDesignParams())
    K = design.feedback_controller()
    nominal = analyze_loop(model.plant, K, model.error_bound).summary()
    on_truth = analyze_loop(truth, K).summary()
    speeds = parse_speeds("0:700:50")
    stability = stability_over_speeds(K, sim.linearize, speeds)
    timings["lqgi_s"] = time.perf_counter() - t
    log(f"LQGi from the identified model: bandwidth {nominal['bandwidth_hz']:.0f} Hz, sensitivity peak "
        f"{nominal['sensitivity_peak']:.2f} (zone {nominal['iso_14839_zone']}; with the true plant "
        f"{on_truth['sensitivity_peak']:.2f}, zone {on_truth['iso_14839_zone']}), robust peak "
        f"{nominal['robust_peak']:.2f}; stable with the true rig at {sum(s.stable for s in stability)} of "
        f"{len(stability)} speeds 0-700 Hz (largest spectral radius "
        f"{max(s.spectral_radius for s in stability):.5f})")
    tip = result.tip.comparison(modes[:2])
    log(f"tip (closed loop, same stabilizer): peaks {[round(p['error_db'], 2) for p in tip['peak_error_db']]} dB, "
        f"elsewhere max {tip['max_error_db']:.2f} dB over {tip['lines'] - tip['excluded']} of {tip['lines']} "
        f"lines ({tip['excluded']} at the anti-resonances {np.round(tip['excluded_hz'], 0).tolist()} Hz, "
        f"where the hammer data are noise)")

    # the peer on the same data
    broadband = next(r for r in records if r.kind in ("noise", "prbs"))
    n_peer = min(args.peer_samples, broadband.n_samples)
    t = time.perf_counter()
    peer = n4sid_peer(broadband.y[:n_peer], broadband.u[:n_peer], result.reduced.nstates,
                      args.peer_block_rows, Ts)
    timings["peer_s"] = time.perf_counter() - t
    peer_error = max_error(truth, peer, freqs)
    peer_unstable = unstable_rates(peer)
    t = time.perf_counter()
    seg = [dataclasses.replace(broadband, y=broadband.y[:n_peer], u=broadband.u[:n_peer], x=broadband.x[:n_peer],
                               r=None, tip=None, tip_force=None)]
    _, _, seg_high, _ = pipeline.fit_high_order(seg, settings)
    seg_red, _ = pipeline.reduce_model(seg_high, settings)
    same_error = max_error(truth, seg_red, freqs)
    timings["hoarx_same_samples_s"] = time.perf_counter() - t
    version = importlib.metadata.version("nfoursid")
    log(f"nfoursid {version} N4SID (order {result.reduced.nstates}, {args.peer_block_rows} block rows, "
        f"{n_peer} samples): error {peer_error:.3f}, unstable poles {np.round(peer_unstable, 1).tolist()} 1/s, "
        f"{timings['peer_s']:.1f} s; HOARX+BT on the same {n_peer} samples: {same_error:.3f}")

    study = None
    if args.study:
        t = time.perf_counter()
        st = order_and_length_study(records, settings, reference=truth, freqs_hz=freqs)
        timings["study_s"] = time.perf_counter() - t
        study = st.to_mapping()
        log(f"study (against the truth): {json.dumps(study)}")

    out = {
        "hoarx_bt_error": round(hoarx_error, 4),
        "hoarx_bt_error_same_samples": round(same_error, 4),
        "high_order_error": round(high_error, 4),
        "peer_error": round(peer_error, 4),
        "peer": {"name": "nfoursid.NFourSID (N4SID, PO-MOESP)", "version": version},
        "band_hz": list(BAND_HZ),
        "orders": {"hoarx": settings.hoarx_order, "reduced": int(result.reduced.nstates),
                   "peer": int(peer.nstates), "peer_block_rows": args.peer_block_rows},
        "samples": {"total": int(sum(r.n_samples for r in records)), "arx": int(broadband.n_samples),
                    "peer": int(n_peer), "plan_s": round(plan.total_duration_s(), 3)},
        "unstable_poles_per_s": [round(float(v), 2) for v in un],
        "true_unstable_poles_per_s": [round(float(v), 2) for v in true_unstable],
        "unstable_pole_error_pct": [round(v, 3) for v in pole_err],
        "first_bending_mode_hz": round(modes[0], 3) if modes else None,
        "first_bending_mode_error_pct": round(mode1_err, 4) if math.isfinite(mode1_err) else None,
        "error_vs_reduced_order": curve,
        "lqgi": {"zone": nominal["iso_14839_zone"], "sensitivity_peak": round(nominal["sensitivity_peak"], 3),
                 "sensitivity_peak_true_plant": round(on_truth["sensitivity_peak"], 3),
                 "robust_peak": round(nominal["robust_peak"], 3),
                 "stable_speeds": sum(s.stable for s in stability), "speeds": len(stability)},
        "tip": {"max_peak_error_db": round(tip["max_peak_error_db"], 3), "max_error_db": round(tip["max_error_db"], 3),
                "excluded_lines": tip["excluded"], "lines": tip["lines"]},
        "study": study,
        "model_file": str(model_file),
        "timings_s": {k: round(v, 2) for k, v in timings.items()},
    }
    print(json.dumps(out))
    return 0 if hoarx_error < peer_error else 1


if __name__ == "__main__":
    raise SystemExit(main())
