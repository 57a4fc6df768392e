"""Run reports (amb_bringup.run_report, the ``report`` CLI): a run directory of two recorded runs and
one bag whose writer was killed, reported from the bags alone with the runner's metrics; a fault run
with a controller swap whose switch and fault events come back from its bag."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from amb_driver.framework.bags import BagRecorder
from amb_bringup.run_metrics import (
    MONITOR_NODE,
    FaultEvent,
    RunArrays,
    SwitchEvent,
    arrays_from_bag,
    compute_metrics,
    held,
)
from amb_bringup.cli.report import main
from amb_ident.errors import RunReportError
from amb_bringup.run_report import metrics_json, report_run
from amb_msgs.msg import BearingSensors, CoilCurrents, ControllerSwitch, FaultStatus, PositionReference

TOPICS = {
    "/amb/sensors": "amb_msgs/msg/BearingSensors",
    "/amb/currents": "amb_msgs/msg/CoilCurrents",
    "/amb/reference": "amb_msgs/msg/PositionReference",
}
T0_NS = 1_700_000_000_000_000_000
TS = 1e-3  # a 1 kHz run keeps the bags small; the description carries the sample time
METRIC_NAMES = ["rms_um", "max_rms_um", "peak_um", "effort_a", "effort_total_a", "touchdown"]


def _write(rec: BagRecorder, ks: range, positions, currents, spin_hz: float) -> None:
    for k in ks:
        t = T0_NS + k * int(TS * 1e9)
        rec.write("/amb/sensors", t, serialize_message(
            BearingSensors(sample=k, positions=positions[k], spin_hz=spin_hz)))
        rec.write("/amb/currents", t + 1, serialize_message(CoilCurrents(sample=k, currents=currents[k])))


def _run(root: Path, name: str, n: int, settle: int, spin_hz: float, seed: int) -> RunArrays:
    """One recorded run: a 3 um, 50 Hz sine error on V13 (20 samples a period), a circle reference
    on the front from sample n/2 when spinning; returns the arrays as the runner had them."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    positions = np.zeros((n, 4))
    positions[:, 0] = -3e-6 * np.sin(2 * np.pi * 50.0 * k * TS)
    positions[:, 1:] = rng.normal(0.0, 0.5e-6, (n, 3))
    currents = rng.normal(0.0, 0.2, (n, 4))
    ref_at = [n // 2] if spin_hz else []
    refs = np.array([[1e-6, 2e-6, 0.0, 0.0]])[:len(ref_at)].reshape(-1, 4)
    desc = {"scenario": "mini-table3", "run": name, "sample_time_s": TS, "n_samples": n,
            "settle_samples": settle, "metrics": METRIC_NAMES, "spin_hz": spin_hz,
            "labels": {"controller": "lqgi"}}
    bag = root / name
    bag.parent.mkdir(parents=True, exist_ok=True)
    with BagRecorder(bag, TOPICS, custom_data={"amb.run": json.dumps(desc)}) as rec:
        for s, r in zip(ref_at, refs):
            rec.write("/amb/reference", T0_NS, serialize_message(PositionReference(sample=s, positions=r)))
        _write(rec, range(n), positions, currents, spin_hz)
    return RunArrays(samples=k, positions=positions, currents=currents,
                     references=held(ref_at, refs, n), corrections=np.zeros((n, 4)),
                     tip=np.zeros((n, 2)), spin_hz=np.full(n, spin_hz), Ts=TS, touchdown=False)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> tuple[Path, dict[str, RunArrays]]:
    root = tmp_path_factory.mktemp("record")
    (root / "scenario.yaml").write_text("name: mini-table3\n")
    written = {"lqgi/levitate": _run(root, "lqgi/levitate", 800, 100, 0.0, 1),
               "lqgi/spin": _run(root, "lqgi/spin", 300, 50, 100.0, 2)}
    # A writer killed by SIGKILL: flushed twice, never closed, its file torn inside the last chunk.
    rec = BagRecorder(root / "killed", TOPICS)
    z = np.zeros((250, 4))
    _write(rec, range(150), z, z, 0.0)
    rec.flush()
    first_chunk_end = rec.storage_file.stat().st_size
    _write(rec, range(150, 250), z, z, 0.0)
    rec.flush()
    os.truncate(rec.storage_file, first_chunk_end + 200)  # the process died writing the 2nd chunk
    return root, written


def test_report_of_a_run_directory(run_dir, tmp_path: Path) -> None:
    root, written = run_dir
    report = report_run(root, tmp_path / "out")
    assert report.scenario == "mini-table3"
    assert [r.name for r in report.runs] == ["killed", "lqgi/levitate", "lqgi/spin"]
    for name, arrays in written.items():
        run = next(r for r in report.runs if r.name == name)
        assert report.metrics[name] == compute_metrics(arrays, METRIC_NAMES, run.settle_samples)
    assert report.metrics["lqgi/levitate"]["rms_um"]["V13"] == pytest.approx(3 / np.sqrt(2), rel=1e-12)
    assert report.nested["rms_um"]["lqgi"]["spin"] == report.metrics["lqgi/spin"]["rms_um"]
    assert set(report.metrics) == set(written)  # the killed bag has no description, so no metrics

    killed = next(r for r in report.runs if r.name == "killed")
    assert not killed.described and killed.samples == killed.received == 150
    text = " ".join(report.problems)
    assert "bag `killed`:" in text and "metadata.yaml is missing" in text
    assert "is not finalized" in text and "200 bytes after it are lost" in text
    assert "run name, metrics and settling unknown" in text

    md = report.report_path.read_text()
    assert report.report_path == tmp_path / "out" / "report.md"
    assert "# Run report: mini-table3" in md
    for name in ("lqgi/levitate", "lqgi/spin", "killed (no description)", "bytes after it are lost"):
        assert name in md
    assert "| V13 | 2.121 |" in md  # the rms table: axis x run, levitate first
    assert "## Switches" not in md  # no run asked for the per-switch metrics
    names = sorted(p.name for p in report.figures)
    assert names == ["control_effort.png", "error_spectra.png", "orbits.png",
                     "spectrogram_01_lqgi_levitate.png"]  # the 0.3 s spin run is too short for one
    for path in report.figures:
        assert path.parent == tmp_path / "out" / "figures" and path.stat().st_size > 1000
        assert f"](figures/{path.name})" in md


def test_single_bag_reports_into_its_parent(run_dir) -> None:
    root, written = run_dir
    report = report_run(root / "lqgi" / "spin")
    assert report.report_path == root / "lqgi" / "report.md" and report.report_path.is_file()
    assert list(report.metrics) == ["lqgi/spin"] and report.problems == []
    assert report.metrics["lqgi/spin"] == compute_metrics(written["lqgi/spin"], METRIC_NAMES, 50)
    with pytest.raises(RunReportError, match="does not exist"):
        report_run(root / "nothing")


def test_cli_json_line_equals_metrics_json(run_dir, tmp_path: Path, capsys) -> None:
    root, _ = run_dir
    assert main([str(root), "--out", str(tmp_path / "cli"), "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert any("lqgi/levitate" in line for line in out[:-1])
    assert json.loads(out[-1]) == metrics_json(report_run(root, tmp_path / "again"))
    assert (tmp_path / "cli" / "report.md").is_file()

    missing = tmp_path / "no-such-run"
    assert main([str(missing)]) == 1
    assert str(missing) in capsys.readouterr().err
    assert main([]) == 2
    assert "report: error:" in capsys.readouterr().err


EVENT_TOPICS = {**TOPICS, "/amb/switch": "amb_msgs/msg/ControllerSwitch",
                "/amb/fault": "amb_msgs/msg/FaultStatus"}
EVENT_METRICS = ["rms_um", "lost_samples", "switches_applied", "switches_rejected",
                 "switch_transients_um", "worst_transient_um", "steady_peak_um", "steady_worst_um",
                 "alarms", "alarms_before", "warnings", "fault_detected", "detection_latency_ms",
                 "alarm_code", "addon_off_after_ms"]
SWITCHES = (
    SwitchEvent(0, "amb_stabilizer", "started", ("controller_file",), ("lqgi.yaml",), "start-up",
                "lqgi.yaml"),
    SwitchEvent(300, "amb_addon", "applied", ("mode", "design_file"), ("repetitive", "r.yaml"),
                "swap", "repetitive from r.yaml"),
    SwitchEvent(350, "amb_addon", "rejected", ("mode",), ("nonsense",), "mode 'nonsense': unknown",
                "repetitive from r.yaml"),
    SwitchEvent(402, "amb_addon", "applied", ("mode",), ("off",), "fault_monitor: residual", "off"),
)
FAULTS = (
    FaultEvent(390, 1, "residual", MONITOR_NODE, "residual above half the threshold"),
    FaultEvent(395, 2, "command_timeout", "amb_driver", "no command for 5 ms"),
    FaultEvent(400, 2, "residual", MONITOR_NODE, "residual 2e-06 m above threshold 1e-06 m"),
)


def _event_run(root: Path, name: str, events: bool) -> RunArrays:
    """A 0.6 s fault run at 1 kHz, injection (settle) at sample 200: a 1 um 50 Hz sine error on V13
    and, when ``events``, a 7 um spike on W13 after the add-on swap at 300, the events above on
    /amb/switch and /amb/fault; without, a bag that does not record those topics."""
    n, settle = 600, 200
    k = np.arange(n)
    positions = np.zeros((n, 4))
    positions[:, 0] = -1e-6 * np.sin(2 * np.pi * 50.0 * k * TS)
    if events:
        positions[310, 1] = -7e-6
    currents = np.random.default_rng(3).normal(0.0, 0.2, (n, 4))
    desc = {"scenario": "fault", "run": name, "sample_time_s": TS, "n_samples": n,
            "settle_samples": settle, "metrics": EVENT_METRICS, "spin_hz": 0.0, "labels": {}}
    ts = int(TS * 1e9)
    with BagRecorder(root / name, EVENT_TOPICS if events else TOPICS,
                     custom_data={"amb.run": json.dumps(desc)}) as rec:
        _write(rec, range(n), positions, currents, 0.0)
        for e in SWITCHES if events else ():
            rec.write("/amb/switch", T0_NS + e.sample * ts + 2, serialize_message(ControllerSwitch(
                sample=e.sample, node=e.node, event=e.event, parameters=list(e.parameters),
                old_values=[""] * len(e.parameters), new_values=list(e.new_values), reason=e.reason,
                active=e.active, active_sha256="ab" * 32)))
        for f in FAULTS if events else ():
            rec.write("/amb/fault", T0_NS + f.sample * ts + 3, serialize_message(FaultStatus(
                sample=f.sample, level=f.level, code=f.code, source=f.source, residual=2e-6,
                threshold=1e-6, detail=f.detail)))
    return RunArrays(samples=k, positions=positions, currents=currents, references=np.zeros((n, 4)),
                     corrections=np.zeros((n, 4)), tip=np.zeros((n, 2)), spin_hz=np.zeros(n), Ts=TS,
                     touchdown=False, switches=SWITCHES if events else (),
                     faults=FAULTS if events else ())


def _row(md: str, section: str, first_cell: str) -> dict[str, str]:
    """The cells of the row starting with ``first_cell`` in ``section``'s table, by column header."""
    lines = md.split(section + "\n", 1)[1].split("\n## ", 1)[0].splitlines()
    table = [line for line in lines if line.startswith("| ")]
    header = [c.strip() for c in table[0].strip("|").split(" | ")]
    row = next(line for line in table if line.startswith(f"| {first_cell} |"))
    return dict(zip(header, (c.strip() for c in row.strip("|").split(" | "))))


def test_switch_and_fault_events_from_the_bag(tmp_path: Path) -> None:
    """The bag's /amb/switch and /amb/fault messages give the arrays' events as recorded, hence the
    same event metrics as the runner's arrays (compared exactly: the same samples and events through
    the same function); report.md puts the per-switch lists into their own Switches tables."""
    root = tmp_path / "record"
    written = {"fault/swap": _event_run(root, "fault/swap", True),
               "fault/quiet": _event_run(root, "fault/quiet", False)}
    arrays, desc, problems = arrays_from_bag(root / "fault" / "swap")
    assert problems == [] and desc["run"] == "fault/swap"
    assert arrays.switches == SWITCHES and arrays.faults == FAULTS  # plain str and int fields
    assert all(type(e.sample) is int and type(e.parameters) is tuple for e in arrays.switches)
    m = compute_metrics(arrays, EVENT_METRICS, 200)
    assert m == compute_metrics(written["fault/swap"], EVENT_METRICS, 200)
    # The figures themselves, so that equal-but-empty events cannot pass: latency (400 - 200) * 1 ms,
    # rel=1e-12 for the two float products; the spike of 7 um after the swap at 300 (the 1 um sine
    # stays below it), rel=1e-12 for the scaling by 1e6.
    assert (m["switches_applied"], m["switches_rejected"], m["alarms"], m["alarms_before"],
            m["warnings"], m["fault_detected"], m["alarm_code"]) == (2, 1, 1, 0, 1, True, "residual")
    assert m["detection_latency_ms"] == pytest.approx(200.0, rel=1e-12)
    assert m["addon_off_after_ms"] == pytest.approx(202.0, rel=1e-12)
    assert [t["sample"] for t in m["switch_transients_um"]] == [300, 402]
    assert m["switch_transients_um"][0]["peak_um"] == pytest.approx(7.0, rel=1e-12)
    assert [(s["from"], s["to"]) for s in m["steady_peak_um"]] == [(200, 300), (300, 402), (402, 600)]

    report = report_run(root, tmp_path / "out")
    # the quiet run recorded no /amb/switch, /amb/fault: its event counts are said to be from none
    assert [p.split(" count no events")[0].split(":")[0] for p in report.problems] == \
        ["bag `fault/quiet`", "bag `fault/quiet`"], report.problems
    assert all("is not in the bag" in p for p in report.problems)
    for name, arrays in written.items():
        # NaN in the quiet run (no transient, no alarm): compared as JSON text, exact for floats.
        assert (json.dumps(report.metrics[name])
                == json.dumps(compute_metrics(arrays, EVENT_METRICS, 200)))
    assert json.dumps(metrics_json(report)["runs"]) == json.dumps(report.metrics)
    quiet = report.metrics["fault/quiet"]
    assert quiet["switches_applied"] == quiet["alarms"] == 0 and quiet["alarm_code"] == ""

    md = report.report_path.read_text()
    assert "## Switches" in md and "### fault/swap: transients after the applied switches" in md
    assert "| 300 | 0.3000 | amb_addon | repetitive from r.yaml | 7.000 |" in md
    assert "| 402 | 0.4020 | amb_addon | off |" in md
    assert "| 300 | 402 | 0.3000 | 0.4020 |" in md  # a steady stretch: from, to in samples and s
    assert "### fault/quiet: transients" not in md  # it had no switch, only its one steady stretch
    assert "### fault/quiet: steady error" in md
    other = md.split("## Other metrics\n", 1)[1].split("\n## ", 1)[0]
    assert "switch_transients_um" not in other and "{" not in other and "[" not in other
    swap = _row(md, "## Other metrics", "fault/swap")
    assert (swap["fault_detected"], swap["alarm_code"], swap["switches_applied"],
            swap["detection_latency_ms"]) == ("yes", "residual", "2", "200.000")
    quiet_row = _row(md, "## Other metrics", "fault/quiet")
    assert (quiet_row["fault_detected"], quiet_row["alarm_code"],
            quiet_row["detection_latency_ms"]) == ("no", "none", "NaN")
