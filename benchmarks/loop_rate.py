"""Lockstep loop rate of the node graph against the ceiling of rclpy itself, measured side by side.

``raw_pingpong_per_s``: two bare rclpy processes, one publishing a BearingSensors message and
waiting for the CoilCurrents answer, the other answering, over the same topics' QoS
(amb_driver.framework.qos.SAMPLE_QOS). ``graph_steps_per_s``: amb_driver (simulator) and amb_stabilizer
(LQGi) in lockstep, the rate the driver reports between its first and last sample.
``graph_steps_per_s_recording``: the same graph with the bag recorder (``amb_bag_recorder``)
writing every topic into a bag. All three run in this one invocation, in turn, ``--repeats``
times each; the medians are printed, and the last line is one JSON object with them, the ratio of
the graph to the raw peer and ``recording_cost`` (1 - recording / plain; issue #8 allows 0.10).

Run inside ``source scripts/env.sh``: ``python benchmarks/loop_rate.py [--samples 20000]``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def pong() -> None:
    import rclpy
    from amb_msgs.msg import BearingSensors, CoilCurrents
    from amb_driver.framework.qos import LOCKSTEP_QOS, SAMPLE_QOS

    from amb_driver.framework.executor import graph_executor

    rclpy.init()
    node = rclpy.create_node("bench_pong")
    executor = graph_executor()
    executor.add_node(node)
    pub = node.create_publisher(CoilCurrents, "/bench/currents", SAMPLE_QOS)
    out = CoilCurrents()

    def answer(m: BearingSensors) -> None:
        out.header = m.header
        out.sample = m.sample
        out.currents = m.positions
        pub.publish(out)

    node.create_subscription(BearingSensors, "/bench/sensors", answer, LOCKSTEP_QOS)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass


def ping(n: int) -> None:
    import numpy as np
    import rclpy
    from amb_msgs.msg import BearingSensors, CoilCurrents
    from amb_driver.framework.qos import COMMAND_QOS, SAMPLE_QOS

    from amb_driver.framework.executor import graph_executor

    rclpy.init()
    node = rclpy.create_node("bench_ping")
    executor = graph_executor()
    executor.add_node(node)
    pub = node.create_publisher(BearingSensors, "/bench/sensors", SAMPLE_QOS)
    msg = BearingSensors()
    state = {"k": 0, "t0": 0.0, "t1": 0.0}
    positions = np.zeros(4)

    def send() -> None:
        msg.sample = state["k"]
        positions[0] = state["k"] * 1e-9
        msg.positions = positions
        pub.publish(msg)

    def on_answer(m: CoilCurrents) -> None:
        if m.sample != state["k"]:
            return
        state["k"] += 1
        if state["k"] == 1:
            state["t0"] = time.monotonic()
        if state["k"] > n:
            state["t1"] = time.monotonic()
            return
        send()

    node.create_subscription(CoilCurrents, "/bench/currents", on_answer, COMMAND_QOS)  # as the driver's
    while node.count_subscribers("/bench/sensors") < 1 or node.count_publishers("/bench/currents") < 1:
        executor.spin_once(timeout_sec=0.02)
    time.sleep(0.5)
    send()
    while not state["t1"]:
        executor.spin_once(timeout_sec=1.0)
    print(json.dumps({"round_trips_per_s": n / (state["t1"] - state["t0"])}))


def raw_pingpong(n: int) -> float:
    me = [sys.executable, __file__]
    peer = subprocess.Popen(me + ["--role", "pong"], stdout=subprocess.DEVNULL)
    try:
        done = subprocess.run(me + ["--role", "ping", "--samples", str(n)], capture_output=True,
                              text=True, timeout=600, check=True)
    finally:
        peer.terminate()
        peer.wait()
    return json.loads(done.stdout.strip().splitlines()[-1])["round_trips_per_s"]


def graph(n: int, controller: Path, record: bool = False) -> float:
    from amb_driver.framework.node_processes import NodeGraph, NodeProcess

    log_dir = Path(tempfile.mkdtemp(prefix="amb-bench-"))
    driver = NodeProcess("amb_driver", "amb_driver_node", {"max_samples": n, "wait_for_subscribers": 1 + record})
    stabilizer = NodeProcess("amb_control", "amb_stabilizer_node",
                             {"controller_file": str(controller), "use_sim_time": True})
    recorder = [NodeProcess("amb_driver", "amb_bag_recorder_node", {"bag_path": str(log_dir / "bag")})] if record else []
    with NodeGraph(recorder + [driver, stabilizer], log_dir=log_dir):
        code = driver.wait(timeout_s=900)
    text = driver.log_text()
    found = re.search(r"done after (\d+) samples.*?([\d.]+) steps/s", text)
    if code != 0 or not found or int(found.group(1)) != n:
        raise RuntimeError(f"the graph run failed:\n{text[-2000:]}")
    return float(found.group(2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--role", choices=("bench", "ping", "pong"), default="bench")
    parser.add_argument("--samples", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--controller", help="LQGi design file (default: results/lqgi_rig.npz, designed if missing)")
    args = parser.parse_args()
    if args.role == "pong":
        return pong()
    if args.role == "ping":
        return ping(args.samples)

    from amb_bringup.experiment_designs import default_controller_file, ensure_controller

    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    controller = Path(args.controller) if args.controller else ensure_controller(default_controller_file())
    raw, steps, recording = [], [], []
    for i in range(args.repeats):
        raw.append(raw_pingpong(args.samples))
        steps.append(graph(args.samples, controller))
        recording.append(graph(args.samples, controller, record=True))
        print(f"run {i + 1}: raw ping-pong {raw[-1]:.0f}/s, graph {steps[-1]:.0f} steps/s, "
              f"recording {recording[-1]:.0f} steps/s", flush=True)
    r, g, rec = statistics.median(raw), statistics.median(steps), statistics.median(recording)
    print(json.dumps({"graph_steps_per_s": g, "graph_steps_per_s_recording": rec, "raw_pingpong_per_s": r,
                      "ratio": g / r, "recording_cost": 1.0 - rec / g,
                      "samples": args.samples, "repeats": args.repeats}))


if __name__ == "__main__":
    main()
