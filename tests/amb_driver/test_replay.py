"""The replay backend (amb_driver.replay, issue #8): a bag's sensors as the rig's, renumbered from
0, from a start offset, looping, with recorded side topics; on the graph, a fresh stabilizer fed a
recorded run's sensors computes the recorded currents again."""

from __future__ import annotations

import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from amb_driver.framework.bags import BagRecorder, amb_typestore
from amb_driver.errors import ReplayError
from amb_driver.replay import ReplayBackend, ReplaySettings, load_recording
from amb_driver.framework.sample_inputs import sample_stamp

TS = 1e-4  # s, the built-in rig's sample time
SENSORS = "amb_msgs/msg/BearingSensors"
REFERENCE = "amb_msgs/msg/PositionReference"
TOPICS = {"/amb/sensors": SENSORS, "/amb/reference": REFERENCE}


def _sensor_msg(store, s: int):
    """Recorded sample s: every field a distinct function of s, so a misplaced sample shows."""
    t = store.types
    sec, nanosec = sample_stamp(s, TS)
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                     frame_id="amb_rotor")
    return t[SENSORS](header=header, sample=s, positions=np.array([1, 2, 3, 4]) * 1e-6 * s,
                      tip=np.array([s, -s]) * 1e-7, encoder_angle=(0.01 * s) % (2 * np.pi),
                      spin_hz=200.0 + 1e-3 * s, housing_accel=np.array([s, 2 * s]) * 1e-3,
                      tip_force=np.array([0.5 * s, -0.25 * s]), injection_hz=float(s),
                      touchdown=bool(s % 11 == 0))


def _reference_msg(store, s: int, stamped: bool, value: float):
    t = store.types
    sec, nanosec = sample_stamp(s, TS) if stamped else (0, 0)
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                     frame_id="")
    return t[REFERENCE](header=header, sample=s, positions=np.array([value, 0.0, 0.0, -value]))


def write_bag(path: Path, samples, references=(), close: bool = True) -> BagRecorder:
    """A bag of /amb/sensors for ``samples`` (in that order; repeats and gaps as given) and
    /amb/reference messages ``(sample, stamped, value)``, each written before its sample's sensors."""
    store = amb_typestore()
    rec = BagRecorder(path, TOPICS)
    refs = {}
    for s, stamped, value in references:
        refs.setdefault(s, []).append((stamped, value))
    for i, s in enumerate(samples):
        for stamped, value in refs.pop(s, []):
            rec.write("/amb/reference", i * 100_000, store.serialize_cdr(
                _reference_msg(store, s, stamped, value), REFERENCE))
        rec.write("/amb/sensors", i * 100_000 + 1, store.serialize_cdr(_sensor_msg(store, s), SENSORS))
    if close:
        rec.close()
    return rec


def _decode(raw: bytes, type_name: str = REFERENCE):
    return amb_typestore().deserialize_cdr(raw, type_name)


def _assert_is_recorded(sample, k: int, s: int) -> None:
    """Replayed sample k is recorded sample s, every field exactly (floats are copied, not computed)."""
    want = _sensor_msg(amb_typestore(), s)
    assert sample.k == k
    assert np.array_equal(sample.positions, want.positions) and np.array_equal(sample.tip, want.tip)
    assert sample.encoder_angle == want.encoder_angle and sample.spin_hz == want.spin_hz
    assert np.array_equal(sample.housing_accel, want.housing_accel)
    assert tuple(sample.tip_force) == tuple(want.tip_force) and sample.touchdown == want.touchdown


# --- unit -----------------------------------------------------------------------------------------


def test_replayed_samples_are_renumbered_from_zero_and_the_driver_is_told_where_they_end(tmp_path):
    """Exact equality: the backend copies recorded float64 values, it computes nothing."""
    write_bag(tmp_path / "run", range(100))
    replay = ReplayBackend(load_recording(ReplaySettings(tmp_path / "run")), TS)
    assert replay.Ts == TS and replay.samples_available == 100 and not replay.loop
    for k in range(100):
        _assert_is_recorded(replay.read(), k, k)
        assert replay.spin_hz == 200.0 + 1e-3 * k
        replay.write(np.full(4, 0.01 * k))
    assert np.array_equal(replay.commands[:, 0], 0.01 * np.arange(100))  # kept for comparison
    with pytest.raises(ReplayError, match=r"loop: sample 100 is past the end of the recording"):
        replay.read()


def test_start_offset_replays_from_its_sample_as_sample_zero(tmp_path):
    """start_s = 2.5 ms at 10 kHz is recorded sample 25 (exact: the offset is rounded to a sample);
    a recording that starts at sample 1000 counts the offset from its first sample."""
    write_bag(tmp_path / "run", range(100))
    rec = load_recording(ReplaySettings(tmp_path / "run", start_s=0.0025), TS)
    assert rec.first_sample == 25 and rec.n == 75 and rec.last_sample == 99
    replay = ReplayBackend(rec)
    assert replay.samples_available == 75 and replay.Ts == TS
    for k in range(75):
        _assert_is_recorded(replay.read(), k, 25 + k)
        replay.write(np.zeros(4))

    write_bag(tmp_path / "late", range(1000, 1050))
    rec = load_recording(ReplaySettings(tmp_path / "late", start_s=0.001), TS)
    assert rec.first_sample == 1010 and rec.n == 40
    _assert_is_recorded(ReplayBackend(rec, TS).read(), 0, 1010)


def test_loop_wraps_to_the_start_and_numbering_goes_on(tmp_path):
    write_bag(tmp_path / "run", range(100))
    replay = ReplayBackend(load_recording(ReplaySettings(tmp_path / "run", start_s=0.009, loop=True), TS))
    assert replay.samples_available is None and replay.recording.n == 10
    for k in range(35):
        _assert_is_recorded(replay.read(), k, 90 + k % 10)
        assert replay.recorded_sample(k) == 90 + k % 10
        replay.write(np.zeros(4))
    assert not np.isnan(replay.commands).any()  # the first pass's commands, all kept


def test_side_topic_messages_are_renumbered_with_their_sample(tmp_path):
    """Recorded references at 10 (stamped), 30 (stamp never set) and 60 (stamped); replay from 20:
    the one in force at 20 (from 10) goes out with k = 0, 30 with k = 10, 60 with k = 40, each with
    its sample field renumbered, a set stamp moved to the time of its new sample (exact integer
    nanoseconds, computed as the driver stamps its sensors), an unset one left at zero."""
    refs = [(10, True, 1e-6), (30, False, 2e-6), (60, True, 3e-6)]
    write_bag(tmp_path / "run", range(100), refs)
    settings = ReplaySettings(tmp_path / "run", start_s=0.002, topics=("/amb/reference",))
    replay = ReplayBackend(load_recording(settings, TS))
    out = {k: replay.side_messages(k) for k in range(80)}
    assert {k: len(v) for k, v in out.items() if v} == {0: 1, 10: 1, 40: 1}
    for k, value, stamped in ((0, 1e-6, True), (10, 2e-6, False), (40, 3e-6, True)):
        (topic, raw), = out[k]
        msg = _decode(raw)
        assert topic == "/amb/reference" and msg.sample == k and msg.positions[0] == value
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sample_stamp(k, TS) if stamped else (0, 0))

    # Looping: the same messages on every pass, numbered on (the carried-in one again at each start).
    looping = ReplayBackend(load_recording(ReplaySettings(tmp_path / "run", start_s=0.002, loop=True,
                                                          topics=("/amb/reference",)), TS))
    assert [_decode(r).sample for _, r in looping.side_messages(80 + 40)] == [120]
    assert [_decode(r).positions[0] for _, r in looping.side_messages(80)] == [1e-6]

    # Without an offset the recorded messages go out as they were (the one at 10 with k = 10).
    plain = ReplayBackend(load_recording(ReplaySettings(tmp_path / "run", topics=("/amb/reference",)), TS))
    assert plain.side_messages(0) == []
    (_, raw), = plain.side_messages(10)
    msg, want = _decode(raw), _reference_msg(amb_typestore(), 10, True, 1e-6)
    assert msg.sample == 10 and msg.header == want.header and np.array_equal(msg.positions, want.positions)


def test_gaps_and_repeats_in_the_replayed_range_are_refused_naming_them(tmp_path):
    samples = [s for s in range(100) if not 40 <= s <= 44 and s != 70]
    write_bag(tmp_path / "gaps", samples)
    with pytest.raises(ReplayError, match=r"^bag: .*misses samples 40-44, 70 in the replayed range 0-99; "
                                          r"a replay must start after sample 70"):
        load_recording(ReplaySettings(tmp_path / "gaps"), TS)
    with pytest.raises(ReplayError, match=r"misses samples 70 in the replayed range 50-99"):
        load_recording(ReplaySettings(tmp_path / "gaps", start_s=0.005), TS)
    assert load_recording(ReplaySettings(tmp_path / "gaps", start_s=0.0071), TS).n == 29  # past them

    write_bag(tmp_path / "repeats", list(range(60)) + [50, 51] + list(range(60, 80)))
    with pytest.raises(ReplayError, match=r"repeats samples 50, 51 in the replayed range 0-79"):
        load_recording(ReplaySettings(tmp_path / "repeats"), TS)
    assert load_recording(ReplaySettings(tmp_path / "repeats", start_s=0.0052), TS).n == 28


def test_unfinalized_bag_replays_its_readable_part_and_says_what_is_missing(tmp_path):
    """A writer killed after its last flush: no metadata.yaml, no MCAP footer; the flushed samples
    replay and the problems say so."""
    rec = write_bag(tmp_path / "live", range(120), close=False)
    rec.flush()
    crashed = tmp_path / "crashed"
    crashed.mkdir()
    shutil.copy(rec.storage_file, crashed / "crashed.mcap")
    rec.close()
    recording = load_recording(ReplaySettings(crashed), TS)
    assert recording.n == 120
    text = "; ".join(recording.problems)
    assert "metadata.yaml is missing" in text and "not finalized" in text
    assert "the readable part ends at sample 119" in text


def test_bad_settings_are_refused_naming_the_field(tmp_path):
    for kwargs, pattern in (
            ({"bag": ""}, r"^bag: got ''; accepted: the path"),
            ({"start_s": -1.0}, r"^start_s: got -1.0; accepted: a finite number >= 0"),
            ({"start_s": float("nan")}, r"^start_s: .*finite"),
            ({"loop": "yes"}, r"^loop: got 'yes'; accepted: true or false"),
            ({"topics": "/amb/reference"}, r"^topics: .*a list of topic names"),
            ({"topics": ("amb/reference",)}, r"^topics: got 'amb/reference'; accepted: absolute topic names"),
            ({"topics": ("/amb/currents",)}, r"^topics: /amb/currents is never republished"),
            ({"topics": ("/amb/sensors",)}, r"^topics: /amb/sensors is never republished"),
            ({"topics": ("/amb/reference", "/amb/reference")}, r"^topics: /amb/reference given more than once")):
        with pytest.raises(ReplayError, match=pattern):
            ReplaySettings(**{"bag": tmp_path / "run", **kwargs})

    write_bag(tmp_path / "run", range(100))
    for settings, sample_time, pattern in (
            (ReplaySettings(tmp_path / "missing"), TS, r"^bag: bag .*missing does not exist"),
            (ReplaySettings(tmp_path / "run", start_s=0.5), TS,
             r"^start_s: got 0.5; accepted: a number in \[0, 0.0099\] \(the recording holds samples 0-99"),
            (ReplaySettings(tmp_path / "run", topics=("/amb/excitation",)), TS,
             r"^topics: /amb/excitation is not recorded in .*recorded besides /amb/sensors: /amb/reference"),
            (ReplaySettings(tmp_path / "run"), 5e-5, r"^bag: .*sample time of 0.0001 s .* driver samples at 5e-05 s")):
        with pytest.raises(ReplayError, match=pattern):
            load_recording(settings, sample_time)


def test_a_replay_refuses_to_change_the_recorded_run(tmp_path):
    """The spin is refused with the reason; disturbances and fault injection are capabilities a
    replay lacks (None), which the driver refuses with the same reason; its side topics are its
    own; its safe state applies no command and plays on."""
    write_bag(tmp_path / "run", range(10))
    replay = ReplayBackend(load_recording(ReplaySettings(tmp_path / "run"), TS))
    with pytest.raises(ValueError, match="^spin: a replay cannot change the recorded run"):
        replay.set_spin(100.0, 10.0)
    assert replay.disturbances is None and replay.faults is None and replay.side_topics is replay
    assert replay.refusal_reason.startswith("a replay cannot change the recorded run (backend replay of ")
    _assert_is_recorded(replay.read(), 0, 0)
    replay.write_safe()
    _assert_is_recorded(replay.read(), 1, 1)
    assert np.isnan(replay.commands[0]).all()  # no command answered sample 0


# --- on the graph ---------------------------------------------------------------------------------

N_RUN = 3000          # samples of the recorded run: 0.3 s
STEP_AT = 1000        # the reference step's sample
STEP = np.array([10e-6, 0.0, 0.0, -5e-6])  # m
DISCOVERY_S = 60.0    # process start-up plus DDS discovery on a loaded 2-core machine


class RawTap:
    """A probe's raw subscriptions: per topic, every message's sample -> list of serialized copies."""

    def __init__(self, probe, topics: dict[str, type]) -> None:
        from amb_driver.framework.qos import MONITOR_QOS
        from amb_driver.framework.wire import sample_of

        self.got: dict[str, dict[int, list[tuple[int, bytes]]]] = {t: {} for t in topics}
        for topic, msg_type in topics.items():
            def on(raw, topic=topic):
                self.got[topic].setdefault(sample_of(raw), []).append((time.time_ns(), bytes(raw)))
            probe.node.create_subscription(msg_type, topic, on, MONITOR_QOS, raw=True)

    def complete(self, topic: str, n: int) -> bool:
        return len(self.got[topic]) >= n


def _graph_env():
    import os
    from amb_driver.framework.node_processes import NodeGraph, NodeProcess
    from graph_probe import GraphProbe
    assert os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST"
    return NodeGraph, NodeProcess, GraphProbe


def _record_run(controller_file, bag: Path, log_dir: Path) -> RawTap:
    """A lockstep run of driver and stabilizer spinning at 200 Hz with a reference step at STEP_AT
    on /amb/reference, recorded from the test process into ``bag``."""
    from amb_msgs.msg import BearingSensors, CoilCurrents, PositionReference
    from amb_driver.framework.qos import SAMPLE_QOS

    NodeGraph, NodeProcess, GraphProbe = _graph_env()
    probe = GraphProbe("test_replay_recorder")
    try:
        tap = RawTap(probe, {"/amb/sensors": BearingSensors, "/amb/currents": CoilCurrents,
                             "/amb/reference": PositionReference})
        ref_pub = probe.node.create_publisher(PositionReference, "/amb/reference", SAMPLE_QOS)
        stabilizer = NodeProcess("amb_control", "amb_stabilizer_node",
                                 {"controller_file": str(controller_file), "use_sim_time": True})
        driver = NodeProcess("amb_driver", "amb_driver_node", {
            "seed": 5, "spin_setpoint_hz": 200.0, "max_samples": N_RUN, "wait_for_subscribers": 2})
        with NodeGraph([stabilizer], log_dir=log_dir) as graph:
            # The stabilizer and this probe's own tap hear the step before the driver starts.
            assert probe.spin_until(lambda: ref_pub.get_subscription_count() >= 2, DISCOVERY_S), \
                stabilizer.log_text()
            step = PositionReference(sample=STEP_AT)
            step.positions = STEP
            ref_pub.publish(step)
            probe.spin_for(0.5)
            driver.log_dir = log_dir
            driver.start()
            graph.nodes.insert(0, driver)
            assert probe.spin_until(lambda: driver.process.poll() is not None, 120), driver.log_text()
            assert driver.process.returncode == 0, driver.log_text()
            probe.spin_until(lambda: tap.complete("/amb/currents", N_RUN) and tap.complete("/amb/sensors", N_RUN), 30)
    finally:
        probe.close()
    rows = sorted((t, topic, raw) for topic, by_sample in tap.got.items()
                  for copies in by_sample.values() for t, raw in copies)
    with BagRecorder(bag, {"/amb/sensors": SENSORS, "/amb/currents": "amb_msgs/msg/CoilCurrents",
                           "/amb/reference": REFERENCE}) as rec:
        for t, topic, raw in rows:
            rec.write(topic, t, raw)
    return tap


def _fields(raw: bytes):
    from rclpy.serialization import deserialize_message
    from amb_msgs.msg import BearingSensors

    m = deserialize_message(raw, BearingSensors)
    return (m.sample, m.header.stamp.sec, m.header.stamp.nanosec, tuple(m.positions), tuple(m.tip),
            m.encoder_angle, m.spin_hz, tuple(m.housing_accel), tuple(m.tip_force), m.touchdown)


@pytest.mark.ros
@pytest.mark.slow
def test_replayed_sensors_into_a_fresh_stabilizer_reproduce_the_recorded_currents(controller_file, tmp_path):
    """Record 3000 samples spinning at 200 Hz with a reference step at sample 1000; replay the bag
    (lockstep, the whole recording, /amb/reference replayed) into a fresh stabilizer with the same
    controller file. Same design, same initial state, same inputs: the arithmetic is the same, so
    the currents agree to round-off, 1e-12 A (in practice exactly); the replayed /amb/sensors
    carry the recorded values exactly (every field, stamps included), and the step goes out once,
    at its sample."""
    from amb_msgs.msg import BearingSensors, CoilCurrents, PositionReference
    from amb_driver.framework.wire import unpack_currents

    bag = tmp_path / "recorded"
    recorded = _record_run(controller_file, bag, tmp_path / "record_logs")
    assert sorted(recorded.got["/amb/sensors"]) == list(range(N_RUN))
    assert sorted(recorded.got["/amb/currents"]) == list(range(N_RUN))
    rec_currents = np.array([unpack_currents(recorded.got["/amb/currents"][k][0][1])[1] for k in range(N_RUN)])
    rec_sensors = [_fields(recorded.got["/amb/sensors"][k][0][1]) for k in range(N_RUN)]
    # The step matters: the rotor follows it (the LQGi's integrators track references), so a replay
    # without it would answer differently from sample 1000 on.
    v13 = np.array([s[3][0] for s in rec_sensors])
    assert abs(v13[2500:].mean() - STEP[0]) < 2e-6, v13[2500:].mean()

    NodeGraph, NodeProcess, GraphProbe = _graph_env()
    probe = GraphProbe("test_replay_probe")
    try:
        tap = RawTap(probe, {"/amb/sensors": BearingSensors, "/amb/currents": CoilCurrents,
                             "/amb/reference": PositionReference})
        stabilizer = NodeProcess("amb_control", "amb_stabilizer_node",
                                 {"controller_file": str(controller_file), "use_sim_time": True})
        driver = NodeProcess("amb_driver", "amb_driver_node", {
            "backend": "replay", "replay.bag": str(bag), "replay.topics": ["/amb/reference"],
            "wait_for_subscribers": 2})
        with NodeGraph([stabilizer, driver], log_dir=tmp_path / "replay_logs"):
            assert probe.spin_until(lambda: driver.process.poll() is not None, 120), driver.log_text()
            assert driver.process.returncode == 0, driver.log_text()
            probe.spin_until(lambda: tap.complete("/amb/currents", N_RUN) and tap.complete("/amb/sensors", N_RUN), 30)
            log = driver.log_text()
    finally:
        probe.close()
    assert f"replaying recorded samples 0-{N_RUN - 1} as 0-{N_RUN - 1}" in log
    assert f"done after {N_RUN} samples" in log  # max_samples 0: the whole recording, then it stops
    got = tap.got
    assert sorted(got["/amb/sensors"]) == list(range(N_RUN)) and sorted(got["/amb/currents"]) == list(range(N_RUN))
    assert all(len(v) == 1 for v in got["/amb/sensors"].values()), "a sample published twice"
    assert [_fields(got["/amb/sensors"][k][0][1]) for k in range(N_RUN)] == rec_sensors
    assert sorted(got["/amb/reference"]) == [STEP_AT] and len(got["/amb/reference"][STEP_AT]) == 1
    currents = np.array([unpack_currents(got["/amb/currents"][k][0][1])[1] for k in range(N_RUN)])
    assert np.max(np.abs(currents - rec_currents)) <= 1e-12  # A


@pytest.mark.ros
@pytest.mark.slow
def test_replay_start_up_errors_name_the_parameter(tmp_path):
    """Exit code 2 with the reason: no bag, a bag that is not there, a recording with a gap, more
    samples asked for than a recording without loop holds."""
    _, NodeProcess, _ = _graph_env()
    write_bag(tmp_path / "gaps", [s for s in range(50) if s != 20])
    write_bag(tmp_path / "short", range(50))
    for params, pattern in (
            ({}, r"replay\.bag: required with backend replay"),
            ({"replay.bag": str(tmp_path / "nowhere")}, r"replay\.bag: bag .*nowhere does not exist"),
            ({"replay.bag": str(tmp_path / "gaps")}, r"replay\.bag: .*misses samples 20 "),
            ({"replay.bag": str(tmp_path / "short"), "max_samples": 60},
             r"max_samples: got 60; accepted with backend replay and without replay\.loop: an integer in \[0, 50\]")):
        driver = NodeProcess("amb_driver", "amb_driver_node", {"backend": "replay", **params}, log_dir=tmp_path)
        driver.start()
        try:
            code = driver.wait(60)
        finally:
            driver.stop()
        assert code == 2, driver.log_text()
        assert re.search(pattern, driver.log_text()), driver.log_text()


@pytest.mark.ros
@pytest.mark.slow
def test_replay_refuses_runtime_changes_of_the_recorded_run_and_runs_on(tmp_path):
    """Spin, disturbance and fault parameters under replay: each refused with the reason naming the
    parameter, and the driver keeps running (here waiting for a command answering sample 0)."""
    _, NodeProcess, GraphProbe = _graph_env()
    write_bag(tmp_path / "run", range(50))
    probe = GraphProbe("test_replay_params_probe")
    driver = NodeProcess("amb_driver", "amb_driver_node", {
        "backend": "replay", "replay.bag": str(tmp_path / "run"), "wait_for_subscribers": 0}, log_dir=tmp_path)
    driver.start()
    try:
        for values, name in (({"spin_setpoint_hz": 100.0}, "spin_setpoint_hz"),
                             ({"disturbances.hum.enabled": False}, "disturbances.hum.enabled"),
                             ({"fault.kind": "sensor_gain"}, "fault.kind")):
            result, = probe.set_parameters("/amb_driver", values, timeout_s=DISCOVERY_S)
            assert not result.successful, values
            assert result.reason.startswith(f"{name}: a replay cannot change the recorded run"), result.reason
        result, = probe.set_parameters("/amb_driver", {"command_timeout_s": 5.0})
        assert result.successful, result.reason  # the driver's own parameters still change
        assert driver.running(), driver.log_text()
    finally:
        driver.stop()
        probe.close()


@pytest.mark.ros
@pytest.mark.slow
def test_realtime_replay_at_a_rate_factor_from_an_offset(tmp_path):
    """Real-time mode at rate factor 0.1 (1000 samples per wall second) from 5 ms into a 300-sample
    recording: samples 50-299 come out as 0-249 with the recorded values, and the driver stops by
    itself at the end. Its reported rate must not exceed the factor's 1000 steps/s by more than 5 %
    (the loop's schedule is absolute; only the first period can be short)."""
    from amb_msgs.msg import BearingSensors, CoilCurrents
    from amb_driver.framework.qos import MONITOR_QOS, SAMPLE_QOS

    _, NodeProcess, GraphProbe = _graph_env()
    write_bag(tmp_path / "run", range(300))
    probe = GraphProbe("test_replay_realtime_probe")
    sensors: dict[int, BearingSensors] = {}
    pub = probe.node.create_publisher(CoilCurrents, "/amb/currents", SAMPLE_QOS)

    def answer(m: BearingSensors) -> None:
        sensors[m.sample] = m
        pub.publish(CoilCurrents(header=m.header, sample=m.sample))

    probe.node.create_subscription(BearingSensors, "/amb/sensors", answer, MONITOR_QOS)
    driver = NodeProcess("amb_driver", "amb_driver_node", {
        "backend": "replay", "replay.bag": str(tmp_path / "run"), "replay.start_s": 0.005,
        "mode": "realtime", "realtime_rate_factor": 0.1, "command_timeout_s": 5.0}, log_dir=tmp_path)
    driver.start()
    try:
        assert probe.spin_until(lambda: driver.process.poll() is not None, DISCOVERY_S), driver.log_text()
        probe.spin_until(lambda: len(sensors) >= 250, 10)
    finally:
        driver.stop()
        probe.close()
    log = driver.log_text()
    assert driver.process.returncode == 0, log
    assert sorted(sensors) == list(range(250))
    store = amb_typestore()
    for k in (0, 1, 100, 249):
        want = _sensor_msg(store, 50 + k)
        assert tuple(sensors[k].positions) == tuple(want.positions) and sensors[k].spin_hz == want.spin_hz
        assert (sensors[k].header.stamp.sec, sensors[k].header.stamp.nanosec) == sample_stamp(k, TS)
    rate = float(re.search(r"done after 250 samples: .*; ([0-9.]+) steps/s", log).group(1))
    assert rate <= 1050.0, log
