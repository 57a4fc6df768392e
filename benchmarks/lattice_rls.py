"""The multichannel QRD lattice (``amb_control.lattice_rls``, sec. 7.3.3) against its peer,
``padasip``'s RLS filter (the standard O(n^2) form of the matrix inversion lemma), on the same
prediction task, side by side in one run; and the lattice's drift over a long run.

The task is the decoupling controller's (eq. 7.28-7.29): predict a 4-channel disturbance
``--ahead`` samples ahead (10, the dissertation's delay) from its last 3 samples, at 10 kHz. The
disturbance is what a spinning rotor's sensors see: a 350 Hz line with a different phase on each
channel plus white noise through a 4th-order Butterworth low-pass at 150 Hz (ch. 7's broadband
injection), mixed across the channels by a fixed coupling matrix. padasip's filter has one output,
so it runs one filter per channel, each on the 12-value regressor of all four channels; the
lattice runs the four outputs at once. Both at lambda = ``--forgetting``. Printed: the time per
sample (median over the timed samples, each filter's whole update, the two in separate loops over
the same samples), the a priori prediction error
per channel relative to the signal (RMS after a 0.1 s warm-up) and the largest difference
between the two filters' predictions from 1 s on (the same least-squares problem: they differ by
their priors, padasip's eps = 1e-6 on the inverse covariance against the lattice's 1e-12 per
stage, which weigh in the poorly excited directions of a regressor whose covariance has a
condition number of 1e7, until forgotten, and by padasip's rounding).

The drift check runs ``--samples`` samples (10^7 for the issue's figure, about 5 minutes) of the
same task and compares the lattice's a posteriori errors of the last samples with the batch
exponentially weighted least-squares solution over the last 32 / (1 - lambda) samples (older ones
weigh e^-32 = 1e-14), and reports the factors' smallest diagonal.

Usage: ``python benchmarks/lattice_rls.py [--samples N] [--peer-samples N] [--ahead D]``
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

RATE_HZ = 10_000.0
ORDER = 3


def disturbance(n: int, seed: int = 0) -> np.ndarray:
    """The 4-channel disturbance of the module docstring, (n, 4)."""
    from scipy.signal import butter, lfilter

    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE_HZ
    phases = np.array([0.0, 0.5 * np.pi, 0.3, 0.3 + 0.5 * np.pi])
    line = np.sin(2 * np.pi * 350.0 * t[:, None] + phases)
    b, a = butter(4, 150.0, fs=RATE_HZ)
    broadband = lfilter(b, a, rng.standard_normal((n, 4)), axis=0)
    broadband *= 1.0 / np.std(broadband)
    coupling = np.eye(4) + 0.2 * rng.standard_normal((4, 4))
    return (line + 0.5 * broadband) @ coupling.T


def regressors(x: np.ndarray, order: int) -> np.ndarray:
    padded = np.vstack([np.zeros((order - 1, x.shape[1])), x])
    return np.hstack([padded[order - 1 - j:order - 1 - j + len(x)] for j in range(order)])


def peer_run(w: np.ndarray, ahead: int, lam: float, n: int) -> dict:
    """The lattice and padasip side by side on the first ``n`` samples."""
    import padasip as pa

    from amb_control.lattice_rls import LatticeSettings, MultichannelLattice

    X = regressors(w, ORDER)
    lattice = MultichannelLattice(LatticeSettings(order=ORDER, forgetting=lam))
    peers = [pa.filters.FilterRLS(ORDER * 4, mu=lam, eps=1e-6, w="zeros") for _ in range(4)]
    t_lattice, t_peer = np.empty(n - ahead), np.empty(n - ahead)
    pred_lattice, pred_peer = np.empty((n - ahead, 4)), np.empty((n - ahead, 4))
    # one loop per filter over the same samples, each timed alone
    for k in range(ahead, n):
        t0 = time.perf_counter()
        lattice.update(w[k - ahead], w[k])
        t_lattice[k - ahead] = time.perf_counter() - t0
        pred_lattice[k - ahead] = w[k] - lattice.prior_error
    for k in range(ahead, n):
        pred_peer[k - ahead] = [float(np.dot(peer.w, X[k - ahead])) for peer in peers]   # a priori, as the lattice's
        t0 = time.perf_counter()
        for ch, peer in enumerate(peers):
            peer.adapt(w[k, ch], X[k - ahead])
        t_peer[k - ahead] = time.perf_counter() - t0
    warm = int(0.1 * RATE_HZ)
    settled = min(int(RATE_HZ), (n - ahead) // 2)   # the priors forgotten: lambda^10000 = 5e-5
    truth = w[ahead:n][warm:]
    scale = np.sqrt(np.mean(truth ** 2, axis=0))

    def rel(pred):
        return (np.sqrt(np.mean((truth - pred[warm:]) ** 2, axis=0)) / scale).round(5).tolist()

    return {"lattice_step_us_median": float(np.median(t_lattice) * 1e6),
            "padasip_step_us_median": float(np.median(t_peer) * 1e6),
            "lattice_relative_error": rel(pred_lattice), "padasip_relative_error": rel(pred_peer),
            "max_prediction_difference": float(np.max(np.abs(pred_lattice[settled:] - pred_peer[settled:]))
                                               / np.max(scale))}


def drift_run(ahead: int, lam: float, n: int) -> dict:
    """``n`` samples through the lattice; the last errors against the batch solution."""
    from amb_control.lattice_rls import LatticeSettings, MultichannelLattice

    window = int(32.0 / (1.0 - lam))   # the samples before weigh lambda^window = e^-32
    if n < window + ORDER + 3:
        raise SystemExit(f"--samples {n}: at least {window + ORDER + 3} at lambda {lam:g} (the batch window)")
    lattice = MultichannelLattice(LatticeSettings(order=ORDER, forgetting=lam))
    chunk = 1_000_000
    tail_x, tail_y, tail_e = [], [], []
    done, seed, previous = 0, 1, None
    t0 = time.perf_counter()
    while done < n:
        m = min(chunk, n - done)
        w = disturbance(m + ahead, seed)
        if previous is not None:   # continuous across chunks: the chunk starts where the last ended
            w[:ahead] = previous
        for k in range(ahead, m + ahead):
            e = lattice.update(w[k - ahead], w[k])
            if done + k - ahead >= n - window - 3:
                tail_x.append(w[k - ahead].copy())
                tail_y.append(w[k].copy())
                tail_e.append(e)
        previous = w[-ahead:].copy()
        done += m
        seed += 1
    elapsed = time.perf_counter() - t0
    x, y = np.array(tail_x), np.array(tail_y)
    # the regressor over the tail: its first ORDER - 1 rows lack history, the checked rows do not
    X = regressors(x, ORDER)
    worst = 0.0
    for t in range(len(x) - 3, len(x)):
        rows = slice(t - window + 1, t + 1)
        weights = lam ** np.arange(window - 1, -1, -1)
        W = np.linalg.solve((X[rows].T * weights) @ X[rows], (X[rows].T * weights) @ y[rows])
        worst = max(worst, float(np.max(np.abs(tail_e[t] - (y[t] - W.T @ X[t])))))
    diag = min(float(np.min(np.diag(R))) for R in lattice.factors())
    return {"drift_samples": n, "drift_max_error_difference": worst, "smallest_factor_diagonal": diag,
            "drift_wall_s": elapsed}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200_000, help="drift run length (default 2e5; the issue: 1e7)")
    ap.add_argument("--peer-samples", type=int, default=20_000, help="side-by-side samples (default 20000)")
    ap.add_argument("--ahead", type=int, default=10, help="prediction horizon, samples (default 10)")
    ap.add_argument("--forgetting", type=float, default=0.999, help="lambda (default 0.999)")
    args = ap.parse_args(argv)
    result = peer_run(disturbance(args.peer_samples), args.ahead, args.forgetting, args.peer_samples)
    print(f"4 channels, order {ORDER}, {args.ahead} samples ahead, lambda {args.forgetting}: "
          f"lattice {result['lattice_step_us_median']:.1f} us per sample (all four outputs), padasip "
          f"{result['padasip_step_us_median']:.1f} us (four filters); relative prediction error lattice "
          f"{result['lattice_relative_error']}, padasip {result['padasip_relative_error']}; the two predictions "
          f"differ by at most {result['max_prediction_difference']:.2e} of the signal")
    result.update(drift_run(args.ahead, args.forgetting, args.samples))
    print(f"drift over {result['drift_samples']} samples ({result['drift_wall_s']:.0f} s): last a posteriori errors "
          f"within {result['drift_max_error_difference']:.2e} of the batch solution; smallest factor diagonal "
          f"{result['smallest_factor_diagonal']:.3e}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
