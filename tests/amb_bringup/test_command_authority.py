"""Only the stabilizer may command the coils (issue #28): on the graph the driver knows its command
source (``command_source`` /amb_stabilizer, set by ``amb_graph``). Another publisher of
/amb/currents is a FAULT naming it, found in the graph's publisher list; the driver does not start
while one is there; and each command whose ``source`` is not the stabilizer's is refused and
counted. Jazzy's rclpy gives a subscriber no publisher identity per message (under the events
executor no message info at all), so the command names its sender itself, as the stabilizer's do:
a stranger's commands are refused unless it names itself /amb_stabilizer on purpose."""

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


def test_a_foreign_publisher_is_a_fault_the_driver_waits_for_it_to_go_and_its_commands_never_act(
        controller_file, tmp_path):
    """A stranger publishing /amb/currents (with the topic's QoS) before the graph starts: the driver
    reports it, naming it, and holds sample 0. The stranger leaves and the graph starts; it comes
    back while the rotor levitates, answering every sample with 3 A on V13 and the right sample
    index, as the user in issue #28 did: it is reported again, each of its commands is refused as
    foreign (its source is not /amb_stabilizer), and the rotor does not move: within 20 um on every
    probe (the LQGi alone keeps it within a few um; one accepted 3 A command would push it further,
    a stream of them into the backup bearings)."""
    NodeGraph, GraphProbe = _env()
    from diagnostic_msgs.msg import DiagnosticArray
    from std_srvs.srv import Trigger
    from amb_msgs.msg import BearingSensors, CoilCurrents, FaultStatus
    from amb_driver.framework.diagnostics import DIAGNOSTICS_QOS
    from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS, SAMPLE_QOS

    stranger = GraphProbe("stranger")
    node = stranger.node
    faults: list = []
    positions: dict[int, np.ndarray] = {}
    driver_status: dict[str, str] = {}
    answering = {"on": False}
    publisher = node.create_publisher(CoilCurrents, "/amb/currents", SAMPLE_QOS)

    def on_sensors(m) -> None:
        positions[m.sample] = np.array(m.positions)
        if answering["on"]:
            out = CoilCurrents(sample=m.sample, header=m.header)
            out.currents = np.array([3.0, 0.0, 0.0, 0.0])
            publisher.publish(out)

    def on_diagnostics(msg) -> None:
        for st in msg.status:
            if st.hardware_id == "amb_driver":
                driver_status.update({kv.key: kv.value for kv in st.values})

    node.create_subscription(FaultStatus, "/amb/fault", faults.append, EVENT_QOS)
    node.create_subscription(BearingSensors, "/amb/sensors", on_sensors, MONITOR_QOS)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, DIAGNOSTICS_QOS)
    reported = lambda: [f for f in faults if f.code == "foreign_publisher"]  # noqa: E731
    try:
        # The driver holds sample 0 until ~/start as well: start is pressed once it has seen the
        # stranger (before that it could not know of it: DDS discovers each endpoint in its time).
        definition = amb_graph(controller_file, listeners=1, wait_for_start=True)
        processes = definition.processes()
        start = node.create_client(Trigger, "/amb_driver/start")
        with NodeGraph(processes.all, log_dir=tmp_path, stop_last=definition.stop_last) as graph:
            assert stranger.spin_until(lambda: bool(reported()), START_S), processes.driver.log_text()
            first = reported()[0]
            assert first.level == FaultStatus.FAULT and first.source == "amb_driver"
            assert first.detail.startswith("/stranger publishes /amb/currents, where only /amb_stabilizer may; "
                                           "the driver does not start while it is there"), first.detail
            assert stranger.spin_until(start.service_is_ready, START_S)
            pressed = start.call_async(Trigger.Request())
            assert stranger.spin_until(pressed.done, START_S) and pressed.result().success
            stranger.spin_for(1.0)
            assert not positions, "the driver started beside a foreign publisher"
            node.destroy_publisher(publisher)
            assert stranger.spin_until(lambda: len(positions) > 500, START_S), processes.driver.log_text()
            publisher = node.create_publisher(CoilCurrents, "/amb/currents", SAMPLE_QOS)
            answering["on"] = True
            assert stranger.spin_until(lambda: len(reported()) >= 2, START_S), processes.driver.log_text()
            began = max(positions)
            assert "its commands are refused unless they name /amb_stabilizer as their source" in reported()[1].detail
            assert stranger.spin_until(lambda: int(driver_status.get("refused_foreign", 0)) > 1000, START_S), \
                (driver_status, processes.driver.log_text())
            graph.check_alive()
            log = processes.driver.log_text()
    finally:
        stranger.close()
    assert log.count("foreign publisher /stranger on /amb/currents") == 2
    assert "sent by a node that does not name itself; only /amb_stabilizer may command" in log
    after = np.array([v for k, v in positions.items() if k >= began])
    assert len(after) > 1000 and np.abs(after).max() < 20e-6, np.abs(after).max()
    # In lockstep the driver at sample k has taken one command per sample before it: the
    # stabilizer's, never one of the stranger's as well (one report, so the two counts agree).
    assert int(driver_status["commands_accepted"]) == int(driver_status["sample"]) > 1000, driver_status
