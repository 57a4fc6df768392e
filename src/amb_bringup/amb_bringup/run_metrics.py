"""The figures of merit of one experiment run, computed from per-sample arrays (tables 3.1-3.2, sec. 3.4)
and from the run's controller switches and fault verdicts (sec. 4.4).

One pure module (numpy only) so that the live experiment runner, which computes them from what it
received on the graph, and the ``report`` tool, which computes them from the run's bag alone, get
the same floats from the same samples. ``arrays_from_bag`` turns a recorded run back into those
arrays; it reads bags through ``amb_driver.framework.bags`` and never imports rclpy.

The event metrics express the controller-swap and fault-detection experiments of sec. 4.4 (fig.
4.14: on a detected fault the add-on is disconnected and the LQGi alone keeps the rotor levitated):
the error transient after each applied switch and the steady error before the next, and whether,
how soon and with which code the fault monitor raised its alarm and the add-on went off. They come
from the /amb/switch and /amb/fault events in ``RunArrays.switches`` and ``RunArrays.faults``, so
the live run and its bag give the same figures.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from amb_driver.framework.bags import RUN_KEY
from amb_driver.framework.sample_inputs import held
from amb_driver.rig import AXES

#: The sample time assumed for a bag without its run description: the rig's 10 kHz.
DEFAULT_TS = 1e-4

#: The ``custom_data`` key of a run bag's ``metadata.yaml`` holding the run description (JSON).

#: Recorded topics the arrays come from.
SENSORS_TOPIC = "/amb/sensors"
CURRENTS_TOPIC = "/amb/currents"
REFERENCE_TOPIC = "/amb/reference"
CORRECTION_TOPIC = "/amb/addon/correction"
SWITCH_TOPIC = "/amb/switch"
FAULT_TOPIC = "/amb/fault"
ESTIMATES_TOPIC = "/amb/addon/estimates"  # amb_control.nodes.addon_node.ESTIMATES_TOPIC

#: The node whose /amb/fault verdicts are the fault detection of sec. 4.4 (the driver's own
#: watchdog verdicts on the same topic do not count as alarms).
MONITOR_NODE = "amb_fault_monitor"
#: The add-on node, whose switch to "off" is the reconfiguration of fig. 4.14.
ADDON_NODE = "amb_addon"
#: The window after an applied switch its transient is measured over, and the window before the
#: next switch (or the run's end) the steady error is measured over, s.
SWITCH_WINDOW_S = 0.1

#: FaultStatus levels (amb_msgs/FaultStatus).
_WARN, _FAULT = 1, 2

#: The metric names ``compute_metrics`` accepts, each with what it is.
METRICS: dict[str, str] = {
    "rms_um": "per axis, RMS tracking error r - y after settling, um (tables 3.1-3.2)",
    "max_rms_um": "worst axis of rms_um, um (secs. 3.4.2-3.4.3)",
    "peak_um": "largest |r - y| over the samples after settling and the four axes, um",
    "effort_a": "per axis, RMS control current after settling, A (sec. 3.4.4)",
    "effort_total_a": "root-sum-square of effort_a over the four axes, A (sec. 3.4.4)",
    "samples": "sensor samples measured after settling (those present in the record)",
    "touchdown": "whether any sensor sample of the whole run (settling included) flagged touchdown",
    "lost_samples": "samples of the whole run (settling included) missing positions or currents",
    "switches_applied": "controller switches applied (/amb/switch 'applied') after settling (sec. 4.4)",
    "switches_rejected": "controller switch requests rejected (/amb/switch 'rejected') after settling",
    "switch_transients_um": "per applied switch after settling, peak |r - y| over SWITCH_WINDOW_S "
                            "from its sample, um: [{sample, node, active, peak_um}]",
    "worst_transient_um": "largest of switch_transients_um's peaks, um (NaN without switches)",
    "steady_peak_um": "per stretch between applied switches after settling, peak |r - y| over its "
                      "last SWITCH_WINDOW_S, um: [{from, to, peak_um}]",
    "steady_worst_um": "largest of steady_peak_um's peaks, um",
    "alarms": "FAULT verdicts of the fault monitor after settling (a fault run's injection) (sec. 4.4)",
    "alarms_before": "FAULT verdicts of the fault monitor before settling (false alarms)",
    "warnings": "WARN verdicts of the fault monitor after settling",
    "fault_detected": "whether the monitor raised a FAULT after settling and none before (sec. 4.4)",
    "detection_latency_ms": "from settling (the injection) to the monitor's first FAULT, ms",
    "alarm_code": "code of the monitor's first FAULT after settling ('' without one)",
    "addon_off_after_ms": "from settling to the add-on's first switch to 'off' at or after the "
                          "first alarm, ms (fig. 4.14)",
    "chatter": "whether the fault monitor reported chatter (a FAULT 'chatter') after settling (sec. 4.3)",
    "chatter_hz": "the frequency of the first chatter the monitor reported after settling, Hz (NaN without)",
    "form_error_um": "the bore's form error against the commanded profile over the cut's last "
                     "revolutions, RMS, um (amb_driver.cutting.machined_bore; NaN without a cut that long, "
                     "or without the encoder angle and the load cell in the arrays)",
    "form_error_pv_um": "the same form error, peak to valley, um",
    "retract_after_ms": "from settling (a fault run's injection) to the sample from which the load cell "
                        "reads no cutting force to the run's end, ms (NaN if the tool never left the cut)",
}


#: The metrics counted from /amb/switch and from /amb/fault events.
SWITCH_METRICS = {"switches_applied", "switches_rejected", "switch_transients_um", "worst_transient_um",
                  "steady_peak_um", "steady_worst_um", "addon_off_after_ms"}
FAULT_METRICS = {"alarms", "alarms_before", "warnings", "fault_detected", "detection_latency_ms", "alarm_code",
                 "addon_off_after_ms", "chatter", "chatter_hz"}
#: The metrics that need the encoder angle and the load cell (``RunArrays.encoder_angle``, ``tip_force``).
CUT_METRICS = {"form_error_um", "form_error_pv_um", "retract_after_ms"}


@dataclass(frozen=True)
class SwitchEvent:
    """A controller switch reported on /amb/switch (amb_msgs/ControllerSwitch)."""

    # See the .msg: for "applied" the first sample the new configuration's output is for.
    sample: int
    node: str                   # "amb_stabilizer", "amb_addon"
    event: str                  # "started", "accepted", "applied", "rejected"
    parameters: tuple[str, ...]
    new_values: tuple[str, ...]
    reason: str
    # What runs afterwards: add-on "off" or "<mode> from <file>", stabilizer the controller file.
    active: str


@dataclass(frozen=True)
class FaultEvent:
    """A health verdict on /amb/fault (amb_msgs/FaultStatus)."""

    sample: int
    level: int                  # 0 OK, 1 WARN, 2 FAULT
    code: str
    source: str                 # node that raised it
    detail: str
    frequency_hz: float = 0.0   # of the oscillation it found (chatter); 0 when none


@dataclass(frozen=True)
class RunArrays:
    """Every sample of one run, indexed by sample k = 0..n-1; NaN where a sample was not received.

    ``references`` and ``corrections`` are as the stabilizer uses them: each message held from its
    sample on, zero before the first (see ``held``); zeros when the run had none. ``touchdown`` is
    whether any sensor sample flagged a touchdown (None: not known), not per sample here, so that
    ``compute_metrics`` can report it; likewise ``switches`` and ``faults``, the /amb/switch and
    /amb/fault events in the order received (empty when the run had none).
    """

    samples: np.ndarray      # (n,) sample indices
    positions: np.ndarray    # (n, 4) m, axis order AXES
    currents: np.ndarray     # (n, 4) A
    references: np.ndarray   # (n, 4) m, held
    corrections: np.ndarray  # (n, 4) m, held
    tip: np.ndarray          # (n, 2) m
    spin_hz: np.ndarray      # (n,) Hz
    Ts: float                # s
    touchdown: bool | None = None
    switches: tuple[SwitchEvent, ...] = ()
    faults: tuple[FaultEvent, ...] = ()
    encoder_angle: np.ndarray | None = None  # (n,) rad; for the cutting metrics (None: not kept)
    tip_force: np.ndarray | None = None      # (n, 2) N, the load cell's (the cut's force)
    housing_accel: np.ndarray | None = None  # (n, 2) m/s^2, the housing accelerometer's (None: not kept)
    #: The add-on's published estimates (/amb/addon/estimates, ch. 6): sample -> the values after it
    #: (the adaptive internal model: the frequencies, then their spreads, Hz; ch. 7: the predictions
    #: target, then its error), every 100 samples while an estimating add-on ran.
    estimates: dict[int, tuple[float, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.samples)
        shapes = {"positions": (n, 4), "currents": (n, 4), "references": (n, 4),
                  "corrections": (n, 4), "tip": (n, 2), "spin_hz": (n,), "encoder_angle": (n,), "tip_force": (n, 2),
                  "housing_accel": (n, 2)}
        for name, shape in shapes.items():
            if getattr(self, name) is None and name in ("encoder_angle", "tip_force", "housing_accel"):
                continue
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"RunArrays.{name}: shape {got}, expected {shape} for {n} samples")
        if not (np.isfinite(self.Ts) and self.Ts > 0):
            raise ValueError(f"RunArrays.Ts: {self.Ts!r} s; accepted: a positive sample time")

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.samples)

    def errors(self) -> np.ndarray:
        """The tracking error r - y per sample and axis, m."""
        return self.references - self.positions


def _rms(column: np.ndarray) -> float:
    x = np.ascontiguousarray(column[np.isfinite(column)])
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def _per_axis(values: np.ndarray, scale: float) -> dict[str, float]:
    return {axis: _rms(values[:, i]) * scale for i, axis in enumerate(AXES)}


def peak_um(errors: np.ndarray) -> float:
    """Largest |r - y| over the (finite) samples and axes, um; NaN without samples."""
    x = np.abs(errors[np.all(np.isfinite(errors), axis=1)])
    return float(np.max(x) * 1e6) if len(x) else float("nan")


def _values(per_axis: Mapping[str, float]) -> np.ndarray:
    return np.array(list(per_axis.values()), dtype=float)


def _max(per_axis: Mapping[str, float]) -> float:
    return float(np.max(_values(per_axis)))


def _touchdown(arrays: RunArrays) -> bool:
    if arrays.touchdown is None:
        raise ValueError("metric 'touchdown': not known for these arrays (RunArrays.touchdown is None)")
    return bool(arrays.touchdown)


def _finite_max(values: Sequence[float]) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(max(finite)) if finite else float("nan")


def _first(events: Sequence[Any]) -> Any:
    """The event with the lowest sample (of several for one sample the first received), or None."""
    return min(events, key=lambda e: e.sample) if events else None


def _switch_window(Ts: float) -> int:
    """SWITCH_WINDOW_S in samples (at least one)."""
    return max(int(round(SWITCH_WINDOW_S / Ts)), 1)


def compute_metrics(arrays: RunArrays, names: Sequence[str], settle_samples: int) -> dict[str, Any]:
    """The metrics ``names`` (keys of ``METRICS``) of a run over the samples from ``settle_samples`` on.

    Per-axis metrics are ``{axis: float}`` in ``AXES`` order, the others plain floats (``samples``
    an int, ``touchdown`` a bool from ``arrays.touchdown``). Samples missing from the record (NaN)
    are left out; a metric over no samples is NaN. Raises ValueError for an unknown name (listing
    the accepted ones) or a settle that leaves no sample.

    The event metrics (sec. 4.4) count the events of ``arrays.switches`` and ``arrays.faults`` at
    samples from the settle on; in a fault run the settle is the injection sample, so alarms before
    it are false alarms and latencies are measured from it. Counts are ints, ``fault_detected`` a
    bool, ``alarm_code`` a str, and ``switch_transients_um``/``steady_peak_um`` lists of dicts of
    plain values (JSON as they are); a latency or peak without its event is NaN. The windows are
    ``SWITCH_WINDOW_S`` rounded to samples.
    """
    unknown = [name for name in names if name not in METRICS]
    if unknown:
        raise ValueError(f"unknown metric {unknown[0]!r}; accepted: {', '.join(METRICS)}")
    settle = int(settle_samples)
    if arrays.n == 0:
        raise ValueError("the run has no samples to compute metrics over")
    if settle < 0 or settle >= arrays.n:
        raise ValueError(f"settle_samples {settle_samples} leaves no sample of the run's {arrays.n}; "
                         f"accepted: 0 to {arrays.n - 1}")
    errors = arrays.errors()[settle:]
    currents = arrays.currents[settle:]
    present = np.all(np.isfinite(arrays.positions[settle:]), axis=1)
    Ts, n, w = arrays.Ts, arrays.n, _switch_window(arrays.Ts)
    applied = [e for e in arrays.switches if e.event == "applied" and e.sample >= settle]
    monitor = [f for f in arrays.faults if f.source == MONITOR_NODE]
    alarms = [f for f in monitor if f.level == _FAULT and f.sample >= settle]
    first_alarm = _first(alarms)
    cache: dict[str, Any] = {}

    def rms_um() -> dict[str, float]:
        if "rms_um" not in cache:
            cache["rms_um"] = _per_axis(errors, 1e6)
        return cache["rms_um"]

    def effort_a() -> dict[str, float]:
        if "effort_a" not in cache:
            cache["effort_a"] = _per_axis(currents, 1.0)
        return cache["effort_a"]

    def transients() -> list[dict[str, Any]]:
        if "transients" not in cache:
            all_errors = arrays.errors()
            cache["transients"] = [
                {"sample": int(e.sample), "node": e.node, "active": e.active,
                 "peak_um": peak_um(all_errors[e.sample:e.sample + w])} for e in applied]
        return cache["transients"]

    def steady() -> list[dict[str, Any]]:
        if "steady" not in cache:
            all_errors = arrays.errors()
            cuts = sorted({int(e.sample) for e in applied if settle < e.sample < n})
            edges = [settle, *cuts, n]
            cache["steady"] = [{"from": a, "to": b, "peak_um": peak_um(all_errors[max(a, b - w):b])}
                               for a, b in zip(edges[:-1], edges[1:])]
        return cache["steady"]

    def addon_off_after_ms() -> float:
        if first_alarm is None:
            return float("nan")
        off = _first([e for e in arrays.switches if e.event == "applied" and e.node == ADDON_NODE
                      and e.active == "off" and e.sample >= first_alarm.sample])
        return float("nan") if off is None else (off.sample - settle) * Ts * 1e3

    def bore():
        if "bore" not in cache:
            cache["bore"] = bore_of(arrays, settle)
        return cache["bore"]

    def retract_after_ms() -> float:
        if arrays.tip_force is None:  # the load cell not kept: NaN, like a metric over no samples
            return float("nan")
        on = np.flatnonzero(np.any(np.abs(arrays.tip_force) > 0.0, axis=1))
        if on.size == 0 or on[-1] >= n - 1:
            return float("nan")
        return (max(int(on[-1]) + 1, settle) - settle) * Ts * 1e3

    chatter = _first([f for f in monitor if f.level == _FAULT and f.code == "chatter" and f.sample >= settle])

    def lost_samples() -> int:
        have = (np.all(np.isfinite(arrays.positions), axis=1)
                & np.all(np.isfinite(arrays.currents), axis=1))
        return int(np.count_nonzero(~have))

    compute: dict[str, Callable[[], Any]] = {
        "rms_um": rms_um,
        "max_rms_um": lambda: _max(rms_um()),
        "peak_um": lambda: peak_um(errors),
        "effort_a": effort_a,
        "effort_total_a": lambda: float(np.sqrt(np.sum(np.square(_values(effort_a()))))),
        "samples": lambda: int(np.count_nonzero(present)),
        "touchdown": lambda: _touchdown(arrays),
        "lost_samples": lost_samples,
        "switches_applied": lambda: len(applied),
        "switches_rejected": lambda: sum(1 for e in arrays.switches
                                         if e.event == "rejected" and e.sample >= settle),
        "switch_transients_um": transients,
        "worst_transient_um": lambda: _finite_max([t["peak_um"] for t in transients()]),
        "steady_peak_um": steady,
        "steady_worst_um": lambda: _finite_max([s["peak_um"] for s in steady()]),
        "alarms": lambda: len(alarms),
        "alarms_before": lambda: sum(1 for f in monitor if f.level == _FAULT and f.sample < settle),
        "warnings": lambda: sum(1 for f in monitor if f.level == _WARN and f.sample >= settle),
        "fault_detected": lambda: bool(alarms) and not any(
            f.level == _FAULT and f.sample < settle for f in monitor),
        "detection_latency_ms": lambda: (float("nan") if first_alarm is None
                                         else (first_alarm.sample - settle) * Ts * 1e3),
        "alarm_code": lambda: "" if first_alarm is None else first_alarm.code,
        "addon_off_after_ms": addon_off_after_ms,
        "chatter": lambda: chatter is not None,
        "chatter_hz": lambda: float("nan") if chatter is None else float(chatter.frequency_hz),
        "form_error_um": lambda: float("nan") if bore() is None else bore().form_error_rms_um,
        "form_error_pv_um": lambda: float("nan") if bore() is None else bore().form_error_pv_um,
        "retract_after_ms": retract_after_ms,
    }
    assert set(compute) == set(METRICS)
    return {name: compute[name]() for name in names}


def bore_of(arrays: RunArrays, settle: int):
    """The bore a run's cut left after ``settle`` (``amb_driver.cutting.MachinedBore``) against the
    tip the references command (a rigid rotor's, extrapolated from the front and rear references on
    the built-in rig); None without the encoder angle and the load cell, or a cut that short."""
    if arrays.encoder_angle is None or arrays.tip_force is None:
        return None
    from amb_driver.cutting import machined_bore
    from amb_driver.rig import load_rig

    angle, force = arrays.encoder_angle, arrays.tip_force
    w_f, w_r = load_rig().tip_from_sensors()
    ref = arrays.references
    commanded = w_f * ref[:, 0:2] + w_r * ref[:, 2:4]
    cutting = np.any(np.abs(np.nan_to_num(force)) > 0.0, axis=1) & (np.arange(arrays.n) >= settle)
    ok = np.isfinite(angle) & np.all(np.isfinite(arrays.tip), axis=1)
    return machined_bore(np.where(ok, angle, 0.0), np.where(ok[:, None], arrays.tip, 0.0), commanded, cutting & ok)


def amplitude_spectrum(x: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies (Hz) and single-sided amplitude of ``x`` (Hann window, mean removed, scaled so
    that a sine of amplitude A on a line shows A): the error spectra of figs. 3.13-3.15."""
    w = np.hanning(len(x))
    amp = 2.0 * np.abs(np.fft.rfft((x - np.mean(x)) * w)) / np.sum(w)
    return np.fft.rfftfreq(len(x), Ts), amp


def nest_by_run(per_run: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """``{run: {metric: value}}`` regrouped as ``{metric: {part: {part: value}}}``, the run name split
    on "/" (``"lqgi/levitate"`` -> ``["lqgi"]["levitate"]``), as ``experiment --json`` nests tables.

    Raises ValueError for an empty name part or a run name that is a prefix of another (``"a"`` and
    ``"a/b"``), which would need one key to be both a value and a table.
    """
    out: dict[str, Any] = {}
    leaves: dict[tuple[str, tuple[str, ...]], str] = {}
    for run, metrics in per_run.items():
        parts = tuple(run.split("/"))
        if any(not p for p in parts):
            raise ValueError(f"run name {run!r}: empty part between '/'")
        for metric, value in metrics.items():
            node = out.setdefault(metric, {})
            for depth, part in enumerate(parts):
                prefix = (metric, parts[:depth + 1])
                if prefix in leaves:
                    raise ValueError(f"run names {leaves[prefix]!r} and {run!r} collide in metric "
                                     f"{metric!r}: one is a prefix of the other")
                if depth == len(parts) - 1:
                    if part in node:
                        raise ValueError(f"run names collide at {run!r} in metric {metric!r}: "
                                         "one is a prefix of the other")
                    node[part] = value
                    leaves[prefix] = run
                else:
                    node = node.setdefault(part, {})
    return out


def _ranges(ranges: Sequence[tuple[int, int]], limit: int = 8) -> str:
    from amb_driver.framework.bags import sample_ranges_text

    return f"{sample_ranges_text(ranges, limit)} ({sum(b - a + 1 for a, b in ranges)} samples)"


def run_description(path: Path | str) -> tuple[dict[str, Any], list[str]]:
    """The ``amb.run`` description of a bag (``{}`` if unavailable) and why it is unavailable."""
    from amb_driver.framework.bags import bag_custom_data
    from amb_driver.errors import BagError

    path = Path(path)
    try:
        raw = bag_custom_data(path).get(RUN_KEY)
    except BagError as err:
        return {}, [f"no run description: {err}"]
    if raw is None:
        if not (path / "metadata.yaml").is_file():
            return {}, [f"no run description ('{RUN_KEY}'): the bag was not finalized and left none "
                        "in custom_data.json; run name, metrics and settling unknown"]
        return {}, [f"no run description: metadata.yaml has no '{RUN_KEY}' custom data"]
    try:
        desc = json.loads(raw)
    except json.JSONDecodeError as err:
        return {}, [f"run description '{RUN_KEY}' is not JSON ({err})"]
    if not isinstance(desc, dict):
        return {}, [f"run description '{RUN_KEY}' is not a JSON object"]
    return desc, []


def arrays_from_bag(path: Path | str) -> tuple[RunArrays, dict[str, Any], list[str]]:
    """A run's arrays from its bag alone, its ``amb.run`` description (``{}`` if missing) and problems.

    Samples are 0..n-1 with n the description's ``n_samples`` or else the highest sensor sample + 1.
    Positions, tip, spin and currents of samples not in the bag are NaN and the problems name the
    missing ranges; references and corrections are held (``held``) from every message in bag order.
    The switch and fault events are every /amb/switch and /amb/fault message in bag order, as plain
    python values; without the topic, none (said in the problems when the run's metrics count them). The
    sample time is the description's, else ``DEFAULT_TS`` (said in the problems). A topic may be
    absent; a bag that cannot be opened at all raises ``amb_driver.errors.BagError``.
    """
    from amb_driver.framework.bags import bag_status, read_samples, read_topic

    path = Path(path)
    status = bag_status(path)
    problems = list(status.problems)
    desc, why = run_description(path)
    problems += why
    try:
        Ts = float(desc["sample_time_s"])
        if not (np.isfinite(Ts) and Ts > 0):
            raise ValueError(Ts)
    except (KeyError, TypeError, ValueError):
        Ts = DEFAULT_TS
        problems.append(f"sample time unknown: {DEFAULT_TS:g} s assumed (10 kHz, the rig's rate)")
    n_known: int | None = None
    if "n_samples" in desc:
        try:
            n_known = int(desc["n_samples"])
        except (TypeError, ValueError):
            problems.append(f"run description: n_samples {desc['n_samples']!r} is not an integer")
    expected = (0, n_known - 1) if n_known else None

    def samples_of(topic: str, fields: Sequence[str]) -> dict[str, Any] | None:
        if topic not in status.types:
            return None
        out = read_samples(path, topic, fields, expected=expected)
        if out["missing"]:
            problems.append(f"{topic}: samples {_ranges(out['missing'])} missing")
        if out["duplicates"]:
            problems.append(f"{topic}: {len(out['duplicates'])} samples recorded more than once "
                            f"(first kept), first {out['duplicates'][0]}")
        return out

    wanted_cut = bool(set(desc.get("metrics", []) if isinstance(desc.get("metrics"), list) else []) & CUT_METRICS)
    # an AFC run's report plots the housing and the weights against the encoder angle (figs. 5.9-5.11)
    addon = desc.get("addon") if isinstance(desc.get("addon"), dict) else {}
    wanted_afc = addon.get("mode") == "afc" or any(
        isinstance(a, dict) and isinstance(a.get("set"), dict) and a["set"].get("mode") == "afc"
        for a in desc.get("timeline", []) if isinstance(desc.get("timeline"), list))
    angle_fields = ("encoder_angle",) if wanted_cut or wanted_afc else ()
    sensors = samples_of(SENSORS_TOPIC, ("positions", "tip", "spin_hz", "touchdown") + angle_fields
                         + (("tip_force",) if wanted_cut else ()) + (("housing_accel",) if wanted_afc else ()))
    if sensors is None:
        problems.append(f"{SENSORS_TOPIC} is not in the bag: no positions")
    n = n_known if n_known is not None else (
        int(sensors["sample"][-1]) + 1 if sensors is not None and len(sensors["sample"]) else 0)
    currents = samples_of(CURRENTS_TOPIC, ("currents",))
    if currents is None:
        problems.append(f"{CURRENTS_TOPIC} is not in the bag: no currents")

    def place(rows: dict[str, Any] | None, name: str, width: int | None, topic: str) -> np.ndarray:
        shape = (n,) if width is None else (n, width)
        out = np.full(shape, np.nan)
        if rows is None or not len(rows["sample"]):
            return out
        ks = rows["sample"].astype(np.int64)
        inside = ks < n
        if name == "positions" and not np.all(inside):
            problems.append(f"{topic}: {int(np.count_nonzero(~inside))} samples at or beyond "
                            f"n_samples {n} ignored")
        out[ks[inside]] = np.asarray(rows[name], dtype=float)[inside]
        return out

    def hold(topic: str, name: str) -> np.ndarray:
        if topic not in status.types:
            return np.zeros((n, 4))
        rows = read_topic(path, topic)
        return held([int(m.sample) for _, m in rows],
                    np.array([getattr(m, name) for _, m in rows], dtype=float).reshape(-1, 4), n)

    wanted = set(desc.get("metrics", [])) if isinstance(desc.get("metrics"), list) else set()

    def events(topic: str, metrics: set[str]) -> list[Any]:
        if topic in status.types:
            return [m for _, m in read_topic(path, topic)]
        if wanted & metrics:
            problems.append(f"{topic} is not in the bag: {', '.join(sorted(wanted & metrics))} count no events")
        return []

    switches = tuple(
        SwitchEvent(sample=int(m.sample), node=str(m.node), event=str(m.event),
                    parameters=tuple(str(p) for p in m.parameters),
                    new_values=tuple(str(v) for v in m.new_values), reason=str(m.reason),
                    active=str(m.active))
        for m in events(SWITCH_TOPIC, SWITCH_METRICS))
    faults = tuple(
        FaultEvent(sample=int(m.sample), level=int(m.level), code=str(m.code), source=str(m.source),
                   detail=str(m.detail), frequency_hz=float(getattr(m, "frequency_hz", 0.0)))
        for m in events(FAULT_TOPIC, FAULT_METRICS))
    estimates = ({int(m.data[0]): tuple(float(x) for x in m.data[1:]) for _, m in read_topic(path, ESTIMATES_TOPIC)}
                 if ESTIMATES_TOPIC in status.types else {})
    touchdown = None
    if sensors is not None:
        flags = np.asarray(sensors["touchdown"], dtype=bool)
        touchdown = bool(np.any(flags[sensors["sample"].astype(np.int64) < n]))
    arrays = RunArrays(
        samples=np.arange(n), positions=place(sensors, "positions", 4, SENSORS_TOPIC),
        currents=place(currents, "currents", 4, CURRENTS_TOPIC),
        references=hold(REFERENCE_TOPIC, "positions"), corrections=hold(CORRECTION_TOPIC, "correction"),
        tip=place(sensors, "tip", 2, SENSORS_TOPIC), spin_hz=place(sensors, "spin_hz", None, SENSORS_TOPIC),
        Ts=Ts, touchdown=touchdown, switches=switches, faults=faults,
        encoder_angle=place(sensors, "encoder_angle", None, SENSORS_TOPIC) if angle_fields else None,
        tip_force=place(sensors, "tip_force", 2, SENSORS_TOPIC) if wanted_cut else None,
        housing_accel=place(sensors, "housing_accel", 2, SENSORS_TOPIC) if wanted_afc else None,
        estimates=estimates)
    return arrays, desc, problems
