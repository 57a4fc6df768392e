"""``experiment afc`` (ch. 5): the shipped ``afc`` scenario with the AFC's design file filled in, and
the levels of each AFC run against the LQGi alone's.

The runs are ``RunArrays``: a graph run's (``GraphRun.arrays``) or a recorded bag's, the same
figures from either. Every level is a synchronous component: the lock-in of the signal at a harmonic of the encoder
angle over whole revolutions (``amb_control.afc.lock_in``), per axis, the worst axis reported, in dB
of the AFC run against the LQGi run beside it (negative is lower). The steady runs are measured over
their last 0.5 s; the run-up in windows of 0.1 s from the start of the ramp, each at its mean spin;
the convergence time from the AFC's switch-on (``decay_rate``), against the LTI equivalent's
(``amb_control.afc.convergence``) for the setting that ran, and its levels over its last 0.2 s
against the 0.2 s before the switch (the same run: the LQGi alone until then).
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

#: AFC run -> the LQGi run it is compared with.
BASELINES = {"afc/run_up": "lqgi/run_up", "afc/steady_500": "lqgi/steady_500", "afc/one_freq_250": "lqgi/250",
             "afc/two_freq_250": "lqgi/250", "afc/centering_250": "lqgi/250"}
STEADY_S = 0.5          # the steady runs' measured span, at their end
WINDOW_S = 0.1          # the run-up's windows
RUN_UP_FROM_HZ = 50.0   # the run-up counts from this spin


def ensure_afc_design(controller: Path, log=sys.stderr) -> Path:
    """``design afc`` for ``controller`` beside it (``afc_<controller>.npz``), made when missing or
    older than the controller."""
    from amb_bringup.experiment_designs import design_beside
    from amb_control.addons.afc import design_afc

    return design_beside(controller, "afc", design_afc, "the AFC", log)


#: The rows of ``experiment afc``, each named after its AFC run.
EXPERIMENTS = tuple(name.split("/", 1)[1] for name in BASELINES) + ("convergence_200",)


def plan_afc(scenario: Scenario, afc_file: Path, experiments=EXPERIMENTS) -> Scenario:
    """The runs of ``experiments`` (each AFC run and the LQGi run it is compared with); each run
    with an AFC (``addon.mode`` afc, or off at start and switched on) gets ``afc_file``."""
    unknown = [e for e in experiments if e not in EXPERIMENTS]
    if unknown:
        raise ScenarioError(f"experiment afc: no experiment {', '.join(unknown)}; accepted: {', '.join(EXPERIMENTS)}")
    wanted = {f"afc/{e}" for e in experiments}
    wanted |= {BASELINES[name] for name in wanted if name in BASELINES}
    runs = []
    for run in scenario.runs:
        if run.name not in wanted:
            continue
        if run.addon is not None and run.name.startswith("afc/"):
            run = dataclasses.replace(run, addon={**run.addon, "design_file": str(afc_file)})
        runs.append(run)
    missing = sorted(wanted - {r.name for r in runs})
    if missing:
        raise ScenarioError(f"scenario {scenario.name}: experiment afc needs the runs {', '.join(missing)}")
    return dataclasses.replace(scenario, runs=tuple(runs))


def _levels(signal: np.ndarray, angle: np.ndarray, span: slice, harmonic: int = 1) -> np.ndarray:
    """The synchronous amplitude per column over the whole revolutions of ``span``."""
    from amb_control.afc import lock_in, whole_revolutions

    a = angle[span]
    whole = whole_revolutions(a)
    return lock_in(np.asarray(signal)[span][whole], a[whole], harmonic)


def _db(afc: np.ndarray, lqgi: np.ndarray) -> float:
    """The worst axis of ``afc`` against ``lqgi``, dB."""
    return float(np.max(20.0 * np.log10(afc / lqgi)))


#: The levels reported, and the RunArrays field each is measured on.
LEVELS = (("sync_current_db", "currents"), ("housing_accel_db", "housing_accel"), ("sync_position_db", "positions"))


def levels_db(afc: RunArrays, lqgi: RunArrays, span: slice, lqgi_span: slice | None = None,
              harmonic: int = 1) -> dict[str, float]:
    """Every level of ``LEVELS`` of ``afc`` over ``span`` against ``lqgi`` over ``lqgi_span``
    (default the same), at ``harmonic``; keys with ``_<h>x`` beyond the first."""
    suffix = "" if harmonic == 1 else f"_{harmonic}x"
    other = span if lqgi_span is None else lqgi_span
    return {key + suffix: _db(_levels(getattr(afc, field), afc.encoder_angle, span, harmonic),
                              _levels(getattr(lqgi, field), lqgi.encoder_angle, other, harmonic))
            for key, field in LEVELS}


def steady_levels(afc: RunArrays, lqgi: RunArrays, harmonics=(1,), Ts: float = 1e-4) -> dict[str, float]:
    n = len(afc.samples)
    span = slice(n - int(round(STEADY_S / Ts)), n)
    out: dict[str, float] = {}
    for h in harmonics:
        out.update(levels_db(afc, lqgi, span, harmonic=h))
    return out


def run_up_levels(afc: RunArrays, lqgi: RunArrays, ramp_from: int, Ts: float) -> dict[str, Any]:
    """Per window of ``WINDOW_S`` from ``ramp_from``: the spin and the levels; the worst above
    ``RUN_UP_FROM_HZ`` and the lowest spin from which every window is 20 dB down or more."""
    width = int(round(WINDOW_S / Ts))
    rows = []
    for start in range(ramp_from, len(afc.samples) - width + 1, width):
        span = slice(start, start + width)
        spin = float(np.mean(lqgi.spin_hz[span]))
        if spin < RUN_UP_FROM_HZ:
            continue
        rows.append({"spin_hz": spin, **levels_db(afc, lqgi, span)})
    if not rows:
        raise ScenarioError(f"run-up: no window of {WINDOW_S:g} s above {RUN_UP_FROM_HZ:g} Hz")
    above = [r["spin_hz"] for i, r in enumerate(rows) if all(x["housing_accel_db"] <= -20.0 for x in rows[i:])]
    return {**{key: max(r[key] for r in rows) for key, _ in LEVELS},
            "housing_20db_from_hz": above[0] if above else None, "windows": rows}


def convergence_levels(run: RunArrays, design_file: Path, values: dict, Ts: float) -> dict[str, Any]:
    """The convergence after the AFC went live (its ``applied`` switch event): the measured time
    (ln 20 over ``decay_rate`` of the synchronous current) and the LTI equivalent's at the mean spin."""
    from amb_control.addons.afc import PLUGIN, load_afc_design, settings_of
    from amb_control.afc import convergence, decay_rate

    live = [e.sample for e in run.switches if e.node == "amb_addon" and e.event == "applied"]
    if not live:
        raise ScenarioError("afc/convergence_200: the add-on never switched to afc (no applied event)")
    start = int(live[-1])
    spin = float(np.mean(run.spin_hz[start:]))
    rev = int(round(1.0 / (spin * Ts)))
    rate = decay_rate(run.currents[start:], run.encoder_angle[start:], rev, Ts)
    design = load_afc_design(design_file)
    settings = settings_of({**PLUGIN.default_values(), **values})
    predicted = convergence(design.loop, design.grids[settings.objective], settings, spin)
    before = slice(max(0, start - int(round(0.2 / Ts))), start)
    after = slice(len(run.samples) - int(round(0.2 / Ts)), len(run.samples))
    return {"convergence_time_s": math.log(20.0) / rate if rate > 0 else None,
            "convergence_time_predicted_s": predicted.time_s, "live_from_sample": start,
            **levels_db(run, run, after, before)}   # its last 0.2 s against the 0.2 s before it went live


def afc_table(scenario: Scenario, graphs: dict[str, RunArrays], afc_file: Path, Ts: float) -> dict[str, dict]:
    """The ``runs`` of ``experiment afc --json`` (module docstring), keyed by the issue's names:
    those of the experiments ``scenario`` has the runs of (``plan_afc``)."""
    from amb_control.addons.afc import parse_harmonics

    by_name = {r.name: r for r in scenario.runs}
    rows: dict[str, dict] = {}
    for name, baseline in BASELINES.items():
        if name not in by_name:
            continue
        key = name.split("/", 1)[1]
        if key == "run_up":
            ramp = next(int(round(a.at_s / Ts)) for a in by_name[name].timeline if "spin_setpoint_hz" in a.values)
            rows[key] = run_up_levels(graphs[name], graphs[baseline], ramp, Ts)
        else:
            harmonics = parse_harmonics(str(by_name[name].addon.get("afc.harmonics", "1")))
            rows[key] = steady_levels(graphs[name], graphs[baseline], harmonics, Ts)
    run = by_name.get("afc/convergence_200")
    if run is not None:
        values = {k.split(".", 1)[1]: v for k, v in run.addon.items() if k.startswith("afc.")}
        rows["convergence_200"] = convergence_levels(graphs[run.name], afc_file, values, Ts)
    return rows


def print_afc_table(rows: dict[str, dict]) -> None:
    print("experiment afc: synchronous levels of the AFC against the LQGi alone (dB, worst axis)")
    for key, row in rows.items():
        shown = [f"{k} {v:.1f}" for k, v in row.items() if k.endswith("_db") and v is not None]
        if key == "run_up" and row.get("housing_20db_from_hz") is not None:
            shown.append(f"housing 20 dB down from {row['housing_20db_from_hz']:.0f} Hz")
        if key == "convergence_200":
            shown.append(f"convergence {row['convergence_time_s']:.3f} s (LTI equivalent "
                         f"{row['convergence_time_predicted_s']:.3f} s)")
        print(f"  {key:<16} " + ", ".join(shown))
