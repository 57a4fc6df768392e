"""``experiment adaptive`` (ch. 7): the shipped ``adaptive`` scenario with the RHAC and
decoupling design files filled in, and each add-on's levels against the LQGi alone.

The runs are ``RunArrays`` (a graph run's, a recorded bag's or ``offline_run``'s). Every figure is
in dB of attenuation against the LQGi run of the same experiment (positive where the add-on is
lower), the worst axis reported:

- ``attenuation_db``: the position at the spin (the lock-in over whole revolutions of the encoder
  angle, ``afc_experiment.levels_db``) over the last ``STEADY_S`` of the hold at full speed
  (``steady``) and, during the run-up, the least in windows of ``WINDOW_S`` from ``RUN_UP_FROM_HZ``
  on (``run_up``) and their median (``run_up_median``);
- ``broadband_attenuation_db``: the position's power per band (below 150 Hz, 150-500 Hz, above:
  ``BANDS``), from Welch's periodogram, over the span ``MEASURED`` names for the experiment; for
  ``broadband`` also over the span after the adaptation was switched off (``after_adapt_off``);
- ``max_error_um``: the largest |y| over the measured span, and ``prediction_error``: the RMS of the
  lattice's a posteriori prediction error over that of its target (RHAC's K_w w, the decoupling's
  w), over the span, from the estimates the add-on publishes every 100 samples.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

import numpy as np

from amb_bringup.run_metrics import RunArrays
from amb_bringup.scenario import Scenario, ScenarioError

EXPERIMENTS = ("spin", "broadband", "both")
CONTROLLERS = ("rhac", "decoupling")
#: The other add-ons on the same spin-up (``--compare``): ch. 5's AFC, ch. 6's adaptive internal
#: model and ch. 3's repetitive add-on.
COMPARED = ("afc", "adaptive_im", "repetitive")
BANDS = (("below_150", 1.0, 150.0), ("150_500", 150.0, 500.0), ("above_500", 500.0, 5000.0))
STEADY_S = 0.5          # the hold's last span measured
WINDOW_S = 0.1          # the run-up's windows
RUN_UP_FROM_HZ = 50.0   # the run-up counts from this spin
CONVERGE_S = 0.5        # the broadband runs count from this long after the settle


def ensure_designs(controller: Path, compare_addon: Path | None = None, log=sys.stderr) -> dict[str, Path]:
    """``design rhac`` and ``design decoupling`` for ``controller`` beside it, made when missing
    or older than the controller; with ``compare_addon`` (the repetitive family's file for the
    same controller) also the AFC's and the adaptive internal model's (``COMPARED``)."""
    from amb_bringup.experiment_designs import design_beside
    from amb_control.addons.decoupling import design_decoupling
    from amb_control.addons.rhac import design_rhac

    designs = {"rhac": design_beside(controller, "rhac", design_rhac, "the RHAC", log),
               "decoupling": design_beside(controller, "decoupling", design_decoupling, "the decoupling inverse",
                                           log)}
    if compare_addon is not None:
        from amb_bringup.adaptive_im_experiment import ensure_adaptive_im_design
        from amb_bringup.afc_experiment import ensure_afc_design

        designs.update(afc=ensure_afc_design(controller, log), adaptive_im=ensure_adaptive_im_design(controller, log),
                       repetitive=compare_addon)
    return designs


def plan_adaptive(scenario: Scenario, designs: dict[str, Path], experiments=EXPERIMENTS) -> Scenario:
    """The runs of ``experiments`` whose add-on ``designs`` has (``COMPARED`` ones only with their
    files), each with its kind's design file; every experiment needs its LQGi run and one run per
    ch. 7 add-on."""
    runs = []
    for run in scenario.runs:
        if run.name.split("/", 1)[-1] not in experiments:
            continue
        if run.addon is not None:
            kind = run.addon.get("mode")
            if kind not in designs:
                if kind in COMPARED:
                    continue
                raise ScenarioError(f"{run.name}: experiment adaptive runs {', '.join(designs)}, not {kind!r}")
            run = dataclasses.replace(run, addon={**run.addon, "design_file": str(designs[kind])})
        runs.append(run)
    names = {r.name for r in runs}
    missing = [f"{c}/{e}" for e in experiments for c in ("lqgi", *CONTROLLERS) if f"{c}/{e}" not in names]
    if missing:
        raise ScenarioError(f"scenario {scenario.name}: experiment adaptive needs the runs {', '.join(missing)}")
    return dataclasses.replace(scenario, runs=tuple(runs))


def _band_power(y: np.ndarray, Ts: float) -> dict[str, np.ndarray]:
    from scipy.signal import welch

    f, P = welch(y, fs=1.0 / Ts, nperseg=min(2048, len(y)), axis=0)
    return {name: np.sum(P[(f >= lo) & (f < hi)], axis=0) for name, lo, hi in BANDS}


def band_attenuation(run: RunArrays, lqgi: RunArrays, span: slice) -> dict[str, float]:
    """Per band, 10 log10 of the LQGi's power over the add-on's, the worst axis."""
    a, b = _band_power(run.positions[span], run.Ts), _band_power(lqgi.positions[span], run.Ts)
    return {name: float(np.min(10.0 * np.log10(b[name] / a[name]))) for name, _, _ in BANDS}


def _spin_spans(run: RunArrays, lqgi: RunArrays) -> tuple[slice, list[slice]]:
    """The hold's last ``STEADY_S`` and the run-up's windows, from the LQGi run's spin."""
    Ts = run.Ts
    spin = np.nan_to_num(lqgi.spin_hz)
    top = float(np.max(spin))
    at_top = np.nonzero(spin >= top - 1e-9)[0]
    if len(at_top) < int(round(STEADY_S / Ts)):
        raise ScenarioError(f"{run.name}: the spin holds {top:g} Hz for less than {STEADY_S:g} s")
    steady = slice(int(at_top[-1]) + 1 - int(round(STEADY_S / Ts)), int(at_top[-1]) + 1)
    width = int(round(WINDOW_S / Ts))
    windows = [slice(s, s + width) for s in range(int(np.argmax(spin > 0)), int(at_top[0]) - width + 1, width)
               if np.mean(spin[s:s + width]) >= RUN_UP_FROM_HZ]
    return steady, windows


def _prediction_error(run: RunArrays, span: slice) -> float | None:
    """RMS of the published prediction errors over that of their targets, over ``span``."""
    values = np.array([v for k, v in run.estimates.items() if span.start <= k < span.stop])
    if not len(values):
        return None
    half = values.shape[1] // 2     # [target per channel, error per channel]
    return float(np.sqrt(np.mean(values[:, half:] ** 2) / np.mean(values[:, :half] ** 2)))


def adaptive_table(scenario: Scenario, graphs: dict[str, RunArrays]) -> dict[str, dict[str, dict[str, Any]]]:
    """The ``runs`` of ``experiment adaptive --json``: experiment -> add-on -> figures."""
    from amb_bringup.afc_experiment import levels_db

    by_name = {r.name: r for r in scenario.runs}
    experiments = [e for e in EXPERIMENTS if f"lqgi/{e}" in graphs]
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for e in experiments:
        lqgi = graphs[f"lqgi/{e}"]
        Ts = lqgi.Ts
        settle = int(round(by_name[f"lqgi/{e}"].settle_s / Ts))
        out[e] = {}
        for c in (*CONTROLLERS, *COMPARED):
            if f"{c}/{e}" not in graphs:
                continue
            run = graphs[f"{c}/{e}"]
            row: dict[str, Any] = {}
            if e in ("spin", "both"):
                steady, windows = _spin_spans(run, lqgi)
                level = levels_db(run, lqgi, steady)["sync_position_db"]
                run_up = [levels_db(run, lqgi, w)["sync_position_db"] for w in windows]
                row["attenuation_db"] = {"steady": -level, "run_up": -max(run_up) if run_up else None,
                                         "run_up_median": -float(np.median(run_up)) if run_up else None}
                measured = slice(settle, len(run.samples))
            else:
                off = next(int(round(a.at_s / Ts)) for a in by_name[f"{c}/{e}"].timeline
                           if any(k.endswith(".adapt") for k in a.values))
                measured = slice(settle + int(round(CONVERGE_S / Ts)), off)
                row["after_adapt_off"] = band_attenuation(run, lqgi, slice(off + int(round(CONVERGE_S / Ts)),
                                                                                len(run.samples)))
            row["broadband_attenuation_db"] = band_attenuation(run, lqgi, measured)
            row["max_error_um"] = float(np.max(np.abs(run.positions[measured])) * 1e6)
            row["lqgi_max_error_um"] = float(np.max(np.abs(lqgi.positions[measured])) * 1e6)
            row["prediction_error"] = _prediction_error(run, measured)
            out[e][c] = row
    return out


def print_adaptive_table(rows: dict[str, dict[str, dict[str, Any]]]) -> None:
    print("experiment adaptive: attenuation against the LQGi alone (dB, worst axis; positive is lower)")
    for e, by_controller in rows.items():
        for c, row in by_controller.items():
            shown = []
            if "attenuation_db" in row:
                att = row["attenuation_db"]
                shown.append(f"at the spin {att['steady']:.1f} steady, {att['run_up']:.1f} run-up "
                             f"(median {att['run_up_median']:.1f})")
            shown.append("bands " + " ".join(f"{k} {v:.1f}" for k, v in row["broadband_attenuation_db"].items()))
            if "after_adapt_off" in row:
                shown.append("adaptation off: " + " ".join(f"{v:.1f}" for v in row["after_adapt_off"].values()))
            shown.append(f"max |y| {row['max_error_um']:.2f} um (LQGi {row['lqgi_max_error_um']:.2f})")
            print(f"  {e:<10} {c:<12} " + "; ".join(shown))
