"""Starting and stopping the graph's nodes as separate processes, the way `ros2 run` would.

An executable is found as ``<prefix>/lib/<package>/<name>`` through the ament index, parameters are
passed as ``--ros-args -p name:=value``, and a node is stopped with SIGINT first (so it can finish
cleanly), then SIGTERM, then SIGKILL. A node started here ends by itself, orderly, if the process
that started it is gone (``PARENT_PID_ENV``; ``executor.run_node`` watches it): a runner killed
outright leaves no orphaned nodes publishing in its DDS domain."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_prefix


#: The environment variable a started node finds its starter's pid in.
PARENT_PID_ENV = "AMB_PARENT_PID"


class NodeStartError(RuntimeError):
    """A node executable could not be found or exited during start-up."""


def executable_path(package: str, executable: str) -> Path:
    """Where `ros2 run package executable` would look."""
    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError as err:
        raise NodeStartError(f"package {package!r} is not in the ament index; source the workspace") from err
    path = prefix / "lib" / package / executable
    if not path.is_file():
        raise NodeStartError(f"{path} not found: {package} has no executable {executable!r}")
    return path


#: Words rcl's YAML reader takes for booleans that PyYAML reads back as strings (it already
#: refuses "yes", "off" and the like): quoted when they are meant as strings.
YAML_11_BOOLEANS = frozenset({"y", "n"})


def ros_parameter_value(value: Any) -> str:
    """A Python value as the YAML text `-p name:=value` expects."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        # `-p name:=value` parses value as YAML: quote what it would not read back as this string
        # ("off" and "no" are booleans there, "1e-3" a number; rcl's parser also takes the YAML 1.1
        # booleans PyYAML reads as strings, "y" and "n" among them).
        try:
            plain = yaml.safe_load(value) == value and value.lower() not in YAML_11_BOOLEANS
        except yaml.YAMLError:
            plain = False
        return value if value and plain else "'" + value.replace("'", "''") + "'"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join("'" + str(v).replace("'", "''") + "'" for v in value) + "]"
    return str(value)


@dataclass
class NodeProcess:
    """One node executable running in its own process, with its output kept in a log file."""

    package: str
    executable: str
    parameters: dict[str, Any] = field(default_factory=dict)
    log_dir: Path | None = None
    process: subprocess.Popen | None = None
    log_path: Path | None = None
    node_name: str | None = None   # `-r __node:=NAME`: a second instance of the same node
    _interrupted: bool = field(default=False, repr=False)

    def start(self, env: dict[str, str] | None = None) -> None:
        cmd = [str(executable_path(self.package, self.executable))]
        if self.parameters or self.node_name:
            cmd.append("--ros-args")
            for name, value in self.parameters.items():
                cmd += ["-p", f"{name}:={ros_parameter_value(value)}"]
            if self.node_name:
                cmd += ["-r", f"__node:={self.node_name}"]
        log_dir = self.log_dir or Path(tempfile.mkdtemp(prefix="amb-nodes-"))
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f"{self.node_name or self.executable}.log"
        log = open(self.log_path, "wb")
        self.process = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                        env={**os.environ, **(env or {}), PARENT_PID_ENV: str(os.getpid())},
                                        stdin=subprocess.DEVNULL)
        log.close()

    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path and self.log_path.exists() else ""

    def interrupt(self) -> None:
        """Send SIGINT once (the node exits in order); ``stop`` then waits without sending it again."""
        if self.process is not None and self.process.poll() is None and not self._interrupted:
            self.process.send_signal(signal.SIGINT)
            self._interrupted = True

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
        if self.process is None:
            return None
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.process.poll() is not None:
                break
            if sig == signal.SIGINT and self._interrupted:
                pass  # sent already: a second SIGINT would cut the node's orderly exit short
            else:
                self.process.send_signal(sig)
            try:
                self.process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                continue
        return self.process.wait()

    def wait(self, timeout_s: float) -> int | None:
        """The exit code, or None if still running after ``timeout_s``."""
        if self.process is None:
            return None
        try:
            return self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None


class NodeGraph:
    """A set of node processes started together and stopped together (a context manager).

    Without ``log_dir`` the nodes' logs go to a temporary directory, removed when the block ends
    without an exception (an exception leaves it for a look; NodeStartError quotes its tail)."""

    def __init__(self, nodes: list[NodeProcess], log_dir: Path | None = None, stop_last: int = 1) -> None:
        self.nodes = nodes
        self.stop_last = stop_last
        self._own_log_dir = log_dir is None
        self.log_dir = log_dir or Path(tempfile.mkdtemp(prefix="amb-graph-"))
        for n in nodes:
            n.log_dir = n.log_dir or self.log_dir

    def __enter__(self) -> "NodeGraph":
        try:
            for n in self.nodes:
                n.start()
        except Exception:
            self.stop()
            raise
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.stop()
        if self._own_log_dir and exc_type is None:
            shutil.rmtree(self.log_dir, ignore_errors=True)

    def stop(self) -> None:
        """All nodes but the first ``stop_last`` together (each exits in order, sending its final
        report, and their waits overlap), then those one by one from the last: the controllers
        before the driver, so it never reports a stale command at exit, and a recorder listed
        first after everything it records."""
        rest = self.nodes[self.stop_last:]
        for n in rest:
            n.interrupt()
        for n in rest:
            n.stop()
        for n in reversed(self.nodes[:self.stop_last]):
            n.stop()

    def check_alive(self) -> None:
        """Raise NodeStartError naming any node that has exited, with the end of its log."""
        for n in self.nodes:
            if n.process is not None and n.process.poll() is not None:
                tail = "\n".join(n.log_text().splitlines()[-15:])
                raise NodeStartError(f"{n.executable} exited with code {n.process.returncode}:\n{tail}")
