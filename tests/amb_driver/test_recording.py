"""Recording any run (issue #8): the bag recorder node on a real graph, its bags against what the
nodes say they published, an independent MCAP reader, the report from the bags alone, and the bag
after SIGINT, SIGTERM and SIGKILL."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from amb_msgs.msg import BearingSensors
from diagnostic_msgs.msg import DiagnosticArray
from amb_driver.framework.bags import bag_status, read_samples, read_topic
from amb_driver.framework.node_processes import NodeGraph, NodeProcess, executable_path
from amb_driver.framework.qos import MONITOR_QOS
from amb_driver.framework.wire import sample_of
from amb_bringup.scenario import builtin_scenario_dir, load_scenario
from graph_probe import GraphProbe

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _bags(record: Path) -> dict[str, Path]:
    """The run bags of a record directory by run name (their folders mirror the run names)."""
    return {str(p.parent.relative_to(record)): p.parent for p in sorted(record.rglob("metadata.yaml"))}


@pytest.mark.timeout(900)  # run alone, this test pays for the recorded table 3
def test_recorded_table3_holds_every_published_message_once(recorded_table3):
    """Per topic, the messages in the eight bags equal what the nodes counted as published (their
    final reports); every run's sensor and current sample indices run 0..n-1 without a gap or a
    repeat, and the add-on's corrections 1..n-1. Exact counts: recording must lose nothing."""
    result, record = recorded_table3["result"], recorded_table3["record"]
    bags = _bags(record)
    assert set(bags) == set(result["runs"]) == {r.name for r in load_scenario(builtin_scenario_dir() /
                                                                              "table3.yaml").runs}
    assert result["bag"] == str(record)
    counts: dict[str, int] = {}
    for name, bag in bags.items():
        status = bag_status(bag)
        assert status.finalized and not status.problems, (name, status.problems)
        for topic, n in status.message_counts.items():
            counts[topic] = counts.get(topic, 0) + n
        description = json.loads(yaml.safe_load((bag / "metadata.yaml").read_text())
                                 ["rosbag2_bagfile_information"]["custom_data"]["amb.run"])
        n = description["n_samples"]
        assert n == recorded_table3["n_samples"] and description["run"] == name
        for topic in ("/amb/sensors", "/amb/currents"):
            s = read_samples(bag, topic, fields=(), expected=(0, n - 1))
            assert s["missing"] == [] and s["duplicates"] == [] and len(s["sample"]) == n, (name, topic)
        if name.startswith("repetitive/"):
            # c_k for k = 1..n-1 answer sensors 0..n-2 and all enter the loop; c_n answers the
            # last sample and may be cut short by the stop (then it is not counted as published).
            c = read_samples(bag, "/amb/addon/correction", fields=(), expected=(1, n - 1))
            assert c["missing"] == [] and c["duplicates"] == [], name
    published = result["published"]
    assert {"/amb/sensors", "/amb/currents", "/amb/addon/correction", "/amb/reference", "/clock",
            "/diagnostics", "/amb/switch"} <= set(published)
    for topic, n in published.items():
        assert counts.get(topic, 0) == n, (topic, counts.get(topic), n)
    n = recorded_table3["n_samples"]
    assert published["/amb/sensors"] == 8 * n and published["/clock"] == 8 * n // 10
    assert counts["/rosout"] > 0  # recorded too; rcl publishes it, so no node counts it


def test_bags_decode_with_an_independent_mcap_reader(recorded_table3):
    """The MCAP files embed their schemas: the mcap library with mcap-ros2-support (no rosbags, no
    workspace types) decodes every sensor message of a bag to the same values rosbags reads."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = recorded_table3["record"] / "repetitive" / "spin_track"
    mcap_file = next(bag.glob("*.mcap"))
    decoded = {}
    with mcap_file.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            decoded.setdefault(channel.topic, []).append((schema.name, message.log_time, msg))
    assert {"/amb/sensors", "/amb/currents", "/amb/addon/correction", "/amb/reference", "/clock",
            "/diagnostics", "/rosout"} <= set(decoded)
    assert {name for name, _, _ in decoded["/amb/sensors"]} == {"amb_msgs/msg/BearingSensors"}
    ours = read_topic(bag, "/amb/sensors")
    assert [m.sample for _, _, m in decoded["/amb/sensors"]] == [m.sample for _, m in ours]
    assert np.array_equal(np.array([m.positions for _, _, m in decoded["/amb/sensors"]]),
                          np.array([m.positions for _, m in ours]))
    # Logged at the sample's own time stamp: sample k at k Ts.
    assert [t for _, t, _ in decoded["/amb/sensors"]][:3] == [0, 100_000, 200_000]


def test_report_computes_the_live_metrics_from_the_bags_alone(recorded_table3, tmp_path):
    """`report DIR --json` equals the live run's metrics exactly (the same floats: the same samples
    through the same functions), and writes report.md with its figures."""
    result, record = recorded_table3["result"], recorded_table3["record"]
    out = tmp_path / "report"
    done = subprocess.run([str(executable_path("amb_bringup", "report")), str(record), "--out", str(out), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    from_bags = json.loads(done.stdout.strip().splitlines()[-1])
    assert from_bags["scenario"] == "table3"
    assert from_bags["runs"] == result["runs"]
    for metric in ("rms_um", "max_rms_um", "peak_um", "effort_a"):
        assert from_bags[metric] == result[metric], metric
    text = (out / "report.md").read_text()
    assert "repetitive/spin_track" in text and "figures/" in text
    assert all((out / line.split("](")[1].rstrip(")")).stat().st_size > 1000
               for line in text.splitlines() if line.startswith("!["))


def test_metadata_is_what_rosbag2_reads(recorded_table3):
    """The layout `ros2 bag info` and `ros2 bag play` read: version 9 metadata, MCAP storage, the
    file listed relative to the bag, per topic its ROS type name, cdr and the offered QoS, counts
    that add up to the file's."""
    bag = recorded_table3["record"] / "lqgi" / "levitate"
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert [(bag / p).is_file() for p in info["relative_file_paths"]] == [True]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert topics["/amb/sensors"]["topic_metadata"]["type"] == "amb_msgs/msg/BearingSensors"
    assert topics["/clock"]["topic_metadata"]["type"] == "rosgraph_msgs/msg/Clock"
    assert topics["/diagnostics"]["topic_metadata"]["type"] == "diagnostic_msgs/msg/DiagnosticArray"
    assert topics["/rosout"]["topic_metadata"]["type"] == "rcl_interfaces/msg/Log"
    for t in topics.values():
        assert t["topic_metadata"]["serialization_format"] == "cdr"
        assert t["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    qos = topics["/amb/sensors"]["topic_metadata"]["offered_qos_profiles"][0]
    assert (qos["reliability"], qos["durability"], qos["depth"]) == ("reliable", "transient_local", 10000)
    assert sum(t["message_count"] for t in topics.values()) == info["message_count"]


def test_stop_signals_finalize_the_bag_and_a_killed_recorder_leaves_a_readable_one(controller_file, tmp_path):
    """Three recorders on one running lockstep loop get SIGINT, SIGTERM and SIGKILL. The first two
    drain, finalize (metadata.yaml, summary) and exit 0 with every sample from 0 to their last in
    order; the killed one leaves an MCAP file without summary, readable up to its last flushed
    chunk (flushed every 0.2 s here), gap-free from sample 0, and `report` says what is missing
    instead of failing."""
    bags = {sig: tmp_path / f"bag_{sig.name.lower()}" for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)}
    recorders = {sig: NodeProcess("amb_driver", "amb_bag_recorder_node",
                                  {"bag_path": str(path), "flush_period_s": 0.2},
                                  node_name=f"recorder_{sig.name.lower()}") for sig, path in bags.items()}
    driver = NodeProcess("amb_driver", "amb_driver_node", {"wait_for_subscribers": 5, "spin_setpoint_hz": 100.0})
    stabilizer = NodeProcess("amb_control", "amb_stabilizer_node", {"controller_file": str(controller_file),
                                                                    "use_sim_time": True})
    probe = GraphProbe("test_recording_signals_probe")
    seen: list[int] = []
    probe.node.create_subscription(BearingSensors, "/amb/sensors", lambda raw: seen.append(sample_of(raw)),
                                   MONITOR_QOS, raw=True)
    # What each recorder has taken in, from its own reports: the signals go out once every one
    # holds 3001 sensor samples (on a loaded machine a recorder can trail the loop by more than
    # its drain limit; the check is that stopping loses nothing it took in).
    taken: dict[str, int] = {}

    def on_diagnostics(m: DiagnosticArray) -> None:
        for status in m.status:
            for kv in status.values:
                if kv.key == "recorded /amb/sensors":
                    taken[status.hardware_id] = int(kv.value)
    probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 100)
    names = [rec.node_name for rec in recorders.values()]
    try:
        with NodeGraph([*recorders.values(), driver, stabilizer], log_dir=tmp_path / "logs") as graph:
            deadline = time.monotonic() + 120
            while (not seen or seen[-1] < 3000 or min(taken.get(n, 0) for n in names) < 3001) \
                    and time.monotonic() < deadline:
                probe.spin_for(0.1)
                graph.check_alive()
            assert seen and seen[-1] >= 3000, "the loop did not run"
            assert min(taken.get(n, 0) for n in names) >= 3001, taken
            for sig, rec in recorders.items():
                rec.process.send_signal(sig)
            codes = {sig: rec.wait(15.0) for sig, rec in recorders.items()}
            assert driver.running() and stabilizer.running()  # the loop never depended on them
    finally:
        probe.close()
    assert codes[signal.SIGINT] == 0 and codes[signal.SIGTERM] == 0, codes
    assert codes[signal.SIGKILL] == -signal.SIGKILL
    for sig in (signal.SIGINT, signal.SIGTERM):
        status = bag_status(bags[sig])
        assert status.finalized and not status.problems, (sig, status.problems)
        s = read_samples(bags[sig], "/amb/sensors", fields=())
        last = int(s["sample"][-1])
        assert last >= 3000 and s["missing"] == [] and s["duplicates"] == [] and int(s["sample"][0]) == 0, sig
        c = read_samples(bags[sig], "/amb/currents", fields=(), expected=(0, int(c_last := read_samples(
            bags[sig], "/amb/currents", fields=())["sample"][-1])))
        # The loop runs on while the recorder closes: the commands of the last few sensor samples
        # may still be on their way (the two topics arrive on separate queues), never a gap.
        assert c["missing"] == [] and c_last >= last - 50, sig
    killed = bag_status(bags[signal.SIGKILL])
    assert not killed.finalized and not (bags[signal.SIGKILL] / "metadata.yaml").exists()
    assert any("metadata.yaml is missing" in p for p in killed.problems), killed.problems
    s = read_samples(bags[signal.SIGKILL], "/amb/sensors", fields=())
    assert len(s["sample"]) >= 1000 and int(s["sample"][0]) == 0 and s["missing"] == [], s["missing"]
    done = subprocess.run([str(executable_path("amb_bringup", "report")), str(bags[signal.SIGKILL]), "--out",
                           str(tmp_path / "killed_report"), "--json"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    text = (tmp_path / "killed_report" / "report.md").read_text()
    assert "not finalized" in text or "metadata.yaml is missing" in text
