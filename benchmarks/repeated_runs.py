"""Lockstep runs one after another in one runner process: each run's wall time, which must not grow.

``experiment run table3`` makes eight graph runs from one process, each with its own runner node
(``amb_driver.framework.experiment_runner``). A runner that leaves anything of itself behind makes
every later run slower: before its events executor was shut down at exit (268220d and earlier),
this printed 3.6, 4.0, 7.1, 18.2 and 35.8 s, the fifth run 9.9 times the first; since, 4.6, 3.9,
3.7, 3.3 and 3.5 s (2026-12-21, two cores). It prints each run's wall time and the last one's ratio
to the first.

Run inside ``source scripts/env.sh``: ``python benchmarks/repeated_runs.py [--runs 5] [--samples
3000]`` (about 5 s per run on two cores); the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

from amb_bringup.experiment_designs import default_controller_file, ensure_controller
from amb_bringup.graph_run import run_on_graph


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--samples", type=int, default=3000)
    args = parser.parse_args()
    controller = ensure_controller(default_controller_file())
    walls = []
    for i in range(args.runs):
        t0 = time.monotonic()
        run_on_graph(controller, args.samples, label=f"run {i + 1}/{args.runs}")
        walls.append(time.monotonic() - t0)
        print(f"run {i + 1}: {walls[-1]:.1f} s wall ({args.samples / walls[-1]:.0f} samples/s)", flush=True)
    print(json.dumps({"samples": args.samples, "wall_s": [round(w, 2) for w in walls],
                      "last_over_first": round(walls[-1] / walls[0], 2)}))


if __name__ == "__main__":
    main()
