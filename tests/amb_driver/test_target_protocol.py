"""The real-time I/O target's wire (issue #28): the datagrams of docs/target_protocol.md, the host's
end classifying each class of wire fault, and the reference target keeping its contract.

The host end is driven here by hand-made datagrams from a socket standing where the target stands,
so every class is produced exactly once and its count is exact. The reference target is driven by
a socket standing where the host stands, at a slow pace (the contract is about samples, not
seconds)."""

from __future__ import annotations

import dataclasses
import math
import socket
import struct
import time
import zlib

import numpy as np
import pytest

from amb_driver.errors import BackendError, SettingError
from amb_driver.reference_target import ReferenceTarget, TargetSettings, WireFaults
from amb_driver.target_backend import TARGET, WIRE_FAULTS, LinkSettings, TargetLink
from amb_driver.backends import BackendContext
from amb_driver.rig import load_rig
from amb_driver.target_protocol import (COMMAND_SIZE, COMMAND_SPIN, SAMPLE_SIZE, CommandDatagram, DatagramError,
                                        SampleDatagram, decode_command, decode_sample, encode_command,
                                        encode_sample)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sample(k: int, session: int = 7, delay_ns: int = 0, **fields) -> SampleDatagram:
    return SampleDatagram(session=session, sample=k, target_time_ns=time.monotonic_ns() - delay_ns,
                          probes=(1e-6 * k, -2e-6, 3e-6, 4e-6), tip=(5e-6, 6e-6), encoder_angle=0.5,
                          encoder_count=81, spin_hz=100.0, housing_accel=(0.1, -0.2), load_cell=(1.5, -2.5),
                          **fields)


# -- the datagrams ---------------------------------------------------------------------------

def test_datagrams_round_trip_exactly_at_their_stated_sizes():
    d = sample(123456789012, status=3, commands_applied=5, commands_late=6, commands_invalid=7, bias_only_samples=8,
               period_ns=100_000)
    raw = encode_sample(d)
    assert len(raw) == SAMPLE_SIZE == 160
    assert decode_sample(raw) == d
    c = CommandDatagram(session=7, sample=42, sequence=9, currents=(0.1, -0.2, 0.3, -0.4), spin_setpoint_hz=200.0,
                        spin_ramp_hz_per_s=math.inf, flags=COMMAND_SPIN)
    raw = encode_command(c)
    assert len(raw) == COMMAND_SIZE == 76
    assert decode_command(raw) == c


def test_every_refused_datagram_names_its_class():
    raw = encode_sample(sample(5))
    for cut in (0, 1, 24, SAMPLE_SIZE - 1):
        with pytest.raises(DatagramError, match=r"^truncated: a sample datagram has 160 bytes, got") as err:
            decode_sample(raw[:cut])
        assert err.value.kind == "truncated"
    with pytest.raises(DatagramError, match=r"^corrupted: a sample datagram has 160 bytes, got 161"):
        decode_sample(raw + b"\0")
    # every single-bit flip is caught by the CRC-32
    for byte in range(0, SAMPLE_SIZE, 7):
        for bit in (0, 5):
            bad = bytearray(raw)
            bad[byte] ^= 1 << bit
            with pytest.raises(DatagramError) as err:
                decode_sample(bytes(bad))
            assert err.value.kind == "corrupted"
    body = bytearray(raw[:-4])
    body[4:6] = struct.pack("<H", 2)
    with pytest.raises(DatagramError, match=r"^version: protocol version 2; this side speaks 1"):
        decode_sample(bytes(body) + struct.pack("<I", zlib.crc32(bytes(body))))
    with pytest.raises(DatagramError, match=r"^truncated: a command datagram has 76 bytes, got 60"):
        decode_command(raw[:60])
    with pytest.raises(DatagramError, match=r"corrupted: a command with non-finite values"):
        decode_command(encode_command(CommandDatagram(session=1, sample=1, sequence=1,
                                                      currents=(math.nan, 0.0, 0.0, 0.0))))


# -- the host's end --------------------------------------------------------------------------

@pytest.fixture
def wire():
    """A host end (TargetLink) and a socket where the target stands, on free loopback ports."""
    target = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target.bind(("127.0.0.1", 0))
    settings = LinkSettings(port=target.getsockname()[1], local_port=free_port(), timeout_s=5.0, late_after_s=20e-3)
    link = TargetLink(settings)
    yield link, target
    link.close()
    target.close()


def send(target: socket.socket, link: TargetLink, raw: bytes) -> None:
    target.sendto(raw, (link.settings.local_address, link.settings.local_port))


def test_the_host_end_counts_each_class_of_wire_fault_once_and_takes_every_new_sample(wire):
    """Samples 0-9 of session 7 with one fault of each class among them, then a restart: the host
    takes each new sample once, in order, its own index running on across the restart and the lost
    sample; every class is counted exactly once and reported as an event."""
    link, target = wire
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    def spoil(raw: bytes, what: str) -> bytes:
        return {"truncate": lambda: raw[:100], "corrupt": lambda: raw[:-1] + bytes([raw[-1] ^ 0x55])}[what]()

    def version3() -> bytes:
        body = bytearray(encode_sample(sample(99))[:-4])
        body[4:6] = struct.pack("<H", 3)
        return bytes(body) + struct.pack("<I", zlib.crc32(bytes(body)))

    # (datagram, made when sent, so its stamp is its send time; the host index it gives, None: refused)
    script = [
        (lambda: encode_sample(sample(0)), 0), (lambda: encode_sample(sample(1)), 1),
        (lambda: encode_sample(sample(1)), None),                            # duplicated
        (lambda: encode_sample(sample(3)), 3),                               # 2 lost ...
        (lambda: encode_sample(sample(2)), None),                            # ... no: reordered
        (lambda: encode_sample(sample(5)), 5),                               # 4 lost
        (lambda: spoil(encode_sample(sample(6)), "truncate"), None),
        (lambda: spoil(encode_sample(sample(6)), "corrupt"), None),
        (version3, None),
        ("stranger", None),                                                  # foreign
        (lambda: encode_sample(sample(6, delay_ns=50_000_000)), 6),          # late (50 ms), still taken
        (lambda: encode_sample(sample(0, session=8)), 7),                    # restart: host index runs on
        (lambda: encode_sample(sample(1, session=8)), 8),
    ]
    taken = []
    for make, host_k in script:
        if make == "stranger":
            stranger.sendto(encode_sample(sample(6)), (link.settings.local_address, link.settings.local_port))
        else:
            send(target, link, make())
        # on the loopback the datagram is waiting when sendto returns: a short wait decides
        d = link.next_sample(0.5 if host_k is not None else 0.01)
        if host_k is None:
            assert d is None
        else:
            assert d is not None and link.k == host_k
            taken.append((d.session, d.sample))
    stranger.close()
    assert taken == [(7, 0), (7, 1), (7, 3), (7, 5), (7, 6), (8, 0), (8, 1)]
    counts = link.counters.counts
    assert counts == {"lost": 1, "duplicated": 1, "reordered": 1, "late": 1, "truncated": 1, "corrupted": 1,
                      "version": 1, "foreign": 1, "restart": 1, "silent": 0}
    kinds = [kind for kind, _ in link.take_events()]
    assert sorted(set(kinds)) == sorted(k for k in WIRE_FAULTS if k != "silent")
    assert link.take_events() == []


def test_a_silent_target_is_reported_once_per_silence(wire):
    link, target = wire
    link.settings = dataclasses.replace(link.settings, timeout_s=0.2)
    send(target, link, encode_sample(sample(0)))
    assert link.next_sample(0.5) is not None
    assert link.next_sample(0.5) is None  # 0.5 s with nothing: beyond the 0.2 s timeout
    assert link.next_sample(0.1) is None
    assert [k for k, _ in link.take_events()] == ["silent"]
    send(target, link, encode_sample(sample(1)))
    assert link.next_sample(0.5) is not None and link.counters.counts["silent"] == 1
    assert link.next_sample(0.5) is None
    assert link.counters.counts["silent"] == 2


def test_the_host_answers_the_newest_sample_with_its_session_and_spin(wire):
    link, target = wire
    send(target, link, encode_sample(sample(41, session=9)))
    assert link.next_sample(0.5) is not None
    link.send(np.array([0.1, 0.2, 0.3, 0.4]), (150.0, 500.0))
    target.settimeout(1.0)
    c = decode_command(target.recv(2048))
    assert (c.session, c.sample, c.currents, c.spin_setpoint_hz, c.spin_ramp_hz_per_s, c.flags) == (
        9, 41, (0.1, 0.2, 0.3, 0.4), 150.0, 500.0, COMMAND_SPIN)


def test_a_polling_host_with_a_window_sleeps_until_the_next_sample_is_nearly_due(wire):
    """With ``poll`` and ``poll_window_s`` the host sleeps until the window before the next sample is
    due (the last one's arrival plus the target's period) and polls only from there; a sample that
    comes before the window still ends the sleep at once. Period 200 ms, window 20 ms: of a wait of
    about 200 ms at least 120 are asleep (polling throughout, none are; the margin covers a machine
    that delays the sleep's end or the sender), and an early sample is taken within 100 ms of its
    send (the window would come 130 ms after it)."""
    import threading

    link, target = wire
    link.poll, link.poll_window_s = True, 0.02
    period = 200_000_000
    send(target, link, encode_sample(sample(0, period_ns=period)))
    assert link.next_sample(0.5) is not None
    timer = threading.Timer(0.2, send, (target, link, encode_sample(sample(1, period_ns=period))))
    timer.start()
    cpu, wall = time.thread_time(), time.monotonic()
    assert link.next_sample(2.0) is not None and link.k == 1
    cpu, wall = time.thread_time() - cpu, time.monotonic() - wall
    timer.join()
    assert wall - cpu > 0.12, (wall, cpu)
    sent: list[float] = []

    def send_early() -> None:
        sent.append(time.monotonic())
        send(target, link, encode_sample(sample(2, period_ns=period)))

    early = threading.Timer(0.05, send_early)
    early.start()
    assert link.next_sample(2.0) is not None and link.k == 2
    taken = time.monotonic()
    early.join()
    assert taken - sent[0] < 0.1, taken - sent[0]


def test_target_parameters_are_checked_naming_the_parameter():
    context = BackendContext(load_rig())
    for values, pattern in (({"target.address": "localhost"}, r"target\.address: 'localhost' is not an IPv4"),
                            ({"target.port": 0}, r"target\.port"),
                            ({"target.timeout_s": 0.0}, r"target\.timeout_s"),
                            ({"target.late_after_s": -1.0}, r"target\.late_after_s")):
        with pytest.raises(BackendError, match=pattern):
            TARGET.open(context, values)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        with pytest.raises(BackendError, match=r"target\.local_port: cannot bind 127\.0\.0\.1:\d+"):
            TARGET.open(context, {"target.local_port": taken.getsockname()[1]})
    backend = TARGET.open(context, {"target.local_port": free_port()})
    try:
        assert backend.paced and backend.disturbances is None and backend.faults is None
        with pytest.raises(BackendError, match=r"spin\.setpoint_hz: 900\.0 is outside the accepted range \[0, 833\]"):
            backend.set_spin(900.0, 100.0)
    finally:
        backend.close()


# -- the reference target's contract -----------------------------------------------------------

class Host:
    """A socket where the host stands, in front of a reference target stepped by the test: on the
    loopback a datagram is in the receiver's buffer when ``sendto`` returns, so each step's outcome
    is exact, whatever the machine's load."""

    def __init__(self, **settings) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        port = free_port()
        self.target = ReferenceTarget(TargetSettings(port=port, host_port=self.sock.getsockname()[1], **settings))
        self.address = ("127.0.0.1", port)

    def receive(self, timeout_s: float = 5.0) -> SampleDatagram:
        self.sock.settimeout(timeout_s)
        return decode_sample(self.sock.recv(2048))

    def answer(self, d: SampleDatagram, currents=(0.0, 0.0, 0.0, 0.0), **fields) -> None:
        c = CommandDatagram(session=d.session, sample=d.sample, sequence=d.sample, currents=tuple(currents))
        self.sock.sendto(encode_command(dataclasses.replace(c, **fields)), self.address)

    def close(self) -> None:
        self.target.close()
        self.sock.close()


def test_without_valid_commands_the_target_holds_then_applies_bias_only_after_the_stated_samples():
    """The contract: answered samples are applied; after 3 samples in a row without a valid command
    (none, then late ones, then ones for another boot, then ones from another address) the status
    says bias only, and the first valid command ends it. The counters the target sends say what it
    received."""
    host = Host(bias_after_samples=3)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    status, previous = [], None
    try:
        for _ in range(60):
            host.target.send_sample()
            d = host.receive()
            status.append(d.bias_only)
            if d.sample < 10 or d.sample >= 40:
                host.answer(d, (0.01, 0.0, 0.0, 0.0))
            elif d.sample < 20:
                host.answer(previous)                       # late: answers the sample before
            elif d.sample < 30:
                host.answer(d, session=d.session ^ 1)       # for another boot: late too
            else:
                stranger.sendto(encode_command(CommandDatagram(session=d.session, sample=d.sample, sequence=0,
                                                               currents=(0.0,) * 4)), host.address)
            host.target.await_answer(time.monotonic() + 0.01)
            host.target.step()
            previous = d
    finally:
        stranger.close()
        host.close()
    # Sample k's status says what acts over [t_{k-1}, t_k]: the command answering k - 1, or the fallback.
    assert not any(status[:11]) and not any(status[41:])
    assert status[11:13] == [False, False] and all(status[13:41])   # held 2 samples, bias only from the 3rd
    assert (d.commands_applied, d.commands_late, d.commands_invalid) == (10 + 19, 20, 10)
    assert d.bias_only_samples == 28


def run_target_and_link(faults: WireFaults, samples: int, late_after_s: float = 10.0,
                        silence_s: float = 0.0) -> tuple[TargetLink, list[int]]:
    """The reference target with ``faults`` stepped ``samples`` times in front of a host end that
    answers each sample it takes; the link and the host indices it took. ``late_after_s`` is long
    unless lateness is what is tested: the steps' own pace is the test's, not a wire's. The host
    waits ``silence_s`` for one more sample at the end."""
    port = free_port()
    link = TargetLink(LinkSettings(port=port, local_port=free_port(), timeout_s=0.5, late_after_s=late_after_s))
    target = ReferenceTarget(TargetSettings(port=port, host_port=link.settings.local_port, faults=faults))
    taken = []
    try:
        for _ in range(samples):
            target.send_sample()
            if faults.hits(faults.delay_every, target.k):
                target.await_answer(time.monotonic() + faults.delay_s + 0.01)  # it goes out when due
            # on the loopback what was sent is waiting when sendto returns: a short wait decides
            if link.next_sample(0.005) is not None:
                taken.append(link.k)
                link.send((0.0,) * 4, None)
            target.await_answer(time.monotonic() + 0.001)
            target.step()
        assert link.next_sample(silence_s) is None
        assert target.commands_applied == len(taken)
    finally:
        target.close()
        link.close()
    return link, taken


@pytest.mark.parametrize("fault, also_lost", [("lose", True), ("duplicate", False), ("reorder", False),
                                              ("truncate", True), ("corrupt", True)])
def test_each_wire_fault_of_the_reference_target_reaches_the_host_as_its_class(fault, also_lost):
    """Every 10th of 100 samples from sample 5 on spoilt one way: the host end counts each as its
    class, takes every other sample once and in order, and counts as lost the samples that never
    came intact (refused ones too; a reordered one came, later)."""
    link, taken = run_target_and_link(WireFaults(**{f"{fault}_every": 10}, first_sample=5), 100)
    spoilt = [k for k in range(100) if (k - 5) % 10 == 9 and k >= 5]
    assert len(spoilt) == 9
    name = {"lose": "lost", "duplicate": "duplicated", "reorder": "reordered", "truncate": "truncated",
            "corrupt": "corrupted"}[fault]
    counts = link.counters.counts
    assert counts[name] == 9, counts
    assert counts["lost"] == (9 if also_lost else 0), counts
    others = {k: n for k, n in counts.items() if k not in (name, "lost")}
    assert not any(others.values()), counts
    assert taken == (list(range(100)) if fault == "duplicate" else sorted(set(range(100)) - set(spoilt))), taken


def test_a_delayed_sample_is_late_at_the_host_and_still_taken():
    """Samples 29, 59 and 89 held back 0.3 s (before their successors, as a slow switch would): the
    host end takes them and counts each late against its threshold of 0.1 s. More lates can only
    come from a stall of the test itself of 0.1 s; none can be missed."""
    faults = WireFaults(delay_every=30, delay_s=0.3)
    link, taken = run_target_and_link(faults, 100, late_after_s=0.1)
    assert taken == list(range(100))
    late = [detail for kind, detail in link.take_events() if kind == "late"]
    for k in (29, 59, 89):
        assert any(d.startswith(f"sample {k} of the target came") for d in late), late
    assert link.counters.counts["late"] == len(late) >= 3


def test_a_restarting_then_silent_target_reaches_the_host_as_both():
    """A reboot at sample 60 (the index starts again) and silence after 80: one restart, one
    silence; the host's own index runs on across the reboot."""
    link, taken = run_target_and_link(WireFaults(restart_at=60, silent_after=80), 90, silence_s=0.6)
    counts = link.counters.counts
    assert taken == list(range(81))
    assert counts == {**dict.fromkeys(WIRE_FAULTS, 0), "restart": 1, "silent": 1}, counts


def test_target_settings_are_checked_naming_the_field():
    with pytest.raises(SettingError, match=r"target\.rate_factor: 0\.0 is outside the accepted range"):
        TargetSettings(rate_factor=0.0)
    with pytest.raises(SettingError, match=r"target\.bias_after_samples: 0 is outside the accepted range \[1, 10000\]"):
        TargetSettings(bias_after_samples=0)
    with pytest.raises(SettingError, match=r"wire_faults\.lose_every: expected an integer >= 0, got -1"):
        WireFaults(lose_every=-1)


def doc_rows(heading: str) -> list[tuple[int, int, str, str]]:
    """(offset, bytes, field, type) of the table under ``heading`` in docs/target_protocol.md."""
    from pathlib import Path
    text = (Path(__file__).resolve().parents[2] / "docs" / "target_protocol.md").read_text()
    table = text.split(heading, 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and cells[0].isdigit():
            rows.append((int(cells[0]), int(cells[1]), cells[2].strip("`"), cells[3]))
    return rows


FORMATS = {"4s": "4s", "u16": "H", "u32": "I", "u64": "Q", "i64": "q", "f64": "d", "4 x f64": "4d", "2 x f64": "2d"}


@pytest.mark.parametrize("heading, raw", [
    ("## Sample (target to host)",
     encode_sample(sample(77, status=2, commands_applied=11, commands_late=12, commands_invalid=13,
                          bias_only_samples=14, period_ns=100_000))),
    ("## Command (host to target)",
     encode_command(CommandDatagram(session=5, sample=77, sequence=3, currents=(0.5, -0.25, 0.125, 1.0),
                                    spin_setpoint_hz=200.0, spin_ramp_hz_per_s=500.0, flags=COMMAND_SPIN))),
])
def test_the_specifications_tables_are_the_bytes_on_the_wire(heading, raw):
    """Every field of docs/target_protocol.md's tables, read at its stated offset with its stated
    type from a datagram this module encodes, is that datagram's value; the rows tile the datagram."""
    rows = doc_rows(heading)
    assert rows and rows[0][0] == 0 and sum(r[1] for r in rows) == len(raw)
    assert all(a[0] + a[1] == b[0] for a, b in zip(rows, rows[1:]))
    is_sample = raw[:4] == b"AMBS"
    d = decode_sample(raw) if is_sample else decode_command(raw)
    for offset, size, name, kind in rows:
        value = struct.unpack_from("<" + FORMATS[kind], raw, offset)
        assert struct.calcsize("<" + FORMATS[kind]) == size, name
        if name == "magic":
            assert value == (raw[:4],)
        elif name == "version":
            assert value == (1,)
        elif name == "crc32":
            assert value == (zlib.crc32(raw[:offset]),) and offset + 4 == len(raw)
        else:
            want = getattr(d, name)
            assert value == (tuple(want) if isinstance(want, tuple) else (want,)), name
