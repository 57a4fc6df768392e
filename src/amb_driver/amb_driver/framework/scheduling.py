"""A real-time thread's scheduling, for the reference target and the in-process loop (issue #28):
the policy and priority (SCHED_FIFO where permitted), the CPUs it may run on, the timer slack, and a
wait that ends at a deadline within microseconds rather than the tens a sleep overshoots by.

Each request is applied where the operating system permits it and reported where it does not
(``RealtimeScheduling.apply`` returns what happened, for the log and the diagnostics): a loop
refused SCHED_FIFO still runs, at normal priority, and says so. This module does not import rclpy.
"""

from __future__ import annotations

import ctypes
import os
import select
import socket
import sys
import time
from dataclasses import dataclass

from amb_driver.errors import SettingError

_PR_SET_TIMERSLACK = 29   # linux/prctl.h
#: Below this much time left, a wait polls instead of sleeping (a sleep overshoots by ~30-60 us here).
SPIN_S = 80e-6


@dataclass(frozen=True)
class RealtimeScheduling:
    """What a real-time thread asks of the scheduler: ``priority`` 1-99 is SCHED_FIFO at that
    priority (0: the normal policy); ``cpus`` the CPUs it may run on (empty: any)."""

    priority: int = 0
    cpus: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.priority, bool) or not isinstance(self.priority, int) or not 0 <= self.priority <= 99:
            raise SettingError("rt_priority", f"{self.priority!r} is outside the accepted range [0, 99] "
                                              "(0: normal scheduling, 1-99: SCHED_FIFO)")
        count = os.cpu_count() or 1
        for cpu in self.cpus:
            if isinstance(cpu, bool) or not isinstance(cpu, int) or not 0 <= cpu < count:
                raise SettingError("cpu_affinity", f"CPU {cpu!r} is outside the accepted range [0, {count - 1}]")

    def apply(self) -> list[str]:
        """Apply to the calling thread what is permitted; one line per request on what happened."""
        report = []
        if self.cpus:
            try:
                os.sched_setaffinity(0, set(self.cpus))
                report.append(f"CPU affinity {sorted(self.cpus)}")
            except (OSError, AttributeError) as err:
                report.append(f"CPU affinity {sorted(self.cpus)} not permitted ({err}); running on any CPU")
        if self.priority:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
                report.append(f"SCHED_FIFO priority {self.priority}")
            except (OSError, AttributeError) as err:
                report.append(f"SCHED_FIFO priority {self.priority} not permitted ({err}); normal scheduling")
        report.append(set_timer_slack(1))
        return report


    def keep_others_off(self) -> str:
        """Every thread of this process (the threads it starts later too, which inherit the
        caller's) onto the CPUs other than ``cpus``, so that none competes with the real-time
        thread or is woken on its CPU (each wake-up there interrupts it); the caller applies its
        own request after. Nothing without ``cpus`` or with no CPU left; a report line."""
        if not self.cpus or not hasattr(os, "sched_setaffinity"):
            return "other threads: on any CPU"
        others = set(range(os.cpu_count() or 1)) - set(self.cpus)
        if not others:
            return f"other threads: no CPU besides {sorted(self.cpus)}; on any CPU"
        try:
            threads = [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:
            threads = [0]
        try:
            for tid in threads:
                os.sched_setaffinity(tid, others)
        except OSError as err:
            return f"other threads on CPUs {sorted(others)} not permitted ({err})"
        return f"other threads on CPUs {sorted(others)}"


def set_timer_slack(ns: int) -> str:
    """The calling thread's timer slack (Linux: 50 us by default, which every sleep may add)."""
    if not sys.platform.startswith("linux"):
        return "timer slack: not settable on this platform"
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) != 0:
            return f"timer slack {ns} ns not permitted (errno {ctypes.get_errno()})"
    except (OSError, AttributeError) as err:
        return f"timer slack {ns} ns not settable ({err})"
    return f"timer slack {ns} ns"


def wait_readable(sock: socket.socket, deadline: float, spin_s: float = SPIN_S) -> bool:
    """Whether ``sock`` has a datagram before the monotonic ``deadline``: sleeps in select while more
    than ``spin_s`` is left, then polls, so the wait ends within microseconds of the deadline."""
    while True:
        left = deadline - time.monotonic()
        if left <= 0.0:
            return bool(select.select([sock], [], [], 0.0)[0])
        if select.select([sock], [], [], left - spin_s if left > spin_s else 0.0)[0]:
            return True


def wait_until(deadline: float, spin_s: float = SPIN_S) -> None:
    """Return at the monotonic ``deadline``: sleep while more than ``spin_s`` is left, then poll."""
    left = deadline - time.monotonic()
    if left > spin_s:
        time.sleep(left - spin_s)
    while time.monotonic() < deadline:
        pass
