"""rectifier_experiment on the graph, shortened (0.2 s of open loop instead of fig. 8.11's 1 s, 0.5 s of
settling per controller instead of 1.5 s; the graph is compared with the offline run of the same
shortened experiment, which it matched to 0.01 dB, 0.001 degree and 0.001 % here): the figures come
from what the graph published, agree with the offline run of the same controller object, the bag
holds every published sample, and bad arguments exit 2 with the reason."""

from __future__ import annotations

import json

import pytest

from amb_driver.framework.bags import bag_status
from rectifier_control.cli.rectifier_experiment import main

pytestmark = pytest.mark.ros


def test_graph_figures_agree_with_the_offline_run(tmp_path, capsys):
    # 0.5 s: the parameter call that switches a mode lands a few ms after the sample this process
    # saw (it may lag the loop); at 0.3 s the DC voltage was still moving enough for that to show
    assert main(["--out", str(tmp_path / "rx"), "--open-loop", "0.2", "--settle", "0.5", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for mode in ("pi", "repetitive", "resonator"):
        # The graph switches modes through parameter calls a few samples away from the offline
        # run's switch; after 0.5 s of settling that moves THD by well under 1 dB.
        assert abs(result["thd_db"][mode] - result["offline"][mode]["thd_db"]) < 1.0, mode
        # Not yet settled after 0.5 s (the 1 degree and 1 % hold after the full 1.5 s,
        # tests/rectifier/test_rectifier_closed_loop.py); the graph must still track the offline run.
        assert abs(result["phase_deg"][mode] - result["offline"][mode]["phase_deg"]) < 0.5, mode
        assert abs(result["vdc_error_pct"][mode] - result["offline"][mode]["vdc_error_pct"]) < 0.5, mode
    assert result["thd_db"]["repetitive"] < result["thd_db"]["pi"] - 15.0  # table 8.2's improvement
    status = bag_status(result["bag"])
    assert status.finalized
    for topic, count in status.message_counts.items():
        assert count == result["published"][topic], topic  # every message the tool received, once


def test_bad_settle_and_open_loop_are_refused(capsys):
    assert main(["--settle", "0.01"]) == 2
    assert "--settle: accepted range [0.2, 60] s" in capsys.readouterr().err
    for bad in ("0", "nan", "11"):
        assert main(["--open-loop", bad]) == 2
        assert "--open-loop: accepted range [0.1, 10] s" in capsys.readouterr().err


def test_an_earlier_run_is_left_as_it_was(tmp_path, capsys):
    """An --out that holds a bag already is refused before anything is written: the earlier run's
    design file keeps its bytes."""
    (tmp_path / "bag").mkdir()
    design = tmp_path / "controller_design.npz"
    design.write_bytes(b"earlier run")
    assert main(["--out", str(tmp_path)]) == 2
    assert f"--out: {tmp_path / 'bag'} exists already" in capsys.readouterr().err
    assert design.read_bytes() == b"earlier run"
