"""``experiment cutting`` (sec. 4.2-4.3): the shipped ``cutting`` scenario with each run's feed set
from the predicted stability lobe, and the table a control engineer reads off it.

The lobes are the turning cutter's (``amb_control.stability_lobes``) from the rig's true
linearization at the run's spin, with the loop's controller: the LQGi alone, or the LQGi with the
add-on's internal model (K_rep, eq. 3.7; ``amb_control.lobes_design.rig_cuts``). A run labelled
with ``factor`` cuts at K_cl = factor times its lobe, the feed f = K_cl Omega / K_c (eq. 4.12) at
the scenario's K_c. Its predicted chatter is the cut's characteristic roots at that K_cl
(``chatter_roots``): past the lobe more than one may grow, and the fastest is not always the
lowest lobe's. The chatter it shows is the fault monitor's (``amb_control.chatter``), the bore is
the one the tip probes saw the cutter leave (``amb_driver.cutting.machined_bore``).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from amb_control.addons.registry import OFF
from amb_control.lobes_design import RigCut, rig_cuts
from amb_control.stability_lobes import ChatterRoot
from amb_driver.cutting import CuttingSettings
from amb_driver.errors import CuttingError
from amb_bringup.scenario import Run, Scenario, ScenarioError

LQGI = "lqgi"


def loop_kind(run: Run) -> str:
    """``lqgi`` for a run without an add-on (or with it off), else the add-on's mode."""
    mode = LQGI if run.addon is None else str(run.addon.get("mode", LQGI))
    return LQGI if mode == OFF else mode


def _factor(run: Run) -> float:
    try:
        factor = float(run.labels["factor"])
    except (KeyError, ValueError):
        raise ScenarioError(f"cutting run {run.name}: labels.factor, the fraction of the lobe it cuts at, "
                            f"must be a number; got {run.labels.get('factor')!r}") from None
    if not 0.0 < factor <= 10.0:
        raise ScenarioError(f"cutting run {run.name}: labels.factor {factor:g}; accepted: (0, 10]")
    return factor


def _covers(addon_file: Path, mode: str, spin_hz: float) -> bool | None:
    """Whether the add-on's internal model ``mode`` holds the spin's harmonic (True/False), or None for
    a kind whose targets are not harmonics of one base (phase_comp)."""
    from amb_control.addon_file import load_addon_design

    params = load_addon_design(addon_file).models[mode].parameters
    if mode == "peak":
        return any(abs(p - spin_hz) < 1e-6 for p in params["peaks_hz"])
    if mode == "repetitive":
        h = spin_hz / params["base_hz"]
        return abs(h - round(h)) < 1e-6 and h >= 1.0 - 1e-9
    return None


def _addon_for_spin(run: Run, controller: Path, addon_file: Path) -> Run:
    """``run`` with its add-on's design file: the scenario's, or, for a peak filter that misses the
    spin, one matched to it (``experiment_designs.spin_matched_peak``). A repetitive internal model
    on another base is refused: it does not cancel the spin's harmonics."""
    from amb_bringup.experiment_designs import spin_matched_peak

    if loop_kind(run) == LQGI:
        return run
    mode, path = loop_kind(run), Path(run.addon.get("design_file") or addon_file)
    covered = _covers(path, mode, run.spin_hz)
    if covered is False and mode == "peak":
        path = spin_matched_peak(path, controller, run.spin_hz)
    elif covered is False:
        raise ScenarioError(f"cutting run {run.name}: the {mode} internal model of {path} does not hold "
                            f"{run.spin_hz:g} Hz; use mode peak, which the experiment matches to the spin")
    return dataclasses.replace(run, addon={**run.addon, "design_file": str(path)})


def _loop_key(run: Run) -> tuple[str, str | None]:
    """The loop a run's lobes come from: ``(lqgi, None)``, or the add-on's mode and design file."""
    kind = loop_kind(run)
    return (LQGI, None) if kind == LQGI else (kind, run.addon.get("design_file"))


def _root_row(root: ChatterRoot) -> dict[str, Any]:
    return {"chatter_hz": root.chatter_hz, "whirl": root.whirl, "growth_per_s": root.growth_per_s}


def plan_cuts(scenario: Scenario, controller: Path, addon_file: Path) -> tuple[Scenario, dict[str, dict[str, Any]]]:
    """The scenario with each run's ``cutting.feed_mm_per_s`` from its lobe (and each add-on run's
    design file matched to its spin), and per run what was predicted: its lobe, K_cl, the feed, the
    cut's roots at K_cl and whether it should chatter."""
    from amb_control.stabilizer import load_controller_checked

    if load_controller_checked(controller).tip_input is None:
        raise ScenarioError(f"controller {controller}: it carries no tip input B_w (eq. 2.18), so the fault "
                            "monitor's observer would take the cut's force for a fault; design it again from a "
                            "model with the tip matrices (`design reduce-rig` and `design lqgi` of this version, "
                            "or an identified model), with its add-on")
    settings = CuttingSettings()
    planned = [_addon_for_spin(r, controller, addon_file) for r in scenario.runs]
    cuts: dict[tuple[str, str | None, float], RigCut] = {}
    for kind, path in sorted({_loop_key(r) for r in planned}, key=str):
        speeds = sorted({r.spin_hz for r in planned if _loop_key(r) == (kind, path)})
        found = rig_cuts(controller, speeds) if kind == LQGI else rig_cuts(controller, speeds, path, kind)
        cuts.update({(kind, path, s): c for s, c in zip(speeds, found)})
    runs, predicted = [], {}
    for run in planned:
        cut, factor = cuts[(*_loop_key(run), run.spin_hz)], _factor(run)
        lobe = cut.lobe
        k_cl = factor * lobe.stiffness_n_per_m
        k_c = float(run.driver.get("cutting.stiffness_n_per_mm2", settings.stiffness_n_per_mm2))
        feed = k_cl * run.spin_hz / (k_c * 1e6) * 1e3   # mm/s, eq. 4.12
        try:
            CuttingSettings(stiffness_n_per_mm2=k_c, feed_mm_per_s=feed)
        except CuttingError as err:
            raise ScenarioError(f"cutting run {run.name}: {factor:g} of its lobe ({lobe.stiffness_n_per_m * 1e-6:.3g} "
                                f"N/um) needs a feed the cut refuses: {err}") from None
        roots = cut.roots(k_cl)
        # a root that does not grow e-fold over the cut (its duration_s) does not chatter within it
        growing = [r for r in roots if r.growth_per_s * run.duration_s >= 1.0]
        # the fastest-growing root past the lobe; below it the least damped, what a stable cut rings at
        first = roots[0] if roots else None
        runs.append(dataclasses.replace(run, driver={**run.driver, "cutting.feed_mm_per_s": feed}))
        predicted[run.name] = {"k_lobe_n_per_um": lobe.stiffness_n_per_m * 1e-6, "k_cl_n_per_um": k_cl * 1e-6,
                               "feed_mm_per_s": feed, "predicted_chatter": bool(growing),
                               "chatter_hz_predicted": first.chatter_hz if first else lobe.chatter_hz,
                               "whirl_predicted": first.whirl if first else lobe.whirl,
                               "growth_per_s_predicted": first.growth_per_s if first else math.nan,
                               "growing_roots": [_root_row(r) for r in growing],
                               "chatter_hz_lobe": lobe.chatter_hz, "factor": factor,
                               "addon_file": _loop_key(run)[1]}
    return dataclasses.replace(scenario, runs=tuple(runs)), predicted


def matched_root(row: dict[str, Any]) -> dict[str, Any] | None:
    """The growing root nearest in frequency to the chatter observed (None without either): with two
    roots past their lobes, which one the probes see first depends on what the engage excites as
    much as on their growth rates, so the observed line is compared with the root it is."""
    if row["chatter_hz"] is None or not row["growing_roots"]:
        return None
    return min(row["growing_roots"], key=lambda r: abs(r["chatter_hz"] - row["chatter_hz"]))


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
               "whirl_predicted": p["whirl_predicted"], "growth_per_s_predicted": _plain(p["growth_per_s_predicted"]),
               "growing_roots": p["growing_roots"], "chatter_hz_lobe": p["chatter_hz_lobe"],
               "rms_um": m["max_rms_um"], "form_error_um": _plain(m["form_error_um"]),
               "form_error_pv_um": _plain(m["form_error_pv_um"]), "touchdown": m["touchdown"],
               "alarm_code": m["alarm_code"], "addon_file": p["addon_file"]}
        matched = matched_root(row)
        row["chatter_hz_root"] = None if matched is None else matched["chatter_hz"]
        if run.fault:
            row.update({"fault": run.fault["kind"], "retract_after_ms": _plain(m["retract_after_ms"]),
                        "detected": m["fault_detected"], "detection_latency_ms": _plain(m["detection_latency_ms"]),
                        "addon_off_after_ms": _plain(m["addon_off_after_ms"])})
        rows.append(row)
    return rows


def print_cutting_table(rows: list[dict]) -> None:
    print("run                         K_cl/lobe  K_cl N/um  chatter (predicted)  at Hz (growing roots, Hz)"
          "          RMS um  form um")
    for r in rows:
        hz = "-" if r["chatter_hz"] is None else f"{r['chatter_hz']:.1f}"
        form = "-" if r["form_error_um"] is None else f"{r['form_error_um']:.2f}"
        grow = ", ".join(f"{g['chatter_hz']:.1f} {g['whirl'][0]}" for g in r["growing_roots"]) or "-"
        print(f"  {r['name']:<26} {r['factor']:>6.2f}  {r['k_cl_n_per_um']:9.3f}  {str(r['chatter']):<5} "
              f"({str(r['predicted_chatter']):<5})        {hz:>6} ({grow:<22})  {r['rms_um']:6.2f}  {form:>6}")
        if "fault" in r:
            print(f"      {r['fault']} injected mid-cut: detected {r['detected']}, tool out after "
                  f"{r['retract_after_ms']} ms, add-on off after {r['addon_off_after_ms']} ms")
