"""``identify``: closed-loop identification of the spindle (sec. 2.3-2.4), on the ROS graph or from bags.

``identify run [--rig FILE] [--controller FILE] [--out DIR] [--seed N] [--json]``
    Runs each experiment of the identification plan on the ROS graph: driver, stabilizer (with
    ``excitation_lockstep``) and recorder as separate processes in lockstep, one graph per
    experiment, each recorded into its own bag under ``DIR/bags``. Then runs the offline pipeline
    on the bags and writes the model file, the plots and ``identification.json`` into DIR.

``identify bag BAG... [--order N] [--reduce n] [--out DIR] [--json]``
    The offline pipeline on recorded bags: high-order ARX (eq. 2.7-2.8), balanced truncation,
    frequency response (eq. 2.10-2.12), W_r (eq. 2.13-2.14), tip dynamics (eq. 2.22-2.24).

With ``--json`` the last line on stdout is one JSON object with ``model_file``, ``samples``,
``order_high``, ``order_reduced`` and ``unstable_poles``. Progress goes to stderr. Exit codes: 0
done, 1 an experiment or the identification failed, 2 bad arguments or unusable bags.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from amb_driver.cli.arguments import CliParser, UsageError
from amb_driver.cli.experiment import default_controller_file, ensure_controller
from amb_driver.node_processes import NodeGraph, NodeProcess, NodeStartError
from amb_ident.bags import bag_status
from amb_ident.errors import AmbIdentError, BagError

SETTLE_S = 0.2   # simulated time the stabilized rotor settles before an experiment starts
TAIL_SAMPLES = 50  # the driver runs on past the experiment so its last currents are answered


def log(msg: str) -> None:
    print(f"[identify] {msg}", file=sys.stderr, flush=True)


def record_on_graph(controller_file: Path, recorder_params: dict[str, Any], n_samples: int,
                    bag_path: Path, *, seed: int = 0, rig_file: str = "", spin_hz: float = 0.0,
                    log_dir: Path | None = None, timeout_s: float = 900.0) -> Path:
    """Run one recorded experiment of ``n_samples`` on a fresh lockstep graph; returns the bag.

    The experiment starts at a fixed sample after settling, so the same seed gives the same bag.
    """
    Ts = float(recorder_params.get("sample_time_s", 1e-4))
    start = int(round(SETTLE_S / Ts))
    driver = NodeProcess("amb_driver", "amb_driver_node", {
        "seed": seed, "rig_file": rig_file, "max_samples": start + n_samples + TAIL_SAMPLES,
        "wait_for_subscribers": 2, "spin_setpoint_hz": float(spin_hz)})
    stabilizer = NodeProcess("amb_control", "amb_stabilizer_node", {
        "controller_file": str(controller_file), "use_sim_time": True, "excitation_lockstep": True})
    recorder = NodeProcess("amb_ident", "ident_recorder_node", {
        **recorder_params, "duration_s": n_samples * Ts, "bag_path": str(bag_path),
        "autostart": True, "start_sample": start, "exit_when_done": True, "use_sim_time": True})
    t0 = time.monotonic()
    with NodeGraph([driver, stabilizer, recorder], log_dir=log_dir) as graph:
        code = None
        while code is None:
            code = recorder.wait(0.5)
            if code is None:
                if not stabilizer.running() or (driver.process.poll() not in (None, 0)):
                    graph.check_alive()
                if driver.process.poll() == 0 and recorder.wait(10.0) is None:
                    raise NodeStartError("the driver finished but the recorder never completed its "
                                         f"bag:\n{recorder.log_text()[-2000:]}")
                if time.monotonic() - t0 > timeout_s:
                    raise NodeStartError(f"experiment into {bag_path} timed out after {timeout_s:.0f} s")
        if code != 0:
            raise NodeStartError(f"ident_recorder_node exited with code {code}:\n{recorder.log_text()[-2000:]}")
    status = bag_status(bag_path)
    if not status.finalized:
        raise NodeStartError(f"bag {bag_path} was not finalized: {'; '.join(status.problems)}")
    log(f"  {bag_path.name}: {n_samples} samples in {time.monotonic() - t0:.1f} s wall")
    return bag_path
