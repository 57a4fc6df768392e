"""How soon the driver names a foreign publisher of /amb/currents (issue #28 asks for 0.5 s): a
driver and stabilizer levitating on the graph (``command_source`` /amb_stabilizer), then, in this
process, a stranger node creates a publisher of /amb/currents; the time from that call to this
process hearing the driver's ``foreign_publisher`` FAULT, ``--repeats`` times (the publisher
destroyed and made again each time, 2 s apart). DDS discovery of the new endpoint is most of it;
the driver looks at the graph every 50 ms.

Run inside ``source scripts/env.sh``: ``python benchmarks/command_authority.py [--repeats 10]``.
The last line is one JSON object: ``detect_s`` (each), ``median_s``, ``worst_s``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()

    from amb_msgs.msg import BearingSensors, CoilCurrents, FaultStatus
    from amb_bringup.experiment_designs import default_controller_file, ensure_controller
    from amb_bringup.graph import amb_graph
    from amb_driver.framework.node_processes import NodeGraph
    from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS, SAMPLE_QOS
    from graph_probe import GraphProbe

    controller = ensure_controller(default_controller_file())
    probe = GraphProbe("stranger")
    node = probe.node
    faults: list = []
    samples: list[int] = []
    node.create_subscription(FaultStatus, "/amb/fault", faults.append, EVENT_QOS)
    node.create_subscription(BearingSensors, "/amb/sensors", lambda m: samples.append(m.sample), MONITOR_QOS)
    definition = amb_graph(controller, listeners=1)
    detect = []
    try:
        with NodeGraph(definition.processes().all, stop_last=definition.stop_last):
            if not probe.spin_until(lambda: len(samples) > 1000, 120):
                raise SystemExit("the graph never came up")
            for _ in range(args.repeats):
                seen = len([f for f in faults if f.code == "foreign_publisher"])
                made = time.monotonic()
                publisher = node.create_publisher(CoilCurrents, "/amb/currents", SAMPLE_QOS)
                if not probe.spin_until(lambda seen=seen: len([f for f in faults if f.code == "foreign_publisher"]) > seen,
                                        30):
                    raise SystemExit("the driver never reported the stranger")
                detect.append(time.monotonic() - made)
                print(f"foreign publisher named after {detect[-1] * 1e3:.0f} ms", flush=True)
                node.destroy_publisher(publisher)
                probe.spin_for(2.0)
    finally:
        probe.close()
    print(json.dumps({"detect_s": detect, "median_s": statistics.median(detect), "worst_s": max(detect)}))


if __name__ == "__main__":
    main()
