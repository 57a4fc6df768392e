"""``experiment adaptive_im`` (ch. 6): the shipped ``adaptive_im`` scenario with the design file
filled in, the RMS per axis of every run (tables 6.1-6.4) and the estimators' steady-state bias
and spread.

The runs are ``RunArrays`` (a graph run's or a recorded bag's). The RMS is of the position (the
objective is geometric centering: r = 0) over each run's measured span, per axis, in um. The
estimators are judged where their truth holds still: each estimate sample (every 100 samples, from
/amb/addon/estimates) inside a span where the spin is constant and at least ``STEADY_AFTER_S`` old,
against the nearest of the lines the rig has there (the spin, the injected line; for table 6.4,
whose chirp never holds still, the spin and the chirp's instantaneous frequency from the chirp's
start, except within ``CROSSING_HZ`` of their crossing).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from amb_bringup.run_metrics import RunArrays
from amb_bringup.scenario import Scenario, ScenarioError
from amb_driver.rig import AXES

EXPERIMENTS = ("table6_1", "table6_2", "table6_3", "table6_4")
CONTROLLERS = ("lqgi", "encoder", "estimate")
STEADY_AFTER_S = 0.1     # an estimate counts this long after the spin stopped changing
CROSSING_HZ = 30.0       # table 6.4: while the chirp is this close to the spin, no estimate counts


def ensure_adaptive_im_design(controller: Path, log=sys.stderr) -> Path:
    """``design adaptive_im`` for ``controller`` beside it (``adaptive_im_<controller>.npz``), made
    when missing or older than the controller."""
    from amb_bringup.experiment_designs import design_beside
    from amb_control.addons.adaptive_im import design_adaptive_im

    return design_beside(controller, "adaptive_im", design_adaptive_im, "the adaptive internal model", log)


def plan_adaptive_im(scenario: Scenario, design_file: Path, experiments=EXPERIMENTS) -> Scenario:
    """The runs of ``experiments``, each with an add-on given ``design_file``; every experiment
    needs its three runs."""
    runs = [dataclasses.replace(r, addon={**r.addon, "design_file": str(design_file)}) if r.addon else r
            for r in scenario.runs if r.name.split("/", 1)[-1] in experiments]
    names = {r.name for r in runs}
    missing = [f"{c}/{e}" for e in experiments for c in CONTROLLERS if f"{c}/{e}" not in names]
    if missing:
        raise ScenarioError(f"scenario {scenario.name}: experiment adaptive_im needs the runs {', '.join(missing)}")
    return dataclasses.replace(scenario, runs=tuple(runs))


def experiments_of(graphs: dict[str, RunArrays]) -> list[str]:
    return [e for e in EXPERIMENTS if all(f"{c}/{e}" in graphs for c in CONTROLLERS)]


def rms_table(graphs: dict[str, RunArrays], settle: dict[str, int]) -> dict[str, dict[str, dict[str, float]]]:
    """``rms_um[experiment][controller][axis]``: the position's RMS over the measured span."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for e in experiments_of(graphs):
        out[e] = {}
        for c in CONTROLLERS:
            name = f"{c}/{e}"
            y = graphs[name].positions[settle[name]:]
            rms = np.sqrt(np.nanmean(y ** 2, axis=0)) * 1e6
            out[e][c] = {axis: round(float(v), 4) for axis, v in zip(AXES, rms)}
    return out


def _truths(experiment: str, spin: float, injection: float) -> list[float]:
    lines = [spin]
    if experiment == "table6_3":
        lines.append(2.0 * spin)
    elif experiment in ("table6_2",) and math.isfinite(injection):
        lines.append(injection)
    return lines


def estimator_table(graphs: dict[str, RunArrays], injections: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """Per experiment, per estimate (in the order the add-on publishes them): its ``bias_hz`` and
    ``std_hz`` against the nearest true line, over the steady samples (module docstring)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for e in experiments_of(graphs):
        run = graphs[f"estimate/{e}"]
        if not run.estimates:
            raise ScenarioError(f"estimate/{e}: no estimates heard on /amb/addon/estimates")
        Ts = run.Ts
        spin = np.nan_to_num(run.spin_hz, nan=-1.0)
        changing = np.nonzero(np.abs(np.diff(spin)) > 1e-9)[0]
        hold = int(round(STEADY_AFTER_S / Ts))
        count = len(next(iter(run.estimates.values()))) // 2
        errors: list[list[float]] = [[] for _ in range(count)]
        for k, values in run.estimates.items():
            if k >= len(spin) or k < hold or spin[k] < 1.0:   # standing still: no line to estimate
                continue
            last_change = changing[changing < k]
            if len(last_change) and k - last_change[-1] < hold:
                continue
            truths = _truths(e, float(spin[k]), float(injections.get(e, math.nan)))
            chirp = injections.get("chirp") if e == "table6_4" else None
            if chirp is not None:
                # the chirp's line is a truth from its start on; near the crossing no estimate counts
                t = k * Ts - chirp["from_s"]
                if t < 0:
                    continue
                line = chirp["start_hz"] + chirp["rate_hz_per_s"] * t
                if abs(line - truths[0]) < CROSSING_HZ:
                    continue
                truths.append(line)
            for i in range(count):
                f = values[i]
                errors[i].append(f - min(truths, key=lambda x: abs(x - f)))
        out[e] = [{"bias_hz": float(np.mean(err)) if err else None, "std_hz": float(np.std(err)) if err else None,
                   "samples": len(err)} for err in errors]
    return out


def injection_references(scenario: Scenario) -> dict[str, Any]:
    """What the scenario injects, for the estimators' truth: table 6.2's line and table 6.4's chirp."""
    by_name = {r.name: r for r in scenario.runs}
    out: dict[str, Any] = {}
    if "estimate/table6_2" in by_name:
        out["table6_2"] = float(by_name["estimate/table6_2"].driver.get("disturbances.sine.frequency_hz", math.nan))
    for action in (by_name["estimate/table6_4"].timeline if "estimate/table6_4" in by_name else ()):
        if "disturbances.chirp.start_hz" in action.values:
            v = action.values
            out["chirp"] = {"from_s": float(action.at_s), "start_hz": float(v["disturbances.chirp.start_hz"]),
                            "rate_hz_per_s": (float(v["disturbances.chirp.stop_hz"]) - float(v["disturbances.chirp.start_hz"]))
                            / float(v["disturbances.chirp.duration_s"])}
    return out


def print_tables(rms: dict, estimators: dict) -> None:
    print("experiment adaptive_im: RMS position per axis (um), the LQGi alone / encoder / estimate")
    for e, rows in rms.items():
        cells = "  ".join(f"{c} " + " ".join(f"{v:.2f}" for v in rows[c].values()) for c in CONTROLLERS)
        print(f"  {e}: {cells}")
    for e, rows in estimators.items():
        shown = ", ".join(f"bias {r['bias_hz']:+.2f} Hz std {r['std_hz']:.2f} Hz" for r in rows
                          if r["bias_hz"] is not None)
        print(f"  {e} estimates: {shown}")
