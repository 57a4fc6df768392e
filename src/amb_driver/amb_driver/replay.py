"""Replaying a recorded run: a bag's sensor stream as a driver backend.

The ``replay`` backend (``amb_driver.backends``) stands where the simulator (or the rig) stands:
``read()`` gives the recorded sensor sample, ``write()`` takes the command that answers it and moves
on. The driver node around it is unchanged, so the graph sees a run: /clock, /amb/sensors numbered
from 0 and stamped with the sample time, in lockstep (as fast as the controller answers) or in real
time (at the recorded timing, or at a rate factor). A fault monitor, an add-on or an
identification can thus be run again against recorded data, and a fresh stabilizer with the
recorded design and initial state fed the recorded sensors computes the recorded currents again.

What a replay cannot do is change the recorded run: spin, disturbances and faults are the
recording's. It has neither disturbances nor fault injection (those capabilities are None), so the
driver refuses changes of them with ``refusal_reason``, and ``set_spin`` refuses with it too
(``BackendError``, a ValueError). Its safe state applies no command: the recording plays on.

The replayed range starts ``start_s`` into the recording and runs to its end; with ``loop`` it
wraps to the start again. Sample ``start + i`` of the recording is replayed as k = i (then, looping,
k = i + n, i + 2n, ...), so the first replayed sample is 0, as the rig numbers them. The replayed
range must hold every sample exactly once: a recording with gaps or repeats there is refused with
the missing ranges named (a later ``start_s`` can skip them). An unfinalized bag (its writer was
killed) replays what is readable, up to its last complete chunk, and says what was lost.

Besides the sensors, recorded per-sample topics (``topics``: a reference, an add-on correction, an
excitation) are republished: for replayed sample k, the recorded messages whose ``sample`` field is
``start + i``, renumbered to k, in the order recorded, before the sensors of k. Their header stamp
moves with the sample (a zero stamp, never set by its publisher, stays zero). A held value in force
when the replayed range starts (a reference step published for an earlier sample) is carried in:
the latest earlier message of a topic that has none for the first replayed sample goes out with
it, renumbered to its sample, on every pass. The messages are decoded and re-encoded with the amb
typestore (``amb_driver.framework.bags.amb_typestore``), so they are valid CDR of the recorded type.

The driver's parameters of this backend (``REPLAY_PARAMETERS``, ``replay.*``) are opened by
``open_replay``: the registry's entry ``REPLAY``.

This module does not import rclpy; the driver node publishes what it returns.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from amb_driver.backends import BackendContext, BackendType
from amb_driver.framework.bags import amb_typestore, bag_status, read_samples, read_topic, sample_ranges_text
from amb_driver.errors import BackendError, BagError, ReplayError
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.framework.sample_inputs import sample_stamp
from amb_driver.simulator import SensorSample

#: The topic whose messages are the replayed samples, and its type.
SENSOR_TOPIC = "/amb/sensors"
SENSOR_TYPE = "amb_msgs/msg/BearingSensors"

#: Recorded topics a replay never republishes, and why.
NOT_REPLAYED = {
    SENSOR_TOPIC: "the replayed sensors themselves",
    "/amb/currents": "the live controller's answer (the driver would take replayed commands for its own)",
    "/clock": "the driver's own clock",
}

_SENSOR_FIELDS = ("positions", "tip", "encoder_angle", "spin_hz", "housing_accel", "tip_force",
                  "touchdown", "header.stamp.sec", "header.stamp.nanosec")

#: How far the recording's sample spacing may be from the driver's sample time (relative): a
#: recording at another rate is refused; stamp rounding (1 ns) and acquisition jitter are not.
SAMPLE_TIME_TOLERANCE = 1e-3


def _stamp_ns(k: int, Ts: float) -> int:
    sec, nanosec = sample_stamp(k, Ts)
    return sec * 1_000_000_000 + nanosec


@dataclass(frozen=True)
class ReplaySettings:
    """What to replay: the bag, where to start in it, whether to loop, which side topics.

    ``start_s``: seconds after the recording's first sample (>= 0). ``topics``: recorded per-sample
    topics to republish besides /amb/sensors (each a topic name with a ``sample`` field, e.g.
    "/amb/reference", "/amb/addon/correction", "/amb/excitation"). Malformed values raise
    ``ReplayError`` naming the field and what it accepts.
    """

    bag: Path
    start_s: float = 0.0
    loop: bool = False
    topics: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.bag, (str, Path)) or not str(self.bag):
            raise ReplayError("bag", f"got {self.bag!r}; accepted: the path of a recorded bag")
        object.__setattr__(self, "bag", Path(self.bag))
        start = self.start_s
        if isinstance(start, bool) or not isinstance(start, (int, float)) or not math.isfinite(start) \
                or start < 0:
            raise ReplayError("start_s", f"got {start!r}; accepted: a finite number >= 0 (seconds)")
        object.__setattr__(self, "start_s", float(start))
        if not isinstance(self.loop, bool):
            raise ReplayError("loop", f"got {self.loop!r}; accepted: true or false")
        topics = self.topics
        if isinstance(topics, str) or not isinstance(topics, (list, tuple)) \
                or not all(isinstance(t, str) for t in topics):
            raise ReplayError("topics", f"got {topics!r}; accepted: a list of topic names")
        for topic in topics:
            if not topic.startswith("/") or len(topic) < 2:
                raise ReplayError("topics", f"got {topic!r}; accepted: absolute topic names "
                                            "such as '/amb/reference'")
            if topic in NOT_REPLAYED:
                raise ReplayError("topics", f"{topic} is never republished ({NOT_REPLAYED[topic]})")
        repeated = sorted({t for t in topics if topics.count(t) > 1})
        if repeated:
            raise ReplayError("topics", f"{', '.join(repeated)} given more than once")
        object.__setattr__(self, "topics", tuple(topics))


@dataclass(frozen=True)
class SideTopic:
    """A recorded per-sample topic: its type, its messages by replayed index i (recorded sample
    start + i), and the message carried in at i = 0 (see the module docstring)."""

    topic: str
    type_name: str
    by_index: dict[int, list[Any]]
    carry_in: list[Any]


@dataclass(frozen=True)
class Recording:
    """The replayed range of a bag's /amb/sensors, as arrays indexed by i (recorded sample
    ``first_sample + i``), with the side topics and what an unfinalized bag lost (``problems``)."""

    settings: ReplaySettings
    sample_time_s: float
    first_sample: int            # recorded index of replayed sample 0
    positions: np.ndarray        # (n, 4) m
    tip: np.ndarray              # (n, 2) m
    encoder_angle: np.ndarray    # (n,) rad
    spin_hz: np.ndarray          # (n,) Hz
    housing_accel: np.ndarray    # (n, 2) m/s^2
    tip_force: np.ndarray        # (n, 2) N
    touchdown: np.ndarray        # (n,) bool
    stamps_ns: np.ndarray        # (n,) recorded header stamps, ns
    side: dict[str, SideTopic] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        """Samples in the replayed range."""
        return len(self.spin_hz)

    @property
    def last_sample(self) -> int:
        """Recorded index of the last replayed sample."""
        return self.first_sample + self.n - 1


def load_recording(settings: ReplaySettings, sample_time_s: float | None = None) -> Recording:
    """Read the replayed range of ``settings.bag``: its /amb/sensors and the selected side topics.

    ``sample_time_s`` is the driver's sample time: ``start_s`` is counted in it, and a recording
    whose sample spacing (from its header stamps) differs by more than ``SAMPLE_TIME_TOLERANCE`` is
    refused; None takes the recording's own spacing. Raises ``ReplayError`` naming the setting
    (``bag``, ``start_s``, ``topics``): an unreadable bag, no sensors, gaps or repeats in the
    replayed range, a start past the end, a side topic not recorded or without a ``sample`` field.
    """
    path = settings.bag
    try:
        status = bag_status(path)
        if status.types.get(SENSOR_TOPIC) not in (None, SENSOR_TYPE):
            raise ReplayError("bag", f"{path}: {SENSOR_TOPIC} has type {status.types[SENSOR_TOPIC]}, "
                                     f"not {SENSOR_TYPE}")
        rec = read_samples(path, SENSOR_TOPIC, _SENSOR_FIELDS)
    except BagError as err:
        raise ReplayError("bag", str(err)) from err
    samples = [int(s) for s in rec["sample"]]
    if not samples:
        raise ReplayError("bag", f"{path}: no {SENSOR_TOPIC} messages to replay")
    stamps = (rec["header.stamp.sec"].astype(np.int64) * 1_000_000_000
              + rec["header.stamp.nanosec"].astype(np.int64))
    Ts = _sample_time(path, samples, stamps, sample_time_s)

    first, last = samples[0], samples[-1]
    start = first + int(round(settings.start_s / Ts))
    if start > last:
        raise ReplayError("start_s", f"got {settings.start_s!r}; accepted: a number in "
                                     f"[0, {(last - first) * Ts:.6g}] (the recording holds samples "
                                     f"{first}-{last} at {Ts:.6g} s)")
    gaps = [(max(a, start), b) for a, b in rec["missing"] if b >= start]
    repeats = [s for s in rec["duplicates"] if s >= start]
    if gaps or repeats:
        what = []
        if gaps:
            what.append(f"misses samples {sample_ranges_text(gaps)}")
        if repeats:
            shown = ", ".join(str(s) for s in repeats[:10]) + (", ..." if len(repeats) > 10 else "")
            what.append(f"repeats samples {shown}")
        after = max([b for _, b in gaps] + repeats)
        hint = f"; a replay must start after sample {after} (start_s > {(after - first) * Ts:.6g})" \
            if after < last else ""
        raise ReplayError("bag", f"{path}: {SENSOR_TOPIC} {' and '.join(what)} in the replayed range "
                                 f"{start}-{last}{hint}")
    i0 = samples.index(start)
    cut = slice(i0, None)
    problems = list(rec["problems"])
    if problems:
        problems.append(f"the readable part ends at sample {last}")
    side = {topic: _side_topic(path, topic, status.types.get(topic), start, last)
            for topic in settings.topics}
    return Recording(
        settings=settings, sample_time_s=Ts, first_sample=start,
        positions=np.asarray(rec["positions"][cut], dtype=float),
        tip=np.asarray(rec["tip"][cut], dtype=float),
        encoder_angle=np.asarray(rec["encoder_angle"][cut], dtype=float),
        spin_hz=np.asarray(rec["spin_hz"][cut], dtype=float),
        housing_accel=np.asarray(rec["housing_accel"][cut], dtype=float),
        tip_force=np.asarray(rec["tip_force"][cut], dtype=float),
        touchdown=np.asarray(rec["touchdown"][cut], dtype=bool),
        stamps_ns=stamps[cut], side=side, problems=problems)


def _sample_time(path: Path, samples: list[int], stamps: np.ndarray, Ts: float | None) -> float:
    """The driver's sample time checked against the recording's stamps, or the recording's own."""
    if len(samples) < 2:
        if Ts is None:
            raise ReplayError("bag", f"{path}: a single {SENSOR_TOPIC} sample has no sample time")
        return Ts
    recorded = (int(stamps[-1]) - int(stamps[0])) / (samples[-1] - samples[0]) * 1e-9
    if Ts is None:
        if recorded <= 0:
            raise ReplayError("bag", f"{path}: the {SENSOR_TOPIC} stamps do not advance")
        return recorded
    if abs(recorded - Ts) > SAMPLE_TIME_TOLERANCE * Ts:
        raise ReplayError("bag", f"{path}: recorded at a sample time of {recorded:.6g} s (from its "
                                 f"header stamps); the driver samples at {Ts:.6g} s (its rig file's)")
    return Ts


def _side_topic(path: Path, topic: str, type_name: str | None, start: int, last: int) -> SideTopic:
    store = amb_typestore()
    if type_name is None:
        known = ", ".join(sorted(t for t in bag_status(path).types if t != SENSOR_TOPIC)) or "none"
        raise ReplayError("topics", f"{topic} is not recorded in {path} (recorded besides "
                                    f"{SENSOR_TOPIC}: {known})")
    names = [name for name, _ in store.fielddefs[type_name][1]]
    if "sample" not in names:
        raise ReplayError("topics", f"{topic} ({type_name}) has no sample field to replay it by")
    try:
        rows = read_topic(path, topic, type_name)
    except BagError as err:
        raise ReplayError("topics", str(err)) from err
    by_index: dict[int, list[Any]] = {}
    before: tuple[int, Any] | None = None
    for _, msg in rows:
        s = int(msg.sample)
        if start <= s <= last:
            by_index.setdefault(s - start, []).append(msg)
        elif s < start and (before is None or s >= before[0]):
            before = (s, msg)
    carry_in = [before[1]] if before is not None and 0 not in by_index else []
    return SideTopic(topic, type_name, by_index, carry_in)


class ReplayBackend:
    """A recording as a driver backend (``amb_driver.backends.DriverBackend``).

    ``read()`` returns replayed sample k (recorded sample ``first_sample + i``, see the module
    docstring); ``write(currents)`` keeps the command (``commands``, the first pass) and advances,
    ``write_safe()`` advances without one. Without ``loop``, ``samples_available`` is the
    recording's length and reading past it raises ``ReplayError``; with it, None (the replay wraps).
    Its side topics are its own (``side_topics`` is the backend); it has no disturbances and no
    fault injection.
    """

    safe_state_text = "no command applied (the recording plays on)"
    side_parameter = "replay.topics"
    disturbances = None
    faults = None
    cutting = None

    def __init__(self, recording: Recording, sample_time_s: float | None = None) -> None:
        self.recording = recording
        self.Ts = float(sample_time_s if sample_time_s is not None else recording.sample_time_s)
        self.k = 0
        self.commands = np.full((recording.n, 4), np.nan)  # A, the command answering each i, first pass
        self._store = amb_typestore()
        bag = recording.settings.bag
        self.side_topics = self
        self.side_types = {topic: side.type_name for topic, side in recording.side.items()}
        self.refusal_reason = (f"a replay cannot change the recorded run (backend replay of {bag}); "
                               "spin, disturbances and faults are the recording's")
        self.description = f"replay of {bag}"
        self.notes = (f"replaying recorded samples {recording.first_sample}-{recording.last_sample} as "
                      f"0-{recording.n - 1}" + (", looping" if self.loop else "")
                      + (f"; with {', '.join(recording.side)}" if recording.side else ""),)
        self.warnings = tuple(f"replay.bag: {problem}" for problem in recording.problems)

    @property
    def loop(self) -> bool:
        return self.recording.settings.loop

    @property
    def samples_available(self) -> int | None:
        """Samples the replay can give (None: it loops without end)."""
        return None if self.loop else self.recording.n

    def index(self, k: int) -> int:
        """The recording's index i (recorded sample ``first_sample + i``) of replayed sample k."""
        n = self.recording.n
        if k < 0 or (k >= n and not self.loop):
            raise ReplayError("loop", f"sample {k} is past the end of the recording ({n} samples "
                                      f"from sample {self.recording.first_sample}); set loop to wrap")
        return k % n

    def recorded_sample(self, k: int) -> int:
        """The recorded sample index that replayed sample k is."""
        return self.recording.first_sample + self.index(k)

    @property
    def spin_hz(self) -> float:
        """The recorded spin speed at the present sample (the last one once the recording ended)."""
        r = self.recording
        k = self.k if self.loop else min(self.k, r.n - 1)
        return float(r.spin_hz[self.index(k)])

    def read(self) -> SensorSample:
        r = self.recording
        i = self.index(self.k)
        return SensorSample(self.k, r.positions[i], r.tip[i], float(r.encoder_angle[i]),
                            float(r.spin_hz[i]), r.housing_accel[i], bool(r.touchdown[i]),
                            (float(r.tip_force[i, 0]), float(r.tip_force[i, 1])))

    def write(self, currents: np.ndarray) -> None:
        if self.k < self.recording.n:
            self.commands[self.k] = np.asarray(currents, dtype=float).reshape(4)
        self.k += 1

    def write_safe(self) -> None:
        """The safe state: no command answers the sample (``commands`` keeps NaN); advance."""
        self.k += 1

    def health(self) -> dict[str, Any]:
        """The recorded index of the present sample (the last one once the recording ended)."""
        k = self.k if self.loop else min(self.k, self.recording.n - 1)
        return {"replay_recorded_sample": self.recorded_sample(k)}

    def side_messages(self, k: int) -> list[tuple[str, bytes]]:
        """``(topic, serialized message)`` of the side topics for replayed sample k, renumbered to
        k, in topic order as selected and recorded order within a topic."""
        i = self.index(k)
        out = []
        for topic, side in self.recording.side.items():
            msgs = side.by_index.get(i, [])
            if i == 0:
                msgs = side.carry_in + msgs
            for msg in msgs:
                out.append((topic, bytes(self._store.serialize_cdr(self._renumbered(msg, k), side.type_name))))
        return out

    def _renumbered(self, msg: Any, k: int) -> Any:
        if not hasattr(msg, "header"):
            return dataclasses.replace(msg, sample=k)
        stamp = msg.header.stamp
        recorded = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
        if recorded == 0:
            return dataclasses.replace(msg, sample=k)
        # Keep the message's offset from its recorded sample's stamp (zero by convention: "the
        # time of the sample it applies to"); a carried-in message takes the stamp of k.
        r = self.recording
        i = int(msg.sample) - r.first_sample
        offset = recorded - int(r.stamps_ns[i]) if 0 <= i < r.n else 0
        new = max(0, _stamp_ns(k, self.Ts) + offset)
        header = dataclasses.replace(msg.header, stamp=type(stamp)(sec=new // 1_000_000_000,
                                                                   nanosec=new % 1_000_000_000))
        return dataclasses.replace(msg, sample=k, header=header)

    # --- what a replay cannot change -------------------------------------------------------------

    def set_spin(self, setpoint_hz: float, ramp_hz_per_s: float) -> None:
        """Refused: the spin is the recording's."""
        raise BackendError("spin", self.refusal_reason)


#: The replay backend's parameters, as the driver declares them (``backend replay``).
REPLAY_PARAMETERS = (
    ParameterSpec("replay.bag", str, "", "backend replay: the bag whose /amb/sensors are replayed (required)",
                  runtime=False),
    ParameterSpec("replay.start_s", float, 0.0, "backend replay: start this far into the recording, s",
                  lo=0.0, hi=1e9, runtime=False),
    ParameterSpec("replay.loop", bool, False, "backend replay: wrap to the start at the end of the recording "
                  "(else the driver stops there)", runtime=False),
    ParameterSpec("replay.topics", list, [], "backend replay: recorded per-sample topics republished "
                  "besides /amb/sensors, each sample's just before its sensors", runtime=False),
)


def open_replay(context: BackendContext, values: Mapping[str, Any]) -> ReplayBackend:
    """The replay of ``values['replay.bag']`` at the rig's sample time; ``BackendError`` naming the
    parameter that is wrong: no bag, one that is missing, unreadable, has gaps in the replayed
    range or a start past its end (``replay.*``), or more ``max_samples`` than a recording without
    ``replay.loop`` holds."""
    if not values["replay.bag"]:
        raise BackendError("replay.bag", "required with backend replay; accepted: the path of a recorded "
                                         "bag (a directory or an .mcap file)")
    try:
        settings = ReplaySettings(Path(values["replay.bag"]), values["replay.start_s"], values["replay.loop"],
                                  tuple(values["replay.topics"]))
        recording = load_recording(settings, context.rig.Ts)
    except ReplayError as err:
        raise BackendError(f"replay.{err.field}", err.reason) from err
    n = recording.n
    if not settings.loop and context.max_samples > n:
        raise BackendError("max_samples", f"got {context.max_samples}; accepted with backend replay and "
                                          f"without replay.loop: an integer in [0, {n}] (the samples "
                                          "recorded from replay.start_s)")
    return ReplayBackend(recording, context.rig.Ts)


#: The registry's entry (``amb_driver.backends``, ``setup.py``).
REPLAY = BackendType("replay", "replay of a recorded bag's /amb/sensors (replay.*)", REPLAY_PARAMETERS,
                     open_replay)
