"""The reference real-time I/O target: the rig's simulator behind the datagram protocol
(``amb_driver.target_protocol``, ``docs/target_protocol.md``), paced by the wall clock in a
process of its own. It is a test fixture and a bench tool, not a rig: it lets the ``target``
backend, its wire faults and the whole graph run here, and it keeps the target-side contract a
real target keeps.

The contract (what the target does whatever the host does):
- at each tick it sends sample k, then applies over [t_k, t_{k+1}] the command answering k if a
  valid one came before the tick t_{k+1} (one sample of computational delay, as the simulator's
  loop has); a command answering an older sample, or a sample of an earlier boot (another
  session), is late and ignored; one from another address or that fails its checks is invalid and
  ignored;
- "came before the tick" is judged by the kernel's receive timestamp of the datagram, so the
  target's own scheduling (a bench process, not an FPGA) does not count against its host; when
  the target is behind its ticks, the host still has one period from the sample's send;
- without one it holds the last command applied, for at most ``bias_after_samples`` samples in a
  row; from then on it applies bias current only (control currents zero) until a valid command
  comes, and says so in the status of every sample it sends.

In real time (``run``) it integrates each interval while the host computes its command
(``Simulator.advance``: that command acts from the next tick on), prepares the next sample before
its tick and sends it at the tick within microseconds (``framework.scheduling``: a final poll rather
than a sleep, SCHED_FIFO and a CPU where permitted, ``TargetSettings.scheduling``).

``WireFaults`` spoils the target's own datagrams on purpose (lost, duplicated, reordered, delayed,
truncated, corrupted, a target that falls silent or restarts), so each class of fault at the wire
can be shown to be counted and survived. ``ros2 run amb_driver reference_target --help`` runs one. This module does
not import rclpy.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import struct
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from amb_driver.errors import SettingError
from amb_driver.framework.scheduling import SPIN_S, RealtimeScheduling, wait_readable, wait_until
from amb_driver.rig import Rig, load_rig
from amb_driver.simulator import Simulator
from amb_driver.target_protocol import (COMMAND_SPIN, STATUS_BIAS_ONLY, STATUS_TOUCHDOWN, DatagramError,
                                        SampleDatagram, decode_command, encode_sample)

#: The target's default ports on the loopback address: it listens on TARGET_PORT, the host on HOST_PORT.
TARGET_PORT = 47410
HOST_PORT = 47411

_LATENCY_RING = 1024  # samples whose answer's latency can still be timed
# SO_TIMESTAMPNS (Linux, asm-generic/socket.h; the socket module does not name it): each datagram
# comes with the kernel's receive time, CLOCK_REALTIME, as a struct timespec.
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@qq")


@dataclass(frozen=True)
class WireFaults:
    """Faults the reference target puts on its own sample datagrams (0: never). The schedule counts
    samples from the first one the host answers (sample 0 of the schedule: where the host's own
    numbering starts), so a run has its faults where its host sees them. ``*_every`` N spoils
    every N-th sample (from ``first_sample`` on); ``silent_after`` stops sending (and hearing: the
    target is gone) after that sample; ``restart_at`` reboots the target there: a new session, its
    sample index from 0 again, the rotor's physics going on."""

    lose_every: int = 0
    duplicate_every: int = 0
    reorder_every: int = 0        # sample k goes out after sample k + 1
    delay_every: int = 0          # sample k goes out ``delay_s`` late (still before k + 1 at slow rates)
    delay_s: float = 0.0
    truncate_every: int = 0
    corrupt_every: int = 0
    nan_every: int = 0            # sample k's first probe reads NaN in a valid datagram (a failed channel)
    first_sample: int = 0
    silent_after: int = 0
    restart_at: int = 0

    def __post_init__(self) -> None:
        for name in ("lose_every", "duplicate_every", "reorder_every", "delay_every", "truncate_every",
                     "corrupt_every", "nan_every", "first_sample", "silent_after", "restart_at"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise SettingError(f"wire_faults.{name}", f"expected an integer >= 0, got {value!r}")
        if not (isinstance(self.delay_s, (int, float)) and 0.0 <= self.delay_s <= 1.0):
            raise SettingError("wire_faults.delay_s", f"{self.delay_s!r} is outside the accepted range [0, 1] s")

    def hits(self, every: int, n: int) -> bool:
        """Whether sample ``n`` of the schedule (-1: not armed yet) is one ``every`` spoils."""
        return every > 0 and n >= self.first_sample and (n - self.first_sample) % every == every - 1


@dataclass(frozen=True)
class TargetSettings:
    """Where the target listens and sends, its pace and its side of the contract."""

    address: str = "127.0.0.1"
    port: int = TARGET_PORT
    host_address: str = "127.0.0.1"
    host_port: int = HOST_PORT
    rate_factor: float = 1.0          # simulated seconds per wall second (1: the rig's real time)
    bias_after_samples: int = 3       # consecutive samples without a valid command before bias only
    max_samples: int = 0              # 0: until stopped
    seed: int = 0
    spin_hz: float = 0.0              # the drive's setpoint at boot (the host's commands change it)
    start_on_answer: bool = False     # hold sample 0 (sent every 10 ms) until the host answers it
    faults: WireFaults = field(default_factory=WireFaults)
    scheduling: RealtimeScheduling = field(default_factory=RealtimeScheduling)  # of ``run``'s thread
    # How long before a tick (or an answer's deadline) the target stops sleeping and polls: on time
    # within microseconds, at a CPU's worth; a shorter window leaves the machine's CPUs idle more.
    spin_s: float = SPIN_S

    def __post_init__(self) -> None:
        for name in ("port", "host_port"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 65535:
                raise SettingError(f"target.{name}", f"{value!r} is outside the accepted range [0, 65535]")
        if not (isinstance(self.rate_factor, (int, float)) and 1e-4 <= self.rate_factor <= 10.0):
            raise SettingError("target.rate_factor", f"{self.rate_factor!r} is outside the accepted range [1e-4, 10]")
        if not (isinstance(self.spin_s, (int, float)) and 0.0 <= self.spin_s <= 0.01):
            raise SettingError("target.spin_s", f"{self.spin_s!r} is outside the accepted range [0, 0.01] s")
        if isinstance(self.bias_after_samples, bool) or not isinstance(self.bias_after_samples, int) \
                or not 1 <= self.bias_after_samples <= 10_000:
            raise SettingError("target.bias_after_samples",
                               f"{self.bias_after_samples!r} is outside the accepted range [1, 10000]")


class ReferenceTarget:
    """One target: a simulator, a socket, and the contract's bookkeeping (module docstring)."""

    def __init__(self, settings: TargetSettings, rig: Rig | None = None) -> None:
        self.settings = settings
        self.sim = Simulator(rig or load_rig(), seed=settings.seed)
        if settings.spin_hz:
            self.sim.set_spin(settings.spin_hz, math.inf)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((settings.address, settings.port))
        self.sock.setblocking(False)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            self._stamped = sys.platform.startswith("linux")
        except OSError:
            self._stamped = False  # then a datagram's arrival is when the target reads it
        self.host = (settings.host_address, settings.host_port)
        self.session = int.from_bytes(os.urandom(4), "little") or 1
        self.k = 0                     # this boot's sample index
        self._period_ns = round(self.sim.Ts / settings.rate_factor * 1e9)
        self.ticks = 0                 # samples since the process started (across reboots)
        self.armed_at: int | None = None  # the tick of the schedule's sample 0 (the first answered)
        self.answer: np.ndarray | None = None     # the valid command answering sample k
        self.applied = np.zeros(4)     # what acts now (held while commands are missing)
        self.misses = 0                # consecutive samples without a valid command
        self.commands_applied = self.commands_late = self.commands_invalid = self.bias_only_samples = 0
        self._spin_command: tuple[float, float] | None = None
        self._held_back: bytes | None = None       # a sample datagram the reordering holds back
        self._delayed: list[tuple[float, bytes]] = []
        self._prepared: bytes | None = None        # sample k's datagram, made before its tick
        self._deadline_ns: int | None = None       # CLOCK_REALTIME by which k's answer must arrive
        # The bench's figures: when each recent sample went out (CLOCK_REALTIME, as the kernel's
        # receive stamps), the latency of its first answer.
        self._sent_ns = np.zeros(_LATENCY_RING, dtype=np.int64)
        self._answered = np.ones(_LATENCY_RING, dtype=bool)
        self.latencies_ns: list[int] = []
        self.overruns = 0              # ticks that began half a period late or more (the target fell behind)

    @property
    def bias_only(self) -> bool:
        return self.misses >= self.settings.bias_after_samples

    # -- the wire -------------------------------------------------------------------------------
    def _sample_datagram(self, stamp_ns: int | None = None) -> bytes:
        m = self.sim.measure()
        status = (STATUS_BIAS_ONLY if self.bias_only else 0) | (STATUS_TOUCHDOWN if m.touchdown else 0)
        counts = self.sim.rig.encoder.counts_per_rev
        probes = tuple(m.positions)
        if self.settings.faults.hits(self.settings.faults.nan_every, self.schedule_sample):
            probes = (math.nan,) + probes[1:]
        return encode_sample(SampleDatagram(
            session=self.session, sample=self.k, period_ns=self._period_ns,
            target_time_ns=time.monotonic_ns() if stamp_ns is None else stamp_ns,
            probes=probes, tip=tuple(m.tip), encoder_angle=m.encoder_angle,
            encoder_count=int(round(m.encoder_angle / (2 * math.pi) * counts)) % counts, spin_hz=m.spin_hz,
            housing_accel=tuple(m.housing_accel), load_cell=tuple(m.tip_force), status=status,
            commands_applied=self.commands_applied & 0xFFFFFFFF, commands_late=self.commands_late & 0xFFFFFFFF,
            commands_invalid=self.commands_invalid & 0xFFFFFFFF,
            bias_only_samples=self.bias_only_samples & 0xFFFFFFFF))

    @property
    def schedule_sample(self) -> int:
        """The present sample's index in the wire faults' schedule; -1 before the host answered."""
        return -1 if self.armed_at is None else self.ticks - self.armed_at

    def _send(self, raw: bytes, now: float) -> None:
        """Sample k's datagram to the host, through the wire faults of ``settings.faults``."""
        f, k = self.settings.faults, self.schedule_sample
        if f.hits(f.lose_every, k):
            return
        if f.hits(f.truncate_every, k):
            raw = raw[: len(raw) // 2]
        if f.hits(f.corrupt_every, k):
            raw = raw[:20] + bytes([raw[20] ^ 0x40]) + raw[21:]
        if f.hits(f.delay_every, k):
            self._delayed.append((now + f.delay_s, raw))
            return
        if f.hits(f.reorder_every, k):
            self._held_back = raw
            return
        self._sendto(raw)
        if f.hits(f.duplicate_every, k):
            self._sendto(raw)
        if self._held_back is not None:
            self._sendto(self._held_back)
            self._held_back = None

    def _time_answer(self, session: int, sample: int, arrived_ns: int) -> None:
        """The latency of the first answer to ``sample`` (of this boot, one of the recent ones)."""
        if session != self.session or not 0 <= self.k - sample < _LATENCY_RING:
            return
        slot = sample % _LATENCY_RING
        if not self._answered[slot]:
            self._answered[slot] = True
            self.latencies_ns.append(arrived_ns - int(self._sent_ns[slot]))

    def _recv(self) -> tuple[bytes, tuple, int]:
        """One datagram, its sender and its arrival (CLOCK_REALTIME ns: the kernel's stamp where
        there is one)."""
        if not self._stamped:
            raw, sender = self.sock.recvfrom(2048)
            return raw, sender, time.time_ns()
        raw, ancillary, _, sender = self.sock.recvmsg(2048, 64)
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
                sec, nsec = _TIMESPEC.unpack_from(data)
                return raw, sender, sec * 1_000_000_000 + nsec
        return raw, sender, time.time_ns()

    def _sendto(self, raw: bytes) -> None:
        try:
            self.sock.sendto(raw, self.host)
        except OSError:
            pass  # no host listening yet: a target sends whatever the host does

    def _receive(self) -> None:
        """Every datagram waiting: the answer to sample k, late and invalid ones counted."""
        while True:
            try:
                raw, sender, arrived_ns = self._recv()
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                continue  # an ICMP error of an earlier send to a closed port
            if sender[0] != self.settings.host_address or sender[1] != self.settings.host_port:
                self.commands_invalid += 1
                continue
            try:
                c = decode_command(raw)
            except DatagramError:
                self.commands_invalid += 1
                continue
            if self.armed_at is None and c.session == self.session and c.sample <= self.k:
                self.armed_at = self.ticks - (self.k - c.sample)
            self._time_answer(c.session, c.sample, arrived_ns)
            if c.session != self.session or c.sample < self.k or (c.sample == self.k and self.answer is not None) \
                    or (self._deadline_ns is not None and arrived_ns > self._deadline_ns):
                self.commands_late += 1
                continue
            if c.sample > self.k:
                self.commands_invalid += 1  # answers a sample not sent yet
                continue
            if c.flags & COMMAND_SPIN and (c.spin_setpoint_hz, c.spin_ramp_hz_per_s) != self._spin_command:
                try:
                    self.sim.set_spin(c.spin_setpoint_hz, c.spin_ramp_hz_per_s)
                except SettingError:
                    self.commands_invalid += 1
                    continue
                self._spin_command = (c.spin_setpoint_hz, c.spin_ramp_hz_per_s)
            self.answer = np.array(c.currents)

    # -- the loop ---------------------------------------------------------------------------------
    @property
    def silent(self) -> bool:
        """Gone (``faults.silent_after``): it neither sends nor hears."""
        after = self.settings.faults.silent_after
        return bool(after) and self.schedule_sample > after

    def prepare_sample(self, tick: float) -> None:
        """Make sample k's datagram ahead of its tick (monotonic s, its stamp), for ``send_sample``."""
        self._prepared = None if self.silent else self._sample_datagram(int(tick * 1e9))

    def send_sample(self) -> None:
        """Sample k out to the host (through the wire faults), and any delayed one now due."""
        now = time.monotonic()
        if not self.silent:
            raw = self._prepared or self._sample_datagram()
            slot = self.k % _LATENCY_RING
            self._sent_ns[slot], self._answered[slot] = time.time_ns(), False
            self._send(raw, now)
        self._prepared = None
        self._flush_delayed(now)

    def _flush_delayed(self, now: float) -> None:
        for due, raw in [d for d in self._delayed if d[0] <= now]:
            self._delayed.remove((due, raw))
            self._sendto(raw)

    def await_answer(self, deadline: float) -> None:
        """Take datagrams until the answer to sample k has come or the wall clock reaches
        ``deadline`` (monotonic s); one that arrived after it is late, whenever it is read."""
        self._deadline_ns = time.time_ns() + round((deadline - time.monotonic()) * 1e9)
        while True:
            now = time.monotonic()
            self._flush_delayed(now)
            if not self.silent:
                self._receive()
            if self.answer is not None or now >= deadline:
                self._deadline_ns = None
                return
            wait_readable(self.sock, min([deadline] + [d[0] for d in self._delayed]), self.settings.spin_s)

    def step(self) -> None:
        """Apply over [t_k, t_{k+1}] what the contract says, and go to sample k + 1 (or reboot
        there, ``faults.restart_at``)."""
        if self.silent:
            self.answer = None  # a silent target hears nothing either
        if self.answer is not None:
            self.applied, self.misses = self.answer, 0
            self.commands_applied += 1
        else:
            self.misses += 1
        if self.bias_only:
            self.bias_only_samples += 1
            self.sim.step(np.zeros(4))
        else:
            self.sim.step(self.applied)
        self.answer = None
        self.k += 1
        self.ticks += 1
        if self.settings.faults.restart_at and self.schedule_sample == self.settings.faults.restart_at:
            self._restart()

    def _restart(self) -> None:
        """A reboot: a new session, the index from 0, nothing held; the rotor's physics goes on."""
        self.session = (self.session + 1) & 0xFFFFFFFF or 1
        self.k = 0
        self.answer, self.misses = None, self.settings.bias_after_samples
        self.applied = np.zeros(4)
        self._held_back, self._delayed = None, []

    def run(self) -> None:
        """Tick at the rig's sample rate times ``rate_factor`` until ``max_samples`` (0: forever):
        send sample k at its tick, integrate [t_k, t_{k+1}] while the host computes, take the
        answer until the next tick, apply it, make sample k + 1 and send it at its tick."""
        s = self.settings
        period = self.sim.Ts / s.rate_factor
        sent = False
        if s.start_on_answer:  # the rig's loop enabled by its host: sample 0 waits for the answer
            while self.answer is None:
                self.send_sample()
                self.await_answer(time.monotonic() + 0.01)
            sent = True
        next_tick = sent_at = time.monotonic()
        while not s.max_samples or self.ticks < s.max_samples:
            if not sent:
                sent_at = time.monotonic()
                self.send_sample()
            sent = False
            self.sim.advance()
            next_tick += period
            # The host has a whole period from the sample's send, also when this target is behind
            # its ticks (a bench process, not an FPGA: its own lateness is ``overruns``).
            self.await_answer(max(next_tick, sent_at + period))
            self.step()
            self.prepare_sample(next_tick)
            delay = next_tick - time.monotonic()
            if delay > 0:
                wait_until(next_tick, s.spin_s)
            elif delay < -0.5 * period:
                self.overruns += 1  # the next sample goes out half a period late or more
                if delay < -0.5:
                    next_tick = time.monotonic()  # far behind (a suspended process): no burst to catch up

    def report(self) -> dict:
        """The bench's figures since the host first answered: samples, how many had their command
        in time (before the next tick) and the fraction that missed it, the answers' latency
        (from the sample's send to its first answer's arrival, late ones included) in us, and
        the ticks the target itself began half a period late or more."""
        ticks = self.ticks - (self.armed_at or 0) if self.armed_at is not None else 0
        lat = np.array(self.latencies_ns, dtype=float) * 1e-3
        pct = (lambda q: float(np.percentile(lat, q))) if lat.size else (lambda q: math.nan)
        return {"samples": ticks, "applied": self.commands_applied, "late": self.commands_late,
                "invalid": self.commands_invalid, "bias_only_samples": self.bias_only_samples,
                "missed_fraction": 1.0 - self.commands_applied / ticks if ticks else math.nan,
                "answered": int(lat.size), "latency_us": {"median": pct(50), "p99": pct(99), "p999": pct(99.9),
                                                          "worst": float(lat.max()) if lat.size else math.nan},
                "target_overruns": self.overruns}

    def close(self) -> None:
        self.sock.close()


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="reference_target",
        description="The reference real-time I/O target: the rig's simulator behind the datagram protocol "
                    "of docs/target_protocol.md, paced by the wall clock. A test fixture and a bench tool, "
                    "not a rig.")
    parser.add_argument("--address", default="127.0.0.1", help="address to listen on (default: loopback)")
    parser.add_argument("--port", type=int, default=TARGET_PORT)
    parser.add_argument("--host-address", default="127.0.0.1", help="the driver's address, the only sender accepted")
    parser.add_argument("--host-port", type=int, default=HOST_PORT)
    parser.add_argument("--rate-factor", type=float, default=1.0,
                        help="simulated seconds per wall second (1: the rig's 10 kHz in real time)")
    parser.add_argument("--bias-after-samples", type=int, default=3)
    parser.add_argument("--max-samples", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--spin-hz", type=float, default=0.0)
    parser.add_argument("--start-on-answer", action="store_true",
                        help="hold sample 0 (sent again every 10 ms) until the host answers it, then tick: the "
                             "rotor does not fall before the host is up (in contact the simulator's sub-steps "
                             "cannot keep a 10 kHz tick)")
    for name in ("lose_every", "duplicate_every", "reorder_every", "delay_every", "truncate_every",
                 "corrupt_every", "nan_every", "first_sample", "silent_after", "restart_at"):
        parser.add_argument(f"--{name.replace('_', '-')}", type=int, default=0,
                            help=f"wire fault: {name} (samples counted from the first the host answers)")
    parser.add_argument("--delay-s", type=float, default=0.0, help="wire fault: how late a delayed sample goes out")
    parser.add_argument("--priority", type=int, default=0,
                        help="SCHED_FIFO priority 1-99 of the ticking thread where permitted (0: normal scheduling)")
    parser.add_argument("--cpu", type=int, action="append", default=[],
                        help="a CPU the ticking thread may run on (repeat for several; default: any)")
    parser.add_argument("--spin-us", type=float, default=SPIN_S * 1e6,
                        help="how long before a tick the target stops sleeping and polls, us (default "
                             f"{SPIN_S * 1e6:g}: ticks on time to microseconds at a CPU's worth; less leaves the "
                             "machine's CPUs idle more, ticks later by the wake-up)")
    parser.add_argument("--report", action="store_true",
                        help="print the bench's figures as one JSON line at the end (ReferenceTarget.report)")
    a = parser.parse_args(argv)
    try:
        faults = WireFaults(**{n: getattr(a, n) for n in (
            "lose_every", "duplicate_every", "reorder_every", "delay_every", "delay_s", "truncate_every",
            "corrupt_every", "nan_every", "first_sample", "silent_after", "restart_at")})
        settings = TargetSettings(address=a.address, port=a.port, host_address=a.host_address,
                                  host_port=a.host_port, rate_factor=a.rate_factor,
                                  bias_after_samples=a.bias_after_samples, max_samples=a.max_samples,
                                  seed=a.seed, spin_hz=a.spin_hz, start_on_answer=a.start_on_answer, faults=faults, spin_s=a.spin_us * 1e-6,
                                  scheduling=RealtimeScheduling(a.priority, tuple(a.cpu)))
        target = ReferenceTarget(settings)
    except (SettingError, OSError) as err:
        print(f"reference_target: {err}", file=sys.stderr)
        return 2
    print(f"reference_target: session {target.session:08x} on {a.address}:{a.port}, host "
          f"{a.host_address}:{a.host_port}, {1.0 / target.sim.Ts * a.rate_factor:.0f} samples/s wall", flush=True)
    signal.signal(signal.SIGTERM, _interrupt)  # a bench stops it with SIGTERM; the report still goes out
    print(f"reference_target: {'; '.join(settings.scheduling.apply())}", flush=True)
    try:
        target.run()
    except KeyboardInterrupt:
        pass
    finally:
        target.close()
        if a.report:
            print(json.dumps(target.report()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
