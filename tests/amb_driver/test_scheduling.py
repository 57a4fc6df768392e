"""The real-time thread's scheduling requests (``amb_driver.framework.scheduling``): refused with
the field and its range when malformed, applied or reported when well formed, and waits that never
end before their deadline."""

from __future__ import annotations

import os
import socket
import time

import pytest

from amb_driver.errors import SettingError
from amb_driver.framework.scheduling import RealtimeScheduling, wait_readable, wait_until


@pytest.mark.parametrize("kwargs, message", [
    ({"priority": 100}, r"rt_priority: 100 is outside the accepted range \[0, 99\]"),
    ({"priority": -1}, r"rt_priority: -1 is outside the accepted range"),
    ({"priority": True}, r"rt_priority: True is outside"),
    ({"cpus": (os.cpu_count() or 1,)}, r"cpu_affinity: CPU \d+ is outside the accepted range \[0, \d+\]"),
])
def test_malformed_requests_are_refused_naming_the_field_and_the_range(kwargs, message):
    with pytest.raises(SettingError, match=message):
        RealtimeScheduling(**kwargs)


def test_the_default_asks_only_for_the_timer_slack():
    """Normal policy, any CPU: nothing but the timer slack is asked for, and the report says what
    happened to it (set, or why not)."""
    report = RealtimeScheduling().apply()
    assert len(report) == 1 and report[0].startswith("timer slack"), report


def test_a_cpu_request_is_applied_or_reported():
    """This thread asks for the CPU it may already run on: the report names the CPU either way."""
    cpu = min(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 0
    before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    try:
        report = RealtimeScheduling(cpus=(cpu,)).apply()
        assert report[0].startswith(f"CPU affinity [{cpu}]"), report
    finally:
        if before is not None:
            os.sched_setaffinity(0, before)


def test_waits_never_end_before_their_deadline():
    deadline = time.monotonic() + 0.002
    wait_until(deadline)
    assert time.monotonic() >= deadline
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        deadline = time.monotonic() + 0.002
        assert not wait_readable(sock, deadline) and time.monotonic() >= deadline
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
            sender.sendto(b"x", sock.getsockname())
            assert wait_readable(sock, time.monotonic() + 5.0)  # a datagram is waiting: True before it
