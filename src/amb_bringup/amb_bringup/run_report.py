"""The report of a recorded experiment: metrics, figures and ``report.md`` from the run's bags alone.

``experiment run SCENARIO.yaml --record DIR`` records each run into its own bag; this module reads
them back (``amb_bringup.run_metrics.arrays_from_bag``) and computes each run's metrics with the same
function the live runner used, so the report repeats its figures exactly. Figures: the error
amplitude spectra (figs. 3.13-3.15), a spectrogram of the front V error with the spin frequency
(figs. 5.9, 6.8, 7.10), the orbits (front and rear), the control effort (fig. 3.21) and, for a run
that cut, its bore against the commanded profile and the tip's spectrogram with the chatter onset
(sec. 4.2-4.3). The bags'
/amb/switch and /amb/fault events give the switch and fault metrics of sec. 4.4; the per-switch
transients and steady errors get their own tables. A bag that was not finalized, or lacks a topic,
is reported with what is missing, never as an exception.
No rclpy; matplotlib with the Agg backend.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from amb_driver.errors import BagError
from amb_driver.rig import AXES
from amb_bringup.run_metrics import (METRICS, RUN_KEY, RunArrays, amplitude_spectrum, arrays_from_bag, bore_of,
                                     compute_metrics, nest_by_run)
from amb_ident.errors import RunReportError

#: Runs at least this long get a spectrogram, s.
SPECTROGRAM_MIN_S = 0.5
#: Upper frequency of the spectra and spectrograms, Hz (as figs. 3.13-3.15), below Nyquist.
F_MAX_HZ = 1500.0
#: Orbit window when the rotor does not spin, s.
ORBIT_STANDSTILL_S = 0.02
#: The list-valued metrics, reported in the "Switches" section rather than in a table cell.
LIST_METRICS = ("switch_transients_um", "steady_peak_um")


@dataclass(frozen=True)
class RunSummary:
    """One bag of a report: what it holds, its metrics and what is missing from it."""

    name: str                 # the run's name from its description, else the bag's relative path
    bag: Path
    description: dict[str, Any]  # the bag's "amb.run" description ({} if it has none)
    samples: int              # n: the run's samples (description) or highest sensor sample + 1
    received: int             # sensor samples present in the bag
    touchdown: bool | None
    spin_hz: float            # median spin rate the sensors reported, Hz (NaN without sensors)
    settle_samples: int
    labels: dict[str, str]
    metrics: dict[str, Any]
    problems: list[str]
    sample_time_s: float      # Ts of the arrays: the description's, else DEFAULT_TS

    @property
    def described(self) -> bool:
        """Whether the bag carried its run description (else name, metrics and settle are unknown)."""
        return bool(self.description)


@dataclass(frozen=True)
class RunReport:
    """Everything ``report_run`` found and wrote."""

    scenario: str
    source: Path
    runs: list[RunSummary]
    metrics: dict[str, dict[str, Any]]   # run name -> metrics, for the runs with a description
    nested: dict[str, Any]               # nest_by_run(metrics)
    problems: list[str]                  # every bag's problems, each naming its bag
    report_path: Path
    figures: list[Path] = field(default_factory=list)


def metrics_json(report: RunReport) -> dict[str, Any]:
    """The report's numbers as one JSON object: scenario, metrics per run and nested by run path."""
    return {"scenario": report.scenario, "runs": report.metrics, **report.nested}


# --- finding and reading the bags -----------------------------------------------------------------

def _is_bag(path: Path) -> bool:
    return path.is_dir() and (any(path.glob("*.mcap")) or (path / "metadata.yaml").is_file())


def _is_excitation_record(bag: Path) -> bool:
    """Whether ``bag`` is an identification recorder's experiment bag without a run description."""
    from amb_driver.framework.bags import bag_custom_data
    from amb_ident.experiment_bag import EXPERIMENT_KEY

    try:
        data = bag_custom_data(bag)
    except BagError:
        return False
    return EXPERIMENT_KEY in data and RUN_KEY not in data


def find_bags(path: Path) -> tuple[list[Path], bool]:
    """The bag directories under ``path`` and whether ``path`` is itself one bag (or its .mcap)."""
    if path.is_file():
        if path.suffix != ".mcap":
            raise RunReportError(f"{path}: not a run directory, a bag directory or an .mcap file")
        return [path.parent], True
    if _is_bag(path):
        return [path], True
    bags = sorted({p.parent for p in path.rglob("*.mcap")})
    if not bags:
        raise RunReportError(f"{path}: no bags in it (no directory holding an .mcap file)")
    return bags, False


def _scenario_file_name(run_dir: Path) -> str | None:
    file = run_dir / "scenario.yaml"
    try:
        data = yaml.safe_load(file.read_text()) if file.is_file() else None
    except (OSError, yaml.YAMLError):
        return None
    if isinstance(data, dict):
        for key in ("name", "scenario"):
            if isinstance(data.get(key), str):
                return data[key]
    return None


def _finite_stretch(x: np.ndarray) -> slice:
    """The longest run of consecutive rows of ``x`` without NaN (a gap breaks a spectrum)."""
    ok = np.all(np.isfinite(x.reshape(len(x), -1)), axis=1)
    best, start, best_len = slice(0, 0), None, 0
    for i, good in enumerate(np.append(ok, False)):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start > best_len:
                best, best_len = slice(start, i), i - start
            start = None
    return best


def _summarize(bag: Path, rel: str) -> tuple[RunSummary, RunArrays]:
    arrays, desc, problems = arrays_from_bag(bag)
    settle = 0
    try:
        settle = int(desc.get("settle_samples", 0))
    except (TypeError, ValueError):
        problems.append(f"settle_samples {desc.get('settle_samples')!r} is not an integer: 0 used")
    names = [str(m) for m in desc.get("metrics", [])] if isinstance(desc.get("metrics"), list) else []
    unknown = [m for m in names if m not in METRICS]
    if unknown:
        problems.append(f"unknown metrics {', '.join(unknown)} not computed "
                        f"(accepted: {', '.join(METRICS)})")
    metrics: dict[str, Any] = {}
    if desc and names:
        try:
            metrics = compute_metrics(arrays, [m for m in names if m in METRICS], settle)
        except ValueError as err:
            problems.append(f"metrics not computed: {err}")
    spin = arrays.spin_hz[np.isfinite(arrays.spin_hz)]
    labels = desc.get("labels") if isinstance(desc.get("labels"), dict) else {}
    summary = RunSummary(
        name=str(desc.get("run") or rel), bag=bag, description=desc, samples=arrays.n,
        received=int(np.count_nonzero(np.all(np.isfinite(arrays.positions), axis=1))),
        touchdown=arrays.touchdown, spin_hz=float(np.median(spin)) if len(spin) else float("nan"),
        settle_samples=settle, labels={str(k): str(v) for k, v in labels.items()}, metrics=metrics,
        problems=problems, sample_time_s=arrays.Ts)
    return summary, arrays


# --- figures ----------------------------------------------------------------------------------

def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path) -> Path:
    plt = _pyplot()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _f_max(Ts: float) -> float:
    return min(F_MAX_HZ, 0.5 / Ts)


def plot_error_spectra(runs: Sequence[tuple[RunSummary, RunArrays]], path: Path) -> Path:
    """Figs. 3.13-3.15: amplitude spectra of the front V and W errors after settling, a panel per run."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(runs), 1, figsize=(8, 2.4 * len(runs) + 0.4), squeeze=False)
    for ax, (run, arrays) in zip(axes[:, 0], runs):
        e = arrays.errors()[run.settle_samples:, :2] * 1e6
        e = e[_finite_stretch(e)]
        for i in range(2):
            if len(e) > 1:
                f, amp = amplitude_spectrum(e[:, i], arrays.Ts)
                ax.semilogy(f, np.maximum(amp, 1e-6), lw=0.8, label=AXES[i])
        ax.set_xlim(0, _f_max(arrays.Ts))
        ax.set_ylabel("|r - y| [um]")
        ax.set_title(run.name, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("frequency [Hz]")
    return _save(fig, path)


def spectrogram(x: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times (s, segment centres), frequencies (Hz) and amplitudes (segments x frequencies) of ``x``
    in Hann-windowed segments overlapping by three quarters, scaled as ``amplitude_spectrum``."""
    n = len(x)
    nperseg = int(min(1024, 2 ** np.floor(np.log2(max(n // 8, 16)))))
    hop = max(nperseg // 4, 1)
    starts = np.arange(0, max(n - nperseg, 0) + 1, hop)
    w = np.hanning(nperseg)
    seg = np.stack([x[s:s + nperseg] for s in starts])
    seg = seg - seg.mean(axis=1, keepdims=True)
    amp = 2.0 * np.abs(np.fft.rfft(seg * w, axis=1)) / np.sum(w)
    return (starts + nperseg / 2) * Ts, np.fft.rfftfreq(nperseg, Ts), amp


def plot_spectrogram(run: RunSummary, arrays: RunArrays, path: Path) -> Path:
    """Figs. 5.9, 6.8, 7.10: the front V error's spectrum against time over the whole run, in dB
    re 1 um, with the spin frequency the sensors reported (missing samples count as zero error)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.6))
    _draw_spectrogram(fig, ax, arrays.errors()[:, 0], arrays, "|r - y| V13 [dB re 1 um]")
    ax.set_title(f"{run.name}: front V error", fontsize=9)
    ax.legend(fontsize=8, loc="upper right")
    return _save(fig, path)


def _draw_spectrogram(fig, ax, x_m: np.ndarray, arrays: RunArrays, label: str, scale: float = 1e6) -> None:
    """The spectrogram of ``x_m`` (m, or any unit with ``scale`` to the one of ``label``; missing
    samples as zero) in dB on ``ax``, with the spin frequency the sensors reported."""
    t, f, amp = spectrogram(np.nan_to_num(x_m * scale, nan=0.0), arrays.Ts)
    mesh = ax.pcolormesh(t, f, 20 * np.log10(np.maximum(amp.T, 1e-6)), shading="auto", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label=label)
    ax.plot(np.arange(arrays.n) * arrays.Ts, arrays.spin_hz, "w--", lw=1.0, label="spin (sensors)")
    ax.set_ylim(0, _f_max(arrays.Ts))
    ax.set_xlim(0, arrays.n * arrays.Ts)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("frequency [Hz]")


def orbit_window(arrays: RunArrays, stop: int) -> int:
    """Samples in the last revolution before ``stop`` (spin from the sensors), or in the last 20 ms
    at standstill."""
    spin = arrays.spin_hz[:stop]
    spin = spin[np.isfinite(spin)]
    if len(spin) and spin[-1] > 0:
        return max(int(round(1.0 / (spin[-1] * arrays.Ts))), 2)
    return max(int(round(ORBIT_STANDSTILL_S / arrays.Ts)), 2)


def plot_orbits(runs: Sequence[tuple[RunSummary, RunArrays]], path: Path) -> Path:
    """Front (V13-W13) and rear (V24-W24) orbits of y and r over the last revolution (the circles and
    ovals of sec. 3.4.4 and eq. 4.1-4.2), or the last 20 ms at standstill."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(runs), 2, figsize=(7, 3.2 * len(runs) + 0.4), squeeze=False)
    for row, (run, arrays) in zip(axes, runs):
        span = _finite_stretch(arrays.positions)
        m = min(orbit_window(arrays, span.stop), span.stop - span.start)
        y = arrays.positions[span.stop - m:span.stop] * 1e6
        r = arrays.references[span.stop - m:span.stop] * 1e6
        for ax, (v, w), where in zip(row, ((0, 1), (2, 3)), ("front", "rear")):
            ax.plot(y[:, v], y[:, w], lw=0.9, label="y")
            ax.plot(r[:, v], r[:, w], "--", lw=0.9, marker="x", markevery=[len(r) - 1], label="r")
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel(f"{AXES[v]} [um]")
            ax.set_ylabel(f"{AXES[w]} [um]")
            ax.set_title(f"{run.name}: {where}, last {m * arrays.Ts * 1e3:.1f} ms", fontsize=9)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
    return _save(fig, path)


def plot_effort(runs: Sequence[tuple[str, dict[str, float]]], path: Path) -> Path:
    """Control effort as fig. 3.21 compares it (sec. 3.4.4): the RMS current per axis after
    settling, a bar group per run."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(5.0, 1.3 * len(runs) + 2), 3.4))
    width = 0.8 / len(AXES)
    x = np.arange(len(runs))
    for i, axis in enumerate(AXES):
        ax.bar(x + (i - 1.5) * width, [e[axis] for _, e in runs], width, label=axis)
    ax.set_xticks(x, [name for name, _ in runs], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("RMS current [A]")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8, ncol=4)
    return _save(fig, path)


def plot_cut(run: RunSummary, arrays: RunArrays, path: Path) -> Path:
    """A cutting run (sec. 4.2-4.3): the bore left over the cut's last revolutions against the
    commanded profile, both off their least-squares circles, and the tip's V displacement spectrum
    against time with the spin and the fault monitor's chatter report (its onset) marked."""
    plt = _pyplot()
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6.4))
    bore = bore_of(arrays, run.settle_samples)
    if bore is not None:
        deg = np.degrees(bore.angle_rad)
        a.plot(deg, bore.radius_m * 1e6, label="bored (tip probes)")
        a.plot(deg, bore.commanded_m * 1e6, "--", label="commanded")
        a.set_title(f"{run.name}: bore over the last {bore.revolutions:g} revolutions, form error "
                    f"{bore.form_error_rms_um:.2f} um RMS, {bore.form_error_pv_um:.2f} um p-v", fontsize=9)
        a.legend(fontsize=8)
    else:
        a.set_title(f"{run.name}: the cut was too short for a bore", fontsize=9)
    a.set_xlabel("cutter angle [deg]")
    a.set_ylabel("radius off its circle [um]")
    a.grid(alpha=0.3)
    _draw_spectrogram(fig, b, arrays.tip[:, 0], arrays, "tip V [dB re 1 um]")
    for e in arrays.faults:
        if e.code == "chatter" and e.level == 2:
            b.axvline(e.sample * arrays.Ts, color="r", lw=1.2, label=f"chatter at {e.frequency_hz:.0f} Hz")
            break
    b.legend(fontsize=8, loc="upper right")
    return _save(fig, path)


def fourier_weights(arrays: RunArrays, axis: int = 0, harmonic: int = 1) -> tuple[np.ndarray, ...]:
    """The AFC's weights of fig. 5.10 from what it published: per revolution, the sine and cosine
    coefficients (a, b of eq. 5.6, m) of its correction on ``axis`` at ``harmonic`` times the
    encoder angle; returns the revolutions' mid times (s), a and b."""
    from amb_control.afc import synchronous_phasor

    angle = np.nan_to_num(arrays.encoder_angle, nan=0.0)
    starts = np.flatnonzero(np.diff(angle) < -np.pi) + 1
    t, phasors = [], []
    for lo, hi in zip(starts[:-1], starts[1:]):
        t.append(0.5 * (lo + hi) * arrays.Ts)
        phasors.append(synchronous_phasor(arrays.corrections[lo:hi, axis], angle[lo:hi], harmonic)[0])
    phasors = np.array(phasors)
    return np.array(t), -phasors.imag, phasors.real   # b - j a


def plot_afc(run: RunSummary, arrays: RunArrays, path: Path) -> Path:
    """An AFC run (ch. 5): the spectrograms of the front V current (fig. 5.9) and of the housing's V
    acceleration (fig. 5.11) with the spin, and the weights of the front V channel per revolution
    (fig. 5.10)."""
    plt = _pyplot()
    fig, (a, b, c) = plt.subplots(3, 1, figsize=(8, 9.0))
    _draw_spectrogram(fig, a, arrays.currents[:, 0], arrays, "current V13 [dB re 1 mA]", scale=1e3)
    a.set_title(f"{run.name}: front V control current", fontsize=9)
    _draw_spectrogram(fig, b, arrays.housing_accel[:, 0], arrays, "housing V [dB re 1 mm/s^2]", scale=1e3)
    b.set_title("housing acceleration, V", fontsize=9)
    t, wa, wb = fourier_weights(arrays)
    c.plot(t, wa * 1e6, label="a (sine)")
    c.plot(t, wb * 1e6, label="b (cosine)")
    c.set_xlim(0, arrays.n * arrays.Ts)
    c.set_xlabel("time [s]")
    c.set_ylabel("weight, V13 [um]")
    c.set_title("adaptive weights of the front V channel, 1x (per revolution, from the correction)", fontsize=9)
    c.grid(alpha=0.3)
    c.legend(fontsize=8)
    return _save(fig, path)


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "run"


def _figures(runs: list[tuple[RunSummary, RunArrays]], fig_dir: Path) -> list[Path]:
    def has(arrays: RunArrays, values: np.ndarray, settle: int) -> bool:
        return settle < arrays.n and bool(np.any(np.all(np.isfinite(values[settle:]), axis=1)))

    with_y = [(s, a) for s, a in runs if has(a, a.positions, s.settle_samples)]
    paths = []
    if with_y:
        paths.append(plot_error_spectra(with_y, fig_dir / "error_spectra.png"))
        paths.append(plot_orbits(with_y, fig_dir / "orbits.png"))
        for i, (s, a) in enumerate(with_y):
            if a.n * a.Ts >= SPECTROGRAM_MIN_S:
                paths.append(plot_spectrogram(s, a, fig_dir / f"spectrogram_{i:02d}_{_slug(s.name)}.png"))
    for i, (s, a) in enumerate(with_y):
        if a.housing_accel is not None and a.encoder_angle is not None and np.any(a.corrections != 0.0):
            paths.append(plot_afc(s, a, fig_dir / f"afc_{i:02d}_{_slug(s.name)}.png"))
        if a.tip_force is not None and np.any(np.nan_to_num(a.tip_force[s.settle_samples:]) != 0.0):
            paths.append(plot_cut(s, a, fig_dir / f"cut_{i:02d}_{_slug(s.name)}.png"))
    efforts = [(s.name, compute_metrics(a, ["effort_a"], s.settle_samples)["effort_a"])
               for s, a in runs if has(a, a.currents, s.settle_samples)]
    if efforts:
        paths.append(plot_effort(efforts, fig_dir / "control_effort.png"))
    return paths


# --- report.md --------------------------------------------------------------------------------

def _cell(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return {True: "yes", False: "no", None: "unknown"}[value]
    if isinstance(value, float):
        return "NaN" if not np.isfinite(value) else f"{value:.3f}"
    if isinstance(value, dict):
        return ", ".join(f"{k} {_cell(v)}" for k, v in value.items())
    # Text (alarm codes, active designs, run names) on one line, its pipes escaped.
    return " ".join(str(value).splitlines()).replace("|", "\\|")


def _scalar(metrics: dict[str, Any], name: str) -> Any:
    """A metric's cell value: empty when the run did not compute it, "none" for an empty text
    (``alarm_code`` without an alarm), so the two are told apart."""
    if name not in metrics:
        return ""
    value = metrics[name]
    return "none" if isinstance(value, str) and not value else value


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    return ["| " + " | ".join(_cell(h) for h in header) + " |",
            "| " + " | ".join("---" for _ in header) + " |",
            *("| " + " | ".join(_cell(c) for c in row) + " |" for row in rows), ""]


def _axis_table(runs: list[RunSummary], metric: str, total: str | None) -> list[str]:
    have = [r for r in runs if metric in r.metrics]
    rows = [[axis, *(r.metrics[metric][axis] for r in have)] for axis in AXES]
    if total and any(total in r.metrics for r in have):
        rows.append([total, *(r.metrics.get(total, "") for r in have)])
    return _table(["axis", *(r.name for r in have)], rows)


def _switches(runs: list[RunSummary]) -> list[str]:
    """The "Switches" section: per run with them, its transient after each applied switch and its
    steady error before each (``switch_transients_um``, ``steady_peak_um``), a table each."""
    have = [r for r in runs if any(r.metrics.get(m) for m in LIST_METRICS)]
    if not have:
        return []
    lines = ["## Switches", "",
             "Peak |r - y| over the samples and axes in the window after each applied controller "
             "switch (`switch_transients_um`) and in the window before each switch or the run's end "
             "(`steady_peak_um`).", ""]
    for r in have:
        Ts = r.sample_time_s
        if r.metrics.get("switch_transients_um"):
            lines += [f"### {r.name}: transients after the applied switches", ""]
            lines += _table(["sample", "time [s]", "node", "active", "peak |r-y| [um]"],
                            [[t["sample"], f"{t['sample'] * Ts:.4f}", t["node"], t["active"],
                              t["peak_um"]] for t in r.metrics["switch_transients_um"]])
        if r.metrics.get("steady_peak_um"):
            lines += [f"### {r.name}: steady error before each switch and the run's end", ""]
            lines += _table(["from", "to", "from [s]", "to [s]", "peak |r-y| [um]"],
                            [[s["from"], s["to"], f"{s['from'] * Ts:.4f}", f"{s['to'] * Ts:.4f}",
                              s["peak_um"]] for s in r.metrics["steady_peak_um"]])
    return lines


def _markdown(report: RunReport, out_dir: Path) -> str:
    runs = report.runs
    lines = [f"# Run report: {report.scenario}", "",
             f"From `{report.source}`: {len(runs)} bag{'s' if len(runs) != 1 else ''}, "
             "metrics computed from the bags alone (`amb_bringup.run_metrics`, as the live runner).", "",
             "## Runs", ""]
    lines += _table(["run", "bag", "samples", "received", "touchdown", "spin (sensors) [Hz]",
                     "settle", "labels"],
                    [[r.name + ("" if r.described else " (no description)"),
                      f"`{_rel(r.bag, out_dir)}`", r.samples, r.received, r.touchdown, r.spin_hz,
                      r.settle_samples, ", ".join(f"{k}={v}" for k, v in r.labels.items())]
                     for r in runs])
    if any("rms_um" in r.metrics for r in runs):
        lines += ["## RMS error r - y after settling [um] (`rms_um`)", ""]
        lines += _axis_table(runs, "rms_um", "max_rms_um")
    if any("effort_a" in r.metrics for r in runs):
        lines += ["## Control effort: RMS current after settling [A] (`effort_a`)", ""]
        lines += _axis_table(runs, "effort_a", "effort_total_a")
    scalars = [m for m in METRICS if m not in ("rms_um", "max_rms_um", "effort_a", "effort_total_a",
                                               *LIST_METRICS)
               and any(m in r.metrics for r in runs)]
    if scalars:
        lines += ["## Other metrics", ""]
        lines += _table(["run", *scalars],
                        [[r.name, *(_scalar(r.metrics, m) for m in scalars)]
                         for r in runs if r.metrics])
    lines += _switches(runs)
    lines += ["## Problems", ""]
    lines += [f"- {p}" for p in report.problems] or ["None: every bag finalized and complete."]
    lines += ["", "## Figures", ""]
    for path in report.figures:
        lines += [f"![{path.stem}]({_rel(path, out_dir)})", ""]
    if not report.figures:
        lines += ["None: no run has samples to plot.", ""]
    return "\n".join(lines)


def _rel(path: Path, base: Path) -> str:
    try:
        return path.resolve().relative_to(base.resolve()).as_posix()
    except ValueError:
        return str(path)


# --- the report -------------------------------------------------------------------------------

def report_run(path: Path | str, out_dir: Path | str | None = None) -> RunReport:
    """Report a run directory (one bag per run, maybe ``scenario.yaml``) or a single bag.

    Writes ``report.md`` and ``figures/*.png`` into ``out_dir`` (default: the run directory, or the
    bag's parent for a single bag). Raises ``RunReportError`` for a path that does not exist, holds
    no bag, or none of whose bags can be read; any other problem goes into the report.
    """
    path = Path(path)
    if not path.exists():
        raise RunReportError(f"{path} does not exist")
    bags, single = find_bags(path)
    run_dir = bags[0].parent if single else path
    if not single:
        # A run's excitation records (amb_ident experiment bags, for `identify bag`) are not runs.
        bags = [b for b in bags if not _is_excitation_record(b)] or bags
    out = Path(out_dir) if out_dir is not None else run_dir
    done: list[tuple[RunSummary, RunArrays]] = []
    problems: list[str] = []
    unreadable: list[str] = []
    seen: set[str] = set()
    for bag in bags:
        rel = _rel(bag, run_dir)
        try:
            summary, arrays = _summarize(bag, rel)
        except (BagError, OSError) as err:
            unreadable.append(f"{bag}: {err}")
            problems.append(f"bag `{rel}` is unreadable: {err}")
            continue
        if summary.name in seen:
            summary.problems.append(f"run name {summary.name!r} repeats an earlier bag's: "
                                    f"reported as {summary.name} [{rel}]")
            summary = dataclasses.replace(summary, name=f"{summary.name} [{rel}]")
        seen.add(summary.name)
        problems += [f"bag `{rel}`: {p}" for p in summary.problems]
        done.append((summary, arrays))
    if not done:
        raise RunReportError("no bag could be read: " + "; ".join(unreadable))
    scenarios = list(dict.fromkeys(str(s.description["scenario"]) for s, _ in done
                                   if s.description.get("scenario")))
    # A directory may hold several scenarios' runs (the demo records a few into one): all named.
    scenario = " + ".join(scenarios) or _scenario_file_name(run_dir) or run_dir.name
    metrics = {s.name: s.metrics for s, _ in done if s.described}
    try:
        nested = nest_by_run(metrics)
    except ValueError as err:
        problems.append(f"metrics not nested by run path: {err}")
        nested = {}
    out.mkdir(parents=True, exist_ok=True)
    figures = _figures(done, out / "figures")
    report = RunReport(scenario=scenario, source=path, runs=[s for s, _ in done], metrics=metrics,
                       nested=nested, problems=problems, report_path=out / "report.md",
                       figures=figures)
    report.report_path.write_text(_markdown(report, out))
    return report


def summary_text(report: RunReport) -> str:
    """A few lines for the terminal: the runs, the RMS error table and the problems' count."""
    lines = [f"scenario {report.scenario}: {len(report.runs)} runs from {report.source}"]
    have = [r for r in report.runs if "rms_um" in r.metrics]
    if have:
        width = max(12, *(len(r.name) + 2 for r in have))
        lines.append("RMS error r - y after settling [um]:")
        lines.append(f"  {'run':<{width}}" + "".join(f"{a:>8}" for a in AXES))
        lines += [f"  {r.name:<{width}}" + "".join(f"{r.metrics['rms_um'][a]:8.3f}" for a in AXES)
                  for r in have]
    for r in report.runs:
        if "rms_um" not in r.metrics:
            lines.append(f"  {r.name}: {r.received} of {r.samples} samples, no rms_um")
    lines.append(f"{len(report.problems)} problems; report {report.report_path}")
    return "\n".join(lines)


__all__ = ["RunReport", "RunSummary", "amplitude_spectrum", "find_bags", "metrics_json",
           "plot_effort", "plot_error_spectra", "plot_orbits", "plot_spectrogram", "report_run",
           "spectrogram", "summary_text"]
