"""Run reports (amb_ident.run_report, the ``report`` CLI): a run directory of two recorded runs and
one bag whose writer was killed, reported from the bags alone with the runner's metrics."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from amb_driver.bags import BagRecorder
from amb_driver.run_metrics import RunArrays, compute_metrics, held
from amb_ident.cli.report import main
from amb_ident.errors import RunReportError
from amb_ident.run_report import metrics_json, report_run
from amb_msgs.msg import BearingSensors, CoilCurrents, PositionReference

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
