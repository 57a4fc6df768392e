"""What the node graph does in ``mode realtime`` against the reference target (issue #28), at the
rig's 10 kHz and at 5 and 2 kHz: per rate, with the stabilizer alone and with the repetitive
add-on, the fraction of samples whose command missed its deadline (it must reach the target before
the next tick) and the latency from a sample's send to its answer's arrival (median, 99th, 99.9th
percentile, worst; late answers included), as the target measures them (``ReferenceTarget.report``).

Each configuration runs for ``--seconds`` of wall time after the graph is up; the target's own late
ticks (``target_overruns``: Python pacing a 100 us tick) are printed beside them. ``loop`` is the
in-process real-time loop the issue asks for next; it is not built, so it prints null. The last
line is one JSON object: ``rates`` keyed by the rate in Hz, each with ``graph`` (``stabilizer``,
``repetitive``) and ``loop``.

Run inside ``source scripts/env.sh``: ``python benchmarks/realtime.py [--seconds 10] [--rates 10000,5000,2000]``.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def graph_on_target(rate_hz: int, seconds: float, controller: Path, addon: Path | None) -> dict:
    """The target's report of one run of the graph on it at ``rate_hz`` samples per wall second."""
    from amb_bringup.graph import amb_graph
    from amb_driver.framework.node_processes import NodeGraph

    port, host_port = free_port(), free_port()
    target = subprocess.Popen([sys.executable, "-m", "amb_driver.reference_target", "--rate-factor",
                               str(rate_hz / 10_000), "--port", str(port), "--host-port", str(host_port), "--report"],
                              stdout=subprocess.PIPE, text=True)
    definition = amb_graph(controller, addon={"design_file": str(addon), "mode": "repetitive"} if addon else None,
                           driver_parameters={"backend": "target", "mode": "realtime", "target.port": port,
                                              "target.local_port": host_port, "command_timeout_s": 600.0,
                                              "target.timeout_s": 5.0})
    processes = definition.processes()
    try:
        with NodeGraph(processes.all, log_dir=Path(tempfile.mkdtemp(prefix="bench_realtime_")),
                       stop_last=definition.stop_last) as graph:
            deadline = time.monotonic() + 120.0
            while "publishing sample 0" not in processes.driver.log_text() and time.monotonic() < deadline:
                time.sleep(0.2)
            time.sleep(seconds)
            graph.check_alive()
    finally:
        target.terminate()
        out, _ = target.communicate(timeout=30)
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="wall time per configuration once running")
    parser.add_argument("--rates", default="10000,5000,2000", help="samples per wall second, comma separated")
    args = parser.parse_args()
    from amb_bringup.experiment_designs import default_addon_pair

    controller, addon = default_addon_pair()
    rates = {}
    for rate in (int(r) for r in args.rates.split(",")):
        rates[str(rate)] = {"graph": {}, "loop": None}
        for name, design in (("stabilizer", None), ("repetitive", addon)):
            report = graph_on_target(rate, args.seconds, controller, design)
            rates[str(rate)]["graph"][name] = report
            lat = report["latency_us"]
            print(f"{rate:>6} Hz  graph, {name:<10}: missed {report['missed_fraction']:.4f} of {report['samples']} "
                  f"samples; latency median {lat['median']:.0f} us, p99 {lat['p99']:.0f}, p99.9 {lat['p999']:.0f}, "
                  f"worst {lat['worst']:.0f}; target overruns {report['target_overruns']}", flush=True)
    print(json.dumps({"seconds": args.seconds, "rates": rates}))


if __name__ == "__main__":
    main()
