"""Only the stabilizer may command the coils (issue #28): on the graph the driver knows its command
source (``command_source`` /amb_stabilizer, set by ``amb_graph``); any other publisher of
/amb/currents is a FAULT naming it, and the driver does not start while one is on the graph.

What is not shown here, because it cannot be done yet: refusing the foreign node's commands one by
one. Jazzy's rclpy gives a subscriber no publisher identity per message (under the events executor
no message info at all), so the driver sees the stranger but cannot tell its commands from the
stabilizer's."""

from __future__ import annotations

import numpy as np
import pytest

from amb_bringup.graph import amb_graph

pytestmark = [pytest.mark.ros, pytest.mark.slow]

START_S = 60.0


def _env():
    from amb_driver.framework.node_processes import NodeGraph
    from graph_probe import GraphProbe
    return NodeGraph, GraphProbe


def test_a_foreign_publisher_of_the_commands_is_a_fault_naming_it_and_the_driver_waits_for_it_to_go(
        controller_file, tmp_path):
    """A stranger publishing /amb/currents (with the topic's QoS) before the graph starts: the driver
    reports it, naming it, and holds sample 0; the stranger leaves and the graph starts; it comes
    back while the rotor levitates and is reported again, and the driver runs on."""
    NodeGraph, GraphProbe = _env()
    from amb_msgs.msg import BearingSensors, CoilCurrents, FaultStatus
    from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS, SAMPLE_QOS

    watcher = GraphProbe("authority_watcher")
    faults: list = []
    samples: list[int] = []
    watcher.node.create_subscription(FaultStatus, "/amb/fault", faults.append, EVENT_QOS)
    watcher.node.create_subscription(BearingSensors, "/amb/sensors", lambda m: samples.append(m.sample), MONITOR_QOS)
    stranger = GraphProbe("stranger")
    publisher = stranger.node.create_publisher(CoilCurrents, "/amb/currents", SAMPLE_QOS)
    reported = lambda: [f for f in faults if f.code == "foreign_publisher"]  # noqa: E731
    try:
        definition = amb_graph(controller_file, listeners=1)
        processes = definition.processes()
        with NodeGraph(processes.all, log_dir=tmp_path, stop_last=definition.stop_last) as graph:
            assert watcher.spin_until(lambda: bool(reported()), START_S), processes.driver.log_text()
            first = reported()[0]
            assert first.level == FaultStatus.FAULT and first.source == "amb_driver"
            assert first.detail.startswith("/stranger publishes /amb/currents, where only /amb_stabilizer may; "
                                           "the driver does not start while it is there"), first.detail
            watcher.spin_for(1.0)
            assert not samples, "the driver started beside a foreign publisher"
            stranger.node.destroy_publisher(publisher)
            assert watcher.spin_until(lambda: len(samples) > 500, START_S), processes.driver.log_text()
            publisher = stranger.node.create_publisher(CoilCurrents, "/amb/currents", SAMPLE_QOS)
            assert watcher.spin_until(lambda: len(reported()) >= 2, START_S), processes.driver.log_text()
            assert "its commands would drive the plant" in reported()[1].detail
            count = len(samples)
            assert watcher.spin_until(lambda: len(samples) > count + 500, START_S)  # it runs on
            graph.check_alive()
            log = processes.driver.log_text()
    finally:
        stranger.close()
        watcher.close()
    assert log.count("foreign publisher /stranger on /amb/currents") == 2
    assert np.all(np.diff(sorted(set(samples))) == 1)
