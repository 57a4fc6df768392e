"""The adaptive internal model add-on (ch. 6): cascaded notches at frequencies estimated from the
disturbance observer's residual, or taken from the encoder, on a band-limited inversion filter
(``amb_control.adaptive_im``, ``amb_control.frequency_estimation``).

``design adaptive_im --model M --controller K [--band 30:300] [--width-hz 10] [--frequencies 2]
[--inversion-band 10:450] --out F [--json]`` designs F of eq. 6.5 (the smallest look-ahead m from
10 at which eq. 6.4 holds for that many notches of that width anywhere in the band), the
disturbance observer of eq. 6.6-6.7 on the model, and writes them with ``sigma_max(z^-m I - G F)``
on a half-hertz grid, so that a setting is checked against eq. 6.4 when it is asked for. ``--json``
prints the look-ahead, the frozen-frequency norm, and the band eq. 6.4 covers for one and for two
notches (``covered_band_hz``), and the rig's closed-loop spectral radius with a notch frozen at
the spin.

On the add-on node (``mode adaptive_im``): ``adaptive_im.frequency_source`` (``estimate``, the
default, reads no encoder; ``encoder``; ``fixed``), ``adaptive_im.frequencies``,
``adaptive_im.initial_hz``, ``adaptive_im.encoder_harmonics``, ``adaptive_im.width_hz``,
``adaptive_im.band_low_hz``, ``adaptive_im.band_high_hz``, ``adaptive_im.forgetting`` and
``adaptive_im.estimator_bandwidth_hz``. A setting whose band eq. 6.4 does not cover (checked every
10 Hz of frozen frequencies) is refused, naming the frequencies where it fails.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from amb_control.adaptive_im import (MAX_FREQUENCIES, SOURCES, AdaptiveImSettings, AdaptiveInternalModel,
                                     BandInversionSettings, analysis_frequencies, covered_band,
                                     frequency_tuple, frozen_condition, frozen_internal_model,
                                     harmonic_tuple, notch_radius)
from amb_control.addons.plugin import AddonPlugin, AddonRuntime, DesignOutcome, Progress, load_design_pair
from amb_control.errors import ControllerFileError, DesignError, DesignParamsFieldError
from amb_control.frequency_estimation import DisturbanceObserver
from amb_driver.framework.arguments import UsageError
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_ident.model_file import (SystemMatrices, arrays_sha256, check_format, expect_sample_time,
                                  matrix_field, read_npz, sample_time_field, seal_holds,
                                  write_npz)

KIND = "adaptive_im_design"
FORMAT_VERSION = 1
DEFAULTS = AdaptiveImSettings()
#: The frozen-frequency grid of the live check, Hz: sigma_max(z^-m I - G F) is smooth, so the
#: worst placement of a notch of several hertz lies within a few per cent of a grid node's.
CHECK_STEP_HZ = 10.0
#: The process noise of the observer's Riccati equation (Q = q B B', R = I, with u in A and y in m).
#: On the add-on pair's model the centering figures at 250 Hz are the same to 1e-3 um from 1e-10 to
#: 1e2 (the residual keeps the disturbance's lines either way); 1e-2 keeps the Riccati equation well
#: conditioned on every reduced model tried (1e-10 left a 20-state model's A - L C unstable).
PROCESS_NOISE = 1e-2


class AdaptiveImFileError(ControllerFileError):
    """An adaptive internal model design file is missing, malformed, edited or for another sample time."""


@dataclass(frozen=True)
class AdaptiveImDesign:
    """What a design file holds: F, its look-ahead m, sigma_max(z^-m I - G F) on ``sigma_freqs_hz``,
    the disturbance observer, and the metadata (figures, provenance)."""

    F: SystemMatrices
    preview: int
    sigma: np.ndarray
    sigma_step_hz: float
    observer: DisturbanceObserver
    metadata: dict[str, Any]

    @property
    def Ts(self) -> float:
        return float(self.F.dt)

    @property
    def sigma_freqs_hz(self) -> np.ndarray:
        return self.sigma_step_hz * np.arange(1, len(self.sigma) + 1)


def save_adaptive_im_design(path: str | os.PathLike, design: AdaptiveImDesign) -> Path:
    F, obs = design.F, design.observer
    arrays = {"Ts": np.array(design.Ts), "F_A": F.A, "F_B": F.B, "F_C": F.C, "F_D": F.D,
              "obs_A": obs.A, "obs_B": obs.B, "obs_C": obs.C, "obs_L": obs.L, "sigma": design.sigma[None, :]}
    arrays = {k: np.asarray(v, float) for k, v in arrays.items()}
    figures = {"preview": design.preview, "sigma_step_hz": design.sigma_step_hz}
    meta = {**design.metadata, **figures, "kind": KIND, "format_version": FORMAT_VERSION,
            "sample_time_s": design.Ts}
    meta.pop("seal_sha256", None)
    meta["seal_sha256"] = arrays_sha256(arrays, figures)
    return write_npz(path, arrays, meta)


def load_adaptive_im_design(path: str | os.PathLike, expected_Ts: float | None = None) -> AdaptiveImDesign:
    """Read and validate a design file (format, seal, sample time, shapes, stable F and observer),
    plain numpy: the node loads it while the rotor spins."""
    err = AdaptiveImFileError
    arrays, meta = read_npz(path, err)
    check_format(meta, KIND, FORMAT_VERSION, path, err)
    preview, step = meta.get("preview"), meta.get("sigma_step_hz")
    if not seal_holds(meta.get("seal_sha256"), arrays, {"preview": preview, "sigma_step_hz": step}):
        raise err(f"{path}: the arrays do not match the checksum written with them (file edited or damaged)")
    if not isinstance(preview, int) or isinstance(preview, bool) or preview < 0:
        raise err(f"{path}: preview = {preview!r}; must be an integer >= 0 (samples)")
    if not isinstance(step, (int, float)) or isinstance(step, bool) or not step > 0:
        raise err(f"{path}: sigma_step_hz = {step!r}; must be a number > 0 (Hz)")
    Ts = sample_time_field(arrays, meta, path, err)
    expect_sample_time(Ts, expected_Ts, path, err)
    A = matrix_field(arrays, "F_A", (None, None), path, err)
    n = A.shape[0]
    B = matrix_field(arrays, "F_B", (n, None), path, err)
    p = B.shape[1]
    F = SystemMatrices(A, B, matrix_field(arrays, "F_C", (p, n), path, err),
                       matrix_field(arrays, "F_D", (p, p), path, err), Ts)
    if n and np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        raise err(f"{path}: the inversion filter F is not stable")
    oA = matrix_field(arrays, "obs_A", (None, None), path, err)
    no = oA.shape[0]
    oB = matrix_field(arrays, "obs_B", (no, None), path, err)
    oC = matrix_field(arrays, "obs_C", (p, no), path, err)
    oL = matrix_field(arrays, "obs_L", (no, p), path, err)
    try:
        observer = DisturbanceObserver(oA, oB, oC, oL)
    except DesignError as exc:
        raise err(f"{path}: {exc}") from None
    sigma = matrix_field(arrays, "sigma", (1, None), path, err)[0]
    return AdaptiveImDesign(F, preview, sigma, float(step), observer, meta)


def require_setting(design: AdaptiveImDesign, settings: AdaptiveImSettings, path="the design") -> None:
    """Refuse (``DesignError``) a setting whose band eq. 6.4 does not cover, naming the frozen
    frequencies where it fails and the band the design covers."""
    fs = 1.0 / design.Ts
    if not settings.band_high_hz + settings.width_hz < 0.5 * fs:
        raise DesignError(f"adaptive_im.band_high_hz: {settings.band_high_hz:g} Hz; accepted: below the Nyquist "
                          f"frequency {0.5 * fs:g} Hz less the width")
    cond = frozen_condition(design.sigma_freqs_hz, design.sigma, (settings.band_low_hz, settings.band_high_hz),
                            settings.width_hz, settings.frequencies, design.preview, fs, CHECK_STEP_HZ)
    if not cond.holds:
        covered = design.metadata.get("design_figures", {}).get("covered_band_hz", {})
        raise DesignError(
            f"adaptive_im: {settings.frequencies} notch(es) of width {settings.width_hz:g} Hz in "
            f"{settings.band_low_hz:g}-{settings.band_high_hz:g} Hz break eq. 6.4 on {path}'s F: frozen at "
            f"{', '.join(f'{f:g}' for f in cond.worst_hz)} Hz, |L| sigma_max(z^-m I - G F) reaches "
            f"{cond.norm:.3f} (must stay below 1); the design covers {covered or 'no band'} "
            "(covered_band_hz, for its width): narrow the band or the width")


def settings_of(values: Mapping[str, Any]) -> AdaptiveImSettings:
    """The setting of the add-on node's ``adaptive_im.*`` parameters (by their spec names).

    ``initial_hz`` and ``encoder_harmonics`` may hold fewer values than ``frequencies`` (a change of
    the count alone): the missing start points spread over the band, the missing harmonics are 0
    (the injection's reference, else the start point)."""
    n = int(values["frequencies"])
    lo, hi = float(values["band_low_hz"]), float(values["band_high_hz"])
    try:
        initial = list(frequency_tuple(values["initial_hz"], "adaptive_im.initial_hz"))
        harmonics = list(harmonic_tuple(values["encoder_harmonics"], "adaptive_im.encoder_harmonics"))
        if len(initial) > n or len(harmonics) > n:
            raise DesignError(f"adaptive_im: initial_hz {values['initial_hz']!r} and encoder_harmonics "
                              f"{values['encoder_harmonics']!r} hold more values than frequencies = {n}")
        initial += [lo + (hi - lo) * (i + 1) / (n + 1) for i in range(len(initial), n)]
        harmonics += [0] * (n - len(harmonics))
        return AdaptiveImSettings(frequency_source=values["frequency_source"], frequencies=n,
                                  initial_hz=tuple(initial), encoder_harmonics=tuple(harmonics),
                                  width_hz=float(values["width_hz"]), band_low_hz=lo, band_high_hz=hi,
                                  forgetting=float(values["forgetting"]),
                                  estimator_bandwidth_hz=float(values["estimator_bandwidth_hz"]))
    except DesignParamsFieldError as exc:
        raise DesignError(f"adaptive_im.{exc.field}: {exc.reason}") from None


def _parse_band(text: str, name: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in str(text).split(":"))
    except ValueError:
        raise UsageError(f"{name} {text!r}: expected low:high in Hz") from None
    if not (0 < lo < hi):
        raise UsageError(f"{name} {text!r}: expected 0 < low < high, Hz")
    return lo, hi


def design_adaptive_im(model_file: str, controller_file: str, out: str, *,
                       settings: AdaptiveImSettings = DEFAULTS, count: int = 2,
                       inversion: BandInversionSettings | None = None, rig_speeds_hz=(50.0, 150.0, 250.0),
                       rig_file: str | None = None, log: Progress = lambda s: None) -> dict:
    """Design the adaptive internal model's F and observer for the LQGi loop of ``controller_file``
    on ``model_file`` (module docstring), write ``out``, return the figures."""
    import control

    from amb_control.addon_analysis import addon_feedback_controller, lqgi_closed_loop
    from amb_control.adaptive_im import band_weights, matching_error_sigma
    from amb_control.analysis import closed_loop_spectral_radius, current_to_sensor_block, open_rig
    from amb_control.inversion import hinf_model_matching, model_matching_plant
    from amb_control.stabilizer import file_sha256
    from amb_driver.framework import records
    from amb_ident.error_bound import frequency_response

    started = time.monotonic()
    inversion = BandInversionSettings() if inversion is None else inversion
    cf, model = load_design_pair(model_file, controller_file)
    Ts = cf.Ts
    fs = 1.0 / Ts
    G = lqgi_closed_loop(cf)
    W, Wu = band_weights(inversion, Ts)
    freqs = analysis_frequencies(Ts)
    band = (settings.band_low_hz, settings.band_high_hz)
    history = []
    for m in range(inversion.preview, inversion.max_preview + 1, inversion.preview_step):
        log(f"look-ahead m = {m}: band-limited model matching (eq. 6.5) on {inversion.low_hz:g}-"
            f"{inversion.high_hz:g} Hz")
        F, gamma = hinf_model_matching(model_matching_plant(G, m, Wu, W, inversion.floor), G.noutputs, 0.02, log)
        sigma = matching_error_sigma(G, F, m, freqs)
        cond = frozen_condition(freqs, sigma, band, settings.width_hz, count, m, fs, CHECK_STEP_HZ)
        history.append({"preview": m, "gamma": gamma, "frozen_norm": cond.norm})
        log(f"  m = {m}: gamma {gamma:.4f}; eq. 6.4 with {count} notch(es) of {settings.width_hz:g} Hz over "
            f"{band[0]:g}-{band[1]:g} Hz: {cond.norm:.4f} (worst at {cond.worst_hz} Hz)")
        if cond.holds:
            break
    else:
        raise DesignError(f"eq. 6.4 not met over {band[0]:g}-{band[1]:g} Hz up to look-ahead m = "
                          f"{inversion.max_preview}: narrow the band or the notches' width, or widen the "
                          "inversion band")
    covered = {}
    for n in (1, 2):
        found = covered_band(freqs, sigma, (inversion.low_hz, inversion.high_hz), settings.width_hz, n, m, fs,
                             CHECK_STEP_HZ)
        covered[str(n)] = list(found) if found else None
        log(f"  eq. 6.4 covers {found} Hz for {n} notch(es) of {settings.width_hz:g} Hz")
    plant = current_to_sensor_block(model.plant, G.noutputs)
    observer = DisturbanceObserver.design(plant.A, plant.B, plant.C, PROCESS_NOISE)
    obs_radius = float(np.max(np.abs(np.linalg.eigvals(observer.A_obs))))
    open_radius = float(np.max(np.abs(np.linalg.eigvals(np.asarray(plant.A)))))
    rig = open_rig(rig_file)
    rho = notch_radius(settings.width_hz, fs)
    rig_checks = []
    for spin in rig_speeds_hz:
        K = addon_feedback_controller(cf, control.ss(F.A, F.B, F.C, F.D, Ts),
                                      frozen_internal_model((float(spin),), rho, m, Ts))
        radius = closed_loop_spectral_radius(current_to_sensor_block(rig.linearize(float(spin)), G.noutputs), K)
        rig_checks.append({"spin_hz": float(spin), "spectral_radius": radius, "stable": radius < 1.0})
        log(f"  on the rig at {spin:g} Hz with the notch there: spectral radius {radius:.6f}")
    F_gain = np.linalg.norm(frequency_response(F, [100.0, 1000.0, 4000.0]), ord=2, axis=(1, 2))
    figures = {"preview": m, "gamma": gamma, "frozen_norm": cond.norm, "frozen_worst_hz": list(cond.worst_hz),
               "band_hz": list(band), "width_hz": settings.width_hz, "frequencies": count,
               "covered_band_hz": covered, "history": history, "inversion": records.to_mapping(inversion),
               "F_gain": {"100": float(F_gain[0]), "1000": float(F_gain[1]), "4000": float(F_gain[2])},
               "observer_spectral_radius": obs_radius, "open_loop_spectral_radius": open_radius,
               "rig": rig_checks, "rig_stable": all(c["stable"] for c in rig_checks)}
    metadata = {"design_figures": figures,
                "provenance": {"tool": "design adaptive_im", "controller_file": str(controller_file),
                               "controller_sha256": file_sha256(controller_file), "model_file": str(model_file),
                               "model_sha256": file_sha256(model_file), "rig": rig.source}}
    design = AdaptiveImDesign(SystemMatrices.of(F), m, sigma, float(freqs[0]), observer, metadata)
    path = save_adaptive_im_design(out, design)
    elapsed = time.monotonic() - started
    log(f"adaptive_im design written to {path} in {elapsed:.1f} s")
    return {**figures, "addon_file": str(path), "design_s": elapsed}


class AdaptiveImPlugin(AddonPlugin):
    kind = "adaptive_im"
    summary = "adaptive internal model with lattice frequency estimation, no encoder (ch. 6)"
    needs_currents = True
    parameters = (
        ParameterSpec("frequency_source", str, DEFAULTS.frequency_source,
                      "estimate (lattice on the observer's residual, no encoder), encoder (h times the spin) "
                      "or fixed (initial_hz)", choices=SOURCES),
        ParameterSpec("frequencies", int, DEFAULTS.frequencies, "number of notches (and of estimators)",
                      lo=1, hi=MAX_FREQUENCIES),
        ParameterSpec("initial_hz", str, "100", "start points of the estimators, or the fixed frequencies, Hz "
                      "(comma-separated; missing ones spread over the band)"),
        ParameterSpec("encoder_harmonics", str, "1", "per notch, h times the encoder's spin; 0: the "
                      "injection's reference frequency, else initial_hz (comma-separated)"),
        ParameterSpec("width_hz", float, DEFAULTS.width_hz, "notch width of the internal model (rho of eq. 6.1), Hz",
                      lo=0.5, hi=200.0),
        ParameterSpec("band_low_hz", float, DEFAULTS.band_low_hz, "lowest frequency a notch may take, Hz",
                      lo=1.0, hi=5000.0),
        ParameterSpec("band_high_hz", float, DEFAULTS.band_high_hz, "highest frequency a notch may take, Hz",
                      lo=1.0, hi=5000.0),
        ParameterSpec("forgetting", float, DEFAULTS.forgetting, "lambda of eq. 6.14", lo=0.9, hi=0.99999),
        ParameterSpec("estimator_bandwidth_hz", float, DEFAULTS.estimator_bandwidth_hz,
                      "notch width of the lattice estimator (theta_2), Hz", lo=0.5, hi=500.0),
    )

    def add_design_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--model", required=True, help="the identified model file (.npz)")
        parser.add_argument("--controller", required=True, help="the LQGi controller file designed from it")
        parser.add_argument("--band", default=f"{DEFAULTS.band_low_hz:g}:{DEFAULTS.band_high_hz:g}",
                            help="low:high, Hz: where the notches may go; eq. 6.4 must hold over it")
        parser.add_argument("--width-hz", type=float, default=DEFAULTS.width_hz, help="the notches' width, Hz")
        parser.add_argument("--frequencies", type=int, default=2, help="notches the band must hold at once")
        parser.add_argument("--inversion-band", default="10:450", help="low:high, Hz, of the band-pass weight of eq. 6.5")
        parser.add_argument("--rig", help="rig YAML file of the true linearization (default: the built-in spindle)")

    def design(self, args: argparse.Namespace, log: Progress) -> DesignOutcome:
        lo, hi = _parse_band(args.band, "--band")
        ilo, ihi = _parse_band(args.inversion_band, "--inversion-band")
        if not 1 <= args.frequencies <= 2:
            raise UsageError(f"--frequencies {args.frequencies}: accepted 1 or 2 (the design's check)")
        try:
            settings = AdaptiveImSettings(frequencies=1, band_low_hz=lo, band_high_hz=hi, width_hz=args.width_hz)
            inversion = BandInversionSettings(low_hz=ilo, high_hz=ihi)
        except DesignParamsFieldError as exc:
            raise UsageError(f"{exc.field}: {exc.reason}") from None
        result = design_adaptive_im(args.model, args.controller, args.out, settings=settings,
                                    count=args.frequencies, inversion=inversion, rig_file=args.rig, log=log)
        text = (f"adaptive_im design written to {result['addon_file']}: look-ahead m = {result['preview']}, eq. 6.4 "
                f"{result['frozen_norm']:.3f} (< 1) for {args.frequencies} notch(es) of {args.width_hz:g} Hz over "
                f"{lo:g}-{hi:g} Hz; covered: {result['covered_band_hz']}; rig "
                f"{'stable' if result['rig_stable'] else 'UNSTABLE'}")
        return DesignOutcome(result, text)

    def save(self, path: str | os.PathLike, design: AdaptiveImDesign) -> Path:
        return save_adaptive_im_design(path, design)

    def load(self, path: str | os.PathLike, expected_Ts: float | None = None) -> AdaptiveImDesign:
        return load_adaptive_im_design(path, expected_Ts)

    def require_live(self, design: AdaptiveImDesign, path: str | os.PathLike) -> None:
        """The file's checks are its loading's; a setting is checked by ``runtime``."""

    def runtime(self, design: AdaptiveImDesign, values: Mapping[str, Any]) -> AddonRuntime:
        settings = settings_of(values)
        require_setting(design, settings, "the design file")
        return AdaptiveInternalModel(design.F, design.preview, design.observer.fresh(), settings, design.Ts)


PLUGIN = AdaptiveImPlugin()
