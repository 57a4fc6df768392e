"""Every node of the toolkit publishes its health on /diagnostics (diagnostic_msgs), named after
itself, with its counters, while its loop has not even started (the timer runs on wall time)."""

import pytest

from amb_driver.framework.node_processes import NodeGraph, NodeProcess
from diagnostic_msgs.msg import DiagnosticArray
from graph_probe import GraphProbe
from rectifier_control.cli.rectifier_design import write_design

pytestmark = pytest.mark.ros

EXPECTED_KEYS = {
    "amb_driver": {"mode", "sample", "safe_state", "commands_accepted", "commands_refused", "commands_late",
                   "commands_missing", "injected_faults"},
    "amb_stabilizer": set(),
    "amb_addon": set(),
    "amb_reference": {"published", "refused_samples", "spin_mismatches"},
    "amb_fault_monitor": {"samples_judged", "level", "residual_threshold_m", "armed", "refused_inputs"},
    "amb_ident_recorder": {"experiments_finished", "recording"},
    "rectifier_driver": {"mode", "sample", "safe_state", "commands_accepted"},
    "rectifier_controller": {"mode", "samples_answered", "refused_inputs"},
}


def test_every_node_reports_its_health(controller_file, tmp_path):
    write_design(tmp_path / "rectifier.npz")
    nodes = [
        NodeProcess("amb_driver", "amb_driver_node", {"wait_for_subscribers": 50}),
        NodeProcess("amb_control", "amb_stabilizer_node", {"controller_file": str(controller_file)}),
        NodeProcess("amb_control", "amb_addon_node", {"mode": "off"}),
        NodeProcess("amb_control", "amb_reference_node", {}),
        NodeProcess("amb_control", "fault_monitor_node", {"controller_file": str(controller_file)}),
        NodeProcess("amb_ident", "ident_recorder_node", {"bag_path": str(tmp_path / "bag")}),
        NodeProcess("rectifier_control", "rectifier_driver_node", {"wait_for_subscribers": 50}),
        NodeProcess("rectifier_control", "rectifier_controller_node", {"design_file": str(tmp_path / "rectifier.npz")}),
    ]
    probe = GraphProbe("diagnostics_probe")
    seen = {}
    probe.node.create_subscription(DiagnosticArray, "/diagnostics",
                                   lambda m: seen.update({s.hardware_id: s for s in m.status}), 50)
    try:
        with NodeGraph(nodes, log_dir=tmp_path) as graph:
            ok = probe.spin_until(lambda: set(EXPECTED_KEYS) <= set(seen), 60.0)
            graph.check_alive()
            assert ok, f"no /diagnostics from {set(EXPECTED_KEYS) - set(seen)}"
    finally:
        probe.close()
    for node, keys in EXPECTED_KEYS.items():
        status = seen[node]
        assert status.name.startswith(f"{node}: ") and status.message
        assert keys <= {kv.key for kv in status.values}, (node, [kv.key for kv in status.values])
        assert status.level[0] in (0, 1), (node, status.message)  # OK or WARN: nothing is wrong yet
