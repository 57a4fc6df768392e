"""Times one simulator sample (measure + step) on the default rig with its default disturbances on.

The rotor is held levitated by a simple decentralized PD on the sensor readings so that the timed
samples exercise the nonlinear bearing law on a rotor near the centre (the case the budget is for)
and not a rotor resting on its backup bearings. Prints a final JSON line {"sim_step_us_median": ...}.

``--cut`` times a second simulator beside the first, boring (``amb_driver.cutting``, the default
cut: 20 um deep, 1.7 mm/s, 1024 surface cells), sample for sample in the same loop, and adds
``cut_step_us_median`` and their ratio ``cut_ratio`` (the issue's budget: at most 1.5).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

try:
    from amb_driver.rig import load_rig
except ImportError:  # run from a checkout without the workspace sourced
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src" / "amb_driver"))
    from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--warmup", type=int, default=2000)
    parser.add_argument("--spin-hz", type=float, default=200.0)
    parser.add_argument("--rig", default=None)
    parser.add_argument("--cut", action="store_true", help="time a boring simulator beside the plain one")
    args = parser.parse_args(argv)
    if args.cut:
        return side_by_side(args)

    sim = Simulator(load_rig(args.rig), seed=0)
    sim.set_spin(args.spin_hz, ramp_hz_per_s=float("inf"))
    controller = _levitation_law(sim)
    u = np.zeros(4)
    times = []
    clock = time.perf_counter
    for n in range(args.warmup + args.steps):
        t0 = clock()
        sample = sim.measure()
        sim.step(u)
        t1 = clock()
        u = controller(sample.positions)
        if n >= args.warmup:
            times.append(t1 - t0)
    if sim.touchdown:
        print("warning: the rotor touched down during the benchmark", file=sys.stderr)
    median_us = statistics.median(times) * 1e6
    print(f"steps={args.steps} median={median_us:.2f} us p90={np.percentile(times, 90) * 1e6:.2f} us "
          f"spin={args.spin_hz:g} Hz touchdown={sim.touchdown}")
    print(json.dumps({"sim_step_us_median": round(median_us, 3)}))
    return 0


def side_by_side(args: argparse.Namespace) -> int:
    """The plain and the cutting simulator stepped alternately in one loop, each timed."""
    from amb_driver.cutting import CuttingProcess, CuttingSettings

    rig = load_rig(args.rig)
    plain, cutting = Simulator(rig, seed=0), Simulator(rig, seed=0)
    for sim in (plain, cutting):
        sim.set_spin(args.spin_hz, ramp_hz_per_s=float("inf"))
    cutting.set_cut(CuttingProcess(CuttingSettings()))
    laws = {id(plain): _levitation_law(plain), id(cutting): _levitation_law(cutting)}
    u = {id(plain): np.zeros(4), id(cutting): np.zeros(4)}
    times: dict[int, list[float]] = {id(plain): [], id(cutting): []}
    clock = time.perf_counter
    for n in range(args.warmup + args.steps):
        for sim in ((plain, cutting) if n % 2 else (cutting, plain)):  # alternate who goes first
            t0 = clock()
            sample = sim.measure()
            sim.step(u[id(sim)])
            t1 = clock()
            u[id(sim)] = laws[id(sim)](sample.positions)
            if n >= args.warmup:
                times[id(sim)].append(t1 - t0)
    a, b = (statistics.median(times[id(s)]) * 1e6 for s in (plain, cutting))
    print(f"steps={args.steps} spin={args.spin_hz:g} Hz: plain median {a:.2f} us, cutting median {b:.2f} us "
          f"(ratio {b / a:.2f}; the cut {cutting.cut.state}, force {cutting.cut.last_force:.2f} N; "
          f"touchdown {plain.touchdown or cutting.touchdown})")
    print(json.dumps({"sim_step_us_median": round(a, 3), "cut_step_us_median": round(b, 3),
                      "cut_ratio": round(b / a, 3)}))
    return 0


def _levitation_law(sim: Simulator):
    """A discrete PD with a velocity filter per axis, gains from the bearing's linearization (eq. 2.2-2.3)."""
    gains = [sim.plant.gains["front"]] * 2 + [sim.plant.gains["rear"]] * 2
    kp = np.array([2.5 * g.negative_stiffness_n_m / g.current_gain_n_a for g in gains])
    kd = kp / (2.0 * np.pi * 60.0)
    a = np.exp(-2.0 * np.pi * 800.0 * sim.Ts)
    state = {"prev": np.zeros(4), "vel": np.zeros(4)}

    def law(y: np.ndarray) -> np.ndarray:
        vel = a * state["vel"] + (1.0 - a) * (y - state["prev"]) / sim.Ts
        state["prev"], state["vel"] = y, vel
        return -(kp * y + kd * vel)

    return law


if __name__ == "__main__":
    raise SystemExit(main())
