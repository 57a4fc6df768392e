"""The designs an experiment runs with, made on first use with the ``design`` tool: the
commissioning LQGi from the rig, the add-on experiments' pair (an LQGi and its add-ons from the rig
reduced to 32 states with W_r bounding its error at standstill) and a second LQGi for the swaps."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


from amb_driver.framework.node_processes import NodeStartError, executable_path


def default_controller_file() -> Path:
    root = Path(os.environ.get("AMB_WORKSPACE", Path.cwd()))
    return root / "results" / "lqgi_rig.npz"


def ensure_controller(path: Path, log=sys.stderr) -> Path:
    """Design the default LQGi from the rig if ``path`` does not exist yet."""
    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    model = path.with_name("model_rig.npz")
    design = str(executable_path("amb_control", "design"))
    print(f"[experiment] no controller file at {path}; designing one from the rig", file=log)
    for cmd in ([design, "reduce-rig", "--out", str(model)],
                [design, "lqgi", "--model", str(model), "--out", str(path)]):
        _run_tool(cmd)
    return path


# The add-on experiments' default pair. Add-ons must be robust against W_r (eq. 3.8) to go live, and
# no add-on is against the commissioning model's W_r (it covers the gyroscopic change up to 350 Hz
# and exceeds 1 at the harmonics); so, as after an identification at standstill, their LQGi and
# add-ons come from the rig reduced to 32 states with W_r bounding its error at 0 Hz.
ADDON_MODEL_ARGS = ["--order", "32", "--bound-speeds", "0"]


# The second stabilizer of `experiment swap`: the same model, a stiffer position weight.
SECOND_LQGI_PARAMS = {"position_weight": 0.05}


def _run_tool(cmd: list[str]) -> None:
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise NodeStartError(f"{' '.join(cmd)} failed:\n{done.stdout}\n{done.stderr}")


def default_addon_pair(log=sys.stderr) -> tuple[Path, Path]:
    """``results/lqgi_addon_rig.npz`` and ``results/addon_rig.npz``, designed if missing."""
    root = default_controller_file().parent
    model, controller, addon = root / "model_addon_rig.npz", root / "lqgi_addon_rig.npz", root / "addon_rig.npz"
    design = str(executable_path("amb_control", "design"))
    if not controller.is_file():
        root.mkdir(parents=True, exist_ok=True)
        print(f"[experiment] designing the add-on experiments' LQGi at {controller}", file=log)
        _run_tool([design, "reduce-rig", "--out", str(model), *ADDON_MODEL_ARGS])
        _run_tool([design, "lqgi", "--model", str(model), "--out", str(controller)])
        addon.unlink(missing_ok=True)
    return controller, ensure_addon(addon, controller, log)


def design_model_of(controller: Path, what: str) -> str:
    """The model file ``controller`` was designed from (its provenance), to design ``what`` from."""
    from amb_control.stabilizer import load_controller_checked

    model = load_controller_checked(controller).metadata.get("provenance", {}).get("model_file")
    if not model or not Path(model).is_file():
        raise NodeStartError(f"{controller}: its model file {model!r} is not there to design {what} from")
    return model


def design_beside(controller: Path, kind: str, design, what: str, log=sys.stderr) -> Path:
    """``<kind>_<controller>.npz`` beside ``controller``, made by ``design(model, controller, out,
    log=)`` from the controller's model when missing or older than the controller."""
    out = controller.with_name(f"{kind}_{controller.stem}.npz")
    if out.is_file() and out.stat().st_mtime >= controller.stat().st_mtime:
        return out
    print(f"[experiment] designing {what} for {controller} at {out}", file=log, flush=True)
    design(design_model_of(controller, what), str(controller), str(out),
           log=lambda line: print(f"[design {kind}] {line}", file=log, flush=True))
    return out


def second_controller(controller: Path, log=sys.stderr) -> Path:
    """A second LQGi for the same model as ``controller`` (``SECOND_LQGI_PARAMS``), designed if missing."""
    import yaml

    out = controller.with_name(controller.stem + "_b.npz")
    if out.is_file() and out.stat().st_mtime >= controller.stat().st_mtime:
        return out
    model = design_model_of(controller, "a second LQGi")
    params = out.with_suffix(".yaml")
    params.write_text(yaml.safe_dump({"lqgi": SECOND_LQGI_PARAMS}))
    print(f"[experiment] designing a second LQGi at {out} ({SECOND_LQGI_PARAMS})", file=log)
    _run_tool([str(executable_path("amb_control", "design")), "lqgi", "--model", model, "--params", str(params),
               "--out", str(out)])
    return out


def ensure_addon(path: Path, controller: Path, log=sys.stderr) -> Path:
    """Design the add-on file (all three internal models) for ``controller`` if ``path`` does not exist yet."""
    if path.is_file():
        return path
    model = design_model_of(controller, "an add-on")
    design = str(executable_path("amb_control", "design"))
    print(f"[experiment] no add-on file at {path}; designing one for {controller}", file=log)
    first = path.with_name(path.stem + "_repetitive.npz")
    second = path.with_name(path.stem + "_peak.npz")
    steps = ([design, "repetitive", "--model", str(model), "--controller", str(controller), "--out", str(first)],
             [design, "peak", "--model", str(model), "--controller", str(controller), "--inversion", str(first),
              "--out", str(second)],
             [design, "phase_comp", "--model", str(model), "--controller", str(controller), "--inversion",
              str(second), "--out", str(path)])
    for cmd in steps:
        _run_tool(cmd)
    for tmp in (first, second):
        tmp.unlink(missing_ok=True)
    return path


#: How many of the spin's harmonics a spin-matched peak filter holds (the shipped one: 100-400 Hz).
MATCHED_PEAK_HARMONICS = 4


def matched_period_samples(spin_hz: float, Ts: float, longest: int = 2000) -> int:
    """The fewest samples N >= 2 whose base frequency fs / N has ``spin_hz`` as a whole multiple (the
    peak filter's harmonics sit on multiples of fs / N, eq. 3.12): 100 at 100 Hz, 200 at 150 Hz."""
    for n in range(2, longest + 1):
        h = spin_hz * n * Ts
        if h >= 1.0 - 1e-9 and abs(h - round(h)) < 1e-6:
            return n
    raise NodeStartError(f"spin {spin_hz:g} Hz: no period of up to {longest} samples has it as a harmonic")


def spin_matched_peak(addon_file: Path, controller: Path, spin_hz: float, log=sys.stderr) -> Path:
    """An add-on file with the inversion filter (and other internal models) of ``addon_file`` and a
    peak filter on the first ``MATCHED_PEAK_HARMONICS`` harmonics of ``spin_hz``, designed next to it
    if missing or older than it: the add-on an experiment at a spin the shipped filter misses runs."""
    from amb_control.stabilizer import load_controller_checked

    out = addon_file.with_name(f"{addon_file.stem}_peak{spin_hz:g}.npz")
    if out.is_file() and out.stat().st_mtime >= addon_file.stat().st_mtime:
        return out
    Ts = load_controller_checked(controller).Ts
    peaks = ",".join(f"{h * spin_hz:g}" for h in range(1, MATCHED_PEAK_HARMONICS + 1))
    print(f"[experiment] designing a peak add-on on {peaks} Hz at {out}", file=log)
    _run_tool([str(executable_path("amb_control", "design")), "peak", "--model", design_model_of(controller, "a peak add-on"),
               "--controller", str(controller), "--inversion", str(addon_file),
               "--period-samples", str(matched_period_samples(spin_hz, Ts)), "--peaks-hz", peaks, "--out", str(out)])
    return out
