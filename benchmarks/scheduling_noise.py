"""How often this machine takes the CPU away from a thread that never sleeps (issue #28): the
pauses a spinning Python loop sees, per second, longer than 20-200 us, for the thread alone, under
SCHED_FIFO (where permitted), and beside a second thread spinning an rclpy executor with a 10 ms
timer in the same process (what the in-process loop's executor costs it through the interpreter's
lock, at the loop's 50 us switch interval). A 10 kHz loop misses its deadline for about every pause
longer than its slack. The last line is one JSON object keyed by the case.

Run inside ``source scripts/env.sh``: ``python benchmarks/scheduling_noise.py [--seconds 5]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time

import numpy as np

THRESHOLDS_US = (20, 30, 50, 70, 100, 200)


def pauses(seconds: float) -> dict[str, float]:
    """Pauses per second of a loop reading the clock, by threshold (us)."""
    gaps = []
    t0 = last = time.perf_counter()
    while last - t0 < seconds:
        t = time.perf_counter()
        if t - last > 20e-6:
            gaps.append(t - last)
        last = t
    g = np.array(gaps) * 1e6
    return {f">{th}us": float((g > th).sum() / seconds) for th in THRESHOLDS_US}


def beside_executor(seconds: float) -> dict[str, float]:
    import rclpy
    from rclpy.node import Node

    from amb_driver.framework.executor import graph_executor
    from amb_driver.realtime_loop import SWITCH_INTERVAL_S

    sys.setswitchinterval(SWITCH_INTERVAL_S)
    rclpy.init()
    node = Node("scheduling_noise")
    executor = graph_executor()
    executor.add_node(node)
    node.create_timer(0.01, lambda: None)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)

    thread = threading.Thread(target=spin)
    thread.start()
    try:
        return pauses(seconds)
    finally:
        stop.set()
        thread.join()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    out = {"alone": pauses(args.seconds)}
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
        out["sched_fifo"] = pauses(args.seconds)
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError) as err:
        out["sched_fifo"] = f"not permitted: {err}"
    out["beside_executor"] = beside_executor(args.seconds)
    for case, figures in out.items():
        print(f"{case:>16}: {figures}", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
