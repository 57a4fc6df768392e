"""The real-time loop's own process (issue #28): the per-sample work with no ROS 2 beside it.

A loop thread that shares its interpreter with an rclpy executor waits for the interpreter's lock
at every callback of the executor's thread (``benchmarks/scheduling_noise.py``: a spinning thread
paused for more than 100 us about 90 times a second beside one 10 ms timer, once alone). So the
host, ``amb_bringup.loop_host``, keeps the ROS 2 nodes (their parameters, services, pairing and
events) and runs the loop here, in a child process of its own: the target backend, the
stabilizer's and the add-on's cores (``StabilizerCore`` and ``AddonCore``, the objects the
lockstep nodes step) and ``RealtimeLoop``. Nothing else runs on this process's interpreter but a
thread blocked in a read of the host's commands, which takes the lock only when one comes.

The host and the loop exchange length-prefixed pickles. Host to loop, on the child's stdin: the
``LoopSpec``, then commands, queued by the reading thread and taken by the loop after an answer
went out, at a sample boundary:

- ``("start",)``, ``("stop",)`` (also the end of stdin: the host is gone);
- ``("controller", controller, shadow_samples)``: shadow it, then take over (``BumplessTransfer``);
- ``("addon", tag, ops, mode)``: handover operations, ``("switch", runtime or None)``,
  ``("retune", values)`` and ``("fade", samples)``, and the mode the corrections are tagged with;
- ``("input", "reference" or "excitation", sample, values)``: r_k or x_k, matched to k by index;
- ``("spin", setpoint_hz, ramp_hz_per_s)``: the spin drive's, sent with every command.

Loop to host, on its stdout (a stray print goes to stderr), written without ever blocking the loop:
``("ready", description)`` or ``("failed", reason)``; ``("started", scheduling)``;
``("samples", mode, records)``, the decimated samples (one in ``publish_every``) in batches of up
to ``SAMPLES_PER_BATCH``, each a ``SAMPLE_RECORD`` (``sample_reports`` reads them; a batch is
dropped and counted when the host does not read, an event never is; a pickle of each sample cost
the loop 11 us, a record 2); ``("switched", k)`` when the new controller answers from
k + 1; ``("applied", tag, k)`` when the ``addon`` operations of ``tag`` took effect at the boundary
of sample k; ``("figures", ...)`` about every 0.1 s (the cores' counts, the live add-on's
estimates, the compute times since the last, the backend's health and the wire's events);
``("refused", command, reason)`` for a command that could not be taken (the loop goes on without
it); ``("stopped", error)`` at the end.

The host's handle is ``LoopProcess``; ``python -m amb_bringup.loop_process`` is the child and
nothing else starts it. This module does not import rclpy.
"""

from __future__ import annotations

import os
import pickle
import select
import struct
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, BinaryIO, NamedTuple

import numpy as np

from amb_control.addon_runtime import AddonCore
from amb_control.stabilizer import LQGiController, StabilizerCore
from amb_driver.backends import BackendContext
from amb_driver.errors import BackendError, SettingError
from amb_driver.framework.scheduling import RealtimeScheduling
from amb_driver.realtime_loop import PublishedSample, RealtimeLoop
from amb_driver.rig import load_rig
from amb_driver.simulator import SensorSample
from amb_driver.target_backend import TARGET

_LENGTH = struct.Struct("<I")
#: One decimated sample: k, the four probes, the tip probes, the encoder angle, the spin, the
#: housing acceleration, the load cell, touchdown, the injection's frequency, u_k and c_{k+1}.
SAMPLE_RECORD = struct.Struct("<q4d2ddd2d2d?d4d4d")
SAMPLES_PER_BATCH = 10
FIGURES_EVERY_S = 0.1          # how often the loop reports its figures
STARTUP_TIMEOUT_S = 120.0      # for the loop's process to import, open its target and say so
_CLOCK_EVERY = 64              # samples between looks at the clock for that
_REPORT_BACKLOG = 1 << 20      # bytes of reports waiting for the host beyond which samples are dropped


class LoopProcessError(RuntimeError):
    """The loop's process could not start (the reason is the child's), or ended."""


@dataclass
class LoopSpec:
    """What the loop's process needs to start: the rig, the target backend's ``target.*``
    parameters, the decimation, the loop thread's scheduling, the live controller and the add-on's
    fade and mode (nothing is live before the host pairs it)."""

    rig_file: str
    target: dict[str, Any]
    publish_every: int
    scheduling: RealtimeScheduling
    poll: bool
    spin: tuple[float, float] | None
    controller: LQGiController
    fade_samples: int
    addon_mode: str
    poll_window_s: float | None = None   # with ``poll``: ``TargetLink.poll_window_s``


class SampleReport(NamedTuple):
    """One decimated sample for the host to publish: the sample, the command answering it, the
    correction for the next one and the add-on mode it came from."""

    sample: SensorSample
    currents: tuple[float, ...]
    correction: tuple[float, ...]
    addon_mode: str


def sample_reports(mode: str, records: bytes) -> list[SampleReport]:
    """The samples of a ``("samples", mode, records)`` report."""
    out = []
    for r in SAMPLE_RECORD.iter_unpack(records):
        s = SensorSample(k=r[0], positions=np.array(r[1:5]), tip=np.array(r[5:7]), encoder_angle=r[7],
                         spin_hz=r[8], housing_accel=np.array(r[9:11]), tip_force=(r[11], r[12]),
                         touchdown=r[13], injection_hz=r[14])
        out.append(SampleReport(s, r[15:19], r[19:23], mode))
    return out


def write_frame(stream: BinaryIO, message: object) -> None:
    body = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_LENGTH.pack(len(body)) + body)
    stream.flush()


def read_frame(stream: BinaryIO) -> Any:
    """The next message of ``stream``, None at its end."""
    head = stream.read(_LENGTH.size)
    if len(head) < _LENGTH.size:
        return None
    (n,) = _LENGTH.unpack(head)
    body = stream.read(n)
    return pickle.loads(body) if len(body) == n else None


class Reporter:
    """The loop's reports to the host on a non-blocking pipe: a frame that does not fit waits in a
    buffer and goes out with the next; past ``_REPORT_BACKLOG`` waiting, decimated samples are
    dropped (counted) so the loop never waits for the host, events never are."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        os.set_blocking(fd, False)
        self._waiting = bytearray()
        self.dropped_samples = 0
        self.host_gone = False

    def send(self, message: object, droppable: bool = False) -> None:
        if droppable and len(self._waiting) > _REPORT_BACKLOG:
            self.dropped_samples += 1
            return
        body = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        self._waiting += _LENGTH.pack(len(body))
        self._waiting += body
        self.flush()

    def flush(self) -> None:
        while self._waiting and not self.host_gone:
            try:
                n = os.write(self.fd, self._waiting)
            except BlockingIOError:
                return
            except (BrokenPipeError, OSError):
                self.host_gone = True
                return
            del self._waiting[:n]

    def drain(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for everything waiting to go out (at the end, off the loop)."""
        end = time.monotonic() + timeout_s
        while self._waiting and not self.host_gone and time.monotonic() < end:
            select.select([], [self.fd], [], max(0.0, end - time.monotonic()))
            self.flush()


class LoopProgram:
    """The loop's two stages over the cores (``realtime_loop.SampleStage`` and ``CorrectionStage``)
    and the host's commands, taken after each answer went out (module docstring)."""

    def __init__(self, spec: LoopSpec, backend, reporter: Reporter) -> None:
        self.stabilizer = StabilizerCore(spec.controller)
        self.addon = AddonCore(spec.fade_samples)
        self.mode = spec.addon_mode
        self.backend = backend
        self.reporter = reporter
        self.commands: deque[tuple] = deque()
        self.loop: RealtimeLoop | None = None
        self.others = ""   # where this process's other threads run (``keep_others_off``)
        self.corrected = 0
        self.last_sample = -1
        self._switched_at = -1
        self._started = False
        self._timing_sent = 0
        self._next_figures = 0.0
        self._batch = bytearray(SAMPLE_RECORD.size * SAMPLES_PER_BATCH)
        self._batched = 0
        self._batch_mode = self.mode

    def answer(self, k: int, positions, correction: np.ndarray, addon_mode: str) -> np.ndarray:
        u = self.stabilizer.answer(k, positions, correction)
        if self.stabilizer.transfer.switched:
            self._switched_at = k
        return u

    def correct(self, sample: SensorSample, currents: np.ndarray) -> tuple[np.ndarray, str]:
        k = sample.k
        if not self._started:
            self._started = True
            self.reporter.send(("started", "; ".join(self.loop.scheduling_report + [self.others])))
        if self._switched_at >= 0:
            self.reporter.send(("switched", self._switched_at))
            self._switched_at = -1
        while self.commands:
            command = self.commands.popleft()
            try:
                self._take(command, k)
            except Exception as err:  # noqa: BLE001 - a command the host should not have sent never ends the loop
                self.reporter.send(("refused", str(command[0]), f"{type(err).__name__}: {err}"))
        c = self.addon.correct(k, sample, currents)
        self.corrected += 1
        self.last_sample = k
        if k % _CLOCK_EVERY == 0:
            now = time.monotonic()
            if now >= self._next_figures:
                self._next_figures = now + FIGURES_EVERY_S
                self.report_figures()
            self.reporter.flush()
        return c, self.mode

    def _take(self, command: tuple, k: int) -> None:
        kind = command[0]
        if kind == "controller":
            self.stabilizer.transfer.request(command[1], command[2])
        elif kind == "addon":
            _, tag, ops, self.mode = command
            handover = self.addon.handover
            for op in ops:
                if op[0] == "switch":
                    handover.switch(op[1])
                elif op[0] == "retune" and handover.active is not None:
                    handover.active.retune(op[1])
                elif op[0] == "fade":
                    handover.fade_samples = op[1]
            self.reporter.send(("applied", tag, k))
        elif kind == "input":
            _, name, sample, values = command
            if name == "reference":
                self.stabilizer.reference.put(sample, values)
                self.addon.reference.put(sample, values)
            else:
                self.stabilizer.excitation.put(sample, values)
        elif kind == "spin":
            self.backend.set_spin(command[1], command[2])

    def publish(self, p: PublishedSample) -> None:
        """One decimated sample into the batch, which goes when full or its mode changes."""
        if p.addon_mode != self._batch_mode:
            self._send_batch()
            self._batch_mode = p.addon_mode
        s, (u0, u1, u2, u3), (c0, c1, c2, c3) = p.sample, p.currents.tolist(), p.correction.tolist()
        y0, y1, y2, y3 = s.positions.tolist()
        t0, t1 = s.tip.tolist()
        a0, a1 = s.housing_accel.tolist()
        f0, f1 = s.tip_force
        SAMPLE_RECORD.pack_into(self._batch, self._batched * SAMPLE_RECORD.size, s.k, y0, y1, y2, y3, t0, t1,
                                s.encoder_angle, s.spin_hz, a0, a1, f0, f1, s.touchdown, s.injection_hz,
                                u0, u1, u2, u3, c0, c1, c2, c3)
        self._batched += 1
        if self._batched == SAMPLES_PER_BATCH:
            self._send_batch()

    def _send_batch(self) -> None:
        if self._batched:
            self.reporter.send(("samples", self._batch_mode, bytes(self._batch[:self._batched * SAMPLE_RECORD.size])),
                               droppable=True)
            self._batched = 0

    def report_figures(self) -> None:
        self._send_batch()
        timing = self.loop.timing
        compute = timing.since(self._timing_sent)
        self._timing_sent = timing.samples
        transfer = self.stabilizer.transfer
        estimates = getattr(self.addon.handover.active, "estimates", None)
        self.reporter.send(("figures", {
            "answered": timing.samples, "last_sample": self.loop.last_sample,
            "refused": self.stabilizer.refused_count,
            "shadow_left": transfer.shadow_left if transfer.pending is not None else 0,
            "corrected": self.corrected, "addon_refused": self.addon.refused_count, "addon_mode": self.mode,
            "estimates": None if estimates is None else estimates(), "compute_ns": compute, "overruns": timing.overruns, "gc_pending": timing.gc_pending,
            "dropped_samples": self.reporter.dropped_samples, "backend": self.backend.health(),
            "events": self.backend.take_events()}))


def _read_commands(stream: BinaryIO, program: LoopProgram, start: threading.Event, stop: threading.Event) -> None:
    """The loop's second thread: blocked in a read but when a command comes (module docstring)."""
    while True:
        try:
            command = read_frame(stream)
        except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError) as err:
            print(f"loop_process: a command that does not read ({type(err).__name__}: {err}); stopping",
                  file=sys.stderr, flush=True)
            command = None
        if command is None or command[0] == "stop":
            stop.set()
            start.set()
            return
        if command[0] == "start":
            start.set()
        else:
            program.commands.append(command)


def main() -> int:
    """The child (module docstring): the spec on stdin, then the loop until stopped."""
    reports = os.dup(1)
    os.dup2(2, 1)  # the reports have the pipe to themselves; a stray print goes to stderr
    commands = sys.stdin.buffer
    reporter = Reporter(reports)
    spec: LoopSpec = read_frame(commands)
    if spec is None:
        return 2
    try:
        rig = load_rig(spec.rig_file or None)
        backend = TARGET.open(BackendContext(rig), spec.target)
        backend.link.poll, backend.link.poll_window_s = spec.poll, spec.poll_window_s
        if spec.spin is not None:
            backend.set_spin(*spec.spin)
    except (SettingError, BackendError, OSError) as err:
        reporter.send(("failed", str(err)))
        reporter.drain(5.0)
        return 2
    program = LoopProgram(spec, backend, reporter)
    loop = RealtimeLoop(backend, program, program, publish_every=spec.publish_every, scheduling=spec.scheduling,
                        timeout_s=0.02, publish=program.publish)
    program.loop = loop
    # The commands' thread (started here, inheriting it) off the loop's CPU; the loop's thread
    # takes its own request when it runs.
    program.others = spec.scheduling.keep_others_off()
    start, stop = threading.Event(), threading.Event()
    threading.Thread(target=_read_commands, args=(commands, program, start, stop), name="commands",
                     daemon=True).start()
    reporter.send(("ready", backend.description))
    reporter.drain(5.0)
    start.wait()
    if not stop.is_set():
        loop.run(stop)
    program.report_figures()
    error = "" if loop.error is None else f"{type(loop.error).__name__}: {loop.error}"
    reporter.send(("stopped", error))
    reporter.drain(5.0)
    backend.close()
    return 0 if loop.error is None else 1


class LoopProcess:
    """The host's handle on the loop's process: started with a ``LoopSpec`` (raises
    ``LoopProcessError`` with the child's reason when it cannot start), ``send`` a command,
    ``start_reading`` hands every report to ``on_report`` on a thread of the handle's (then
    ``("ended",)`` when the child's output ends), ``stop``."""

    def __init__(self, spec: LoopSpec, on_report: Callable[[tuple], None]) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "amb_bringup.loop_process"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._send_lock = threading.Lock()
        self.on_report = on_report
        self.send_message(spec)
        ready = select.select([self.proc.stdout], [], [], STARTUP_TIMEOUT_S)[0]
        first = read_frame(self.proc.stdout) if ready else ("failed", f"no answer within {STARTUP_TIMEOUT_S:g} s")
        if first is None or first[0] != "ready":
            self.proc.kill()
            self.proc.wait()
            reason = first[1] if first is not None else f"it ended (exit code {self.proc.returncode}) before it was ready"
            raise LoopProcessError(f"the loop's process: {reason}")
        self.description: str = first[1]
        self._reader = threading.Thread(target=self._read, name="loop_reports", daemon=True)

    def start_reading(self) -> None:
        self._reader.start()

    def send(self, *command: Any) -> None:
        self.send_message(command)

    def send_message(self, message: object) -> None:
        with self._send_lock:
            try:
                write_frame(self.proc.stdin, message)
            except (BrokenPipeError, ValueError, OSError):
                pass  # the loop has ended: its ``stopped`` report or the end of its output says why

    def _read(self) -> None:
        while (report := read_frame(self.proc.stdout)) is not None:
            self.on_report(report)
        self.on_report(("ended", self.proc.wait()))

    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask the loop to stop (the target falls back to bias by its contract), wait for its last
        reports, and end the process."""
        self.send("stop")
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self._reader.is_alive():
            self._reader.join(timeout=timeout_s)
        try:
            self.proc.stdin.close()
        except OSError:
            pass


if __name__ == "__main__":
    # By its name, not as __main__: the reports' classes must unpickle as amb_bringup.loop_process's.
    from amb_bringup import loop_process

    sys.exit(loop_process.main())
