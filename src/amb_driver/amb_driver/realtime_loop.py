"""The real-time loop (issue #28): a paced backend's samples answered in memory.

A ROS 2 process per node exchanging one message per sample keeps about 2,000 round trips a second
here; a 10 kHz rig needs one answer every 100 us. So, as ros2_control's controller manager does,
one process hosts the controllers as ROS 2 nodes (``amb_bringup.loop_host``), and this loop calls
their per-sample cores directly, in a process of its own with no ROS in it
(``amb_bringup.loop_process``; ``benchmarks/realtime.py`` runs it bare too): the stabilizer
answers sample k (``SampleStage.answer``, the critical path: from the sample's arrival to the
command's send), then the add-on computes the correction for k + 1 from y_k and u_k
(``CorrectionStage.correct``), off that path. Every ``publish_every``-th sample goes to
``publish`` after the answer is out (decimated: the host publishes the sensor, current and
correction topics with their message types, at a tenth of the rate by default).

Timing hygiene: the thread's scheduling (``framework.scheduling.RealtimeScheduling``) is applied
where permitted and reported where not; the garbage collector is frozen and off while the loop
runs (``gc.freeze``: what exists is never scanned; objects in reference cycles made meanwhile are
reclaimed when it stops, and ``LoopTiming.gc_pending`` says how many wait); the per-sample path
writes into arrays made once. ``LoopTiming`` counts each sample's compute time (arrival to send),
the overruns (a newer sample already waiting when the answer went out: the answer was late) and
the samples that came while the loop was not ready. This module does not import rclpy.
"""

from __future__ import annotations

import gc
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from amb_driver.backends import DriverBackend, PacedBackend
from amb_driver.framework.scheduling import RealtimeScheduling
from amb_driver.simulator import SensorSample

#: How long the loop thread may hold the interpreter before another thread asks for it (Python's
#: default is 5 ms: a publisher holding it so long would cost the loop 50 samples at 10 kHz).
SWITCH_INTERVAL_S = 5e-5
_TIMING_RING = 1 << 16  # compute times kept for the percentiles (6.5 s at 10 kHz)


class SampleStage(Protocol):
    """What the loop asks of the stabilizer for each sample: u_k for sample k, with c_k in force."""

    def answer(self, k: int, positions: np.ndarray, correction: np.ndarray, addon_mode: str) -> np.ndarray: ...


class CorrectionStage(Protocol):
    """What the loop asks of an add-on after u_k went out: c_{k+1} and the mode it came from."""

    def correct(self, sample: SensorSample, currents: np.ndarray) -> tuple[np.ndarray, str]: ...


class LoopBackend(DriverBackend, PacedBackend, Protocol):
    """What the loop drives: a driver backend (sensors, commands, the safe state) that is paced."""


@dataclass
class LoopTiming:
    """The loop's own figures since it started (module docstring)."""

    samples: int = 0
    overruns: int = 0
    worst_ns: int = 0
    gc_pending: int = 0
    compute_ns: np.ndarray = field(default_factory=lambda: np.zeros(_TIMING_RING, dtype=np.int64))

    def record(self, ns: int) -> None:
        self.compute_ns[self.samples % _TIMING_RING] = ns
        self.samples += 1
        if ns > self.worst_ns:
            self.worst_ns = ns

    def since(self, samples: int) -> np.ndarray:
        """The compute times recorded after the first ``samples`` (as many as the ring still holds)."""
        first = max(samples, self.samples - _TIMING_RING)
        return self.compute_ns[np.arange(first, self.samples) % _TIMING_RING]

    def merge(self, compute_ns: np.ndarray, overruns: int, gc_pending: int) -> None:
        """Another process's loop figures: its new compute times (``since``) and its totals."""
        n = len(compute_ns)
        if n:
            self.compute_ns[np.arange(self.samples, self.samples + n) % _TIMING_RING] = compute_ns
            self.samples += n
            self.worst_ns = max(self.worst_ns, int(compute_ns.max()))
        self.overruns, self.gc_pending = overruns, gc_pending

    def figures(self, scheduling: list[str]) -> dict[str, Any]:
        """The timing for the diagnostics and the bench."""
        return {"samples": self.samples, "overruns": self.overruns,
                "overrun_fraction": self.overruns / self.samples if self.samples else float("nan"),
                "compute_us": self.percentiles_us(), "gc_pending": self.gc_pending,
                "scheduling": "; ".join(scheduling)}

    def percentiles_us(self) -> dict[str, float]:
        """Median, 99th and 99.9th percentile of the recent compute times and the worst ever, us."""
        recent = self.compute_ns[:min(self.samples, _TIMING_RING)] * 1e-3
        if not recent.size:
            return {"median": float("nan"), "p99": float("nan"), "p999": float("nan"), "worst": float("nan")}
        p50, p99, p999 = np.percentile(recent, (50, 99, 99.9))
        return {"median": float(p50), "p99": float(p99), "p999": float(p999), "worst": self.worst_ns * 1e-3}


@dataclass
class PublishedSample:
    """One decimated sample for the host to publish, on the loop's thread: the sample, the command
    answering it and the correction for the next one (the loop's arrays: read them at once)."""

    sample: SensorSample
    currents: np.ndarray
    correction: np.ndarray
    addon_mode: str


class RealtimeLoop:
    """The loop thread's work (module docstring): ``run`` until ``stop`` is set or the backend has
    no sample within ``timeout_s`` ``max_silent`` times in a row (0: never give up)."""

    def __init__(self, backend: LoopBackend, stabilizer: SampleStage, addon: CorrectionStage | None = None,
                 publish_every: int = 10, scheduling: RealtimeScheduling | None = None,
                 timeout_s: float = 0.05, publish: Callable[["PublishedSample"], None] | None = None) -> None:
        if isinstance(publish_every, bool) or not isinstance(publish_every, int) or publish_every < 1:
            raise ValueError(f"publish_every: {publish_every!r}; accepted: an integer >= 1")
        self.backend = backend
        self.stabilizer = stabilizer
        self.addon = addon
        self.publish_every = publish_every
        self.scheduling = scheduling or RealtimeScheduling()
        self.timeout_s = timeout_s
        self.timing = LoopTiming()
        self.publish = publish
        self.scheduling_report: list[str] = []
        self.last_sample = -1
        self.error: BaseException | None = None
        self._c = np.zeros(4)
        self._mode = ""

    def run(self, stop: threading.Event, started: threading.Event | None = None) -> None:
        """The loop; any exception ends it with the backend in its safe state, kept in ``error``."""
        self.scheduling_report = self.scheduling.apply()
        previous_interval = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        gc.collect()
        gc.freeze()
        gc.disable()
        backend, timing, every = self.backend, self.timing, self.publish_every
        clock = time.perf_counter_ns
        try:
            backend.start()
            if started is not None:
                started.set()
            while not stop.is_set():
                if not backend.next_sample(self.timeout_s):
                    continue
                t0 = clock()
                s = backend.read()
                u = self.stabilizer.answer(s.k, s.positions, self._c, self._mode)
                backend.write(u)
                timing.record(clock() - t0)
                if backend.sample_waiting():
                    timing.overruns += 1  # the next sample came before this answer went out
                self.last_sample = s.k
                if self.addon is not None:
                    self._c, self._mode = self.addon.correct(s, u)
                if s.k % every == 0:
                    if self.publish is not None:
                        self.publish(PublishedSample(s, u, self._c, self._mode))
                    timing.gc_pending = gc.get_count()[0]
        except BaseException as err:  # noqa: BLE001 - whatever ends the loop, the coils go to bias
            self.error = err
            try:
                backend.write_safe()
            except Exception:  # noqa: BLE001 - the target falls back to bias by its own contract
                pass
        finally:
            gc.enable()
            gc.unfreeze()
            sys.setswitchinterval(previous_interval)

    def figures(self) -> dict[str, Any]:
        """The timing for the diagnostics and the bench (``LoopTiming.figures``)."""
        return self.timing.figures(self.scheduling_report)
