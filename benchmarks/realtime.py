"""What the node graph in ``mode realtime`` and the real-time loop do against the reference target (issue #28), at the
rig's 10 kHz and at 5 and 2 kHz: per rate, with the stabilizer alone and with the repetitive
add-on, the fraction of samples whose command missed its deadline (it must reach the target before
the next tick) and the latency from a sample's send to its answer's arrival (median, 99th, 99.9th
percentile, worst; late answers included), as the target measures them (``ReferenceTarget.report``).

``loop`` is the real-time loop (``ros2 run amb_bringup realtime_loop``: the stabilizer and the
repetitive add-on hosted as nodes in one process, their cores stepped in the loop's own process
with no ROS in it), measured the same way right after the graph at each rate (its own compute
times and overruns are in its /diagnostics); ``--loop-priority`` and ``--loop-cpu`` give the
loop's thread SCHED_FIFO and a CPU (the target gets the other CPU at a higher priority), ``--poll``
makes it poll for samples.

With ``--record`` the loop runs again beside the bag recorder writing every topic
(``loop_recording``). ``bare`` is the same loop with no ROS in its process (``RealtimeLoop`` with the LQGi and the
repetitive runtime alone, no second interpreter thread): what this machine allows any Python loop.

Each configuration runs for ``--seconds`` of wall time after it is up, and the target is stopped
before its host, so the host's shutdown leaves no unanswered ticks in the figures (it once did: 2-4
points of the misses at 2 kHz). The target's own late ticks (``target_overruns``: a Python process
pacing 100 us ticks, behind its clock; the host still gets one period from each sample's send) are
printed beside them. The last line is one JSON object: ``rates`` keyed by
the rate in Hz, each with ``graph`` (``stabilizer``, ``repetitive``), ``loop``, ``bare`` and, with
``--record``, ``loop_recording``.

Run inside ``source scripts/env.sh``: ``python benchmarks/realtime.py [--seconds 10] [--rates 10000,5000,2000]
[--loop-priority 50 --loop-cpu 1 --poll] [--record]``.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def graph_on_target(rate_hz: int, seconds: float, controller: Path, addon: Path | None) -> dict:
    """The target's report of one run of the graph on it at ``rate_hz`` samples per wall second."""
    from amb_bringup.graph import amb_graph
    from amb_driver.framework.node_processes import NodeGraph

    port, host_port = free_port(), free_port()
    target = target_process(rate_hz, port, host_port)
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
            return target_report(target)
    finally:
        if target.poll() is None:
            target.kill()


def target_report(target: subprocess.Popen) -> dict:
    """Stop the target (SIGTERM) and return its report: before the host stops, so that the host's
    own shutdown leaves no unanswered ticks in the figures."""
    if target.poll() is None:
        target.terminate()
    out, _ = target.communicate(timeout=30)
    return json.loads(out.strip().splitlines()[-1])


#: The reference target's final-poll window (``--target-spin-us``), us: set by ``main``.
TARGET_SPIN_US = 10.0


def target_process(rate_hz: int, port: int, host_port: int, *more: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "amb_driver.reference_target", "--rate-factor",
                             str(rate_hz / 10_000), "--port", str(port), "--host-port", str(host_port), "--report",
                             "--spin-us", str(TARGET_SPIN_US), *more], stdout=subprocess.PIPE, text=True)


def loop_on_target(rate_hz: int, seconds: float, controller: Path, addon: Path, priority: int, cpu: int,
                   poll: bool, record: bool = False, poll_window_us: int = 0) -> dict:
    """The target's report of one run of the real-time loop on it; with ``record``, beside the bag
    recorder writing every topic (the loop waits for it)."""
    from amb_bringup.graph import GraphNode, loop_host
    from amb_driver.framework.node_processes import NodeGraph

    port, host_port = free_port(), free_port()
    pinned = ("--priority", str(min(priority + 10, 99)), "--cpu", str(1 - cpu)) if priority and cpu in (0, 1) else ()
    target = target_process(rate_hz, port, host_port, "--start-on-answer", *pinned)
    logs = Path(tempfile.mkdtemp(prefix="bench_loop_"))
    loop = loop_host(controller, addon={"mode": "repetitive", "design_file": str(addon)}, target_port=port,
                     local_port=host_port, loop_parameters={
                         "target.timeout_s": 5.0, "rt_priority": priority, "cpu_affinity": cpu, "rt_poll": poll,
                         "rt_poll_window_us": poll_window_us,
                         "wait_for_subscribers": int(record)}).process()
    recorder = [GraphNode("amb_driver", "amb_bag_recorder_node", "amb_bag_recorder", {
        "bag_path": str(logs / "bag"), "description": "{}", "use_sim_time": False}).process()] if record else []
    try:
        with NodeGraph(recorder + [loop], log_dir=logs, stop_last=len(recorder)):
            deadline = time.monotonic() + 120.0
            while "real-time loop on" not in loop.log_text() and time.monotonic() < deadline:
                time.sleep(0.2)
            time.sleep(seconds)
            if not loop.running():
                raise RuntimeError(f"the loop stopped:\n{loop.log_text()}")
            return target_report(target)
    finally:
        if target.poll() is None:
            target.kill()


class BareStabilizer:
    """The bare loop's stabilizer: the LQGi of the controller file alone, no node around it."""

    def __init__(self, controller: Path) -> None:
        from amb_control.stabilizer import BumplessTransfer, LQGiController, load_controller_robust

        self.transfer = BumplessTransfer(LQGiController(load_controller_robust(str(controller), expected_Ts=1e-4)))
        self.u = np.zeros(4)

    def answer(self, k, positions, correction, addon_mode):
        return self.transfer.step(positions, correction, out=self.u)


class BareAddon:
    """The bare loop's add-on: the repetitive runtime of the design file, from rest."""

    def __init__(self, addon: Path) -> None:
        from amb_control.addons.registry import addon_plugin

        plugin = addon_plugin("repetitive")
        self.runtime = plugin.runtime(plugin.load(str(addon), expected_Ts=1e-4),
                                      {spec.name: spec.default for spec in plugin.parameters})
        self.c = np.zeros(4)

    def correct(self, sample, currents):
        from amb_driver.closed_loop import LoopSample

        loop_sample = LoopSample(sample.k, sample.encoder_angle, sample.spin_hz, currents)
        return self.runtime.step(sample.positions, None, out=self.c, sample=loop_sample), "repetitive"


def bare_loop(port: int, host_port: int, seconds: float, controller: Path, addon: Path, priority: int, cpu: int,
              poll: bool, poll_window_us: int = 0) -> None:
    """The child of ``bare_loop_on_target``: ``RealtimeLoop`` with the LQGi and the add-on, no ROS."""
    import threading

    from amb_driver.framework.scheduling import RealtimeScheduling
    from amb_driver.realtime_loop import RealtimeLoop
    from amb_driver.rig import load_rig
    from amb_driver.target_backend import LinkSettings, TargetBackend, TargetLink

    link = TargetLink(LinkSettings(port=port, local_port=host_port, timeout_s=5.0))
    link.poll, link.poll_window_s = poll, poll_window_us * 1e-6 or None
    loop = RealtimeLoop(TargetBackend(load_rig(), link), BareStabilizer(controller), BareAddon(addon),
                        scheduling=RealtimeScheduling(priority, (cpu,) if cpu >= 0 else ()))
    stop, started = threading.Event(), threading.Event()
    timer = threading.Timer(seconds, stop.set)
    timer.start()
    threading.Thread(target=lambda: started.wait() and print("started", flush=True), daemon=True).start()
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
    loop.run(stop, started)
    timer.cancel()


def bare_loop_on_target(rate_hz: int, seconds: float, controller: Path, addon: Path, priority: int, cpu: int,
                        poll: bool, poll_window_us: int = 0) -> dict:
    """The target's report of the loop with no ROS in its process: the floor of this machine."""
    port, host_port = free_port(), free_port()
    pinned = ("--priority", str(min(priority + 10, 99)), "--cpu", str(1 - cpu)) if priority and cpu in (0, 1) else ()
    target = target_process(rate_hz, port, host_port, "--start-on-answer", *pinned)
    child = subprocess.Popen([sys.executable, __file__, "--bare-child", json.dumps(
        [port, host_port, seconds + 60.0, str(controller), str(addon), priority, cpu, poll, poll_window_us])],
        stdout=subprocess.PIPE, text=True)
    try:
        if child.stdout.readline().strip() != "started":
            raise RuntimeError("the bare loop did not start")
        time.sleep(seconds)
        return target_report(target)
    finally:
        child.terminate()
        child.wait(timeout=30)
        if target.poll() is None:
            target.kill()


def print_row(rate: int, name: str, report: dict) -> None:
    lat = report["latency_us"]
    print(f"{rate:>6} Hz  {name:<18}: missed {report['missed_fraction']:.4f} of {report['samples']} "
          f"samples; latency median {lat['median']:.0f} us, p99 {lat['p99']:.0f}, p99.9 {lat['p999']:.0f}, "
          f"worst {lat['worst']:.0f}; target overruns {report['target_overruns']}", flush=True)


def main() -> None:
    global TARGET_SPIN_US
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="wall time per configuration once running")
    parser.add_argument("--rates", default="10000,5000,2000", help="samples per wall second, comma separated")
    parser.add_argument("--loop-priority", type=int, default=0, help="the loop thread's SCHED_FIFO priority (0: normal)")
    parser.add_argument("--loop-cpu", type=int, default=-1, help="the loop thread's CPU (-1: any)")
    parser.add_argument("--poll", action="store_true", help="the loop polls for samples instead of sleeping")
    parser.add_argument("--record", action="store_true",
                        help="also the loop beside the bag recorder writing every topic (loop_recording)")
    parser.add_argument("--poll-window-us", type=int, default=0,
                        help="with --poll: the loop sleeps until this long before the next sample is due, then "
                             "polls (0: polls throughout)")
    parser.add_argument("--only", default="graph,loop,bare",
                        help="which configurations to run, comma separated, of graph, loop and bare")
    parser.add_argument("--target-spin-us", type=float, default=TARGET_SPIN_US,
                        help="how long before its tick the reference target polls instead of sleeping, us")
    parser.add_argument("--bare-child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    TARGET_SPIN_US = args.target_spin_us
    if args.bare_child:
        port, host_port, seconds, controller, addon, priority, cpu, poll, window = json.loads(args.bare_child)
        bare_loop(port, host_port, seconds, Path(controller), Path(addon), priority, cpu, poll, window)
        return
    from amb_bringup.experiment_designs import default_addon_pair

    controller, addon = default_addon_pair()
    only = set(args.only.split(","))
    if not only <= {"graph", "loop", "bare"}:
        parser.error(f"--only: {args.only!r}; accepted: graph, loop and bare, comma separated")
    rates = {}
    for rate in (int(r) for r in args.rates.split(",")):
        rates[str(rate)] = {}
        for name, design in (("stabilizer", None), ("repetitive", addon)) if "graph" in only else ():
            report = graph_on_target(rate, args.seconds, controller, design)
            rates[str(rate)].setdefault("graph", {})[name] = report
            print_row(rate, f"graph, {name}", report)
        if "loop" in only:
            report = loop_on_target(rate, args.seconds, controller, addon, args.loop_priority, args.loop_cpu,
                                    args.poll, poll_window_us=args.poll_window_us)
            rates[str(rate)]["loop"] = report
            print_row(rate, "loop, repetitive", report)
        if args.record and "loop" in only:
            report = loop_on_target(rate, args.seconds, controller, addon, args.loop_priority, args.loop_cpu,
                                    args.poll, record=True, poll_window_us=args.poll_window_us)
            rates[str(rate)]["loop_recording"] = report
            print_row(rate, "loop, recording", report)
        if "bare" in only:
            report = bare_loop_on_target(rate, args.seconds, controller, addon, args.loop_priority, args.loop_cpu,
                                         args.poll, args.poll_window_us)
            rates[str(rate)]["bare"] = report
            print_row(rate, "bare loop (no ROS)", report)
    print(json.dumps({"seconds": args.seconds, "target_spin_us": TARGET_SPIN_US, "rates": rates}))


if __name__ == "__main__":
    main()
