"""``analyze CONTROLLER.npz [--speeds 0:700:50] [--rig FILE] [--json]``: check a controller file.

Loads the controller file (format, dimensions, sample time and closed-loop stability against its
own nominal model are checked on load), then reports

- the nominal figures (eq. 2.35-2.36 against the stored design model and W_r): bandwidth,
  sensitivity peak and its ISO 14839-3 zone, robust peak;
- closed-loop stability against the rig's full-order linearization at each speed (spectral
  radius of the loop, stable when below 1), and the sensitivity figures against the rig at the
  first speed.

Exit codes: 0 stable at every speed, 1 unstable at some speed, 2 bad arguments or files.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

import control

from amb_control.analysis import (
    analyze_loop,
    controller_from_2dof,
    current_to_sensor_block,
    parse_speeds,
    rig_truth,
    stability_over_speeds,
)
from amb_control.cli.design import jsonable
from amb_driver.framework.arguments import CliParser, UsageError
from amb_control.errors import AmbControlError
from amb_control.stabilizer import load_controller_checked
from amb_driver.errors import AmbDriverError


def analyze_controller(controller_file: str, speeds_hz: Sequence[float],
                       rig_file: str | None = None) -> dict:
    """The report described in the module docstring, as a dict."""
    cf = load_controller_checked(controller_file)
    K_lq = controller_from_2dof(control.ss(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts))
    nominal = analyze_loop(cf.plant, K_lq, cf.error_bound).summary()
    truth_at = rig_truth(rig_file)
    cache: dict[float, control.StateSpace] = {}

    def truth(speed: float) -> control.StateSpace:
        if speed not in cache:
            cache[speed] = current_to_sensor_block(truth_at(speed), cf.plant.ninputs)
        return cache[speed]

    results = stability_over_speeds(K_lq, truth, speeds_hz)
    first = truth(float(speeds_hz[0]))
    if first.dt != cf.plant.dt:
        raise AmbControlError(f"the rig samples at {first.dt} s but the controller at {cf.Ts} s")
    vs_rig = analyze_loop(first, K_lq).summary()
    return {
        "controller_file": str(controller_file),
        "nominal": nominal,
        "rig": {
            "speed_hz": float(speeds_hz[0]),
            "bandwidth_hz": vs_rig["bandwidth_hz"],
            "sensitivity_peak": vs_rig["sensitivity_peak"],
            "iso_14839_zone": vs_rig["iso_14839_zone"],
        },
        "speeds": [
            {"speed_hz": r.speed_hz, "spectral_radius": r.spectral_radius, "stable": r.stable}
            for r in results
        ],
        "all_stable": all(r.stable for r in results),
    }


def _build_parser() -> argparse.ArgumentParser:
    p = CliParser(prog="analyze", description="Check a controller file against the rig.")
    p.add_argument("controller", help="controller design file (.npz)")
    p.add_argument("--speeds", default="0:700:50",
                   help="spin speeds in Hz, start:stop:step (stop included) or a comma list")
    p.add_argument("--rig", help="rig YAML file (default: the built-in spindle)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = _build_parser().parse_args(argv)
        try:
            speeds = parse_speeds(args.speeds)
        except ValueError as exc:
            raise UsageError(f"--speeds: {exc}") from exc
    except UsageError as exc:
        print(exc.report("analyze"), file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)

    try:
        report = analyze_controller(args.controller, speeds, args.rig)
    except (AmbControlError, AmbDriverError) as exc:
        print(f"analyze: {exc}", file=sys.stderr)
        return 2

    if args.json:
        print(json.dumps(jsonable(report)))
    else:
        n = report["nominal"]
        print(f"{args.controller}: nominal bandwidth {n['bandwidth_hz']:.1f} Hz, sensitivity peak "
              f"{n['sensitivity_peak']:.2f} (zone {n['iso_14839_zone']}), robust peak "
              f"{n['robust_peak']:.3f}")
        for r in report["speeds"]:
            state = "stable" if r["stable"] else "UNSTABLE"
            print(f"  {r['speed_hz']:7.1f} Hz  spectral radius {r['spectral_radius']:.6f}  {state}")
    return 0 if report["all_stable"] else 1


if __name__ == "__main__":
    sys.exit(main())
