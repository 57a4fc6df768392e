"""The adaptive feedforward add-on (ch. 5): MIMO (or SISO) AFC of the spin and chosen harmonics,
with T of eq. 5.7 on a speed grid in its design file (``amb_control.afc``).

The design file holds the LQGi loop seen from the correction (``CorrectionLoop`` of the identified
model with the LQGi, for the LTI-equivalent checks) and T for both objectives on a uniform grid
(eq. 5.22-5.23), sealed with its figures. Before a setting (``afc.objective``, ``afc.harmonics``,
``afc.gain``, ``afc.coupling``, ``afc.band_low_hz``, ``afc.band_high_hz``) goes live, its LTI
equivalent (eq. 5.15-5.19) must be stable at every spin of its band, checked every
``check_step_hz`` of the design: ``runtime`` refuses it otherwise, naming the spin where it fails,
and the add-on node rejects the change. Outside the band the weights are held.

``design afc --model M --controller K [--objective u|y] [--harmonics 1,2] [--gain MU]
[--band 30:520] [--speeds 5:520:5] [--grid-step-hz 1] [--plot F.png] --out F [--json]`` prints, per frequency of the analysis grid,
the largest stable gain of the MIMO and the SISO law on the identified model (``max_stable_gain``)
and on the rig's true linearization at that spin (``max_stable_gain_true``: the SISO verdict
follows the sign of Re eig T, which the gyroscopic rig shares with the model), and the
convergence time at the chosen gain (``convergence_time_s``).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from amb_control.addons.plugin import AddonPlugin, AddonRuntime, DesignOutcome, Progress, load_design_pair
from amb_control.afc import (COUPLINGS, OBJECTIVES, AdaptiveFeedforward, AfcSettings, CorrectionLoop,
                             TransferGrid, convergence, first_unstable_spin, is_stable, max_stable_gain,
                             sensitivity_peaks)
from amb_control.errors import ControllerFileError, DesignError
from amb_driver.framework.arguments import UsageError
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_ident.model_file import (arrays_sha256, check_format, expect_sample_time, finite_or_none, matrix_field,
                                  read_npz, sample_time_field, seal_holds, write_npz)

KIND = "afc_design"
FORMAT_VERSION = 1
DEFAULTS = AfcSettings()


class AfcFileError(ControllerFileError):
    """An AFC design file is missing, malformed, edited after writing, or for another sample time."""


@dataclass(frozen=True)
class AfcDesign:
    """What an AFC design file holds: the correction loop (identified model with the LQGi), T for
    each objective on the grid, the spin step of the live check, and the metadata (figures,
    provenance with ``controller_sha256``)."""

    loop: CorrectionLoop
    grids: dict[str, TransferGrid]
    check_step_hz: float
    metadata: dict[str, Any]

    @property
    def Ts(self) -> float:
        return self.loop.Ts


def parse_harmonics(text: str, name: str = "afc.harmonics") -> tuple[int, ...]:
    """``"1,2"`` to ``(1, 2)``; ``DesignError`` naming ``name`` and the accepted form."""
    try:
        values = tuple(int(v) for v in str(text).split(",") if v.strip())
    except ValueError:
        values = ()
    if not values or any(v < 1 for v in values) or len(set(values)) != len(values):
        raise DesignError(f"{name}: got {text!r}; accepted: distinct integers >= 1 separated by commas "
                          "(1 is the spin), e.g. '1' or '1,2'")
    return values


def settings_of(values: Mapping[str, Any]) -> AfcSettings:
    """The setting of the add-on node's ``afc.*`` parameters (by their spec names)."""
    return AfcSettings(values["objective"], parse_harmonics(values["harmonics"]), float(values["gain"]),
                       values["coupling"], (float(values["band_low_hz"]), float(values["band_high_hz"])))


def save_afc_design(path: str | os.PathLike, design: AfcDesign) -> Path:
    loop = design.loop
    arrays = {"Ts": np.array(loop.Ts), "loop_A": loop.A, "loop_B": loop.B, "loop_Cu": loop.C_u,
              "loop_Cy": loop.C_y}
    for objective, grid in design.grids.items():
        arrays[f"T_{objective}_re"] = grid.values.real.reshape(len(grid.values), -1)
        arrays[f"T_{objective}_im"] = grid.values.imag.reshape(len(grid.values), -1)
    arrays = {k: np.asarray(v, float) for k, v in arrays.items()}
    steps = {o: g.step_hz for o, g in design.grids.items()}
    meta = {**design.metadata, "kind": KIND, "format_version": FORMAT_VERSION, "sample_time_s": loop.Ts,
            "grid_step_hz": steps, "check_step_hz": design.check_step_hz}
    meta.pop("seal_sha256", None)
    meta["seal_sha256"] = arrays_sha256(arrays, {"grid_step_hz": steps, "check_step_hz": design.check_step_hz})
    return write_npz(path, arrays, meta)


def load_afc_design(path: str | os.PathLike, expected_Ts: float | None = None) -> AfcDesign:
    """Read and validate an AFC design file: format, seal (arrays with the grid and check steps),
    sample time, shapes, a stable loop (plain numpy: the node loads it while the rotor spins)."""
    err = AfcFileError
    arrays, meta = read_npz(path, err)
    check_format(meta, KIND, FORMAT_VERSION, path, err)
    steps, check_step = meta.get("grid_step_hz"), meta.get("check_step_hz")
    if not seal_holds(meta.get("seal_sha256"), arrays, {"grid_step_hz": steps, "check_step_hz": check_step}):
        raise err(f"{path}: the arrays and grid steps do not match the checksum written with them "
                  "(file edited or damaged)")
    Ts = sample_time_field(arrays, meta, path, err)
    expect_sample_time(Ts, expected_Ts, path, err)
    A = matrix_field(arrays, "loop_A", (None, None), path, err)
    n = A.shape[0]
    if A.shape != (n, n):
        raise err(f"{path}: 'loop_A' must be square, got {A.shape}")
    B = matrix_field(arrays, "loop_B", (n, None), path, err)
    p = B.shape[1]
    loop = CorrectionLoop(A, B, matrix_field(arrays, "loop_Cu", (p, n), path, err),
                          matrix_field(arrays, "loop_Cy", (p, n), path, err), Ts)
    if not loop.spectral_radius() < 1.0:
        raise err(f"{path}: the LQGi loop it holds is not stable (a pole on or outside |z| = 1)")
    if not isinstance(check_step, (int, float)) or isinstance(check_step, bool) or not check_step > 0:
        raise err(f"{path}: check_step_hz = {check_step!r}; must be a number > 0 (Hz)")
    if not isinstance(steps, dict) or set(steps) != set(OBJECTIVES):
        raise err(f"{path}: grid_step_hz must map each objective ({', '.join(OBJECTIVES)}) to its step, Hz")
    grids = {}
    for objective in OBJECTIVES:
        step = steps[objective]
        if not isinstance(step, (int, float)) or isinstance(step, bool) or not step > 0:
            raise err(f"{path}: grid_step_hz.{objective} = {step!r}; must be a number > 0 (Hz)")
        re = matrix_field(arrays, f"T_{objective}_re", (None, p * p), path, err)
        im = matrix_field(arrays, f"T_{objective}_im", (re.shape[0], p * p), path, err)
        if re.shape[0] < 2:
            raise err(f"{path}: T_{objective} needs at least two grid nodes")
        grids[objective] = TransferGrid(float(step), (re + 1j * im).reshape(-1, p, p))
    return AfcDesign(loop, grids, float(check_step), meta)


def require_setting(design: AfcDesign, settings: AfcSettings, path="the design") -> None:
    """Refuse (``DesignError`` with the spin) a setting whose LTI equivalent is unstable somewhere
    in its band, or whose band leaves the design's grid."""
    grid = design.grids[settings.objective]
    top = max(settings.harmonics) * settings.band_hz[1]
    if top > grid.top_hz:
        raise DesignError(f"afc: harmonic {max(settings.harmonics)} at band_high_hz {settings.band_hz[1]:g} Hz "
                          f"is {top:g} Hz, beyond {path}'s grid (to {grid.top_hz:g} Hz)")
    spin = first_unstable_spin(design.loop, grid, settings, design.check_step_hz)
    if spin is not None:
        raise DesignError(
            f"afc: {settings.coupling} on {settings.objective} with harmonics "
            f"{','.join(map(str, settings.harmonics))} and gain {settings.gain:g} 1/s is unstable at "
            f"{spin:g} Hz spin (its LTI equivalent, eq. 5.15-5.19, on {path}'s model: a pole on or "
            f"outside |z| = 1); the band {settings.band_hz[0]:g}-{settings.band_hz[1]:g} Hz must be stable "
            f"throughout: lower afc.gain or narrow the band")


def t_figures(T: np.ndarray) -> dict[str, Any]:
    """Why a SISO law is stable or not at a frequency (sec. 5.4.1): the smallest real part of T's
    eigenvalues (the averaged SISO law C' = -mu T C / 2 is stable iff it is positive), the phase of
    T's diagonal against +-90 degrees, and the coupling the SISO form ignores (sigma_max of T's
    off-diagonal part over that of its diagonal)."""
    diag = np.diag(np.diag(T))
    return {"min_real_eig_T": float(np.linalg.eigvals(T).real.min()), "sigma_max": float(np.linalg.norm(T, 2)),
            "diagonal_phase_deg": [round(float(np.degrees(np.angle(d))), 2) for d in np.diag(T)],
            "coupling": float(np.linalg.norm(T - diag, 2) / np.linalg.norm(diag, 2))}


def design_afc(model_file: str, controller_file: str, out: str, *, settings: AfcSettings = DEFAULTS,
               grid_step_hz: float = 1.0, check_step_hz: float = 5.0,
               speeds_hz=tuple(range(5, 521, 5)), rig_file: str | None = None, log: Progress = lambda s: None) -> dict:
    """Design the AFC for the LQGi loop of ``controller_file`` on ``model_file``, write ``out``,
    return the figures (module docstring)."""
    from amb_control.analysis import open_rig
    from amb_control.stabilizer import file_sha256

    started = time.monotonic()
    cf, model = load_design_pair(model_file, controller_file)
    loop = CorrectionLoop.of_controller(cf)
    top = 0.5 / cf.Ts * (1.0 - 1e-9)   # to Nyquist: any harmonic of any band the rig can spin to
    grids = {o: TransferGrid.of_loop(loop, o, grid_step_hz, top) for o in OBJECTIVES}
    interpolation = {o: grids[o].interpolation_error(loop, o) for o in OBJECTIVES}
    log(f"T (eq. 5.7) on {len(grids['u'].values)} nodes every {grid_step_hz:g} Hz to {top:g} Hz; "
        f"interpolation error (eq. 5.22) u {interpolation['u']:.2%}, y {interpolation['y']:.2%}")
    design = AfcDesign(loop, grids, float(check_step_hz), {})
    require_setting(design, settings, model_file)
    rig = open_rig(rig_file)
    grid = grids[settings.objective]
    speeds = [float(v) for v in speeds_hz]
    if max(speeds) * max(settings.harmonics) > grids["u"].top_hz:
        raise UsageError(f"--speeds: {max(speeds):g} Hz times harmonic {max(settings.harmonics)} is beyond "
                         f"Nyquist ({grids['u'].top_hz:g} Hz)")
    gains: dict[str, dict[str, float]] = {c: {} for c in COUPLINGS}
    gains_true: dict[str, dict[str, float]] = {c: {} for c in COUPLINGS}
    times: dict[str, float | None] = {}
    why: dict[str, dict[str, Any]] = {}
    peaks: dict[str, dict[str, float]] = {}
    for spin in speeds:
        truth = rig.linearize(float(spin))
        rig_loop = CorrectionLoop.of(truth.A, truth.B, truth.C, truth.D, cf.Ac, cf.Bc, cf.Cc, cf.Ts)
        key = f"{spin:g}"
        f0 = float(spin) * settings.harmonics[0]
        why[key] = {**t_figures(grid.at(f0)),
                    "min_real_eig_T_true": float(np.linalg.eigvals(rig_loop.response([f0], settings.objective)[0])
                                                 .real.min())}
        near = np.linspace(0.8 * f0, 1.2 * f0, 40)  # even: f0 itself, the internal model's pole, left out
        if not settings.band_hz[0] <= spin <= settings.band_hz[1]:
            near = near[:0]
        if len(near) and is_stable(loop, grid, settings, float(spin)):
            S, T = sensitivity_peaks(loop, grid, settings, float(spin), near)
            peaks[key] = {"sensitivity": float(S.max()), "complementary": float(T.max())}
        for coupling in COUPLINGS:
            s = replace(settings, coupling=coupling)
            gains[coupling][key] = max_stable_gain(loop, grid, s, float(spin))
            # the AFC runs the design's T; the plant it runs on is the rig at that spin
            gains_true[coupling][key] = max_stable_gain(rig_loop, grid, s, float(spin))
        times[key] = finite_or_none(convergence(loop, grid, settings, float(spin)).time_s)  # None: unstable
        log(f"  {spin:g} Hz: largest stable gain MIMO {gains['mimo'][key]:.3g} (rig {gains_true['mimo'][key]:.3g}), "
            f"SISO {gains['siso'][key]:.3g} (rig {gains_true['siso'][key]:.3g}) 1/s; "
            f"convergence {times[key] if times[key] is not None else math.inf:.3g} s at {settings.gain:g} 1/s")
    siso_unstable = [float(k) for k, v in gains["siso"].items() if v == 0.0]
    figures = {
        "objective": settings.objective, "harmonics": list(settings.harmonics), "gain": settings.gain,
        "band_hz": list(settings.band_hz), "grid_step_hz": grid_step_hz, "check_step_hz": check_step_hz,
        "interpolation_error": interpolation, "max_stable_gain": gains, "max_stable_gain_true": gains_true,
        "convergence_time_s": times,
        "siso_unstable_for_every_gain_hz": siso_unstable,
        "mimo_stable_where_siso_is_not_hz": [f for f in siso_unstable if gains["mimo"][f"{f:g}"] > 0.0],
        "min_real_eig_T": {k: v["min_real_eig_T"] for k, v in why.items()},
        "T": why, "sensitivity_peaks": peaks,
    }
    metadata = {"design_figures": figures, "defaults": {
        "objective": settings.objective, "harmonics": list(settings.harmonics), "gain": settings.gain,
        "coupling": settings.coupling, "band_hz": list(settings.band_hz)},
        "provenance": {"tool": "design afc", "controller_file": str(controller_file),
                       "controller_sha256": file_sha256(controller_file), "model_file": str(model_file),
                       "model_sha256": file_sha256(model_file), "rig": rig.source}}
    path = save_afc_design(out, AfcDesign(loop, grids, float(check_step_hz), metadata))
    elapsed = time.monotonic() - started
    log(f"afc design written to {path} in {elapsed:.1f} s")
    return {**figures, "addon_file": str(path), "design_s": elapsed}


class AfcPlugin(AddonPlugin):
    kind = "afc"
    summary = "adaptive feedforward of the spin and its harmonics (ch. 5)"
    needs_currents = True
    parameters = (
        ParameterSpec("objective", str, DEFAULTS.objective,
                      "e of eq. 5.2: u (inertial balancing, least current) or y (geometric centering)",
                      choices=OBJECTIVES),
        ParameterSpec("harmonics", str, "1", "harmonics of the encoder angle to cancel, e.g. '1' or '1,2'"),
        ParameterSpec("gain", float, DEFAULTS.gain, "learning gain mu of eq. 5.11, 1/s (normalized by "
                      "sigma_max(T)^2, amb_control.afc.gradient_map)", lo=1e-3, hi=1e6),
        ParameterSpec("coupling", str, DEFAULTS.coupling, "mimo (eq. 5.11 with T) or siso (eq. 5.14, T = I)",
                      choices=COUPLINGS),
        ParameterSpec("band_low_hz", float, DEFAULTS.band_hz[0], "lowest spin at which the AFC adapts, Hz",
                      lo=0.1, hi=5000.0),
        ParameterSpec("band_high_hz", float, DEFAULTS.band_hz[1], "highest spin at which the AFC adapts, Hz",
                      lo=0.1, hi=5000.0),
    )

    def add_design_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--model", required=True, help="the identified model file (.npz)")
        parser.add_argument("--controller", required=True, help="the LQGi controller file designed from it")
        parser.add_argument("--objective", choices=OBJECTIVES, default=DEFAULTS.objective)
        parser.add_argument("--harmonics", default="1", help="harmonics of the spin, e.g. 1 or 1,2")
        parser.add_argument("--gain", type=float, default=DEFAULTS.gain, help="mu of eq. 5.11, 1/s")
        parser.add_argument("--band", default=f"{DEFAULTS.band_hz[0]:g}:{DEFAULTS.band_hz[1]:g}",
                            help="spin band low:high, Hz, in which the AFC adapts and must be stable")
        parser.add_argument("--grid-step-hz", type=float, default=1.0, help="spacing of T's grid (eq. 5.23)")
        parser.add_argument("--check-step-hz", type=float, default=5.0,
                            help="spin step of the live stability check of a setting")
        parser.add_argument("--speeds", default="5:520:5",
                            help="spins (Hz) of the reported largest stable gains, start:stop:step or a list")
        parser.add_argument("--rig", help="rig YAML file of the true linearization (default: the built-in spindle)")
        parser.add_argument("--plot", help="write fig. 5.3 as this rig has it (largest stable gains) to this image")

    def design(self, args: argparse.Namespace, log: Progress) -> DesignOutcome:
        try:
            lo, hi = (float(v) for v in args.band.split(":"))
            settings = AfcSettings(args.objective, parse_harmonics(args.harmonics, "--harmonics"), args.gain,
                                   "mimo", (lo, hi))
        except ValueError as exc:
            raise UsageError(f"--band {args.band!r}: expected low:high in Hz") from exc
        except DesignError as exc:
            raise UsageError(str(exc)) from exc
        from amb_control.analysis import parse_speeds

        try:
            speeds = parse_speeds(args.speeds)
        except ValueError as exc:
            raise UsageError(f"--speeds: {exc}") from exc
        for name in ("grid_step_hz", "check_step_hz"):
            value = getattr(args, name)
            if not (math.isfinite(value) and value > 0):
                raise UsageError(f"--{name.replace('_', '-')} {value}: must be a number > 0 (Hz)")
        result = design_afc(args.model, args.controller, args.out, settings=settings,
                            grid_step_hz=args.grid_step_hz, check_step_hz=args.check_step_hz,
                            speeds_hz=speeds, rig_file=args.rig, log=log)
        if args.plot:
            from amb_control.addon_plots import plot_afc_analysis
            result["plot"] = str(plot_afc_analysis(result, args.plot))
        unstable = result["siso_unstable_for_every_gain_hz"]
        text = (f"afc design written to {result['addon_file']}: MIMO on {settings.objective} at gain "
                f"{settings.gain:g} 1/s stable over {lo:g}-{hi:g} Hz; SISO unstable for every gain at "
                f"{len(unstable)} of {len(result['convergence_time_s'])} spins"
                + (f" ({min(unstable):g}-{max(unstable):g} Hz)" if unstable else ""))
        return DesignOutcome(result, text)

    def save(self, path: str | os.PathLike, design: AfcDesign) -> Path:
        return save_afc_design(path, design)

    def load(self, path: str | os.PathLike, expected_Ts: float | None = None) -> AfcDesign:
        return load_afc_design(path, expected_Ts)

    def require_live(self, design: AfcDesign, path: str | os.PathLike) -> None:
        """The file's checks are its loading's; a setting is checked by ``runtime``."""

    def runtime(self, design: AfcDesign, values: Mapping[str, Any]) -> AddonRuntime:
        settings = settings_of(values)
        require_setting(design, settings, "the design file")
        return AdaptiveFeedforward(design.grids[settings.objective], settings, design.Ts)


PLUGIN = AfcPlugin()
