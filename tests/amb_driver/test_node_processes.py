"""Node processes as `ros2 run` starts them: a graph's temporary log directory is removed after a
clean run and kept after a failed one, and a node whose starter is killed outright ends by itself."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from amb_driver.framework.node_processes import NodeGraph, NodeProcess

pytestmark = pytest.mark.ros


def test_a_graphs_own_log_directory_goes_after_a_clean_run_and_stays_after_a_failure():
    graph = NodeGraph([NodeProcess("amb_control", "amb_addon_node", {"mode": "off"})])
    with graph:
        assert graph.nodes[0].running()
    assert not graph.log_dir.exists()

    graph = NodeGraph([NodeProcess("amb_control", "amb_addon_node", {"mode": "off"})])
    with pytest.raises(RuntimeError, match="looked at"):
        with graph:
            raise RuntimeError("a run that failed is looked at")
    assert (graph.log_dir / "amb_addon_node.log").is_file()
    shutil.rmtree(graph.log_dir)


#: Wall time a node is given to notice its starter is gone and end: it looks at every turn of its
#: spin loop (0.1 s idle), then exits orderly (final report, at most FINAL_ACK_S): seconds, not 60.
ORPHAN_EXIT_S = 60.0


def _state(pid: int) -> str:
    """The process state letter of ``pid`` ("" when it is gone; "Z" once it exited, unreaped)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return ""


def test_a_node_whose_starter_is_killed_outright_ends_by_itself(tmp_path):
    """A runner SIGKILLed (a test's timeout, an OOM kill) cannot stop its nodes; left running they
    would go on publishing in its DDS domain. Each node started by NodeProcess ends once its
    starter is gone, with its orderly exit (code 0, its log says why)."""
    starter = subprocess.Popen([sys.executable, "-c", (
        "import sys, time\n"
        "from amb_driver.framework.node_processes import NodeProcess\n"
        "from pathlib import Path\n"
        f"n = NodeProcess('amb_control', 'amb_addon_node', {{'mode': 'off'}}, log_dir=Path({str(tmp_path)!r}))\n"
        "n.start()\n"
        "print(n.process.pid, flush=True)\n"
        "time.sleep(600)\n")], stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        node_pid = int(starter.stdout.readline())
        log = tmp_path / "amb_addon_node.log"
        end = time.monotonic() + ORPHAN_EXIT_S
        while "amb_addon" not in (log.read_text() if log.exists() else "") and time.monotonic() < end:
            time.sleep(0.1)  # the node is up and spinning
        assert _state(node_pid) not in ("", "Z"), log.read_text()
        os.kill(starter.pid, signal.SIGKILL)
        starter.wait(10)
        while _state(node_pid) not in ("", "Z") and time.monotonic() < end:
            time.sleep(0.1)
        assert _state(node_pid) in ("", "Z"), f"still running {ORPHAN_EXIT_S:g} s on:\n{log.read_text()}"
        assert "the process that started this node is gone: stopping" in log.read_text(), log.read_text()
    finally:  # whatever is left of the starter's session, the node too if it failed to end
        subprocess.run(["pkill", "-KILL", "-s", str(starter.pid)], check=False)
        starter.wait(10)
