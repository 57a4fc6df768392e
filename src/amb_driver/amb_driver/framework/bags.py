"""Rosbag2 bags of the rig's topics: recording raw CDR messages and reading them back.

A bag is a rosbag2 directory with MCAP storage and version 9 metadata, written with rosbags, as
``ros2 bag record`` would lay it out. Every connection carries its message definition, so the MCAP
file embeds the schemas and a reader without this workspace can decode it. The recorder takes the
raw CDR bytes of an rclpy raw subscription and never deserializes them; this module does not import
rclpy.

A bag whose writer was killed before ``close`` has no ``metadata.yaml`` and its MCAP file has no
summary or footer. rosbags' MCAP reader needs the footer, so such a file is salvaged: its complete
top-level records are found, rosbags' own MCAP scanner reads them, and whatever follows the last
complete record (the chunk being written when the process died) is reported as lost.
"""

from __future__ import annotations

import functools
import json
import struct
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np
import yaml
from ament_index_python.packages import get_package_share_directory
from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.storage_mcap import McapReader, McapWriter
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.store import Typestore

from amb_driver.errors import BagError

#: The rosbag2 metadata version written (Jazzy's).
BAG_VERSION = 9
#: The custom data of a bag, written when it opens (``metadata.yaml`` only comes on close).
CUSTOM_DATA_FILE = "custom_data.json"
#: The custom-data key of a recorded run's description (scenario, run, sample time, metrics, ...).
RUN_KEY = "amb.run"

#: rmw's infinite duration as rosbag2 writes it into version 9 metadata.
_INFINITE = QosTime(sec=9_223_372_036, nsec=854_775_807)

#: The QoS the rig's per-sample publishers offer (amb_driver.framework.qos.SAMPLE_QOS, which is an rclpy
#: profile; this module has no rclpy): reliable, transient-local, keep-last 10000. Stored per connection so replay can offer the same profile.
SAMPLE_QOS = Qos(
    history=QosHistory.KEEP_LAST,
    depth=10_000,
    reliability=QosReliability.RELIABLE,
    durability=QosDurability.TRANSIENT_LOCAL,
    deadline=_INFINITE,
    lifespan=_INFINITE,
    liveliness=QosLiveliness.AUTOMATIC,
    liveliness_lease_duration=_INFINITE,
    avoid_ros_namespace_conventions=False,
)

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER = 0x01
_OP_FOOTER = 0x02
_OP_DATA_END = 0x0F


@functools.cache
def amb_typestore() -> Typestore:
    """The ROS 2 Jazzy typestore with every installed amb_msgs message registered.

    Built from the .msg files of the installed amb_msgs package, so bags decode without rclpy.
    Cached: callers share one store and must not register further types into it.
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    msg_dir = Path(get_package_share_directory("amb_msgs")) / "msg"
    types: dict[str, Any] = {}
    for msg_file in sorted(msg_dir.glob("*.msg")):
        types.update(get_types_from_msg(msg_file.read_text(), f"amb_msgs/msg/{msg_file.stem}"))
    if not types:
        raise BagError(f"no amb_msgs message definitions found in {msg_dir}")
    store.register(types)
    return store


class BagRecorder:
    """Writes raw CDR messages of fixed topics into a new rosbag2 bag (MCAP, version 9).

    The bag is opened on construction. ``close`` (or leaving the ``with`` block, also on an
    exception) writes the MCAP summary and ``metadata.yaml``. ``flush`` puts everything written so
    far on disk as complete MCAP chunks, which bounds what a SIGKILL can lose.
    """

    def __init__(
        self,
        path: Path | str,
        topics: Mapping[str, str],
        *,
        qos: Qos | Mapping[str, Qos] | None = SAMPLE_QOS,
        typestore: Typestore | None = None,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        """Create the bag at ``path`` with one connection per ``topic -> type name`` entry.

        ``qos`` is the offered QoS profile stored with every connection, or one per topic
        (``None``: none stored).
        ``custom_data`` goes into ``metadata.yaml`` (rosbag2's ``custom_data`` map) on close, and
        at once into ``custom_data.json`` beside the MCAP file (``CUSTOM_DATA_FILE``), so that a bag
        killed before it was closed still says what it was (rosbag2 ignores the extra file).
        """
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"bag path {self.path} exists already; refusing to overwrite it")
        if not topics:
            raise BagError(f"bag {self.path}: no topics to record")
        self._store = typestore if typestore is not None else amb_typestore()
        for topic, type_name in topics.items():
            self._check_type(topic, type_name)
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self._custom: dict[str, str] = {}
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, value)
            self._custom[key] = value
        self._connections: dict[str, Connection] = {}
        self._counts: dict[str, int] = {}
        self._open = True
        try:
            self._writer.open()
            self._write_custom_data()
            for topic, type_name in topics.items():
                self.add_topic(topic, type_name, qos.get(topic) if isinstance(qos, Mapping) else qos)
        except (WriterError, BagError):
            self._open = False
            self._writer.abort()
            raise

    def _check_type(self, topic: str, type_name: str) -> None:
        if type_name not in self._store.fielddefs:
            raise BagError(f"topic {topic}: message type {type_name!r} is not in the typestore")

    def add_topic(self, topic: str, type_name: str, qos: Qos | None = SAMPLE_QOS) -> None:
        """Add a connection for ``topic`` (a recorder that discovers topics while recording);
        ``qos`` is the profile its publishers offer, stored for replay (``None``: none stored)."""
        if not self._open:
            raise BagError(f"bag {self.path} is closed; cannot add {topic}")
        if topic in self._connections:
            raise BagError(f"bag {self.path}: topic {topic} is recorded already")
        self._check_type(topic, type_name)
        try:
            self._connections[topic] = self._writer.add_connection(
                topic, type_name, typestore=self._store,
                offered_qos_profiles=[qos] if qos is not None else [])
        except WriterError as err:
            raise BagError(f"bag {self.path}: {err}") from err
        self._counts[topic] = 0

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return dict(self._counts)

    @property
    def storage_file(self) -> Path:
        """The bag's MCAP file."""
        return self.path / f"{self.path.name}.mcap"

    def write(self, topic: str, timestamp_ns: int, raw_cdr: bytes | memoryview) -> None:
        """Append one serialized message of ``topic`` received at ``timestamp_ns``."""
        if not self._open:
            raise BagError(f"bag {self.path} is closed; cannot write to {topic}")
        connection = self._connections.get(topic)
        if connection is None:
            raise BagError(f"topic {topic} is not recorded in bag {self.path} "
                           f"(recorded: {', '.join(self._connections)})")
        self._writer.write(connection, int(timestamp_ns), raw_cdr)
        self._counts[topic] += 1

    def set_custom_data(self, key: str, value: str) -> None:
        """Set (or replace) a ``custom_data`` entry of ``metadata.yaml``, written on close."""
        if not self._open:
            raise BagError(f"bag {self.path} is closed; cannot set custom data {key!r}")
        self._writer.set_custom_data(key, value)
        self._custom[key] = value
        self._write_custom_data()

    def _write_custom_data(self) -> None:
        if self._custom:
            tmp = self.path / f".{CUSTOM_DATA_FILE}.tmp"
            tmp.write_text(json.dumps(self._custom, indent=1))
            tmp.replace(self.path / CUSTOM_DATA_FILE)  # atomic: a kill leaves the old or the new one

    def flush(self) -> None:
        """Write the pending chunk to the MCAP file and flush it to the OS.

        Without it, rosbags keeps up to 1 MiB of messages in memory per chunk; a killed process
        loses them. Costs one chunk record and one message index per call.
        """
        if not self._open:
            return
        storage = self._writer.storage
        assert isinstance(storage, McapWriter)
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()

    def close(self) -> None:
        """Finalize the bag: MCAP summary and footer, then ``metadata.yaml``. Idempotent."""
        if self._open:
            self._open = False
            self._writer.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


@dataclass(frozen=True)
class BagStatus:
    """What a bag holds and, for an unfinalized one, what is missing from it."""

    path: Path
    storage_file: Path
    finalized: bool
    message_counts: dict[str, int]
    types: dict[str, str]
    lost_bytes: int = 0
    problems: list[str] = field(default_factory=list)


class _SalvagedMcapReader(McapReader):
    """rosbags' MCAP reader for a file without summary or footer (writer killed before close).

    The data section ends at the last complete top-level record; rosbags' scanner reads up to it.
    """

    lost_bytes: int = 0

    def _open(self) -> None:
        assert self.bio
        if self.bio.read(8) != _MCAP_MAGIC:
            raise ReaderError(f"{self.path} is not an MCAP file (bad magic)")
        self.data_start = 8
        end = 8
        size = self.bio.seek(0, 2)
        self.bio.seek(8)
        while True:
            head = self.bio.read(9)
            if len(head) < 9:
                break
            op_, length = struct.unpack("<BQ", head)
            if op_ in (_OP_FOOTER, _OP_DATA_END) or end + 9 + length > size:
                break
            if end == 8 and op_ != _OP_HEADER:
                raise ReaderError(f"{self.path}: first record is not an MCAP header")
            end += 9 + length
            self.bio.seek(end)
        self.data_end = end
        self.lost_bytes = size - end
        self.meta_scan()
        assert self.statistics
        counts = self.statistics.channel_message_counts
        self.connections = [x._replace(msgcount=counts.get(x.id, 0)) for x in self.connections]

    def ordered_messages(self, connections: Sequence[Connection]) -> list[tuple[Connection, int, bytes]]:
        """Every message of ``connections`` in the readable part, stably ordered by timestamp."""
        return sorted(self.messages_scan(connections), key=lambda m: m[1])


@dataclass
class _OpenBag:
    connections: list[Connection]
    status: BagStatus
    messages: Any  # (connections) -> iterable of (connection, timestamp, raw)


def _storage_file(path: Path) -> Path:
    if path.is_file():
        return path
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"bag {path}: no .mcap file found (is it a bag directory?)")
    if len(files) > 1:
        raise BagError(f"bag {path}: several .mcap files without metadata.yaml: "
                       f"{', '.join(f.name for f in files)}")
    return files[0]


def _status(path: Path, storage: Path, connections: list[Connection], finalized: bool,
            lost_bytes: int, problems: list[str]) -> BagStatus:
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    for conn in connections:
        counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
        types[conn.topic] = conn.msgtype
    return BagStatus(path, storage, finalized, counts, types, lost_bytes, problems)


@contextmanager
def _open_bag(path: Path | str) -> Iterator[_OpenBag]:
    """Open a finalized bag with rosbags, or salvage the MCAP file of an unfinalized one."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    if path.is_dir() and (path / "metadata.yaml").exists():
        try:
            reader = Reader(path)
            reader.open()
        except (ReaderError, OSError) as err:
            raise BagError(f"bag {path}: {err}") from err
        try:
            storage = next(iter(sorted(path.glob("*.mcap*"))), path)
            status = _status(path, storage, reader.connections, True, 0, [])
            yield _OpenBag(reader.connections, status, reader.messages)
        finally:
            reader.close()
        return

    storage = _storage_file(path)
    problems = [] if path.is_file() else [f"{path / 'metadata.yaml'} is missing (bag not closed)"]
    mcap = McapReader(storage)
    try:
        mcap.open()
    except ReaderError as err:
        salvaged = _SalvagedMcapReader(storage)
        try:
            salvaged.open()
        except ReaderError as err2:
            raise BagError(f"bag {path}: {storage.name} is unreadable: {err2}") from err2
        problems.append(f"{storage.name} is not finalized ({err}); read up to its last complete "
                        f"record, {salvaged.lost_bytes} bytes after it are lost")
        try:
            status = _status(path, storage, salvaged.connections, False, salvaged.lost_bytes,
                             problems)
            yield _OpenBag(salvaged.connections, status, salvaged.ordered_messages)
        finally:
            salvaged.close()
        return
    try:
        status = _status(path, storage, mcap.connections, not problems, 0, problems)
        yield _OpenBag(mcap.connections, status, mcap.messages)
    finally:
        mcap.close()


def bag_custom_data(path: Path | str) -> dict[str, str]:
    """The ``custom_data`` map of a bag: its ``metadata.yaml``'s, or for a bag that was not closed
    the ``custom_data.json`` its writer left (empty if neither is there)."""
    meta = Path(path) / "metadata.yaml"
    if not meta.is_file():
        side = Path(path) / CUSTOM_DATA_FILE
        try:
            data = json.loads(side.read_text()) if side.is_file() else {}
        except (OSError, json.JSONDecodeError) as err:
            raise BagError(f"bag {path}: {CUSTOM_DATA_FILE} is unreadable ({err})") from err
        return {str(k): str(v) for k, v in data.items()}
    try:
        info = yaml.safe_load(meta.read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise BagError(f"bag {path}: metadata.yaml is unreadable ({err})") from err
    data = info.get("rosbag2_bagfile_information", {}).get("custom_data") or {}
    return {str(k): str(v) for k, v in data.items()}


def bag_status(path: Path | str) -> BagStatus:
    """Topics, types and message counts of a bag, and what is missing if it was not closed."""
    with _open_bag(path) as bag:
        return bag.status


def _read(path: Path | str, topic: str, type_name: str | None,
          ) -> tuple[list[tuple[int, Any]], BagStatus]:
    store = amb_typestore()
    with _open_bag(path) as bag:
        conns = [c for c in bag.connections if c.topic == topic]
        if not conns:
            known = ", ".join(sorted({c.topic for c in bag.connections})) or "none"
            hint = "" if bag.status.finalized else f"; {'; '.join(bag.status.problems)}"
            raise BagError(f"topic {topic} is not in bag {path} (topics: {known}){hint}")
        for conn in conns:
            if type_name is not None and conn.msgtype != type_name:
                raise BagError(f"topic {topic} in bag {path} has type {conn.msgtype}, "
                               f"not {type_name}")
        rows = [(ts, store.deserialize_cdr(raw, conn.msgtype))
                for conn, ts, raw in bag.messages(conns)]
        return rows, bag.status


def read_topic(path: Path | str, topic: str, type_name: str | None = None,
               ) -> list[tuple[int, Any]]:
    """Every message of ``topic`` as ``(timestamp_ns, msg)``, deserialized with the amb typestore.

    ``path`` is a bag directory (finalized or not) or an .mcap file. ``type_name``, if given, must
    match the recorded type. Messages come in bag (timestamp) order; what an unfinalized bag lacks
    is in ``bag_status(path).problems``.
    """
    return _read(path, topic, type_name)[0]


def _field(msg: Any, name: str) -> Any:
    for part in name.split("."):
        msg = getattr(msg, part)
    return msg


def sample_ranges_text(ranges: Sequence[tuple[int, int]], limit: int | None = None) -> str:
    """Inclusive sample ranges (``read_samples``' ``missing``) as text: ``40-44, 70``; past
    ``limit`` ranges, how many more there are."""
    shown = ranges if limit is None else ranges[:limit]
    text = [str(a) if a == b else f"{a}-{b}" for a, b in shown]
    if len(ranges) > len(shown):
        text.append(f"and {len(ranges) - len(shown)} more ranges")
    return ", ".join(text)


def read_samples(path: Path | str, topic: str, fields: Sequence[str] = ("positions",), *,
                 expected: tuple[int, int] | None = None) -> dict[str, Any]:
    """The ``fields`` of ``topic``'s messages as numpy arrays ordered by their ``sample`` index.

    Returns the arrays under the field names (dotted names reach into sub-messages) plus
    ``sample`` and ``timestamp_ns``; ``missing``: gaps in the sample indices as inclusive
    ``(first, last)`` ranges (also before and after the recorded ones if ``expected`` gives the
    inclusive range that was published); ``duplicates``: sample indices recorded more than once
    (the arrays keep the first copy); ``problems``: what is missing from an unfinalized bag.
    """
    rows, status = _read(path, topic, None)
    samples = np.array([int(m.sample) for _, m in rows], dtype=np.uint64)
    order = np.argsort(samples, kind="stable")
    sorted_samples = samples[order]
    unique, first_index, counts = np.unique(sorted_samples, return_index=True, return_counts=True)
    keep = order[first_index]
    out: dict[str, Any] = {
        "sample": unique,
        "timestamp_ns": np.array([rows[i][0] for i in keep], dtype=np.int64),
    }
    for name in fields:
        out[name] = np.array([_field(rows[i][1], name) for i in keep])
    missing: list[tuple[int, int]] = []
    indices = [int(s) for s in unique]
    if expected is not None and (not indices or indices[0] > expected[0]):
        missing.append((expected[0], (indices[0] - 1) if indices else expected[1]))
    for prev, nxt in zip(indices, indices[1:]):
        if nxt > prev + 1:
            missing.append((prev + 1, nxt - 1))
    if expected is not None and indices and indices[-1] < expected[1]:
        missing.append((indices[-1] + 1, expected[1]))
    out["missing"] = missing
    out["duplicates"] = [int(s) for s in unique[counts > 1]]
    out["problems"] = list(status.problems)
    return out
