"""Times one rectifier sample: the switched and averaged simulators' step and each controller mode's step.

The plant runs closed loop on the default circuit (table 8.1) in steady state, so the switched steps
include the dead-time pieces and the zero-crossing non-linearity they are budgeted for. Each figure
is the median over the timed samples, compared with the 100 us of a 10 kHz loop. Prints a final
JSON line {"switched_step_us_median": ..., ...}.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

try:
    from rectifier_control.controller import RectifierController
    from rectifier_control.controller_design import design_controller, load_controller_config
except ImportError:  # run from a checkout without the workspace sourced
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src" / "rectifier_control"))
    from rectifier_control.controller import RectifierController
    from rectifier_control.controller_design import design_controller, load_controller_config
from rectifier_control.circuit import load_circuit  # noqa: E402
from rectifier_control.simulator import AveragedRectifier, SwitchedRectifier  # noqa: E402

BUDGET_US = 100.0  # one sample of the 10 kHz loop (sec. 8.5.1)


def _time_loop(plant, controller, steps: int, warmup: int) -> tuple[list[float], list[float]]:
    """(plant step times, controller step times) in seconds over ``steps`` samples after ``warmup``."""
    clock = time.perf_counter
    t_plant, t_ctl = [], []
    for n in range(warmup + steps):
        m = plant.measure()
        t0 = clock()
        duty = controller.step(m)
        t1 = clock()
        plant.step(duty)
        t2 = clock()
        if n >= warmup:
            t_ctl.append(t1 - t0)
            t_plant.append(t2 - t1)
    return t_plant, t_ctl


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--warmup", type=int, default=10000, help="samples to reach steady state first")
    parser.add_argument("--config", help="rectifier YAML (circuit and controller); default: the package's")
    args = parser.parse_args(argv)

    design = design_controller(load_circuit(args.config), load_controller_config(args.config))
    circuit = design.circuit
    out: dict[str, float] = {}
    rows = []
    for fidelity, cls in (("switched", SwitchedRectifier), ("averaged", AveragedRectifier)):
        for mode in ("pi", "repetitive", "resonator"):
            plant = cls(circuit)
            plant.reset(dc_voltage=circuit.v_dc_setpoint_v)
            ctl = RectifierController(design, mode=mode)
            t_plant, t_ctl = _time_loop(plant, ctl, args.steps, args.warmup)
            if mode == "pi":
                out[f"{fidelity}_step_us_median"] = round(statistics.median(t_plant) * 1e6, 3)
                rows.append((f"{fidelity} simulator step", statistics.median(t_plant) * 1e6))
            if fidelity == "switched":
                out[f"{mode}_controller_step_us_median"] = round(statistics.median(t_ctl) * 1e6, 3)
                rows.append((f"{mode} controller step", statistics.median(t_ctl) * 1e6))
                loop = statistics.median([a + b for a, b in zip(t_plant, t_ctl)]) * 1e6
                out[f"{mode}_switched_loop_us_median"] = round(loop, 3)
                rows.append((f"{mode} + switched simulator, one sample", loop))
    for name, us in rows:
        print(f"{name:<42} median {us:8.2f} us  ({100.0 * us / BUDGET_US:5.1f} % of the {BUDGET_US:g} us budget)")
    out["budget_us"] = BUDGET_US
    out["within_budget"] = all(v < BUDGET_US for k, v in out.items() if k.endswith("_us_median"))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
