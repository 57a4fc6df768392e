"""``rectifier_design [--config YAML] --out FILE [--json]``: design the rectifier controller (the
LQR + PI loops of sec. 8.4.1 and 8.4.4, the repetitive add-on of eq. 8.12-8.17 and the resonator of
eq. 8.18-8.25) from the circuit and controller configuration and write the design file that
``rectifier_controller_node`` loads (``design_file``).

Exit codes: 0 written, 1 the design failed, 2 bad arguments or configuration.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from amb_driver.cli.arguments import CliParser, UsageError
from rectifier_control.circuit import load_circuit, read_config
from rectifier_control.closed_loop import RectifierControllerDesign, design_controller, load_controller_config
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


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="rectifier_design", description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="rectifier YAML (circuit and controller); default: the package's")
    parser.add_argument("--out", required=True, help="design file to write (.npz)")
    parser.add_argument("--json", action="store_true", help="print one JSON object with the figures")
    try:
        args = parser.parse_args(argv)
        _, figures = write_design(args.out, args.config)
    except (UsageError, CircuitConfigError) as err:
        print(err.report("rectifier_design") if isinstance(err, UsageError) else f"rectifier_design: {err}",
              file=sys.stderr)
        return 2
    except RectifierError as err:
        print(f"rectifier_design: {err}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(figures))
    else:
        print(f"rectifier design written to {figures['design_file']}: small-gain figures "
              f"{figures['repetitive_small_gain']:.3f} (repetitive, eq. 8.11) and "
              f"{figures['resonator_small_gain']:.3f} (resonator, eq. 8.22)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
