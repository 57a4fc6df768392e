"""``rectifier_sync``: what the rectifier's add-ons do when the sampling is not synchronized with the source.

``rectifier_sync [--config YAML] [--modes repetitive,resonator] [--offsets-hz 0.001,0.02,0.05,-0.05]
[--seconds 60] [--json]``

For each add-on and source frequency offset, offline on the averaged plant (eq. 8.4): the loop runs
synchronized at the design frequency for 1 s under the add-on, then the source moves by the offset
(``closed_loop.source_offset_run``). Without the synchronism check the add-on runs on, and the table
gives the time until the input current first exceeds twice its synchronized peak (the loop
diverging) and the peak over ``--seconds``; with the check (the controller as the node runs it) the
add-on is faded out to ``pi``, and the table gives the sample it happened at and the peak over 2 s.
The bench of sec. 8.5.1 synchronized PWM and sampling with the source; ``docs/architecture.md``
quotes these figures.

Exit codes: 0 done, 1 the design failed, 2 bad arguments or configuration.
"""

from __future__ import annotations

import json
import math
import sys

from amb_driver.framework.arguments import CliParser, UsageError
from rectifier_control.circuit import load_circuit
from rectifier_control.closed_loop import source_offset_run
from rectifier_control.controller_design import MODES, design_controller, load_controller_config
from rectifier_control.errors import CircuitConfigError, RectifierError

ADDONS = tuple(m for m in MODES if m != "pi")
CHECKED_S = 2.0


def _float_list(text: str, name: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{name}: expected comma-separated numbers, got {text!r}") from None
    if not values or not all(math.isfinite(v) and abs(v) <= 1.0 for v in values):
        raise UsageError(f"{name}: accepted values are finite offsets within [-1, 1] Hz, got {text!r}")
    return values


def main(argv: list[str] | None = None) -> int:
    p = CliParser(prog="rectifier_sync", description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("--config", help="rectifier YAML (circuit and controller); default: the package's")
    p.add_argument("--modes", default=",".join(ADDONS), help=f"add-ons to run (default {','.join(ADDONS)})")
    p.add_argument("--offsets-hz", default="0.001,0.02,0.05,-0.05",
                   help="source frequency offsets from the design's, Hz (default 0.001,0.02,0.05,-0.05)")
    p.add_argument("--seconds", type=float, default=60.0, help="seconds run off synchronism (default 60)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    try:
        args = p.parse_args(argv)
        modes = [m for m in args.modes.split(",") if m]
        if not modes or any(m not in ADDONS for m in modes):
            raise UsageError(f"--modes: accepted values are {', '.join(ADDONS)}, got {args.modes!r}")
        offsets = _float_list(args.offsets_hz, "--offsets-hz")
        if not (math.isfinite(args.seconds) and 0.1 <= args.seconds <= 600.0):
            raise UsageError(f"--seconds: accepted range [0.1, 600] s, got {args.seconds:g}")
        design = design_controller(load_circuit(args.config), load_controller_config(args.config))
    except UsageError as err:
        print(err.report("rectifier_sync"), file=sys.stderr)
        return 2
    except (CircuitConfigError, OSError) as err:
        print(f"rectifier_sync: {err}", file=sys.stderr)
        return 2
    except RectifierError as err:
        print(f"rectifier_sync: {err}", file=sys.stderr)
        return 1

    f0 = design.circuit.source_frequency_hz
    print(f"Add-ons off synchronism (averaged plant, designed for {f0:g} Hz; source moved after 1 s synchronized)")
    print(f"  {'add-on':<11}{'source Hz':>11}{'ppm':>7}{'synced peak A':>15}"
          f"{'unchecked: 2x peak after':>26}{'peak A':>8}{'checked: off at sample':>24}{'peak A':>8}")
    rows = []
    for mode in modes:
        for off in offsets:
            f = f0 + off
            free = source_offset_run(design, mode, f, args.seconds, checked=False)
            guarded = source_offset_run(design, mode, f, CHECKED_S)
            t = free.divergence_s()
            off_at = guarded.run.mode.index("pi") if "pi" in guarded.run.mode else None
            rows.append({"mode": mode, "frequency_hz": f, "offset_hz": off,
                         "synchronized_peak_a": free.synchronized_peak_a,
                         "unchecked": {"divergence_s": t, "peak_a": free.peak_a, "seconds": args.seconds},
                         "checked": {"fallback_sample": off_at, "peak_a": guarded.peak_a, "seconds": CHECKED_S,
                                     "mode_after": guarded.mode_after}})
            div = f"{t:.1f} s" if t is not None else f"not in {args.seconds:g} s"
            print(f"  {mode:<11}{f:>11.4f}{1e6 * off / f0:>+7.0f}{free.synchronized_peak_a:>15.2f}{div:>26}"
                  f"{free.peak_a:>8.2f}{'-' if off_at is None else off_at:>24}{guarded.peak_a:>8.2f}", flush=True)
    if args.json:
        print(json.dumps({"design_frequency_hz": f0, "runs": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
