"""Start-up of a node graph: the wall time of a 10-sample lockstep run, with and without the shipped
Fast DDS discovery profile, side by side; each node module's import time; and the same graph's
lockstep rate.

``graph_start_s``: ``amb_bringup.graph_run.run_on_graph`` from its call to its return (every
node process started, discovered, 10 samples in lockstep, stopped in order) for driver, stabilizer,
repetitive add-on and fault monitor. Each run is its own process, with
``FASTRTPS_DEFAULT_PROFILES_FILE`` pointing at ``config/fastdds_graph.xml`` (``profile``) or
unset (``fastdds_defaults``); the two alternate, ``--repeats`` times each, and the medians and
their ratio are printed. ``import_s``: ``python -c "import <node module>"`` per node, median of
three, beside ``import control`` (python-control, which no node imports). ``graph_steps_per_s``:
the same graph run for ``--rate-samples`` samples, the rate the driver reports (median of three).

Run inside ``source scripts/env.sh``: ``python benchmarks/graph_startup.py [--repeats 5]``; the
last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

RUN = """
import sys, time
from amb_bringup.experiment_designs import default_addon_pair
from amb_bringup.graph_run import run_on_graph
controller, addon = default_addon_pair()
t0 = time.monotonic()
run = run_on_graph(controller, int(sys.argv[1]), addon={"mode": "repetitive", "design_file": str(addon)},
                   monitor={}, label="startup")
print(time.monotonic() - t0, run.steps_per_s)
"""

NODE_MODULES = {
    "amb_driver_node": "amb_driver.nodes.driver_node",
    "amb_stabilizer_node": "amb_control.nodes.stabilizer_node",
    "amb_addon_node": "amb_control.nodes.addon_node",
    "fault_monitor_node": "amb_control.nodes.fault_monitor_node",
    "amb_bag_recorder_node": "amb_driver.nodes.bag_recorder_node",
    "python-control (peer)": "control",
}



def graph_run(profile: Path | None, n_samples: int = 10) -> tuple[float, float]:
    """(wall s of run_on_graph, steps/s the driver reports) in a process of its own."""
    env = {k: v for k, v in os.environ.items() if k != "FASTRTPS_DEFAULT_PROFILES_FILE"}
    if profile is not None:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
    done = subprocess.run([sys.executable, "-c", RUN, str(n_samples)], env=env, capture_output=True, text=True,
                          timeout=600)
    if done.returncode != 0:
        raise RuntimeError(done.stderr[-2000:])
    wall, rate = done.stdout.strip().splitlines()[-1].split()
    return float(wall), float(rate)


def import_s(module: str) -> float:
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-c", f"import {module}"], check=True)
    return time.monotonic() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--rate-samples", type=int, default=10_000)
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats: must be at least 1")
    if args.rate_samples < 1000:
        parser.error("--rate-samples: must be at least 1000")

    from amb_driver.framework.qos import fastdds_profile_path

    profile = fastdds_profile_path()
    runs: dict[str, list[float]] = {"profile": [], "fastdds_defaults": []}
    for _ in range(args.repeats):
        runs["profile"].append(graph_run(profile)[0])
        runs["fastdds_defaults"].append(graph_run(None)[0])
    medians = {k: statistics.median(v) for k, v in runs.items()}
    for k, v in runs.items():
        print(f"graph start, {k}: median {medians[k]:.2f} s (runs {', '.join(f'{x:.2f}' for x in v)})")
    imports = {name: statistics.median(import_s(m) for _ in range(3)) for name, m in NODE_MODULES.items()}
    for name, s in imports.items():
        print(f"import {name}: {s:.2f} s")
    rate = statistics.median(graph_run(profile, args.rate_samples)[1] for _ in range(3))
    print(f"lockstep rate, driver + stabilizer + add-on + monitor: {rate:.0f} steps/s")
    print(json.dumps({"graph_start_s_profile": round(medians["profile"], 3),
                      "graph_start_s_fastdds_defaults": round(medians["fastdds_defaults"], 3),
                      "ratio": round(medians["profile"] / medians["fastdds_defaults"], 3),
                      "import_s": {k: round(v, 3) for k, v in imports.items()},
                      "graph_steps_per_s": round(rate, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
