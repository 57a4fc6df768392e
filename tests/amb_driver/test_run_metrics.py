"""Run metrics (amb_bringup.run_metrics): exact figures on synthetic arrays, the hold of references
and corrections, the switch and fault metrics of sec. 4.4 on synthetic events, nesting by run path,
refusals, and the same floats from a run's bag."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from amb_driver.framework.bags import BagRecorder
from amb_bringup.run_metrics import (
    DEFAULT_TS,
    METRICS,
    MONITOR_NODE,
    SWITCH_WINDOW_S,
    FaultEvent,
    RunArrays,
    SwitchEvent,
    arrays_from_bag,
    compute_metrics,
    held,
    nest_by_run,
)
from amb_msgs.msg import BearingSensors, CoilCurrents, PositionReference, ReferenceCorrection

TOPICS = {
    "/amb/sensors": "amb_msgs/msg/BearingSensors",
    "/amb/currents": "amb_msgs/msg/CoilCurrents",
    "/amb/reference": "amb_msgs/msg/PositionReference",
    "/amb/addon/correction": "amb_msgs/msg/ReferenceCorrection",
}
T0_NS = 1_700_000_000_000_000_000


def _arrays(n: int = 1000, Ts: float = 1e-4, **extra) -> RunArrays:
    zeros = np.zeros((n, 4))
    fields = dict(samples=np.arange(n), positions=zeros.copy(), currents=zeros.copy(),
                  references=zeros.copy(), corrections=zeros.copy(), tip=np.zeros((n, 2)),
                  spin_hz=np.zeros(n), Ts=Ts, touchdown=False)
    fields.update(extra)
    return RunArrays(**fields)


def test_rms_of_a_known_sine_and_the_other_metrics() -> None:
    """V13 error: a 100 Hz sine of 3 um sampled at 10 kHz, 8 whole periods after settling.

    On whole periods sampled more than twice per period the mean of sin^2 is exactly 1/2, so the
    RMS is 3/sqrt(2) um; what is left is float rounding of 800 squares and a sum (about 1e-15
    relative), hence rel=1e-12. The other axes carry constants, a spike and a spike before settling.
    """
    n, settle, Ts = 1000, 200, 1e-4
    k = np.arange(n)
    positions = np.zeros((n, 4))
    references = np.zeros((n, 4))
    positions[:, 0] = -3e-6 * np.sin(2 * np.pi * 100.0 * k * Ts)   # e = r - y = +3 um sine
    references[:, 1] = 2e-6                                        # W13: 2 um constant error
    positions[500, 2] = -5e-6                                      # V24: one 5 um spike
    positions[100, 3] = 50e-6                                      # W24: 50 um, before settling
    currents = np.zeros((n, 4))
    currents[:, 0] = 0.5
    currents[:, 1] = np.where(k % 2 == 0, 1.0, -1.0)
    arrays = _arrays(n, Ts, positions=positions, references=references, currents=currents,
                     touchdown=True)
    m = compute_metrics(arrays, list(METRICS), settle)

    assert list(m) == list(METRICS)
    assert m["rms_um"]["V13"] == pytest.approx(3.0 / np.sqrt(2.0), rel=1e-12)
    assert m["rms_um"]["W13"] == pytest.approx(2.0, rel=1e-12)
    assert m["rms_um"]["V24"] == pytest.approx(5.0 / np.sqrt(800.0), rel=1e-12)
    assert m["rms_um"]["W24"] == 0.0
    assert m["max_rms_um"] == m["rms_um"]["V13"]
    assert m["peak_um"] == pytest.approx(5.0, rel=1e-12)
    assert m["effort_a"] == {"V13": 0.5, "W13": 1.0, "V24": 0.0, "W24": 0.0}
    assert m["effort_total_a"] == pytest.approx(np.sqrt(1.25), rel=1e-15)
    assert m["samples"] == 800
    assert m["touchdown"] is True
    # Settling from 0 takes in the 50 um spike on W24.
    assert compute_metrics(arrays, ["peak_um"], 0)["peak_um"] == pytest.approx(50.0, rel=1e-12)
    json.dumps(m)  # plain floats, ints, bools: JSON as they are


def test_missing_samples_are_left_out() -> None:
    n = 400
    positions = np.full((n, 4), 1e-6)
    positions[100:150] = np.nan
    currents = np.full((n, 4), 2.0)
    currents[300:] = np.nan
    arrays = _arrays(n, positions=positions, currents=currents)
    m = compute_metrics(arrays, ["rms_um", "peak_um", "effort_a", "samples"], 0)
    assert m["rms_um"] == dict.fromkeys(("V13", "W13", "V24", "W24"), pytest.approx(1.0, rel=1e-12))
    assert m["peak_um"] == pytest.approx(1.0, rel=1e-12)
    assert m["effort_a"]["V13"] == 2.0
    assert m["samples"] == 350
    empty = _arrays(n, positions=np.full((n, 4), np.nan))
    assert np.isnan(compute_metrics(empty, ["max_rms_um"], 0)["max_rms_um"])


def _switch(sample: int, event: str, node: str = "amb_addon", active: str = "off") -> SwitchEvent:
    return SwitchEvent(sample=sample, node=node, event=event, parameters=("mode",), new_values=("x",),
                       reason="test", active=active)


def _fault(sample: int, level: int, code: str = "residual", source: str = MONITOR_NODE) -> FaultEvent:
    return FaultEvent(sample=sample, level=level, code=code, source=source, detail="")


SWITCH_METRICS = ["switches_applied", "switches_rejected", "switch_transients_um",
                  "worst_transient_um", "steady_peak_um", "steady_worst_um", "lost_samples"]
FAULT_METRICS = ["alarms", "alarms_before", "warnings", "fault_detected", "detection_latency_ms",
                 "alarm_code", "addon_off_after_ms"]


def test_switch_transients_and_steady_windows() -> None:
    """Controller swaps (sec. 4.4): which events count, the transient window after each applied
    switch, the steady window before the next, and the samples lost.

    At Ts 1e-4 the window is SWITCH_WINDOW_S / Ts = 1000 samples. Every error is one spike of a
    known size on one axis; the peaks are compared with rel=1e-12 because the only inexact step is
    the scaling of a metre value by 1e6 (one rounding, about 1e-16 relative). Each window's peak
    sits on one of its edges with a larger spike just outside, so a window off by one sample fails.
    """
    n, settle, Ts = 4000, 1000, 1e-4
    assert round(SWITCH_WINDOW_S / Ts) == 1000
    refs = np.zeros((n, 4))
    # Windows: transient T1 [1000, 2000) of the switch at settle, steady S1 [1500, 2500) of the
    # stretch [1000, 2500), transient T2 [2500, 3500) of the switches at 2500, steady S2 [3000, 4000).
    refs[999, 0] = 40e-6    # before settling, one sample before T1: in no window
    refs[1010, 0] = 6e-6    # T1's peak
    refs[1499, 1] = 4e-6    # in T1 (below its peak), one sample before S1
    refs[1500, 2] = -3.5e-6  # S1's first sample and peak
    refs[2499, 3] = 2.5e-6  # S1's last sample
    refs[2500, 3] = 5e-6    # T2's first sample, one after S1
    refs[3499, 1] = -9e-6   # T2's last sample and peak
    refs[3500, 0] = 12e-6   # one sample after T2: S2's peak
    refs[3999, 1] = 3e-6    # the run's last sample
    positions = np.zeros((n, 4))
    currents = np.zeros((n, 4))
    positions[100:110] = np.nan         # 10 lost before settling
    currents[3100:3105] = np.nan        # 5 lost currents ...
    positions[3103:3108, 2] = np.nan    # ... overlapping 5 samples lost on one position axis: 8
    switches = (
        _switch(0, "started", "amb_stabilizer", "lqgi.yaml"),
        _switch(500, "applied", active="repetitive from r.yaml"),   # before settling
        _switch(800, "rejected"),                                   # before settling
        _switch(1000, "applied", active="repetitive from r.yaml"),  # at settle: counted, no cut
        _switch(1200, "accepted", active="peak from p.yaml"),       # not counted
        _switch(1400, "rejected", "amb_stabilizer", "lqgi.yaml"),
        _switch(2500, "applied", active="peak from p.yaml"),
        _switch(2500, "applied", "amb_stabilizer", "lqgi2.yaml"),   # same sample: one cut
        _switch(4500, "applied"),                                   # beyond the run: no samples
    )
    arrays = _arrays(n, Ts, positions=positions, currents=currents, references=refs,
                     switches=switches)
    m = compute_metrics(arrays, SWITCH_METRICS, settle)

    assert m["switches_applied"] == 4 and m["switches_rejected"] == 1
    transients = m["switch_transients_um"]
    assert [(t["sample"], t["node"], t["active"]) for t in transients] == [
        (1000, "amb_addon", "repetitive from r.yaml"), (2500, "amb_addon", "peak from p.yaml"),
        (2500, "amb_stabilizer", "lqgi2.yaml"), (4500, "amb_addon", "off")]
    assert [t["peak_um"] for t in transients[:3]] == pytest.approx([6.0, 9.0, 9.0], rel=1e-12)
    assert math.isnan(transients[3]["peak_um"])  # its window lies past the run's end
    assert m["worst_transient_um"] == pytest.approx(9.0, rel=1e-12)  # the NaN one left out
    steady = m["steady_peak_um"]
    assert [(s["from"], s["to"]) for s in steady] == [(1000, 2500), (2500, 4000)]
    assert [s["peak_um"] for s in steady] == pytest.approx([3.5, 12.0], rel=1e-12)
    assert m["steady_worst_um"] == pytest.approx(12.0, rel=1e-12)
    assert m["lost_samples"] == 18
    assert all(type(t["sample"]) is int and type(t["peak_um"]) is float for t in transients)
    json.dumps(m)  # plain values, lists of dicts: JSON as they are

    # No switches: no transients, one steady stretch from settling to the end, its last window.
    quiet = compute_metrics(_arrays(n, Ts, references=refs), SWITCH_METRICS, settle)
    assert quiet["switches_applied"] == quiet["switches_rejected"] == quiet["lost_samples"] == 0
    assert quiet["switch_transients_um"] == [] and math.isnan(quiet["worst_transient_um"])
    assert quiet["steady_peak_um"] == [{"from": 1000, "to": 4000, "peak_um": pytest.approx(12.0, rel=1e-12)}]
    # The window shrinks to the stretch when the stretch is shorter: [3600, 3700) holds no spike
    # (a full window [2700, 3700) would take in the 9 and 12 um ones).
    short = compute_metrics(_arrays(n, Ts, references=refs, switches=(_switch(3700, "applied"),)),
                            ["steady_peak_um"], 3600)["steady_peak_um"]
    assert [(s["from"], s["to"], s["peak_um"]) for s in short] == [
        (3600, 3700, 0.0), (3700, 4000, pytest.approx(3.0, rel=1e-12))]


def test_fault_detection_latency_and_addon_off() -> None:
    """Fault detection (sec. 4.4, fig. 4.14): settle is the injection sample; only the monitor's
    verdicts count; the alarm 25 samples after it at Ts 1e-4 is a 2.5 ms latency, the add-on off 31
    samples after it 3.1 ms. The milliseconds are compared with rel=1e-12: (k - settle) * Ts * 1e3
    is two float products, each rounded once (a few 1e-16 relative).
    """
    n, settle, Ts = 1000, 300, 1e-4
    faults = (
        _fault(100, 1),                                  # WARN before the injection
        _fault(310, 1),                                  # WARN after it
        _fault(320, 2, "command_timeout", "amb_driver"),  # another source's FAULT: not an alarm
        _fault(340, 2, "touchdown"),                     # received before the earlier alarm ...
        _fault(325, 2, "residual"),                      # ... which is the first by sample
        _fault(330, 0),                                  # OK: nothing
    )
    switches = (
        _switch(200, "applied", active="off"),                      # off before the alarm
        _switch(250, "applied", active="repetitive from r.yaml"),
        _switch(326, "accepted", active="off"),                     # accepted, not yet applied
        _switch(327, "applied", "amb_stabilizer", "off"),           # not the add-on
        _switch(331, "applied", active="off"),                      # the reconfiguration
        _switch(360, "applied", active="off"),
    )
    arrays = _arrays(n, Ts, faults=faults, switches=switches)
    m = compute_metrics(arrays, FAULT_METRICS, settle)
    assert {k: m[k] for k in ("alarms", "alarms_before", "warnings", "fault_detected", "alarm_code")} == {
        "alarms": 2, "alarms_before": 0, "warnings": 1, "fault_detected": True, "alarm_code": "residual"}
    assert m["detection_latency_ms"] == pytest.approx(2.5, rel=1e-12)
    assert m["addon_off_after_ms"] == pytest.approx(3.1, rel=1e-12)
    json.dumps(m)

    # A monitor FAULT before the injection is a false alarm: not detected, though the later alarm
    # still has its latency. The driver's FAULT before it changes nothing.
    early = _arrays(n, Ts, faults=faults + (_fault(150, 2),), switches=switches)
    m = compute_metrics(early, FAULT_METRICS, settle)
    assert (m["alarms"], m["alarms_before"], m["fault_detected"]) == (2, 1, False)
    assert m["detection_latency_ms"] == pytest.approx(2.5, rel=1e-12)
    driver = _arrays(n, Ts, faults=faults + (_fault(150, 2, "touchdown", "amb_driver"),))
    assert compute_metrics(driver, ["fault_detected"], settle)["fault_detected"] is True

    # An alarm without the add-on going off after it; no alarm at all (only WARNs and others').
    no_off = compute_metrics(_arrays(n, Ts, faults=faults, switches=switches[:4]), FAULT_METRICS, settle)
    assert no_off["alarms"] == 2 and math.isnan(no_off["addon_off_after_ms"])
    quiet = compute_metrics(_arrays(n, Ts, faults=faults[:3] + faults[5:], switches=switches),
                            FAULT_METRICS, settle)
    assert (quiet["alarms"], quiet["warnings"], quiet["fault_detected"], quiet["alarm_code"]) == (
        0, 1, False, "")
    assert math.isnan(quiet["detection_latency_ms"]) and math.isnan(quiet["addon_off_after_ms"])


def test_held_from_each_message_on_zero_before_the_first() -> None:
    out = held([5, 2, 5, 12], [[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0]], 8)
    assert out.shape == (8, 2)
    # zero before sample 2; sample 2's value until 5; of the two for sample 5 the later; 12 >= n.
    assert out[:, 0].tolist() == [0, 0, 2, 2, 2, 3, 3, 3]
    assert out[:, 1].tolist() == [0, 0, 20, 20, 20, 30, 30, 30]
    assert np.array_equal(held([], np.zeros((0, 4)), 3), np.zeros((3, 4)))
    assert held([0], [[7.0, 7.0, 7.0, 7.0]], 0).shape == (0, 4)
    with pytest.raises(ValueError, match="2 sample indices for 1 value rows"):
        held([1, 2], [[1.0]], 4)


def test_nest_by_run_splits_run_names_on_slashes() -> None:
    per_run = {"lqgi/levitate": {"rms_um": {"V13": 1.0}, "peak_um": 2.0},
               "lqgi/spin": {"rms_um": {"V13": 3.0}},
               "single": {"peak_um": 4.0}}
    assert nest_by_run(per_run) == {
        "rms_um": {"lqgi": {"levitate": {"V13": 1.0}, "spin": {"V13": 3.0}}},
        "peak_um": {"lqgi": {"levitate": 2.0}, "single": 4.0}}
    assert nest_by_run({}) == {}
    with pytest.raises(ValueError, match="prefix"):
        nest_by_run({"a": {"peak_um": 1.0}, "a/b": {"peak_um": 2.0}})
    with pytest.raises(ValueError, match="prefix"):
        nest_by_run({"a/b": {"peak_um": 1.0}, "a": {"peak_um": 2.0}})
    with pytest.raises(ValueError, match="empty part"):
        nest_by_run({"a//b": {"peak_um": 1.0}})


def test_refusals_name_what_is_wrong() -> None:
    arrays = _arrays(100)
    with pytest.raises(ValueError, match=r"unknown metric 'rms'; accepted: rms_um, max_rms_um"):
        compute_metrics(arrays, ["rms_um", "rms"], 0)
    with pytest.raises(ValueError, match="settle_samples 100 leaves no sample of the run's 100"):
        compute_metrics(arrays, ["rms_um"], 100)
    with pytest.raises(ValueError, match="settle_samples -1"):
        compute_metrics(arrays, ["rms_um"], -1)
    with pytest.raises(ValueError, match="touchdown"):
        compute_metrics(_arrays(100, touchdown=None), ["touchdown"], 0)
    with pytest.raises(ValueError, match=r"RunArrays.currents: shape \(99, 4\)"):
        _arrays(100, currents=np.zeros((99, 4)))


# --- from a bag -------------------------------------------------------------------------------

def _write_run(bag: Path, n: int, Ts: float, *, skip: range = range(0), description: dict | None = None,
               seed: int = 1) -> RunArrays:
    """Record a synthetic run into ``bag`` (sensor and current samples in ``skip`` left out); return
    the arrays the runner would have had from the same messages."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    positions = rng.normal(0.0, 1e-6, (n, 4))
    positions[:, 0] += 4e-6 * np.sin(2 * np.pi * 50.0 * k * Ts)
    currents = rng.normal(0.0, 0.3, (n, 4))
    tip = rng.normal(0.0, 1e-7, (n, 2))
    spin = np.full(n, 200.0)
    ref_at = [0, n // 3]
    refs = rng.normal(0.0, 5e-6, (len(ref_at), 4))
    corrs = rng.normal(0.0, 1e-7, (n, 4))  # row i: the add-on's answer to sample i, for i + 1
    custom = {"amb.run": json.dumps(description)} if description is not None else None
    ts = int(round(Ts * 1e9))
    with BagRecorder(bag, TOPICS, custom_data=custom) as rec:
        for i, s in enumerate(ref_at):
            msg = PositionReference(sample=s, positions=refs[i])
            rec.write("/amb/reference", T0_NS + s * ts - 1, serialize_message(msg))
        for i in range(n):
            if i in skip:
                continue
            sensors = BearingSensors(sample=i, positions=positions[i], tip=tip[i], spin_hz=spin[i],
                                     touchdown=(i == n - 2))
            rec.write("/amb/sensors", T0_NS + i * ts, serialize_message(sensors))
            rec.write("/amb/currents", T0_NS + i * ts + 1,
                      serialize_message(CoilCurrents(sample=i, currents=currents[i])))
            if i + 1 < n:
                corr = ReferenceCorrection(sample=i + 1, correction=corrs[i], controller="peak")
                rec.write("/amb/addon/correction", T0_NS + i * ts + 2, serialize_message(corr))
    answered = [i for i in range(n - 1) if i not in skip]
    positions[list(skip)] = np.nan
    currents[list(skip)] = np.nan
    tip[list(skip)] = np.nan
    spin[list(skip)] = np.nan
    return RunArrays(samples=k, positions=positions, currents=currents,
                     references=held(ref_at, refs, n),
                     corrections=held([i + 1 for i in answered], corrs[answered], n), tip=tip,
                     spin_hz=spin, Ts=Ts, touchdown=True)


def _same(a: RunArrays, b: RunArrays) -> None:
    for name in ("samples", "positions", "currents", "references", "corrections", "tip", "spin_hz"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert a.Ts == b.Ts and a.touchdown == b.touchdown
    assert a.switches == b.switches and a.faults == b.faults


def _same_metrics(a: dict, b: dict) -> None:
    """Equal metrics, NaN equal to NaN (a run without switches has NaN peaks and latencies): the
    JSON text, whose floats are the shortest repr that reads back bit for bit, so this is exact."""
    assert list(a) == list(b)
    assert json.dumps(a) == json.dumps(b)


def test_arrays_from_bag_give_the_same_floats(tmp_path: Path) -> None:
    desc = {"scenario": "s", "run": "lqgi/spin", "sample_time_s": 1e-3, "n_samples": 400,
            "settle_samples": 100, "metrics": list(METRICS), "spin_hz": 200.0, "labels": {"a": "b"}}
    written = _write_run(tmp_path / "run", 400, 1e-3, description=desc)
    arrays, got_desc, problems = arrays_from_bag(tmp_path / "run")
    # the bag has no /amb/switch or /amb/fault while its metrics count their events: said, not silent
    assert got_desc == desc and [p.split(":")[0] for p in problems] == ["/amb/switch is not in the bag",
                                                                        "/amb/fault is not in the bag"]
    _same(arrays, written)
    _same_metrics(compute_metrics(arrays, desc["metrics"], 100),
                  compute_metrics(written, desc["metrics"], 100))


def test_arrays_from_bag_with_gaps_and_no_description(tmp_path: Path) -> None:
    desc = {"run": "gaps", "sample_time_s": 1e-3, "n_samples": 300, "settle_samples": 0,
            "metrics": ["rms_um"]}
    written = _write_run(tmp_path / "gaps", 300, 1e-3, skip=range(120, 140), description=desc)
    arrays, _, problems = arrays_from_bag(tmp_path / "gaps")
    _same(arrays, written)
    assert "/amb/sensors: samples 120-139 (20 samples) missing" in problems
    assert "/amb/currents: samples 120-139 (20 samples) missing" in problems
    assert compute_metrics(arrays, ["rms_um"], 0) == compute_metrics(written, ["rms_um"], 0)

    # No description: n from the highest sensor sample, the rig's sample time assumed, said so.
    _write_run(tmp_path / "bare", 200, 1e-4, skip=range(150, 200))
    arrays, desc, problems = arrays_from_bag(tmp_path / "bare")
    assert desc == {} and arrays.n == 150 and arrays.Ts == DEFAULT_TS
    assert any("no 'amb.run' custom data" in p for p in problems)
    assert any("0.0001 s assumed (10 kHz" in p for p in problems)
