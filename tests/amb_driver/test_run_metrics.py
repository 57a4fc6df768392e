"""Run metrics (amb_driver.run_metrics): exact figures on synthetic arrays, the hold of references
and corrections, nesting by run path, refusals, and the same floats from a run's bag."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from amb_driver.bags import BagRecorder
from amb_driver.run_metrics import (
    DEFAULT_TS,
    METRICS,
    RunArrays,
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


def test_arrays_from_bag_give_the_same_floats(tmp_path: Path) -> None:
    desc = {"scenario": "s", "run": "lqgi/spin", "sample_time_s": 1e-3, "n_samples": 400,
            "settle_samples": 100, "metrics": list(METRICS), "spin_hz": 200.0, "labels": {"a": "b"}}
    written = _write_run(tmp_path / "run", 400, 1e-3, description=desc)
    arrays, got_desc, problems = arrays_from_bag(tmp_path / "run")
    assert got_desc == desc and problems == []
    _same(arrays, written)
    assert (compute_metrics(arrays, desc["metrics"], 100)
            == compute_metrics(written, desc["metrics"], 100))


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
