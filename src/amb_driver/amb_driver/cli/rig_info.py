"""``rig_info``: describe the rig (unstable poles, bending modes and whirl, mode shapes) or export its linear model.

    rig_info [--rig FILE] [--speeds 0,700]            readable description
    rig_info --json [--rig FILE] [--speeds 0,700]     one JSON object
    rig_info --export-model FILE.npz --speed S [--rig FILE]

The JSON object holds ``sample_rate_hz``; ``unstable_poles`` (continuous-time open-loop poles with
positive real part at standstill, [re, im] in rad/s); ``modes`` (per speed, the bending modes sorted
by frequency with their whirl direction; at standstill each planar mode appears once with
``multiplicity`` 2); ``mode_shapes`` (the first two bending modes at standstill at the sensor,
actuator and tip stations, normalized so that the largest displacement along the rotor is 1).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from amb_driver.errors import AmbDriverError
from amb_driver.framework.arguments import CliParser, UsageError
from amb_driver.plant import MODE_STATIONS
from amb_driver.rig import AXES, RIG_FORMAT_VERSION, TIP_AXES, load_rig
from amb_driver.rotor import rigid_body_properties
from amb_driver.simulator import Simulator

MODEL_FORMAT_VERSION = 1


def _parse_speeds(text: str) -> list[float]:
    speeds = []
    for part in text.split(","):
        part = part.strip()
        try:
            value = float(part)
        except ValueError:
            raise UsageError(f"--speeds: {part!r} is not a number (expected e.g. 0,700)") from None
        if not math.isfinite(value) or value < 0.0:
            raise UsageError(f"--speeds: {part!r} must be a finite speed >= 0 Hz")
        speeds.append(value)
    if not speeds:
        raise UsageError("--speeds: give at least one speed, e.g. 0,700")
    return speeds


def build_parser() -> argparse.ArgumentParser:
    parser = CliParser(prog="rig_info", description="Describe the simulated AMB spindle rig or export its "
                                                  "discrete-time linear model.")
    parser.add_argument("--rig", metavar="FILE", help="rig YAML file (default: the dissertation's spindle)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--speeds", default="0,700", metavar="LIST",
                        help="comma-separated spin speeds in Hz for the mode table (default 0,700)")
    parser.add_argument("--export-model", metavar="FILE.npz",
                        help="write the discrete linear model (A, B, C, D, Ts) at --speed to FILE.npz")
    parser.add_argument("--speed", type=float, metavar="HZ", help="spin speed of the exported model, Hz")
    return parser


def describe(sim: Simulator, speeds: list[float]) -> dict:
    """The rig summary as a JSON-ready dict (poles in rad/s, frequencies in Hz)."""
    poles = sim.continuous_open_loop_poles(0.0)
    unstable = sorted((p for p in poles if p.real > 0.0), key=lambda p: (-p.real, p.imag))
    modes = []
    for s in speeds:
        flexible = [{"freq_hz": m.freq_hz, "whirl": m.whirl, "damping_ratio": m.damping_ratio,
                     "multiplicity": m.multiplicity} for m in sim.flexible_modes(s)]
        modes.append({"speed_hz": s, "flexible": flexible})
    standstill = sim.flexible_modes(0.0)[:2]
    shapes = [{"mode": i + 1, "freq_hz": m.freq_hz, **{st: m.shape[st] for st in MODE_STATIONS}}
              for i, m in enumerate(standstill)]
    props = rigid_body_properties(sim.plant.model)
    bearings = {}
    for side in ("front", "rear"):
        spec = getattr(sim.rig.bearings, side)
        g = sim.plant.gains[side]
        bearings[side] = {"position_m": spec.position_m, "current_gain_n_a": g.current_gain_n_a,
                          "negative_stiffness_n_m": g.negative_stiffness_n_m,
                          "load_capacity_n": spec.load_capacity_n}
    return {
        "rig": sim.rig.name,
        "rig_file": sim.rig.source,
        "sample_rate_hz": sim.rig.sampling.rate_hz,
        # eigenvalue round-off leaves ~1e-13 rad/s on real poles: report those as real
        "unstable_poles": [[float(p.real), 0.0 if abs(p.imag) <= 1e-9 * abs(p) else float(p.imag)]
                           for p in unstable],
        "modes": modes,
        "mode_shapes": shapes,
        "rotor": {"mass_kg": props.mass_kg, "length_m": sim.rig.rotor.length_m,
                  "cg_position_m": props.cg_position_m,
                  "retained_modes_per_plane": int(sim.plant.modal.n_modes)},
        "bearings": bearings,
    }


def _text(info: dict) -> str:
    lines = [f"rig {info['rig']} ({info['rig_file']})",
             f"sampling {info['sample_rate_hz']:g} Hz; rotor {info['rotor']['mass_kg']:.2f} kg, "
             f"{info['rotor']['length_m']:.3f} m, {info['rotor']['retained_modes_per_plane']} modes per plane "
             "(2 rigid-body)"]
    for side, b in info["bearings"].items():
        lines.append(f"{side} bearing at {b['position_m']:.3f} m: k_i = {b['current_gain_n_a']:.1f} N/A, "
                     f"k_s = {b['negative_stiffness_n_m'] / 1e6:.3f} N/um, capacity {b['load_capacity_n']:.0f} N")
    lines.append(f"open-loop unstable poles at standstill ({len(info['unstable_poles'])}):")
    for re, im in info["unstable_poles"]:
        lines.append(f"  {re:9.2f} {im:+9.2f}j rad/s  ({math.hypot(re, im) / (2 * math.pi):.1f} Hz)")
    for entry in info["modes"]:
        lines.append(f"bending modes at {entry['speed_hz']:g} Hz spin:")
        for m in entry["flexible"]:
            mult = " (x2, V and W)" if m["multiplicity"] == 2 else ""
            lines.append(f"  {m['freq_hz']:8.1f} Hz  {m['whirl']:<8}  zeta {m['damping_ratio']:.4f}{mult}")
    lines.append("mode shapes at standstill (largest displacement along the rotor = 1):")
    lines.append("  mode  freq Hz  " + "  ".join(f"{s:>14}" for s in MODE_STATIONS))
    for m in info["mode_shapes"]:
        lines.append(f"  {m['mode']:4d}  {m['freq_hz']:7.1f}  " + "  ".join(f"{m[s]:14.3f}" for s in MODE_STATIONS))
    return "\n".join(lines)


def export_model(sim: Simulator, speed_hz: float, path: Path) -> dict:
    """Write the discrete linear model at a speed as npz (A, B, C, D, Ts and JSON metadata)."""
    sys_d = sim.linearize(speed_hz)
    meta = {
        "format_version": MODEL_FORMAT_VERSION,
        "kind": "amb_rig_truth_model",
        "sample_time_s": sim.Ts,
        "spin_hz": speed_hz,
        "inputs": [f"i_{a}" for a in AXES] + [f"f_tip{a}" for a in TIP_AXES],
        "outputs": [f"y_{a}" for a in AXES] + [f"z_tip{a}" for a in TIP_AXES],
        "units": {"inputs": ["A"] * 4 + ["N"] * 2, "outputs": ["m"] * 6},
        "axes": list(AXES),
        "states": int(sys_d.nstates),
        "provenance": {"tool": "rig_info", "rig": sim.rig.name, "rig_file": sim.rig.source,
                       "rig_format_version": RIG_FORMAT_VERSION,
                       "note": "linearized about the centre with the bias current; includes amplifiers, "
                               "sensor bandwidths and one sample of computation delay on the currents"},
    }
    np.savez(path, A=np.asarray(sys_d.A), B=np.asarray(sys_d.B), C=np.asarray(sys_d.C), D=np.asarray(sys_d.D),
             Ts=np.asarray(sim.Ts), metadata=np.asarray(json.dumps(meta)))
    return meta


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        speeds = _parse_speeds(args.speeds)
        if args.export_model is not None and args.speed is None:
            raise UsageError("--export-model needs --speed S (spin speed in Hz)")
        if args.speed is not None and args.export_model is None:
            raise UsageError("--speed only applies to --export-model FILE.npz")
        if args.export_model is not None and not args.export_model.endswith(".npz"):
            raise UsageError(f"--export-model: {args.export_model!r} must end in .npz")
        if args.speed is not None and (not math.isfinite(args.speed) or args.speed < 0.0):
            raise UsageError(f"--speed: {args.speed!r} must be a finite speed >= 0 Hz")
    except UsageError as exc:
        print(exc.report(parser.prog), file=sys.stderr)
        print(parser.format_usage().rstrip(), file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    try:
        rig = load_rig(args.rig)
        sim = Simulator(rig)
        for s in speeds + ([args.speed] if args.speed is not None else []):
            if s > rig.spin.max_speed_hz:
                raise UsageError(f"speed {s:g} Hz is above the rig's max_speed_hz {rig.spin.max_speed_hz:g} Hz")
    except (AmbDriverError, FileNotFoundError, UsageError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    if args.export_model is not None:
        path = Path(args.export_model)
        try:
            meta = export_model(sim, args.speed, path)
        except OSError as exc:
            print(f"{parser.prog}: error: cannot write {path}: {exc.strerror or exc}", file=sys.stderr)
            return 2
        if args.json:
            print(json.dumps({"model_file": str(path), **meta}))
        else:
            print(f"wrote {path}: {meta['states']} states, inputs {', '.join(meta['inputs'])}; "
                  f"outputs {', '.join(meta['outputs'])}; Ts = {sim.Ts:g} s at {args.speed:g} Hz spin")
        return 0
    info = describe(sim, speeds)
    print(json.dumps(info) if args.json else _text(info))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
