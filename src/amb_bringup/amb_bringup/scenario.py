"""Scenario files: an experiment on the ROS graph as data (``experiment run SCENARIO.yaml``).

A scenario names the rig (a rig file, or the built-in spindle), the controller (and add-on file),
the metrics to compute and the topics to record, and lists its runs. Each run is one graph (driver, stabilizer, and as asked the add-on, the
orbit reference and the fault monitor) for ``settle_s + duration_s`` of simulated time, with the
nodes' start-up parameters and a timeline of actions in simulated time: parameter changes of any
node (spin setpoint and ramp, disturbance switches, fault injections, add-on modes, orbit
settings) and reference positions. Metrics are computed over the samples after ``settle_s``.
A run's ``fault`` is injected by the driver at ``settle_s`` (the fault-detection runs of sec. 4.4,
whose metrics count from the injection); ``monitor_calibration`` sets the fault monitor's residual
threshold from clean offline runs before any graph starts. String values may name the run's files:
``{controller}``, ``{addon_file}`` and ``{second_controller}`` (a second LQGi designed from the same
model, for the stabilizer swaps of sec. 4.4). A timeline action says whether its parameter call is
expected to be ``accepted`` (the default) or ``refused`` (an unsafe swap, on purpose).

Loading validates everything before anything runs; an error names the file, the line and the
field (``table3.yaml:14: runs[2].spin_hz: got 900.0; accepted: a number in [0, 700]``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from amb_control.addons.registry import OFF, addon_kinds
from amb_driver.errors import AmbDriverError
from amb_driver.framework import records
from amb_driver.fault_injection import FAULT_PARAMETERS
from amb_driver.rig import load_rig

SCENARIO_VERSION = 1
#: Nodes a run can have, by the key that configures them in a run and their node name.
NODES = {"driver": "amb_driver", "stabilizer": "amb_stabilizer", "addon": "amb_addon",
         "orbit": "amb_reference", "monitor": "amb_fault_monitor"}
CONTROLLERS = ("commissioning", "addon_pair")
ORBIT_FIELDS = {"shape": str, "frequency_hz": float, "amplitude_um": float, "motion": str,
                "oval_ratio": float, "phase_deg": float, "ramp_s": float}
DEFAULT_TOPICS = ("/amb/*", "/clock", "/diagnostics", "/rosout")
#: Placeholders a string value may hold, replaced by the run's files when it runs.
PLACEHOLDERS = ("controller", "addon_file", "second_controller")
#: What a timeline action's parameter call is expected to do.
EXPECT = ("accepted", "refused")
#: A run's ``fault`` block: the driver's fault.* parameters without the prefix (the sample is settle_s).
FAULT_FIELDS = {spec.name.removeprefix("fault."): spec for spec in FAULT_PARAMETERS if spec.name != "fault.at_sample"}
_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")
_NAME = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")


class ScenarioError(AmbDriverError, ValueError):
    """A scenario file is malformed: names the file, the line and the field."""


@dataclass(frozen=True)
class Action:
    """A parameter change of ``node`` at simulated time ``at_s``, made through its parameter service."""

    at_s: float
    node: str
    values: dict[str, Any]
    expect: str = "accepted"    # or "refused"


@dataclass(frozen=True)
class Excitation:
    """A reference excitation from ``at_s`` for ``duration_s`` (sec. 2.3): amb_ident's
    identification recorder with ``parameters`` (signal, amplitude_m, band_low_hz, ...; it checks
    them at start), recording its experiment bag for ``identify bag``."""

    at_s: float
    duration_s: float
    parameters: dict[str, Any]


@dataclass(frozen=True)
class Run:
    """One graph run of a scenario."""

    name: str
    spin_hz: float = 0.0
    settle_s: float = 1.0
    duration_s: float = 0.5
    seed: int = 0
    addon: dict[str, Any] | None = None      # amb_addon parameters (mode, design_file)
    orbit: dict[str, Any] | None = None      # orbit fields (ORBIT_FIELDS)
    monitor: dict[str, Any] | None = None    # amb_fault_monitor parameters
    driver: dict[str, Any] = field(default_factory=dict)
    stabilizer: dict[str, Any] = field(default_factory=dict)
    references: tuple[tuple[float, tuple[float, ...]], ...] = ()   # (at_s, positions m)
    timeline: tuple[Action, ...] = ()
    labels: dict[str, str] = field(default_factory=dict)
    fault: dict[str, Any] | None = None      # injected at settle_s: kind and the other FAULT_FIELDS
    excitation: Excitation | None = None

    def driver_parameters(self, rate_hz: float) -> dict[str, Any]:
        """The driver's start-up parameters of this run: ``driver`` and the fault, if any, as
        ``fault.*`` parameters injected at the settle sample."""
        fault = {f"fault.{k}": v for k, v in (self.fault or {}).items()}
        if fault:
            fault["fault.at_sample"] = int(round(self.settle_s * rate_hz))
        return {**self.driver, **fault}


@dataclass(frozen=True)
class MonitorCalibration:
    """The fault monitor's residual threshold from clean offline runs of table 3's four conditions
    (``amb_control.fault_calibration``): ``margin`` times the largest clean residual peak."""

    duration_s: float = 1.0
    margin: float = 1.5
    seed: int = 1
    mode: str = "repetitive"    # the add-on running in the calibration runs


@dataclass(frozen=True)
class Identification:
    """The closed-loop identification of sec. 2.3-2.4 as a scenario (``identify run|whirl``): its
    records come from an excitation plan, each on its own graph with the identification recorder,
    then the offline pipeline. ``plan`` is None for ``amb_ident.excitation.default_plan()``, else
    the mapping of ``ExperimentPlan.to_mapping`` (checked by amb_ident when it runs; ``plan_at``
    is its ``file:line`` for that error)."""

    kind: str = "plan"                          # "plan" (identify run) or "whirl" (identify whirl)
    plan: dict[str, Any] | None = None
    plan_at: str = ""
    seed: int = 0
    order: int | None = None                    # high-order ARX lags (the pipeline's default)
    reduce: int | None = None                   # reduced states (the pipeline's default)
    speeds_hz: tuple[float, ...] = (0.0, 200.0, 400.0)   # whirl: spin speeds
    mode_hz: float = 1100.0                     # whirl: the bending mode


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file."""

    name: str
    description: str
    rig: str                        # rig file for the driver; '' the built-in spindle
    controller: str                 # 'commissioning', 'addon_pair' or a controller file
    addon_file: str                 # '' for the pair's (or none)
    metrics: tuple[str, ...]
    topics: tuple[str, ...]
    runs: tuple[Run, ...]
    source: Path | None = None
    monitor_calibration: MonitorCalibration | None = None
    identification: Identification | None = None

    def run(self, name: str) -> Run:
        for r in self.runs:
            if r.name == name:
                return r
        raise KeyError(name)


class _Checker:
    """Reads typed fields out of the loaded document, raising ScenarioError with file:line.

    ``lines`` are the records builder's (``records.yaml_lines``: a field path's line); a scenario is
    read by hand rather than as one record, since its runs inherit unset fields from ``defaults``
    and its node parameters are checked against the nodes' own specs."""

    def __init__(self, source: str, lines: dict[str, int]) -> None:
        self.source, self.lines = source, lines

    def fail(self, path: tuple, reason: str) -> ScenarioError:
        return ScenarioError(f"{self.where(path)}: {self.name(path)}: {reason}")

    def where(self, path: tuple) -> str:
        """``file:line`` of the field at ``path`` (of its nearest enclosing field)."""
        return records.where_in(self.source, self.lines, self.name(path))

    @staticmethod
    def name(path: tuple) -> str:
        text = ""
        for p in path:
            text += f"[{p}]" if isinstance(p, int) else (f".{p}" if text else str(p))
        return text or "(document)"

    def mapping(self, value: Any, path: tuple, known: set[str], required: tuple[str, ...] = ()) -> dict:
        if not isinstance(value, dict):
            raise self.fail(path, f"got {type(value).__name__}; accepted: a mapping")
        for key in value:
            if key not in known:
                raise self.fail(path + (key,), f"unknown field; known: {', '.join(sorted(known))}")
        for key in required:
            if key not in value:
                raise self.fail(path, f"missing field {key!r}")
        return value

    def number(self, value: Any, path: tuple, lo: float, hi: float, lo_open: bool = False,
               integer: bool = False) -> float:
        kind = "an integer" if integer else "a number"
        accepted = f"{kind} in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
        ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok_type:
            raise self.fail(path, f"got {value!r}; accepted: {accepted}")
        if not math.isfinite(value) or value < lo or value > hi or (lo_open and value == lo):
            raise self.fail(path, f"got {value!r}; accepted: {accepted}")
        return int(value) if integer else float(value)

    def text(self, value: Any, path: tuple, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(value, str) or (choices is not None and value not in choices):
            accepted = "one of " + ", ".join(repr(c) for c in choices) if choices else "a string"
            raise self.fail(path, f"got {value!r}; accepted: {accepted}")
        return value

    def parameters(self, value: Any, path: tuple) -> dict[str, Any]:
        """Node parameters: names to scalars or lists of strings (the node checks the ranges)."""
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise self.fail(path, f"got {type(value).__name__}; accepted: a mapping of parameter names to values")
        for key, v in value.items():
            scalar = isinstance(v, (bool, int, float, str))
            strings = isinstance(v, list) and v and all(isinstance(x, str) for x in v)
            if not isinstance(key, str) or not (scalar or strings):
                raise self.fail(path + (key,), f"got {v!r}; accepted: a bool, number, string or list of strings")
            if isinstance(v, float) and not math.isfinite(v):
                raise self.fail(path + (key,), f"got {v!r}; accepted: a finite number")
            for text in ([v] if isinstance(v, str) else v if isinstance(v, list) else []):
                for name in _PLACEHOLDER.findall(text):
                    if name not in PLACEHOLDERS:
                        raise self.fail(path + (key,), f"unknown placeholder {{{name}}}; accepted: "
                                        + ", ".join(f"{{{p}}}" for p in PLACEHOLDERS))
        return dict(value)


# --- loading ---------------------------------------------------------------------------------

RUN_FIELDS = {"name", "spin_hz", "settle_s", "duration_s", "seed", "addon", "orbit", "monitor", "driver",
              "stabilizer", "references", "timeline", "labels", "fault", "excitation"}
#: Recorder parameters a run's excitation may not set: the scenario sets them.
EXCITATION_SET = ("autostart", "start_sample", "exit_when_done", "bag_path", "sample_time_s", "use_sim_time")
TOP_FIELDS = {"scenario", "version", "description", "rig", "controller", "addon_file", "metrics", "record", "defaults",
              "runs", "monitor_calibration", "identification"}
IDENTIFICATION_KINDS = ("plan", "whirl")


def _fault(c: _Checker, value: Any, path: tuple) -> dict[str, Any]:
    value = c.mapping(value, path, set(FAULT_FIELDS), required=("kind",))
    out: dict[str, Any] = {}
    for key, v in value.items():
        spec = FAULT_FIELDS[key]
        if spec.kind is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        reason = spec.check(v)
        if reason is not None:
            raise c.fail(path + (key,), reason.split(": ", 1)[1])
        out[key] = v
    if out["kind"] == "none":
        raise c.fail(path + ("kind",), "got 'none'; accepted: one of "
                     + ", ".join(repr(k) for k in FAULT_FIELDS["kind"].choices if k != "none")
                     + " (leave the fault out for a clean run)")
    return out


def _identification(c: _Checker, value: Any, path: tuple, max_spin: float, Ts: float) -> Identification:
    value = c.mapping(value, path, {"kind", "plan", "seed", "order", "reduce", "speeds_hz", "mode_hz"})
    d = Identification()
    kind = c.text(value.get("kind", d.kind), path + ("kind",), IDENTIFICATION_KINDS)
    plan = value.get("plan", "default")
    if plan != "default" and not isinstance(plan, dict):
        raise c.fail(path + ("plan",), f"got {plan!r}; accepted: default, or a plan {{Ts, settle_s, gap_s, "
                     "experiments: [...]}} (the layout `identify plan` prints)")
    if kind == "whirl" and "plan" in value:
        raise c.fail(path + ("plan",), "a whirl's multisines come from mode_hz; no plan")
    for key in ("speeds_hz", "mode_hz") if kind == "plan" else ():
        if key in value:
            raise c.fail(path + (key,), "only for kind: whirl")
    speeds = value.get("speeds_hz", list(d.speeds_hz))
    if not isinstance(speeds, list) or not speeds:
        raise c.fail(path + ("speeds_hz",), f"got {speeds!r}; accepted: a list of spin speeds in [0, {max_spin:g}] Hz")
    optional = {}
    for key, lo, hi in (("order", 1, 1000), ("reduce", 4, 500)):
        if value.get(key) is not None:
            optional[key] = c.number(value[key], path + (key,), lo, hi, integer=True)
    return Identification(
        kind=kind, plan=None if plan == "default" else dict(plan),
        plan_at=c.where(path + ("plan",)),
        seed=c.number(value.get("seed", d.seed), path + ("seed",), 0, 2**31 - 1, integer=True),
        speeds_hz=tuple(c.number(v, path + ("speeds_hz", i), 0.0, max_spin) for i, v in enumerate(speeds)),
        mode_hz=c.number(value.get("mode_hz", d.mode_hz), path + ("mode_hz",), 0.0, 0.5 / Ts, lo_open=True),
        **optional)


def _excitation(c: _Checker, value: Any, path: tuple, end_s: float) -> Excitation:
    value = c.parameters(value, path)
    for key in ("at_s", "duration_s"):
        if key not in value:
            raise c.fail(path, f"missing field {key!r}")
    at = c.number(value.pop("at_s"), path + ("at_s",), 0.0, end_s)
    duration = c.number(value.pop("duration_s"), path + ("duration_s",), 0.0, end_s - at, lo_open=True)
    for key in EXCITATION_SET:
        if key in value:
            raise c.fail(path + (key,), "set by the scenario (at_s, the run's record); not an excitation parameter")
    if not value.get("signal"):
        raise c.fail(path, "missing field 'signal' (prbs, multisine, noise or hammer)")
    return Excitation(at, duration, value)


def _calibration(c: _Checker, value: Any, path: tuple) -> MonitorCalibration:
    value = c.mapping(value, path, {"duration_s", "margin", "seed", "mode"})
    d = MonitorCalibration()
    return MonitorCalibration(
        duration_s=c.number(value.get("duration_s", d.duration_s), path + ("duration_s",), 0.0, 600.0, lo_open=True),
        margin=c.number(value.get("margin", d.margin), path + ("margin",), 1.0, 100.0, lo_open=True),
        seed=c.number(value.get("seed", d.seed), path + ("seed",), 0, 2**31 - 1, integer=True),
        mode=c.text(value.get("mode", d.mode), path + ("mode",), addon_kinds()))  # any registered add-on kind


def _orbit(c: _Checker, value: Any, path: tuple, Ts: float) -> dict[str, Any]:
    value = c.mapping(value, path, set(ORBIT_FIELDS), required=("frequency_hz",))
    out: dict[str, Any] = {}
    for key, kind in ORBIT_FIELDS.items():
        if key not in value:
            continue
        if kind is str:
            choices = {"shape": ("circle", "oval"), "motion": ("rotational", "translational")}[key]
            out[key] = c.text(value[key], path + (key,), choices)
        else:
            lo, hi, lo_open = {"frequency_hz": (0.0, 0.5 / Ts, True), "amplitude_um": (0.0, 100.0, True),
                               "oval_ratio": (0.0, 10.0, True), "phase_deg": (-360.0, 360.0, False),
                               "ramp_s": (0.0, 3600.0, False)}[key]
            out[key] = c.number(value[key], path + (key,), lo, hi, lo_open=lo_open)
            if key == "frequency_hz" and out[key] >= hi:
                raise c.fail(path + (key,), f"got {out[key]!r}; accepted: below the Nyquist frequency {hi:g} Hz")
    return out


def _run(c: _Checker, value: Any, path: tuple, defaults: dict, max_spin: float, Ts: float) -> Run:
    value = c.mapping(value, path, RUN_FIELDS, required=("name",))
    merged = {**defaults, **value}
    name = c.text(value["name"], path + ("name",))
    if not _NAME.match(name):
        raise c.fail(path + ("name",), f"got {name!r}; accepted: letters, digits, _ . - and / between parts")

    def where(key: str) -> tuple:
        return path + (key,) if key in value else ("defaults", key)

    spin = c.number(merged.get("spin_hz", 0.0), where("spin_hz"), 0.0, max_spin)
    settle = c.number(merged.get("settle_s", 1.0), where("settle_s"), 0.0, 60.0)
    duration = c.number(merged.get("duration_s", 0.5), where("duration_s"), 0.0, 3600.0, lo_open=True)
    seed = c.number(merged.get("seed", 0), where("seed"), 0, 2**31 - 1, integer=True)
    end_s = settle + duration
    addon = None
    if merged.get("addon") is not None:
        addon = c.parameters(merged["addon"], where("addon"))
        c.text(addon.get("mode"), where("addon") + ("mode",), (OFF,) + addon_kinds())
    orbit = _orbit(c, merged["orbit"], where("orbit"), Ts) if merged.get("orbit") is not None else None
    monitor = c.parameters(merged["monitor"], where("monitor")) if merged.get("monitor") is not None else None
    driver = c.parameters(merged.get("driver"), where("driver"))
    stabilizer = c.parameters(merged.get("stabilizer"), where("stabilizer"))
    for key, params in (("driver", driver), ("stabilizer", stabilizer)):
        if "max_samples" in params or "controller_file" in params and key == "stabilizer":
            bad = "max_samples" if "max_samples" in params else "controller_file"
            raise c.fail(where(key) + (bad,), "set by the scenario (duration_s, controller); not a run parameter")
    references = []
    refs = merged.get("references") or []
    if not isinstance(refs, list):
        raise c.fail(where("references"), "accepted: a list of {at_s, positions_um: [V13, W13, V24, W24]}")
    for i, ref in enumerate(refs):
        rp = where("references") + (i,)
        ref = c.mapping(ref, rp, {"at_s", "positions_um"}, required=("at_s", "positions_um"))
        at = c.number(ref["at_s"], rp + ("at_s",), 0.0, end_s)
        pos = ref["positions_um"]
        if not isinstance(pos, list) or len(pos) != 4:
            raise c.fail(rp + ("positions_um",), f"got {pos!r}; accepted: four numbers, um (V13, W13, V24, W24)")
        references.append((at, tuple(c.number(p, rp + ("positions_um", j), -100.0, 100.0) * 1e-6
                                     for j, p in enumerate(pos))))
    timeline = []
    actions = merged.get("timeline") or []
    if not isinstance(actions, list):
        raise c.fail(where("timeline"), "accepted: a list of {at_s, node, set: {parameter: value}}")
    present = {"amb_driver", "amb_stabilizer"} | ({"amb_addon"} if addon is not None else set()) \
        | ({"amb_reference"} if orbit is not None else set()) | ({"amb_fault_monitor"} if monitor is not None else set())
    for i, act in enumerate(actions):
        ap = where("timeline") + (i,)
        act = c.mapping(act, ap, {"at_s", "node", "set", "expect"}, required=("at_s", "node", "set"))
        at = c.number(act["at_s"], ap + ("at_s",), 0.0, end_s)
        if at >= end_s:
            raise c.fail(ap + ("at_s",), f"got {at!r}; accepted: before the end of the run ({end_s:g} s)")
        node = c.text(act["node"], ap + ("node",), tuple(NODES.values()))
        if node not in present:
            raise c.fail(ap + ("node",), f"{node} is not in this run (it has {', '.join(sorted(present))})")
        values = c.parameters(act["set"], ap + ("set",))
        if not values:
            raise c.fail(ap + ("set",), "accepted: at least one parameter")
        expect = c.text(act.get("expect", "accepted"), ap + ("expect",), EXPECT)
        timeline.append(Action(at, node, values, expect))
    labels = merged.get("labels") or {}
    if not isinstance(labels, dict) or not all(isinstance(v, (str, int, float)) for v in labels.values()):
        raise c.fail(where("labels"), "accepted: a mapping of names to strings")
    fault = _fault(c, merged["fault"], where("fault")) if merged.get("fault") is not None else None
    excitation = (_excitation(c, merged["excitation"], where("excitation"), end_s)
                  if merged.get("excitation") is not None else None)
    if fault is not None and any(k.startswith("fault.") for k in driver):
        bad = next(k for k in driver if k.startswith("fault."))
        raise c.fail(where("driver") + (bad,), "set by the run's fault block (injected at settle_s); "
                     "not a driver parameter here")
    return Run(name, spin, settle, duration, seed, addon, orbit, monitor, driver, stabilizer, tuple(references),
               tuple(sorted(timeline, key=lambda a: a.at_s)), {str(k): str(v) for k, v in labels.items()}, fault,
               excitation)


def parse_scenario(text: str, source: str = "<scenario>", metrics: dict[str, str] | None = None) -> Scenario:
    """Validate a scenario document; ``metrics`` are the metric names accepted (name -> meaning)."""
    if metrics is None:
        from amb_bringup.run_metrics import METRICS as metrics
    try:
        composed = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark, context = getattr(err, "problem_mark", None), getattr(err, "context_mark", None)
        where = f"{source}:{mark.line + 1}" if mark is not None else source
        started = f"; {err.context} started at line {context.line + 1}" if context is not None else ""
        raise ScenarioError(f"{where}: not valid YAML ({getattr(err, 'problem', None) or err}{started})") from None
    c = _Checker(source, records.yaml_lines(composed) if composed is not None else {})
    data = c.mapping(data, (), TOP_FIELDS, required=("scenario",))
    version = data.get("version", SCENARIO_VERSION)
    if version != SCENARIO_VERSION:
        raise c.fail(("version",), f"got {version!r}; accepted: {SCENARIO_VERSION}")
    name = c.text(data["scenario"], ("scenario",))
    controller = c.text(data.get("controller", "addon_pair"), ("controller",))
    addon_file = c.text(data.get("addon_file", ""), ("addon_file",))
    listed = data.get("metrics", ["rms_um"])
    if not isinstance(listed, list) or not listed:
        raise c.fail(("metrics",), f"accepted: a list of metric names out of {', '.join(metrics)}")
    for i, m in enumerate(listed):
        c.text(m, ("metrics", i), tuple(metrics))
    topics: tuple[str, ...] = DEFAULT_TOPICS
    if "record" in data:
        rec = c.mapping(data["record"], ("record",), {"topics"})
        t = rec.get("topics")
        if not isinstance(t, list) or not t or not all(isinstance(x, str) and x.startswith("/") for x in t):
            raise c.fail(("record", "topics"), f"got {t!r}; accepted: a list of topic names, a trailing * "
                         "matches a prefix")
        topics = tuple(t)
    defaults = c.mapping(data.get("defaults") or {}, ("defaults",), RUN_FIELDS - {"name"})
    rig_file = c.text(data.get("rig", ""), ("rig",))
    try:
        rig = load_rig(rig_file or None)
    except (OSError, AmbDriverError) as err:
        raise c.fail(("rig",), f"{rig_file}: {err}") from None
    if "identification" in data:
        for key in ("runs", "defaults", "metrics", "record", "monitor_calibration", "addon_file"):
            if key in data:
                raise c.fail((key,), "not for an identification scenario (its records come from the plan; "
                             "the pipeline reports its own figures)")
        controller = c.text(data.get("controller", "commissioning"), ("controller",))
        if controller != "commissioning" and not controller.endswith(".npz"):
            raise c.fail(("controller",), f"got {controller!r}; accepted: commissioning or a controller file "
                         "(.npz) to identify under")
        ident = _identification(c, data["identification"], ("identification",), rig.spin.max_speed_hz, rig.Ts)
        return Scenario(name, str(data.get("description", "")), rig_file, controller, "", (), (), (),
                        identification=ident)
    if "runs" not in data:
        raise c.fail((), "missing field 'runs' (or 'identification' for an identification scenario)")
    runs_data = data["runs"]
    if not isinstance(runs_data, list) or not runs_data:
        raise c.fail(("runs",), "accepted: a non-empty list of runs")
    runs = tuple(_run(c, r, ("runs", i), defaults, rig.spin.max_speed_hz, rig.Ts) for i, r in enumerate(runs_data))
    seen: set[str] = set()
    for i, r in enumerate(runs):
        if r.name in seen:
            raise c.fail(("runs", i, "name"), f"{r.name!r} is used twice; run names must be unique")
        seen.add(r.name)
    if controller not in CONTROLLERS and not controller.endswith(".npz"):
        raise c.fail(("controller",), f"got {controller!r}; accepted: one of {', '.join(CONTROLLERS)} or a "
                     "controller file (.npz)")
    if any(r.addon is not None and r.addon.get("mode") != "off" for r in runs) and controller.endswith(".npz") \
            and not addon_file and not all("design_file" in (r.addon or {}) for r in runs if r.addon):
        raise c.fail(("addon_file",), "required with a controller file when a run has an add-on (an add-on is "
                     "designed for one LQGi)")
    for i, r in enumerate(runs):
        if "rig_file" in r.driver:
            raise c.fail(("runs", i, "driver", "rig_file"), "set by the scenario's rig field; not a run parameter")
    calibration = (_calibration(c, data["monitor_calibration"], ("monitor_calibration",))
                   if data.get("monitor_calibration") is not None else None)
    if calibration is not None and not any(r.monitor is not None for r in runs):
        raise c.fail(("monitor_calibration",), "no run has a monitor to calibrate")
    return Scenario(name, str(data.get("description", "")), rig_file, controller, addon_file, tuple(listed), topics,
                    runs, monitor_calibration=calibration)


def load_scenario(path: Path | str, metrics: dict[str, str] | None = None) -> Scenario:
    """Read and validate a scenario file; ``ScenarioError`` names the line and field."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read it ({err.strerror or err})") from None
    scenario = parse_scenario(text, str(path), metrics)
    return Scenario(**{**scenario.__dict__, "source": path})


def builtin_scenario_dir() -> Path:
    """Where the scenario files shipped with amb_driver are installed (share/amb_driver/scenarios)."""
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("amb_bringup")) / "scenarios"


def resolve_scenario(name_or_path: str) -> Path:
    """A scenario file path, or the shipped scenario of that name (``table3`` -> .../table3.yaml)."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return path
    shipped = builtin_scenario_dir() / f"{name_or_path}.yaml"
    if shipped.is_file():
        return shipped
    known = sorted(p.stem for p in builtin_scenario_dir().glob("*.yaml"))
    raise ScenarioError(f"{name_or_path}: no such file and no shipped scenario of that name "
                        f"(shipped: {', '.join(known)})")
