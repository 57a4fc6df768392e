"""A real-time I/O target as the ``target`` driver backend: the rig sampled and actuated by a card
that owns time, reached over UDP with the datagrams of ``amb_driver.target_protocol``
(``docs/target_protocol.md``). ``amb_driver.reference_target`` is such a target running the
simulator, for tests and the bench.

The target paces the loop (``paced``): the driver waits for each sample, publishes it, and sends
the controller's answer the moment it comes; the target applies it from its next tick, or holds
and then falls back to bias current by its own contract. So the backend runs in ``mode realtime``
only. ``TargetLink`` is the host's end of the wire; it gives each new sample once and in order,
and classifies every other datagram, each class counted (``WireCounters``) and handed to the driver
as an event for /amb/fault, none of them fatal:

- ``foreign``: from an address other than the target's;
- ``truncated``, ``corrupted``, ``version``: refused by the protocol's checks;
- ``duplicated``: a sample already taken; ``reordered``: an older sample, come after a newer one
  (it is not used: a newer sample is already out); ``lost``: samples never received;
- ``late``: a sample whose one-way delay (host receive time less the target's stamp) exceeds the
  smallest seen by more than ``late_after_s`` (it is still used);
- ``restart``: a new target session (the sample index starts again); ``silent``: no sample for
  ``timeout_s``. The driver's own sample index runs on across both.

The target's counters of what it received (commands applied, late, invalid, samples in bias only)
come back in every sample and are in the diagnostics. This module does not import rclpy.
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections import deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from amb_driver.backends import BackendContext, BackendType
from amb_driver.errors import BackendError
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.framework.records import check_number
from amb_driver.reference_target import HOST_PORT, TARGET_PORT
from amb_driver.rig import Rig
from amb_driver.simulator import SensorSample
from amb_driver.target_protocol import (COMMAND_SPIN, CommandDatagram, DatagramError, SampleDatagram,
                                        decode_sample, encode_command)

#: The wire's fault classes, in the order the diagnostics list them.
WIRE_FAULTS = ("lost", "duplicated", "reordered", "late", "truncated", "corrupted", "version", "foreign",
               "restart", "silent")

# Samples of one session remembered to tell a duplicate from a reordered datagram.
_SEEN_WINDOW = 64


@dataclass(frozen=True)
class LinkSettings:
    """The two ends of the wire and the host's timeouts (the ``target.*`` parameters)."""

    address: str = "127.0.0.1"
    port: int = TARGET_PORT
    local_address: str = "127.0.0.1"
    local_port: int = HOST_PORT
    timeout_s: float = 0.05
    late_after_s: float = 2e-4


@dataclass
class WireCounters:
    """What the host's end of the wire has seen, by class (module docstring)."""

    received: int = 0
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(WIRE_FAULTS, 0))

    def add(self, kind: str, n: int = 1) -> None:
        self.counts[kind] += n


class TargetLink:
    """The host's end of the wire: ``next_sample`` gives each new sample once, in order, and
    ``send`` answers the one it gave last. A host that fell behind gets every sample waiting, not
    only the newest: an observer steps once per sample and must see each (its answers to the old
    ones are late at the target, which holds meanwhile)."""

    def __init__(self, settings: LinkSettings) -> None:
        self.settings = settings
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((settings.local_address, settings.local_port))
        self.sock.setblocking(False)
        self.target = (settings.address, settings.port)
        self.counters = WireCounters()
        self.events: list[tuple[str, str]] = []   # (class, detail) since the driver last took them
        self.session: int | None = None
        self.current: SampleDatagram | None = None   # the sample given last, which ``send`` answers
        self.k = -1                 # its host index (runs on across restarts and lost samples)
        self._newest: SampleDatagram | None = None   # the newest sample accepted
        self._newest_k = -1
        self._queue: deque[tuple[int, SampleDatagram]] = deque()   # accepted, not given yet
        self._offset = 0            # host index = target index + offset, within a session
        self._seen: set[int] = set()
        self._min_delay_ns: int | None = None
        self._silent_since: float | None = None
        self._last_sample_at = time.monotonic()
        self._sequence = 0
        self.poll = False   # wait for a sample by polling the socket, not sleeping in select (a CPU's worth)
        # With ``poll``: sleep until this long before the next sample is due (the last one's arrival
        # plus the target's period), poll from there; None: poll throughout.
        self.poll_window_s: float | None = None

    def start_from_now(self) -> None:
        """Drop every datagram waiting (what the target sent before the host was ready: stale)
        and number the next sample 0, as the first of a new session."""
        for _ in self._waiting():
            pass
        self._queue.clear()
        self._seen.clear()
        self.session, self.current, self._newest = None, None, None
        self.k = self._newest_k = -1
        self._min_delay_ns = None
        self._last_sample_at = time.monotonic()

    def _event(self, kind: str, detail: str, n: int = 1) -> None:
        self.counters.add(kind, n)
        self.events.append((kind, f"{detail} ({self.counters.counts[kind]} so far)"))

    def take_events(self) -> list[tuple[str, str]]:
        events, self.events = self.events, []
        return events

    def next_sample(self, timeout_s: float) -> SampleDatagram | None:
        """Wait up to ``timeout_s`` for the next sample after the one given last and return it
        (its host index is ``self.k``), classifying every other datagram on the way; None without one."""
        end = time.monotonic() + timeout_s
        while True:
            if not self._queue:
                self._drain()
            if self._queue:
                self.k, self.current = self._queue.popleft()
                return self.current
            now = time.monotonic()
            if now - self._last_sample_at > self.settings.timeout_s and self._silent_since is None:
                self._silent_since = self._last_sample_at
                self._event("silent", f"no sample from the target at {self.target[0]}:{self.target[1]} "
                                      f"for {self.settings.timeout_s:g} s (after host sample {self.k})")
            if now >= end:
                return None
            if not self.poll:
                select.select([self.sock], [], [], end - now)
            elif self.poll_window_s is not None and self.current is not None:
                wake = self._last_sample_at + self.current.period_ns * 1e-9 - self.poll_window_s
                if wake > now:  # a sample that comes sooner ends the sleep
                    select.select([self.sock], [], [], min(wake, end) - now)

    def waiting(self) -> bool:
        """Whether a sample (or another datagram) has come after the one given last."""
        return bool(self._queue) or bool(select.select([self.sock], [], [], 0.0)[0])

    def _waiting(self) -> Iterator[tuple[bytes, tuple]]:
        """Every datagram waiting on the socket, with its sender, until none is left."""
        while True:
            try:
                yield self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                continue  # an ICMP error of an earlier send (no target listening yet)

    def _drain(self) -> None:
        """Every datagram waiting: new samples to the queue, the rest classified."""
        for raw, sender in self._waiting():
            rx = time.monotonic_ns()
            if sender != self.target:
                self._event("foreign", f"a datagram of {len(raw)} bytes from {sender[0]}:{sender[1]}, "
                                       f"not the target {self.target[0]}:{self.target[1]}")
                continue
            try:
                d = decode_sample(raw)
            except DatagramError as err:
                self._event(err.kind, err.detail)
                continue
            self._accept(d, rx)

    def _accept(self, d: SampleDatagram, rx_ns: int) -> None:
        """Queue ``d`` if it is a new sample; count what it says about the wire."""
        self.counters.received += 1
        if d.session != self.session:
            if self.session is not None:
                self._event("restart", f"the target restarted: session {self.session:08x} -> {d.session:08x} "
                                       f"at its sample {d.sample} (host sample {self._newest_k + 1})")
            self.session = d.session
            self._offset = self._newest_k + 1 - d.sample
            self._seen.clear()
            self._min_delay_ns = None
        elif d.sample in self._seen:
            self._event("duplicated", f"sample {d.sample} of the target came again")
            return
        elif self._newest is not None and d.sample < self._newest.sample:
            self._seen.add(d.sample)
            self.counters.counts["lost"] -= 1  # counted lost when the newer one came; it did come
            self._event("reordered", f"sample {d.sample} of the target came after {self._newest.sample}; not used")
            return
        else:
            gap = d.sample - self._newest.sample - 1 if self._newest is not None else 0
            if gap > 0:
                self._event("lost", f"{gap} sample(s) of the target before {d.sample} did not come", n=gap)
        delay = rx_ns - d.target_time_ns
        if self._min_delay_ns is None or delay < self._min_delay_ns:
            self._min_delay_ns = delay
        elif (delay - self._min_delay_ns) * 1e-9 > self.settings.late_after_s:
            self._event("late", f"sample {d.sample} of the target came {(delay - self._min_delay_ns) * 1e-6:.3f} ms "
                                f"later than the quickest (late after {self.settings.late_after_s * 1e3:g} ms)")
        self._seen.add(d.sample)
        if len(self._seen) > _SEEN_WINDOW:
            self._seen = {s for s in self._seen if s > d.sample - _SEEN_WINDOW}
        self._newest, self._newest_k = d, d.sample + self._offset
        self._queue.append((self._newest_k, d))
        self._last_sample_at = time.monotonic()
        self._silent_since = None

    def send(self, currents, spin: tuple[float, float] | None) -> None:
        """The command answering the sample given last: ``currents`` (A), and the spin drive's
        (setpoint Hz, ramp Hz/s) when given."""
        d = self.current
        if d is None:
            return
        self._sequence = (self._sequence + 1) & 0xFFFFFFFF
        c0, c1, c2, c3 = (float(v) for v in currents)
        raw = encode_command(CommandDatagram(
            session=d.session, sample=d.sample, sequence=self._sequence, currents=(c0, c1, c2, c3),
            spin_setpoint_hz=spin[0] if spin else 0.0, spin_ramp_hz_per_s=spin[1] if spin else 0.0,
            flags=COMMAND_SPIN if spin else 0))
        try:
            self.sock.sendto(raw, self.target)
        except OSError:
            pass  # the target's port closed: the target falls back to bias by its contract

    def close(self) -> None:
        self.sock.close()


class TargetBackend:
    """The ``target`` backend (module docstring): the newest sample of the link as the sensors, the
    controller's answer sent at once. Disturbances, faults and cuts are the rig's own: none here."""

    paced = True
    safe_state_text = "control currents zero, bias only (the target's own fallback if commands stop)"
    samples_available = None
    refusal_reason = None
    disturbances = None
    faults = None
    cutting = None
    side_topics = None
    warnings: tuple[str, ...] = ()

    def __init__(self, rig: Rig, link: TargetLink) -> None:
        self.rig = rig
        self.link = link
        self.Ts = rig.Ts
        s = link.settings
        self.description = f"I/O target at {s.address}:{s.port} (host end {s.local_address}:{s.local_port})"
        self.notes = () if s.address.startswith("127.") else (
            f"the target is at {s.address}, not on the loopback: every host that can reach "
            f"{s.local_address}:{s.local_port} can send it a datagram (they are counted as foreign and refused)",)
        self._spin: tuple[float, float] | None = None
        self._sample: SensorSample | None = None

    @property
    def spin_hz(self) -> float:
        return self.link.current.spin_hz if self.link.current is not None else 0.0

    def start(self) -> None:
        """The loop starts: what the target sent before is stale, and the next sample is sample 0."""
        self.link.start_from_now()

    def next_sample(self, timeout_s: float) -> bool:
        """Wait for the target's next sample (the pacing); False when none came within ``timeout_s``."""
        if self.link.next_sample(timeout_s) is None:
            return False
        self._sample = None
        return True

    def read(self) -> SensorSample:
        if self._sample is None:
            d = self.link.current
            if d is None:
                raise BackendError("target", "no sample has come from the target yet")
            self._sample = SensorSample(k=self.link.k, positions=np.array(d.probes), tip=np.array(d.tip),
                                        encoder_angle=d.encoder_angle, spin_hz=d.spin_hz,
                                        housing_accel=np.array(d.housing_accel), touchdown=d.touchdown,
                                        tip_force=d.load_cell)
        return self._sample

    def write(self, currents: np.ndarray) -> None:
        self.link.send(currents, self._spin)

    def sample_waiting(self) -> bool:
        return self.link.waiting()

    def write_safe(self) -> None:
        self.link.send((0.0, 0.0, 0.0, 0.0), self._spin)

    def set_spin(self, setpoint_hz: float, ramp_hz_per_s: float) -> None:
        self._spin = checked_spin(self.rig, setpoint_hz, ramp_hz_per_s)

    def take_events(self) -> list[tuple[str, str]]:
        return self.link.take_events()

    def health(self) -> dict[str, Any]:
        d = self.link.current
        values: dict[str, Any] = {"target_session": f"{self.link.session:08x}" if self.link.session else "none",
                                  "wire_received": self.link.counters.received,
                                  **{f"wire_{k}": n for k, n in self.link.counters.counts.items()}}
        if d is not None:
            values.update(target_sample=d.sample, target_period_us=d.period_ns * 1e-3, target_bias_only=d.bias_only,
                          target_commands_applied=d.commands_applied, target_commands_late=d.commands_late,
                          target_commands_invalid=d.commands_invalid, target_bias_only_samples=d.bias_only_samples)
        return values

    def close(self) -> None:
        self.link.close()


def checked_spin(rig: Rig, setpoint_hz: float, ramp_hz_per_s: float) -> tuple[float, float]:
    """The spin drive's (setpoint Hz, ramp Hz/s) for the target's commands; BackendError naming the
    field and its range when out of it (an infinite ramp: at once)."""
    sp = check_number(setpoint_hz, "spin.setpoint_hz", {"lo": 0.0, "hi": rig.spin.max_speed_hz, "unit": "Hz"},
                      error=BackendError)
    ramp = ramp_hz_per_s if ramp_hz_per_s == math.inf else check_number(
        ramp_hz_per_s, "spin.ramp_hz_per_s", {"lo": 0.0, "lo_open": True, "hi": 1e6, "unit": "Hz/s"},
        error=BackendError)
    return sp, ramp


def _address(values: Mapping[str, Any], name: str) -> str:
    value = values[name]
    try:
        socket.inet_aton(value)
    except OSError:
        raise BackendError(name, f"{value!r} is not an IPv4 address; accepted: a dotted quad "
                                 "(127.0.0.1, the loopback, by default)") from None
    if value.count(".") != 3:
        raise BackendError(name, f"{value!r} is not a dotted quad")
    return value


def open_target(context: BackendContext, values: Mapping[str, Any]) -> TargetBackend:
    """The link to the target of the ``target.*`` values; BackendError naming the one that is wrong."""
    settings = LinkSettings(address=_address(values, "target.address"), port=values["target.port"],
                            local_address=_address(values, "target.local_address"),
                            local_port=values["target.local_port"], timeout_s=values["target.timeout_s"],
                            late_after_s=values["target.late_after_s"])
    try:
        link = TargetLink(settings)
    except OSError as err:
        raise BackendError("target.local_port", f"cannot bind {settings.local_address}:{settings.local_port}: "
                                                f"{err.strerror}") from None
    return TargetBackend(context.rig, link)


#: The registry's entry (``amb_driver.backends``, ``setup.py``).
TARGET = BackendType("target", "a real-time I/O target over UDP (docs/target_protocol.md)", (
    ParameterSpec("target.address", str, "127.0.0.1", "the target's IPv4 address (loopback by default)",
                  runtime=False),
    ParameterSpec("target.port", int, TARGET_PORT, "the target's UDP port", lo=1, hi=65535, runtime=False),
    ParameterSpec("target.local_address", str, "127.0.0.1", "the address the driver listens on", runtime=False),
    ParameterSpec("target.local_port", int, HOST_PORT, "the UDP port the driver listens on", lo=1, hi=65535,
                  runtime=False),
    ParameterSpec("target.timeout_s", float, 0.05, "no sample for this long is a silent target (a FAULT)",
                  lo=1e-4, hi=60.0, runtime=False),
    ParameterSpec("target.late_after_s", float, 2e-4,
                  "a sample whose one-way delay exceeds the quickest seen by this much is late (a WARN)",
                  lo=1e-6, hi=10.0, runtime=False),
), open_target)
