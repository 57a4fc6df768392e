"""The lattice frequency estimator (eq. 6.12-6.14) against its peer, a short-time FFT peak tracker
with parabolic interpolation, on the same signals (issue 26: the lattice converges at least as fast
at equal steady-state error, or the README says where not and why).

The signal: one line on four channels with different amplitudes (1, 0.8, 0.6, 0.5) in white noise
of 0.3 per channel, stepping from 200 Hz to 230 Hz at 1 s, 3 s at 10 kHz; every estimator starts
at 150 Hz. Per estimator setting: the steady-state bias and standard deviation over 0.5-1.0 s, and
the settling time after the step (from the step to the last sample outside 230 +- 1 Hz). The
lattice runs at three forgetting factors lambda, the FFT at three windows (hop 100 samples). Then
``pairs``: for each lattice setting, the FFT window whose steady-state spread is nearest, and the
two settling times.

With ``--centering``, also the add-on on the simulated rig (offline, the same runtime the add-on
node runs): geometric centering at a steady 250 Hz, 1 s after 0.3 s of the LQGi alone, RMS per
axis over the last 0.5 s for the LQGi alone, the encoder-updated and the estimated internal model,
and the estimate's bias and spread; the add-on pair's LQGi (``results/``) and ``design
adaptive_im``'s defaults, made on first use.

The last line printed is one JSON object: ``lattice`` and ``fft`` (lists of settings with
``bias_hz``, ``std_hz``, ``settle_s``), ``pairs`` and, with ``--centering``, ``centering``.

Usage: ``python benchmarks/frequency_estimators.py [--seed N] [--centering]``
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

FS = 10_000.0


def _signal(seed: int) -> tuple[np.ndarray, float]:
    rng = np.random.default_rng(seed)
    n = int(3 * FS)
    t = np.arange(n) / FS
    f = np.where(t < 1.0, 200.0, 230.0)
    phase = np.cumsum(2 * math.pi * f / FS)
    u = np.sin(phase)[:, None] * np.array([1.0, 0.8, 0.6, 0.5]) + 0.3 * rng.standard_normal((n, 4))
    return u, 1.0


def _figures(estimates: np.ndarray, step_s: float) -> dict:
    steady = estimates[int(0.5 * FS):int(1.0 * FS)]
    after = estimates[int(step_s * FS):]
    outside = np.nonzero(np.abs(after - 230.0) > 1.0)[0]
    return {"bias_hz": float(steady.mean() - 200.0), "std_hz": float(steady.std()),
            "settle_s": float((outside[-1] + 1) / FS) if len(outside) else 0.0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--centering", action="store_true", help="also the add-on on the simulated rig at 250 Hz")
    args = ap.parse_args(argv)

    from amb_control.frequency_estimation import CascadedNotches, EstimatorSettings, FftPeakTracker

    u, step_s = _signal(args.seed)
    lattice = []
    for lam in (0.999, 0.9995, 0.9998):
        est = CascadedNotches(EstimatorSettings(forgetting=lam), FS, 4, 1, (150.0,))
        f = np.array([est.step(row)[0] for row in u])
        lattice.append({"forgetting": lam, **_figures(f, step_s)})
        print(f"lattice lambda {lam}: bias {lattice[-1]['bias_hz']:+.3f} Hz, std {lattice[-1]['std_hz']:.3f} Hz, "
              f"settles in {lattice[-1]['settle_s']:.3f} s", file=sys.stderr)
    fft = []
    for window in (500, 1000, 2000):
        tracker = FftPeakTracker(FS, window, 100, (20.0, 400.0), 1, (150.0,))
        f = np.array([tracker.step(row)[0] for row in u])
        fft.append({"window": window, **_figures(f, step_s)})
        print(f"FFT window {window}: bias {fft[-1]['bias_hz']:+.3f} Hz, std {fft[-1]['std_hz']:.3f} Hz, "
              f"settles in {fft[-1]['settle_s']:.3f} s", file=sys.stderr)
    pairs = []
    for row in lattice:
        peer = min(fft, key=lambda r: abs(math.log(max(r["std_hz"], 1e-9) / max(row["std_hz"], 1e-9))))
        pairs.append({"forgetting": row["forgetting"], "lattice_std_hz": row["std_hz"],
                      "lattice_settle_s": row["settle_s"], "fft_window": peer["window"],
                      "fft_std_hz": peer["std_hz"], "fft_settle_s": peer["settle_s"]})
    out = {"lattice": lattice, "fft": fft, "pairs": pairs}
    if args.centering:
        out["centering"] = _centering()
    print(json.dumps(out))
    return 0


def _centering(spin_hz: float = 250.0) -> dict:
    from pathlib import Path

    from amb_bringup.experiment_designs import default_addon_pair, design_model_of
    from amb_control.addons.adaptive_im import PLUGIN, design_adaptive_im, load_adaptive_im_design
    from amb_control.stabilizer import LQGiController
    from amb_driver.closed_loop import simulate_closed_loop
    from amb_driver.rig import load_rig
    from amb_driver.simulator import Simulator

    controller, _ = default_addon_pair()
    design_file = Path(controller).with_name(f"adaptive_im_{Path(controller).stem}.npz")
    if not design_file.is_file() or design_file.stat().st_mtime < Path(controller).stat().st_mtime:
        design_adaptive_im(design_model_of(controller, "the adaptive internal model"), str(controller),
                           str(design_file))
    design = load_adaptive_im_design(design_file)
    result = {}
    for source in (None, "encoder", "estimate"):
        sim = Simulator(load_rig(), seed=1)
        sim.set_spin(spin_hz, math.inf)
        lqgi = LQGiController.from_file(controller)
        simulate_closed_loop(sim, lqgi, 3000)
        addon = None if source is None else PLUGIN.runtime(
            design, {**PLUGIN.default_values(), "frequency_source": source, "initial_hz": "200"})
        freqs = []
        runs = []
        for _ in range(100):     # 1 s in blocks of 100 samples, the estimate read after each
            runs.append(simulate_closed_loop(sim, lqgi, 100, addon=addon))
            if addon is not None:
                freqs.append(float(addon.frequencies_hz[0]))
        positions = np.concatenate([r.positions for r in runs])[5000:]
        row = {"rms_um": (np.sqrt(np.mean(positions ** 2, axis=0)) * 1e6).round(3).tolist()}
        if source == "estimate":
            f = np.array(freqs[50:])
            row.update(bias_hz=float(f.mean() - spin_hz), std_hz=float(f.std()))
        result[source or "lqgi"] = row
        print(f"centering at {spin_hz:g} Hz, {source or 'LQGi alone'}: RMS {row['rms_um']} um", file=sys.stderr)
    return result


if __name__ == "__main__":
    sys.exit(main())
