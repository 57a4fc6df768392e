"""``experiment cutting`` (sec. 4.2-4.3): the shipped ``cutting`` scenario with each run's feed set
from the predicted stability lobe, and the table a control engineer reads off it.

The lobes are the turning cutter's (``amb_control.stability_lobes``) from the rig's true
linearization at the run's spin, with the loop's controller: the LQGi alone, or the LQGi with the
add-on's internal model (K_rep, eq. 3.7; ``amb_control.lobes_design.rig_lobes``). A run labelled
with ``factor`` cuts at K_cl = factor times its lobe, the feed f = K_cl Omega / K_c (eq. 4.12) at
the scenario's K_c. The chatter it shows is the fault monitor's (``amb_control.chatter``), the bore
is the one the tip probes saw the cutter leave (``amb_driver.cutting.machined_bore``).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from amb_control.lobes_design import rig_lobes
from amb_control.stability_lobes import Lobe
from amb_driver.cutting import CuttingSettings
from amb_driver.errors import CuttingError
from amb_bringup.scenario import Run, Scenario, ScenarioError

LQGI = "lqgi"


def loop_kind(run: Run) -> str:
    """``lqgi`` for a run without an add-on, else the add-on's mode."""
    return LQGI if run.addon is None else str(run.addon.get("mode", LQGI))


def _factor(run: Run) -> float:
    try:
        factor = float(run.labels["factor"])
    except (KeyError, ValueError):
        raise ScenarioError(f"cutting run {run.name}: labels.factor, the fraction of the lobe it cuts at, "
                            f"must be a number; got {run.labels.get('factor')!r}") from None
    if not 0.0 < factor <= 10.0:
        raise ScenarioError(f"cutting run {run.name}: labels.factor {factor:g}; accepted: (0, 10]")
    return factor


def plan_cuts(scenario: Scenario, controller: Path, addon_file: Path) -> tuple[Scenario, dict[str, dict[str, Any]]]:
    """The scenario with each run's ``cutting.feed_mm_per_s`` from its lobe, and per run what was
    predicted: its lobe, K_cl, the feed and whether it should chatter."""
    from amb_control.stabilizer import load_controller_checked

    if load_controller_checked(controller).tip_input is None:
        raise ScenarioError(f"controller {controller}: it carries no tip input B_w (eq. 2.18), so the fault "
                            "monitor's observer would take the cut's force for a fault; design it again from a "
                            "model with the tip matrices (`design reduce-rig` and `design lqgi` of this version, "
                            "or an identified model), with its add-on")
    settings = CuttingSettings()
    lobes: dict[tuple[str, float], Lobe] = {}
    for kind in sorted({loop_kind(r) for r in scenario.runs}):
        speeds = sorted({r.spin_hz for r in scenario.runs if loop_kind(r) == kind})
        found = rig_lobes(controller, speeds) if kind == LQGI else rig_lobes(controller, speeds, addon_file, kind)
        lobes.update({(kind, s): lb for s, lb in zip(speeds, found)})
    runs, predicted = [], {}
    for run in scenario.runs:
        lobe, factor = lobes[(loop_kind(run), run.spin_hz)], _factor(run)
        k_cl = factor * lobe.stiffness_n_per_m
        k_c = float(run.driver.get("cutting.stiffness_n_per_mm2", settings.stiffness_n_per_mm2))
        feed = k_cl * run.spin_hz / (k_c * 1e6) * 1e3   # mm/s, eq. 4.12
        try:
            CuttingSettings(stiffness_n_per_mm2=k_c, feed_mm_per_s=feed)
        except CuttingError as err:
            raise ScenarioError(f"cutting run {run.name}: {factor:g} of its lobe ({lobe.stiffness_n_per_m * 1e-6:.3g} "
                                f"N/um) needs a feed the cut refuses: {err}") from None
        runs.append(dataclasses.replace(run, driver={**run.driver, "cutting.feed_mm_per_s": feed}))
        predicted[run.name] = {"k_lobe_n_per_um": lobe.stiffness_n_per_m * 1e-6, "k_cl_n_per_um": k_cl * 1e-6,
                               "feed_mm_per_s": feed, "predicted_chatter": factor > 1.0,
                               "chatter_hz_predicted": lobe.chatter_hz, "whirl_predicted": lobe.whirl,
                               "factor": factor}
    return dataclasses.replace(scenario, runs=tuple(runs)), predicted


def _plain(x: Any) -> Any:
    return None if isinstance(x, float) and not math.isfinite(x) else x


def cutting_table(scenario: Scenario, predicted: dict[str, dict[str, Any]], metrics: dict[str, dict]) -> list[dict]:
    """Per run, the prediction beside what the graph showed (``--json``'s ``runs``)."""
    rows = []
    for run in scenario.runs:
        m, p = metrics[run.name], predicted[run.name]
        row = {"name": run.name, "controller": loop_kind(run), "spin_hz": run.spin_hz,
               "k_cl_n_per_um": p["k_cl_n_per_um"], "k_lobe_n_per_um": p["k_lobe_n_per_um"],
               "factor": p["factor"], "feed_mm_per_s": p["feed_mm_per_s"],
               "predicted_chatter": p["predicted_chatter"], "chatter": m["chatter"],
               "chatter_hz": _plain(m["chatter_hz"]), "chatter_hz_predicted": p["chatter_hz_predicted"],
               "rms_um": m["max_rms_um"], "form_error_um": _plain(m["form_error_um"]),
               "form_error_pv_um": _plain(m["form_error_pv_um"]), "touchdown": m["touchdown"],
               "alarm_code": m["alarm_code"]}
        if run.fault:
            row.update({"fault": run.fault["kind"], "retract_after_ms": _plain(m["retract_after_ms"]),
                        "detected": m["fault_detected"], "detection_latency_ms": _plain(m["detection_latency_ms"]),
                        "addon_off_after_ms": _plain(m["addon_off_after_ms"])})
        rows.append(row)
    return rows


def print_cutting_table(rows: list[dict]) -> None:
    print("run                         K_cl/lobe  K_cl N/um  chatter (predicted)  at Hz (predicted)  RMS um  form um")
    for r in rows:
        hz = "-" if r["chatter_hz"] is None else f"{r['chatter_hz']:.1f}"
        form = "-" if r["form_error_um"] is None else f"{r['form_error_um']:.2f}"
        print(f"  {r['name']:<26} {r['factor']:>6.2f}  {r['k_cl_n_per_um']:9.3f}  {str(r['chatter']):<5} "
              f"({str(r['predicted_chatter']):<5})        {hz:>6} ({r['chatter_hz_predicted']:.1f})   "
              f"{r['rms_um']:6.2f}  {form:>6}")
        if "fault" in r:
            print(f"      {r['fault']} injected mid-cut: detected {r['detected']}, tool out after "
                  f"{r['retract_after_ms']} ms, add-on off after {r['addon_off_after_ms']} ms")
