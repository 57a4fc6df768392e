"""Bags (amb_driver.framework.bags): record raw CDR into MCAP rosbag2 bags, read back, salvage unclosed bags."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from ruamel.yaml import YAML

from amb_driver.framework.bags import (
    BagError,
    BagRecorder,
    bag_custom_data,
    amb_typestore,
    bag_status,
    read_samples,
    read_topic,
)
from amb_msgs.msg import BearingSensors, CoilCurrents, Excitation

N = 300
TS_NS = 100_000  # 10 kHz
T0_NS = 1_700_000_000_000_000_000
TOPICS = {
    "/amb/sensors": "amb_msgs/msg/BearingSensors",
    "/amb/currents": "amb_msgs/msg/CoilCurrents",
    "/amb/excitation": "amb_msgs/msg/Excitation",
}


def _stamp(msg, t_ns: int) -> None:
    msg.header.stamp.sec = t_ns // 1_000_000_000
    msg.header.stamp.nanosec = t_ns % 1_000_000_000
    msg.header.frame_id = "rotor"


def _messages(n: int = N, seed: int = 3) -> dict[str, list[tuple[int, object]]]:
    """n deterministic messages per topic, as (timestamp_ns, rclpy message)."""
    rng = np.random.default_rng(seed)
    out: dict[str, list[tuple[int, object]]] = {t: [] for t in TOPICS}
    for k in range(n):
        t = T0_NS + k * TS_NS
        s = BearingSensors()
        _stamp(s, t)
        s.sample = k
        s.positions = rng.normal(0.0, 1e-5, 4)
        s.tip = rng.normal(0.0, 1e-6, 2)
        s.encoder_angle = float(rng.uniform(0.0, 2 * np.pi))
        s.spin_hz = 250.0 + k * 1e-3
        s.housing_accel = rng.normal(0.0, 0.1, 2)
        s.touchdown = bool(k % 7 == 0)
        c = CoilCurrents()
        _stamp(c, t)
        c.sample = k
        c.currents = rng.normal(0.0, 0.5, 4)
        e = Excitation()
        _stamp(e, t)
        e.sample = k
        e.excitation = rng.normal(0.0, 1e-6, 4)
        e.signal = ("prbs", "multisine", "noise", "none")[k % 4]
        out["/amb/sensors"].append((t, s))
        out["/amb/currents"].append((t + 1, c))
        out["/amb/excitation"].append((t + 2, e))
    return out


def _record(path: Path, msgs: dict[str, list[tuple[int, object]]], close: bool = True,
            ) -> BagRecorder:
    rec = BagRecorder(path, TOPICS)
    for k in range(len(msgs["/amb/sensors"])):
        for topic in TOPICS:
            t, m = msgs[topic][k]
            rec.write(topic, t, serialize_message(m))
    if close:
        rec.close()
    return rec


def _same_header(a, b) -> None:
    assert a.header.stamp.sec == b.header.stamp.sec
    assert a.header.stamp.nanosec == b.header.stamp.nanosec
    assert a.header.frame_id == b.header.frame_id


def test_round_trip_is_exact(tmp_path: Path) -> None:
    msgs = _messages()
    bag = tmp_path / "ident"
    rec = _record(bag, msgs)
    assert rec.counts == dict.fromkeys(TOPICS, N)

    sensors = read_topic(bag, "/amb/sensors", "amb_msgs/msg/BearingSensors")
    assert len(sensors) == N
    for (t, got), (t0, want) in zip(sensors, msgs["/amb/sensors"]):
        assert t == t0
        _same_header(got, want)
        assert got.sample == want.sample
        assert np.array_equal(got.positions, np.asarray(want.positions))
        assert np.array_equal(got.tip, np.asarray(want.tip))
        assert got.encoder_angle == want.encoder_angle
        assert got.spin_hz == want.spin_hz
        assert np.array_equal(got.housing_accel, np.asarray(want.housing_accel))
        assert got.touchdown == want.touchdown

    currents = read_topic(bag, "/amb/currents")
    assert [t for t, _ in currents] == [t for t, _ in msgs["/amb/currents"]]
    for (_, got), (_, want) in zip(currents, msgs["/amb/currents"]):
        _same_header(got, want)
        assert got.sample == want.sample
        assert np.array_equal(got.currents, np.asarray(want.currents))

    excitation = read_topic(bag, "/amb/excitation")
    assert len(excitation) == N
    for (_, got), (_, want) in zip(excitation, msgs["/amb/excitation"]):
        _same_header(got, want)
        assert got.sample == want.sample
        assert np.array_equal(got.excitation, np.asarray(want.excitation))
        assert got.signal == want.signal

    samples = read_samples(bag, "/amb/sensors", ("positions", "header.stamp.nanosec"),
                           expected=(0, N - 1))
    assert samples["missing"] == [] and samples["duplicates"] == [] and samples["problems"] == []
    assert np.array_equal(samples["sample"], np.arange(N))
    assert samples["positions"].shape == (N, 4)
    assert np.array_equal(samples["positions"],
                          np.array([m.positions for _, m in msgs["/amb/sensors"]]))

    with pytest.raises(BagError, match="BearingSensors, not amb_msgs/msg/CoilCurrents"):
        read_topic(bag, "/amb/sensors", "amb_msgs/msg/CoilCurrents")
    with pytest.raises(BagError, match="/amb/nothing"):
        read_topic(bag, "/amb/nothing")


def test_metadata_is_version_9_mcap_with_qos_and_counts(tmp_path: Path) -> None:
    bag = tmp_path / "meta"
    _record(bag, _messages(20))
    info = YAML(typ="safe").load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["meta.mcap"]
    assert info["message_count"] == 60
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(topics) == set(TOPICS)
    for name, entry in topics.items():
        meta = entry["topic_metadata"]
        assert meta["type"] == TOPICS[name]
        assert meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"].startswith("RIHS01_")
        assert entry["message_count"] == 20
        (qos,) = meta["offered_qos_profiles"]
        assert qos["reliability"] == "reliable" and qos["durability"] == "transient_local"
    status = bag_status(bag)
    assert status.finalized and status.problems == []
    assert status.message_counts == dict.fromkeys(TOPICS, 20)


def test_mcap_embeds_the_message_definitions(tmp_path: Path) -> None:
    bag = tmp_path / "schemas"
    _record(bag, _messages(5))
    data = (bag / "schemas.mcap").read_bytes()
    assert data.startswith(b"\x89MCAP0\r\n") and data.endswith(b"\x89MCAP0\r\n")
    store = amb_typestore()
    for type_name in TOPICS.values():
        assert type_name.encode() in data
        msgdef, _ = store.generate_msgdef(type_name, ros_version=2)
        assert msgdef.encode() in data  # ros2msg text, with its std_msgs/Header dependency
    assert b"float64[4] positions" in data and b"MSG: std_msgs/Header" in data
    assert b"ros2msg" in data


def test_gaps_and_duplicates_are_reported(tmp_path: Path) -> None:
    msgs = _messages(40)
    sensors = msgs["/amb/sensors"]
    kept = [sensors[k] for k in range(40) if k not in (5, 6, 7, 20)]
    kept.insert(10, sensors[9])  # sample 9 twice
    kept.insert(30, sensors[33])  # sample 33 twice, out of order
    bag = tmp_path / "gaps"
    with BagRecorder(bag, {"/amb/sensors": TOPICS["/amb/sensors"]}) as rec:
        for i, (_, m) in enumerate(kept):
            rec.write("/amb/sensors", T0_NS + i, serialize_message(m))
    out = read_samples(bag, "/amb/sensors", expected=(0, 41))
    assert out["missing"] == [(5, 7), (20, 20), (40, 41)]
    assert out["duplicates"] == [9, 33]
    expected = [k for k in range(40) if k not in (5, 6, 7, 20)]
    assert out["sample"].tolist() == expected
    assert np.array_equal(out["positions"], np.array([sensors[k][1].positions for k in expected]))


def test_unknown_topic_and_existing_path_are_refused(tmp_path: Path) -> None:
    bag = tmp_path / "refuse"
    with BagRecorder(bag, {"/amb/sensors": TOPICS["/amb/sensors"]}) as rec:
        with pytest.raises(BagError, match="/amb/unknown"):
            rec.write("/amb/unknown", T0_NS, b"\x00\x01\x00\x00")
    with pytest.raises(BagError, match=re.escape(str(bag))):
        BagRecorder(bag, TOPICS)
    with pytest.raises(BagError, match="amb_msgs/msg/NoSuchType"):
        BagRecorder(tmp_path / "other", {"/amb/x": "amb_msgs/msg/NoSuchType"})
    assert not (tmp_path / "other").exists()


def test_bag_without_metadata_is_read_from_its_mcap(tmp_path: Path) -> None:
    bag = tmp_path / "nometa"
    _record(bag, _messages(50))
    (bag / "metadata.yaml").unlink()
    status = bag_status(bag)
    assert not status.finalized
    assert any("metadata.yaml is missing" in p for p in status.problems)
    assert status.message_counts == dict.fromkeys(TOPICS, 50)
    out = read_samples(bag, "/amb/currents", ("currents",), expected=(0, 49))
    assert out["missing"] == [] and out["sample"].tolist() == list(range(50))
    assert out["problems"] == status.problems


def test_killed_writer_bag_is_readable_up_to_last_complete_chunk(tmp_path: Path) -> None:
    """A writer that never closes (SIGKILL): no metadata.yaml, no summary, a torn last chunk."""
    msgs = _messages(250)
    bag = tmp_path / "live"
    rec = BagRecorder(bag, TOPICS)
    mcap = rec.storage_file

    def write(ks: range) -> None:
        for k in ks:
            for topic in TOPICS:
                t, m = msgs[topic][k]
                rec.write(topic, t, serialize_message(m))

    write(range(150))
    rec.flush()
    first_chunks = mcap.stat().st_size
    write(range(150, 250))
    rec.flush()
    second = mcap.read_bytes()
    assert len(second) > first_chunks + 200

    # The process died while writing the second chunk: the file stops inside it.
    crashed = tmp_path / "crashed"
    crashed.mkdir()
    (crashed / "crashed.mcap").write_bytes(second[:first_chunks + 200])
    status = bag_status(crashed)
    assert not status.finalized
    assert status.message_counts == dict.fromkeys(TOPICS, 150)
    assert status.lost_bytes == 200
    assert any("metadata.yaml is missing" in p for p in status.problems)
    assert any("200 bytes after it are lost" in p for p in status.problems)
    out = read_samples(crashed, "/amb/sensors", expected=(0, 249))
    assert out["sample"].tolist() == list(range(150))
    assert out["missing"] == [(150, 249)] and out["duplicates"] == []
    assert np.array_equal(out["positions"],
                          np.array([m.positions for _, m in msgs["/amb/sensors"][:150]]))
    got = read_topic(crashed, "/amb/excitation")
    assert [m.signal for _, m in got] == [m.signal for _, m in msgs["/amb/excitation"][:150]]

    # Killed right after a flush: every flushed message is there.
    shutil.rmtree(crashed)
    crashed.mkdir()
    (crashed / "crashed.mcap").write_bytes(second)
    assert bag_status(crashed).message_counts == dict.fromkeys(TOPICS, 250)
    assert len(read_topic(crashed, "/amb/currents")) == 250

    # The live writer still finalizes normally afterwards.
    rec.close()
    assert bag_status(bag).finalized
    assert len(read_topic(bag, "/amb/sensors")) == 250


def test_empty_unclosed_bag_says_topic_is_missing(tmp_path: Path) -> None:
    """Killed before the first flush: only the MCAP header is on disk, the topics are unknown."""
    bag = tmp_path / "early"
    rec = BagRecorder(bag, TOPICS)
    rec.write("/amb/sensors", T0_NS, serialize_message(_messages(1)["/amb/sensors"][0][1]))
    rec._writer.storage.bio.flush()  # what the OS holds when the process dies
    crashed = tmp_path / "early_crash"
    crashed.mkdir()
    shutil.copy(rec.storage_file, crashed / "early_crash.mcap")
    rec.close()
    status = bag_status(crashed)
    assert status.message_counts == {} and not status.finalized
    with pytest.raises(BagError, match=r"/amb/sensors is not in bag .*metadata.yaml is missing"):
        read_topic(crashed, "/amb/sensors")


def test_a_bag_that_was_never_closed_keeps_its_custom_data(tmp_path: Path) -> None:
    """The description is on disk from the start (custom_data.json beside the MCAP file), so a
    killed run still says what it was and how long it should have been; metadata.yaml wins once
    the bag is closed, and a later set_custom_data replaces the entry in both."""
    bag = tmp_path / "live"
    rec = BagRecorder(bag, TOPICS, custom_data={"amb.run": '{"n_samples": 250}'})
    assert bag_custom_data(bag) == {"amb.run": '{"n_samples": 250}'}
    rec.set_custom_data("amb.run", '{"n_samples": 120}')
    assert bag_custom_data(bag) == {"amb.run": '{"n_samples": 120}'}
    rec.close()
    (bag / "custom_data.json").write_text('{"amb.run": "stale"}')
    assert bag_custom_data(bag) == {"amb.run": '{"n_samples": 120}'}  # metadata.yaml's
