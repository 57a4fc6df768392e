"""A command-line experiment run from a test in its own process group: past the timeout the
experiment and every node process it started go together, instead of leaving orphaned nodes
publishing in the session's DDS domain."""

from __future__ import annotations

import os
import signal
import subprocess


def run_experiment(cmd: list[str], timeout_s: float, what: str) -> tuple[str, str]:
    """``cmd``'s stdout and stderr; an AssertionError naming ``what`` if it does not finish within
    ``timeout_s`` or exits other than 0 (with the end of its stderr)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        raise AssertionError(f"{what} did not finish within {timeout_s:g} s:\n{stderr[-3000:]}") from None
    assert proc.returncode == 0, stderr[-3000:]
    return stdout, stderr
