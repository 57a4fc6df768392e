"""Node processes as `ros2 run` starts them: a graph's temporary log directory is removed after a
clean run and kept after a failed one."""

import shutil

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
