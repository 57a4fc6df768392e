"""``rectifier_design [--config YAML] --out FILE [--json]``: design the rectifier controller (the
LQR + PI loops of sec. 8.4.1 and 8.4.4, the repetitive add-on of eq. 8.12-8.17 and the resonator of
eq. 8.18-8.25) from the circuit and controller configuration and write the design file that
``rectifier_controller_node`` loads (``design_file``). It reports each add-on's small-gain figure
and the chokes for which that condition still holds with this design (``choke_tolerance.choke_tolerance``).

Exit codes: 0 written, 1 the design failed, 2 bad arguments or configuration.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from amb_driver.framework.arguments import CliParser, run_command
from rectifier_control.circuit import load_circuit, read_config
from rectifier_control.choke_tolerance import choke_tolerance
from rectifier_control.controller_design import (
    RectifierControllerDesign, design_controller, load_controller_config,
)
from rectifier_control.design_file import save_rectifier_design
from rectifier_control.errors import CircuitConfigError, RectifierError


def write_design(out: str | Path, config_path: str | None = None) -> tuple[RectifierControllerDesign, dict]:
    """Design from the YAML at ``config_path`` (None: the package's rectifier.yaml), write ``out``."""
    data, source = read_config(config_path)
    design = design_controller(load_circuit(config_path), load_controller_config(config_path))
    path = save_rectifier_design(out, design, data, {"tool": "rectifier_design", "config": source})
    figures = {"design_file": str(path), "repetitive_small_gain": design.repetitive.small_gain,
               "resonator_small_gain": design.resonator.small_gain,
               "v_dc_setpoint_v": design.circuit.v_dc_setpoint_v, "config": source}
    return design, figures


def tolerance_figures(design: RectifierControllerDesign) -> dict:
    """The chokes for which each add-on's small-gain condition holds (``choke_tolerance.choke_tolerance``)."""
    tolerance = choke_tolerance(design)
    return {"repetitive_inductance_range_h": tolerance.repetitive_h,
            "resonator_inductance_range_h": tolerance.resonator_h,
            "inductance_scan_h": [f * tolerance.nominal_h for f in tolerance.limits]}


def _inductance_range(span: tuple[float | None, float | None] | None, scan: list[float]) -> str:
    """Where an add-on's small-gain condition holds, for the text report ('4.71 to beyond 50 mH')."""
    if span is None:
        return "none, not even the nominal choke"
    lo = f"{span[0] * 1e3:.3g}" if span[0] is not None else f"below {scan[0] * 1e3:.3g}"
    hi = f"{span[1] * 1e3:.3g}" if span[1] is not None else f"beyond {scan[1] * 1e3:.3g}"
    return f"{lo} to {hi} mH"


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="rectifier_design", description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="rectifier YAML (circuit and controller); default: the package's")
    parser.add_argument("--out", required=True, help="design file to write (.npz)")
    parser.add_argument("--json", action="store_true", help="print one JSON object with the figures")
    return run_command("rectifier_design", lambda: _design(parser.parse_args(argv)),
                       bad_input=(CircuitConfigError,), failures=(RectifierError,))


def _design(args) -> int:
    """Write the design file ``args`` ask for and print its figures."""
    design, figures = write_design(args.out, args.config)
    figures.update(tolerance_figures(design))
    if args.json:
        print(json.dumps(figures))
    else:
        print(f"rectifier design written to {figures['design_file']}: small-gain figures "
              f"{figures['repetitive_small_gain']:.3f} (repetitive, eq. 8.11) and "
              f"{figures['resonator_small_gain']:.3f} (resonator, eq. 8.22)")
        scan = figures["inductance_scan_h"]
        print(f"  chokes for which the condition holds: repetitive "
              f"{_inductance_range(figures['repetitive_inductance_range_h'], scan)}, resonator "
              f"{_inductance_range(figures['resonator_inductance_range_h'], scan)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
