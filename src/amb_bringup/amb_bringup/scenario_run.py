"""Scenario files run on the graph (``experiment run SCENARIO``): each run's nodes, references,
timeline and recording, its metrics, and the fault monitor's calibration a scenario asks for."""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from amb_driver.framework.arguments import UsageError
from amb_driver.rig import load_rig
from amb_bringup.graph_run import GraphRun, run_on_graph
from amb_bringup.run_metrics import compute_metrics, nest_by_run
from amb_bringup.scenario import (PLACEHOLDERS, MonitorCalibration, Run, Scenario)
from amb_bringup.experiment_designs import (default_addon_pair, default_controller_file, ensure_controller, second_controller)


@dataclass
class ScenarioRun:
    """What ``run_scenario`` returns: the JSON result, each run's GraphRun and the files used."""

    result: dict
    graphs: dict[str, GraphRun]
    controller: Path
    addon_file: Path | None


def scenario_files(scenario: Scenario, controller: Path | None = None,
                   addon_file: Path | None = None) -> tuple[Path, Path | None]:
    """The controller and add-on files of a scenario (designed if they are the defaults and missing)."""
    if controller is not None:
        return controller, addon_file or (Path(scenario.addon_file) if scenario.addon_file else None)
    if scenario.controller == "commissioning":
        return ensure_controller(default_controller_file()), Path(scenario.addon_file) if scenario.addon_file else None
    if scenario.controller == "addon_pair":
        pair = default_addon_pair()
        return pair[0], addon_file or (Path(scenario.addon_file) if scenario.addon_file else pair[1])
    return Path(scenario.controller), addon_file or (Path(scenario.addon_file) if scenario.addon_file else None)


def excitation_parameters(run: Run, rate_hz: float, root: Path, files: "ScenarioFiles") -> dict:
    """The identification recorder's parameters for a run's ``excitation``: from ``at_s`` for
    ``duration_s``, its experiment bag in ``root``/<run name> (for ``identify bag``)."""
    e = run.excitation
    return {**files.fill(e.parameters), "start_sample": int(round(e.at_s * rate_hz)), "duration_s": e.duration_s,
            "sample_time_s": 1.0 / rate_hz, "experiment_name": e.parameters.get("experiment_name", run.name),
            "bag_path": str(root.joinpath(*run.name.split("/")))}


def run_bag_path(record: Path, run_name: str) -> Path:
    """A run's bag directory inside the scenario's record directory: its name's parts as folders."""
    return record.joinpath(*run_name.split("/"))


class ScenarioFiles:
    """The files a scenario's ``{placeholder}`` strings name; the second LQGi designed on first use."""

    def __init__(self, controller: Path, addon_file: Path | None, second: Path | None = None) -> None:
        self.controller, self.addon_file, self.second = controller, addon_file, second

    def value(self, name: str) -> str:
        if name == "controller":
            return str(self.controller)
        if name == "addon_file":
            if self.addon_file is None:
                raise UsageError("{addon_file}: the scenario has no add-on file (addon_file, or --addon)")
            return str(self.addon_file)
        if self.second is None:
            self.second = second_controller(self.controller)
        return str(self.second)

    def fill(self, values: dict) -> dict:
        """``values`` with every ``{controller}``, ``{addon_file}``, ``{second_controller}`` replaced."""
        def one(v):
            if isinstance(v, list):
                return [one(x) for x in v]
            if not isinstance(v, str) or "{" not in v:
                return v
            for name in PLACEHOLDERS:
                if "{" + name + "}" in v:
                    v = v.replace("{" + name + "}", self.value(name))
            return v
        return {k: one(v) for k, v in values.items()}


def timeline_outcomes(run: Run, actions: list, results: list, switches: list = ()) -> list[dict]:
    """Each timeline action of ``run`` with what its parameter call did against what was expected.

    A loaded machine can lose a service answer (as the driver's ~/start showed); for the nodes
    that report their switches, the /amb/switch event of the request ("accepted" or "rejected",
    same node, parameters and values) then tells the outcome. Its sample is the last the node had
    processed when the request came: in lockstep, at least the one before the action's (the
    driver publishes sensor sample k only once the loop has answered k - 1).
    """
    from amb_control.nodes.switch_events import SwitchRequest

    left, out = list(results), []
    events = [e for e in switches if e[2] in ("accepted", "rejected")]
    for action, (k, node, values) in zip(run.timeline, actions):
        r = next((r for r in left if r[0] == k and r[1] == node and r[2] == values), None)
        if r is not None:
            left.remove(r)
            outcome, reason = ("accepted" if r[3] else "refused"), r[4]
        else:
            asked = SwitchRequest.of(values, {})   # as the node reports it
            e = next((e for e in events if e[1] == node and e[0] >= k - 1 and tuple(e[3]) == asked.parameters
                      and tuple(e[4]) == asked.new_values), None)
            if e is not None:
                events.remove(e)
            outcome = "no answer" if e is None else "accepted" if e[2] == "accepted" else "refused"
            reason = "" if e is None else f"{e[5]} (from /amb/switch: the service's answer was lost)"
        out.append({"at_s": action.at_s, "sample": k, "node": node, "set": values, "expect": action.expect,
                    "outcome": outcome, "reason": reason, "as_expected": outcome == action.expect})
    return out


def calibrate_monitor(controller: Path, addon_file: Path | None, cal: MonitorCalibration, rig_file: str = "",
                      addon_off: bool = False):
    """The fault monitor's residual threshold for ``controller`` from clean offline runs of table 3's
    four conditions with the add-on in ``cal.mode`` (or off: a second stabilizer runs without it)
    (``amb_control.fault_calibration``, sec. 4.4)."""
    from amb_control.addons.registry import addon_plugin
    from amb_control.fault_calibration import Condition, calibrate_threshold
    from amb_control.fault_detection import ResidualDesign, ResidualSettings
    from amb_control.stabilizer import load_controller_checked

    if addon_file is None and not addon_off:
        raise UsageError("monitor_calibration: needs the add-on file its calibration runs use (addon_file, or --addon)")
    rig = load_rig(rig_file or None)
    cf = load_controller_checked(controller, expected_Ts=rig.Ts)
    print(f"[experiment] calibrating the residual threshold of {controller}: {cal.duration_s:g} s per condition, "
          f"seed {cal.seed}, add-on {'off' if addon_off else cal.mode}", file=sys.stderr, flush=True)
    return calibrate_threshold(rig, str(controller), ResidualDesign.from_controller_file(cf), ResidualSettings(),
                               [Condition(label, spin, orb) for label, spin, orb in table3_conditions()],
                               duration_s=cal.duration_s, seed=cal.seed, margin=cal.margin,
                               # loaded by its kind's plug-in, as the add-on node loads it
                               addon=None if addon_off else addon_plugin(cal.mode).load(addon_file, expected_Ts=rig.Ts),
                               mode=None if addon_off else cal.mode)


def calibrate_thresholds(scenario: Scenario, runs: list[Run], files: ScenarioFiles, out: Path):
    """The monitor's threshold for the scenario's controller (with the add-on in the calibration's
    mode) and for every other controller file its runs swap the stabilizer to (add-on off: the
    stabilizer refuses a swap while an add-on runs), written to ``out`` as the monitor's
    ``residual_thresholds_file``; returns the first controller's calibration and the table. A file
    no controller can be loaded from (a swap the stabilizer must refuse) is left out, saying why."""
    from amb_control.errors import AmbControlError
    from amb_control.stabilizer import file_sha256
    from amb_control.residual_thresholds import ControllerThreshold, ResidualThresholds, save_residual_thresholds
    from amb_ident.errors import ModelFileError

    others = dict.fromkeys(files.fill(a.values)["controller_file"] for r in runs for a in r.timeline
                           if a.node == "amb_stabilizer" and "controller_file" in a.values)
    others.pop(str(files.controller), None)
    table, calibrations = ResidualThresholds(), []
    for path in (str(files.controller), *others):
        try:
            cal = calibrate_monitor(Path(path), files.addon_file, scenario.monitor_calibration, scenario.rig,
                                    addon_off=bool(calibrations))
        except (AmbControlError, ModelFileError, OSError) as err:
            if not calibrations:
                raise
            print(f"[experiment] no residual threshold for {path}: {err}", file=sys.stderr, flush=True)
            continue
        print(f"[experiment] residual threshold of {path}: {cal.threshold_m * 1e6:.3f} um", file=sys.stderr, flush=True)
        table = table.with_entry(ControllerThreshold(file_sha256(path), cal.threshold_m, path, cal.margin, cal.peaks_m))
        calibrations.append(cal)
    save_residual_thresholds(out, table)
    return calibrations[0], table


def run_scenario(scenario: Scenario, record: Path | None = None, overrides: dict | None = None,
                 controller: Path | None = None, addon_file: Path | None = None,
                 second_controller_file: Path | None = None) -> ScenarioRun:
    """Run every run of ``scenario`` on its own graph, recorded into ``record``/<run name> if given.

    ``overrides`` replace run fields (``settle_s``, ``duration_s``, ``seed``, ``spin_hz``) in every
    run. Returns the metrics per run (``runs``) and nested by the run names' parts (one key per
    metric), ``timeline`` (each run's actions with their outcome against ``expect``) and
    ``unexpected_actions``, the calibration when the scenario has one, and, when recorded, ``bag``
    (the record directory), ``bags`` and ``published`` (messages per topic over every run, from the
    nodes' own counters)."""
    import dataclasses

    if scenario.identification is not None:
        raise UsageError(f"scenario {scenario.name}: an identification scenario; run it with "
                         "`experiment run` or `identify run|whirl --scenario`")
    controller, addon_file = scenario_files(scenario, controller, addon_file)
    files = ScenarioFiles(controller, addon_file, second_controller_file)
    runs = [dataclasses.replace(r, **{k: v for k, v in (overrides or {}).items() if v is not None})
            for r in scenario.runs]
    if any(r.addon is not None and "design_file" not in r.addon for r in runs) and addon_file is None:
        raise UsageError(f"scenario {scenario.name}: a run has an add-on but no add-on file is given "
                         "(addon_file in the scenario, or --addon)")
    if record is not None:
        taken = [run_bag_path(record, r.name) for r in runs if run_bag_path(record, r.name).exists()]
        if taken:
            raise UsageError(f"--record {record}: {taken[0]} exists already; record into a new directory")
        record.mkdir(parents=True, exist_ok=True)
        if scenario.source is not None:
            (record / "scenario.yaml").write_text(scenario.source.read_text())
    rate_hz = load_rig(scenario.rig or None).sampling.rate_hz
    calibration = thresholds = scratch_thresholds = None
    if scenario.monitor_calibration is not None and any(
            r.monitor is not None and "residual_threshold_m" not in r.monitor for r in runs):
        # (kept with the bags when recorded; else in a directory removed with this object)
        if record is None:
            scratch_thresholds = tempfile.TemporaryDirectory(prefix="amb_thresholds_")
        thresholds_file = Path(scratch_thresholds.name if record is None else record) / "residual_thresholds.yaml"
        calibration, thresholds = calibrate_thresholds(scenario, runs, files, thresholds_file)
    per_run: dict[str, dict] = {}
    timeline: dict[str, list[dict]] = {}
    graphs: dict[str, GraphRun] = {}
    bags: dict[str, str] = {}
    published: dict[str, int] = {}
    started = time.monotonic()
    for i, run in enumerate(runs):
        settle = int(round(run.settle_s * rate_hz))
        n = settle + int(round(run.duration_s * rate_hz))
        addon = ({"design_file": str(addon_file), **files.fill(run.addon)} if run.addon is not None else None)
        monitor = None if run.monitor is None else {
            **({"residual_threshold_m": calibration.threshold_m, "residual_thresholds_file": str(thresholds_file)}
               if calibration is not None else {}),
            **files.fill(run.monitor)}
        orb = None
        if run.orbit is not None:
            o = run.orbit
            orb = {**orbit(o["frequency_hz"], run.spin_hz, o.get("shape", "circle"), o.get("motion", "rotational"),
                           o.get("amplitude_um", CIRCLE_UM), o.get("oval_ratio", 0.5)),
                   **{k: o[k] for k in ("phase_deg", "ramp_s") if k in o}}
        actions = [(int(round(a.at_s * rate_hz)), a.node, files.fill(a.values)) for a in run.timeline]
        references = {int(round(at * rate_hz)): np.array(pos) for at, pos in run.references}
        description = {"scenario": scenario.name, "run": run.name, "sample_time_s": 1.0 / rate_hz,
                       "n_samples": n, "settle_samples": settle, "metrics": list(scenario.metrics),
                       "spin_hz": run.spin_hz, "labels": run.labels, "controller_file": str(controller),
                       "addon_file": str(addon_file) if addon_file else "",
                       "fault": run.fault or {}, "monitor": monitor or {}, "addon": addon or {},
                       "excitation": ({"at_s": run.excitation.at_s, "duration_s": run.excitation.duration_s,
                                       **run.excitation.parameters} if run.excitation else {}),
                       "timeline": [{"at_s": a.at_s, "sample": k, "node": node, "set": values, "expect": a.expect}
                                    for a, (k, node, values) in zip(run.timeline, actions)]}
        bag = run_bag_path(record, run.name) if record is not None else None
        # An excitation's experiment bag goes beside the run's bags, or into a scratch directory
        # removed after the run when nothing is recorded.
        scratch = Path(tempfile.mkdtemp(prefix="amb_excitation_")) if run.excitation and record is None else None
        excitation = None if run.excitation is None else \
            excitation_parameters(run, rate_hz, scratch or record / "excitation", files)
        label = f"{scenario.name} {run.name} ({i + 1}/{len(runs)})"
        print(f"[experiment] {label}: {n / rate_hz:g} s simulated" + (f", recording into {bag}" if bag else ""),
              file=sys.stderr, flush=True)
        try:
            graph = run_on_graph(controller, n, spin_hz=run.spin_hz, seed=run.seed, reference=references or None,
                                 addon=addon, orbit=orb, monitor=monitor, actions=actions,
                                 driver_parameters={**({"rig_file": scenario.rig} if scenario.rig else {}),
                                                    **files.fill(run.driver_parameters(rate_hz))},
                                 stabilizer_parameters=files.fill(run.stabilizer), record=bag,
                                 description=description, record_topics=scenario.topics, label=label,
                                 excitation=excitation)
        finally:
            if scratch is not None:
                shutil.rmtree(scratch, ignore_errors=True)
        per_run[run.name] = compute_metrics(graph.arrays(1.0 / rate_hz), scenario.metrics, settle)
        graphs[run.name] = graph
        if run.timeline:
            timeline[run.name] = timeline_outcomes(run, actions, graph.action_results or [], graph.switches or [])
            for o in timeline[run.name]:
                if not o["as_expected"]:
                    print(f"[experiment] {run.name}: {o['node']} {o['outcome']} {o['set']} at {o['at_s']:g} s "
                          f"(expected {o['expect']}): {o['reason']}", file=sys.stderr)
        if graph.touchdown:
            print(f"[experiment] {run.name}: the rotor touched down", file=sys.stderr)
        if graph.duplicated_samples:   # one lockstep graph publishes each sample once
            print(f"[experiment] {run.name}: heard {graph.duplicated_samples} sample(s) twice on the loop's "
                  f"topics: another graph on DDS domain {os.environ.get('ROS_DOMAIN_ID', '0')}? Its figures "
                  "are not this run's alone", file=sys.stderr)
        if "rms_um" in per_run[run.name]:
            log_condition(run.name, "", per_run[run.name]["rms_um"], graph.steps_per_s)
        if bag is not None:
            bags[run.name] = str(bag)
            for topic, count in (graph.published or {}).items():
                published[topic] = published.get(topic, 0) + count
    if scratch_thresholds is not None:
        scratch_thresholds.cleanup()
    print(f"[experiment] {scenario.name}: {len(runs)} run(s) in {time.monotonic() - started:.0f} s wall",
          file=sys.stderr, flush=True)
    result = {"scenario": scenario.name, "runs": per_run, **nest_by_run(per_run),
              "timeline": timeline,
              "unexpected_actions": sum(not o["as_expected"] for t in timeline.values() for o in t),
              "controller_file": str(controller), "addon_file": str(addon_file) if addon_file else ""}
    if files.second is not None:
        result["second_controller_file"] = str(files.second)
    if calibration is not None:
        result["monitor_calibration"] = {"threshold_m": calibration.threshold_m, "peaks_m": calibration.peaks_m,
                                         "margin": calibration.margin, "duration_s": calibration.duration_s,
                                         "seed": calibration.seed, "mode": scenario.monitor_calibration.mode,
                                         # per controller file: what the monitor follows the swaps with
                                         "thresholds": {e.controller_file: e.threshold_m for e in thresholds.thresholds},
                                         **({"thresholds_file": str(thresholds_file)} if record is not None else {})}
    if record is not None:
        result.update(bag=str(record), bags=bags, published=published)
        (record / "metrics.json").write_text(json.dumps(result, indent=2))
    return ScenarioRun(result, graphs, controller, addon_file)


CIRCLE_UM = 7.5  # sec. 3.4.1: a 200 Hz circle of 7.5 um amplitude on the front axes


def orbit(frequency_hz: float, spin_hz: float, shape: str = "circle", motion: str = "rotational",
          amplitude_um: float = CIRCLE_UM, oval_ratio: float = 0.5) -> dict:
    """Parameters of ``amb_reference``: synchronized to the encoder when spinning, to time otherwise."""
    return {"shape": shape, "frequency_hz": float(frequency_hz), "amplitude_m": amplitude_um / 1e6,
            "motion": motion, "sync": "encoder" if spin_hz > 0 else "time", "oval_ratio": oval_ratio}


def log_condition(label: str, controller: str, rms: dict, steps_per_s: float) -> None:
    print(f"[experiment] {label:<14} {controller:<11} " + "  ".join(f"{a} {v:5.2f}" for a, v in rms.items())
          + f" um  ({steps_per_s:.0f} steps/s)", file=sys.stderr, flush=True)


def table3_conditions() -> list[tuple[str, float, dict | None]]:
    """Sec. 3.4.1's four conditions: (label, spin Hz, ``amb_reference`` parameters or None)."""
    return [("levitate", 0.0, None), ("track", 0.0, orbit(200.0, 0.0)),
            ("spin", 200.0, None), ("spin_track", 200.0, orbit(200.0, 200.0))]
