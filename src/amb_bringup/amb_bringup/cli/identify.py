"""``identify``: closed-loop identification of the spindle (sec. 2.3-2.4), on the ROS graph or from bags.

``identify run [--scenario FILE] [--rig FILE] [--controller FILE] [--out DIR] [--seed N] [--json]``
    Runs each experiment of the identification plan on the ROS graph: driver, stabilizer (with
    ``excitation_lockstep``) and recorder as separate processes in lockstep, one graph per
    experiment, each recorded into its own bag under ``DIR/bags``. Then runs the offline pipeline
    on the bags and writes the model file, the plots and ``identification.json`` into DIR. The
    plan, seed, controller and pipeline settings come from an identification scenario file
    (``amb_bringup.scenario``; default the shipped ``identification``); the flags override it.

``identify whirl [--scenario FILE] [--speeds 0,200,400] [--mode-hz 1100] [--out DIR] [--json]``
    Multisines around a bending mode at several spin speeds on the graph; the forward and backward
    whirl frequencies per speed (figs. 2.13-2.15). Default scenario: the shipped ``whirl``.

``identify plan [--scenario FILE]``
    Prints the scenario's excitation plan as YAML in the layout a scenario's ``plan:`` takes.

``identify bag BAG... [--order N] [--reduce n] [--out DIR] [--json]``
    The offline pipeline on recorded bags: high-order ARX (eq. 2.7-2.8), balanced truncation,
    frequency response (eq. 2.10-2.12), W_r (eq. 2.13-2.14), tip dynamics (eq. 2.22-2.24).

With ``--json`` the last line on stdout is one JSON object with ``model_file``, ``samples``,
``order_high``, ``order_reduced`` and ``unstable_poles``. Progress goes to stderr. Exit codes: 0
done, 1 an experiment or the identification failed, 2 bad arguments or unusable bags.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from amb_driver.framework.arguments import CliParser, UsageError, run_command
from amb_bringup.experiment_designs import default_controller_file, ensure_controller
from amb_bringup.graph import amb_graph
from amb_driver.framework.node_processes import NodeGraph, NodeStartError
from amb_driver.framework.bags import bag_status
from amb_bringup.scenario import Scenario, ScenarioError, load_scenario, resolve_scenario
from amb_ident.errors import AmbIdentError, BagError

SETTLE_S = 0.2   # simulated time the stabilized rotor settles before an experiment starts
TAIL_SAMPLES = 50  # the driver runs on past the experiment so its last currents are answered


def log(msg: str) -> None:
    print(f"[identify] {msg}", file=sys.stderr, flush=True)


def record_on_graph(controller_file: Path, recorder_params: dict[str, Any], n_samples: int,
                    bag_path: Path, *, seed: int = 0, rig_file: str = "", spin_hz: float = 0.0,
                    log_dir: Path | None = None, timeout_s: float = 900.0, other_listeners: int = 0) -> Path:
    """Run one recorded experiment of ``n_samples`` on a fresh lockstep graph; returns the bag.

    The experiment starts at a fixed sample after settling, so the same seed gives the same bag.
    ``other_listeners``: further /amb/sensors subscribers already up (a test's probe); the driver
    waits for all of them, so it cannot start before the recorder has matched.
    """
    Ts = float(recorder_params.get("sample_time_s", 1e-4))
    start = int(round(SETTLE_S / Ts))
    # driver, stabilizer and the identification recorder, linked as amb_bringup.graph links them
    # (excitation lockstep, the widened watchdogs); the recorder ends the run when its bag is done
    processes = amb_graph(controller_file, n_samples=start + n_samples + TAIL_SAMPLES, spin_hz=spin_hz, seed=seed,
                          excitation={**recorder_params, "duration_s": n_samples * Ts, "bag_path": str(bag_path),
                                      "start_sample": start, "exit_when_done": True},
                          listeners=other_listeners, driver_parameters={"rig_file": rig_file}).processes()
    driver, stabilizer, (recorder,) = processes.driver, processes.stabilizer, processes.side
    t0 = time.monotonic()
    with NodeGraph([driver, stabilizer, recorder], log_dir=log_dir) as graph:
        code = None
        while code is None:
            code = recorder.wait(0.5)
            if code is None:
                if not stabilizer.running() or (driver.process.poll() not in (None, 0)):
                    graph.check_alive()
                if driver.process.poll() == 0 and recorder.wait(10.0) is None:
                    raise NodeStartError("the driver finished but the recorder never completed its "
                                         f"bag:\n{recorder.log_text()[-2000:]}")
                if time.monotonic() - t0 > timeout_s:
                    raise NodeStartError(f"experiment into {bag_path} timed out after {timeout_s:.0f} s")
        if code != 0:
            raise NodeStartError(f"ident_recorder_node exited with code {code}:\n{recorder.log_text()[-2000:]}")
    status = bag_status(bag_path)
    if not status.finalized:
        raise NodeStartError(f"bag {bag_path} was not finalized: {'; '.join(status.problems)}")
    log(f"  {bag_path.name}: {n_samples} samples in {time.monotonic() - t0:.1f} s wall")
    return bag_path


# --- experiments on the graph ----------------------------------------------------------------

def recorder_parameters(planned) -> dict[str, Any]:
    """The recorder's parameters for one planned record (``amb_ident.excitation.PlannedExperiment``)."""
    params: dict[str, Any] = {"experiment_name": planned.name, "discard_periods": int(planned.discard_periods),
                              "sample_time_s": float(planned.Ts)}
    if planned.signal == "hammer":
        spec = planned.spec
        params.update({
            "signal": "hammer", "hammer_peak_force_n": float(spec.hammer_peak_force_n),
            "hammer_duration_s": float(spec.hammer_duration_s),
            "hammer_direction_deg": 90.0 * planned.channels[0],  # tip axis V = 0 deg, W = 90 deg
            "hammer_period_s": planned.period * planned.Ts,
            # The first hit lands a period into the record, so the record holds every hit whole.
            "hammer_delay_s": planned.period * planned.Ts})
        return params
    s = planned.settings
    params.update({
        "signal": s.signal, "amplitude_m": float(s.amplitude_m), "band_low_hz": float(s.band_hz[0]),
        "band_high_hz": float(s.band_hz[1]), "channel": int(s.channel), "seed": int(s.seed),
        "multisine_lines": int(s.lines), "multisine_period_samples": int(s.period_samples),
        "shape": ",".join(f"{f!r}:{a!r}" for f, a in s.shape), "ramp_s": float(s.ramp_s),
        "avoid_hz": ",".join(repr(f) for f in s.avoid_hz)})
    return params


def record_samples(planned) -> int:
    """Samples the recorder keeps for a planned record: a hammer record gets a period of lead-in
    before its first hit and one of margin (the hit lands a sample or two after it is asked for)."""
    return planned.n_samples + (2 * planned.period if planned.signal == "hammer" else 0)


# --- bags to records -------------------------------------------------------------------------

def record_from_bag(path: Path | str):
    """An ``ExcitationRecord`` of the pipeline from an experiment bag (``amb_ident.experiment_bag``)."""
    from amb_ident.excitation import ExcitationSettings, excitation_signal
    from amb_ident.experiment_bag import read_experiment
    from amb_ident.excitation_record import ExcitationRecord

    data = read_experiment(path)
    d = data.description
    kind = data.signal
    discard = int(d.get("discard_periods", 0))
    if kind == "hammer":
        axis = int(round(float(d.get("hammer_direction_deg", 0.0)) / 90.0)) % 2
        period = int(round(float(d.get("hammer_period_s", 0.0)) / data.Ts))
        force = data.tip_force[:, axis]
        hits = np.flatnonzero((force != 0) & (np.r_[0.0, force[:-1]] == 0))
        if period <= 0 or hits.size == 0:
            raise BagError(f"bag {path}: a hammer record needs periodic hits (hammer_period_s > 0) and "
                           f"at least one recorded hit; found {hits.size}")
        start = int(hits[0])
        n = (data.n_samples - start) // period * period
        if n < (discard + 1) * period:
            raise BagError(f"bag {path}: {n // period} whole hit periods recorded; need more than "
                           f"discard_periods = {discard}")
        s = slice(start, start + n)
        return ExcitationRecord(kind="hammer", y=data.y[s], u=data.u[s], x=data.x[s], Ts=data.Ts, r=data.r[s],
                                tip=data.tip[s], tip_force=data.tip_force[s], channels=(axis,), period=period,
                                discard_periods=discard, name=str(d.get("name", "hammer")),
                                first_sample=data.first + start)
    fields = {k: d[k] for k in ("signal", "amplitude_m", "channel", "duration_s", "seed", "lines",
                                "period_samples", "ramp_s") if k in d}
    settings = ExcitationSettings(**fields, band_hz=tuple(d["band_hz"]), Ts=data.Ts,
                                  shape=tuple(tuple(p) for p in d.get("shape", ())),
                                  avoid_hz=tuple(d.get("avoid_hz", ())))
    freqs = period = None
    if kind == "multisine":
        period = settings.period_samples
        freqs = excitation_signal(settings).design.freqs_hz
    channels = tuple(settings.channels)
    return ExcitationRecord(kind=kind, y=data.y, u=data.u, x=data.x, Ts=data.Ts, r=data.r, tip=data.tip,
                            tip_force=data.tip_force, channels=channels, period=period, discard_periods=discard,
                            freqs_hz=freqs, name=str(d.get("name", kind)), first_sample=data.first)


# --- the pipeline, plots, report -------------------------------------------------------------

def run_pipeline(records, out: Path, *, order: int | None, reduce: int | None, provenance: dict[str, Any],
                 study: bool = False) -> dict[str, Any]:
    from dataclasses import replace

    from amb_ident.identification_settings import IdentificationSettings
    from amb_ident.pipeline import identify

    settings = IdentificationSettings()
    if order is not None:
        settings = replace(settings, hoarx_order=order)
    if reduce is not None:
        settings = replace(settings, reduced_order=reduce)

    def progress(stage: str, fraction: float) -> None:
        if fraction in (0.0, 1.0):
            log(f"  {stage}: {'start' if fraction == 0.0 else 'done'}")

    t0 = time.monotonic()
    result = identify(records, settings, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    model_file = out / "model_identified.npz"
    result.save(model_file, provenance=provenance)
    log(f"model file {model_file} ({time.monotonic() - t0:.1f} s)")
    from amb_ident.identification_plots import plot_identification
    plots = plot_identification(result, out, records=records if study else None, log=log)
    summary = result.summary()
    return {
        "model_file": str(model_file),
        "samples": int(sum(r.n_samples for r in records)),
        "order_high": int(result.high_order.nstates),
        "order_reduced": int(result.reduced.nstates),
        "unstable_poles": int(result.unstable_poles.size),
        "summary": summary,
        "plots": [str(p) for p in plots],
    }


def print_report(result: dict[str, Any]) -> None:
    s = result["summary"]
    print("Closed-loop identification (sec. 2.3-2.4)")
    print(f"  {result['samples']} samples; high-order ARX realization {result['order_high']} states, "
          f"reduced to {result['order_reduced']} with {result['unstable_poles']} unstable poles")
    for key, value in s.items():
        if isinstance(value, (int, float, str)):
            print(f"  {key}: {value:.4g}" if isinstance(value, float) else f"  {key}: {value}")
    print(f"  model file {result['model_file']}")


# --- command line ----------------------------------------------------------------------------

def identification_scenario(name_or_path: str, kind: str, command: str = "") -> Scenario:
    """An identification scenario of ``kind`` ("plan" or "whirl"), by file or shipped name."""
    scenario = load_scenario(resolve_scenario(name_or_path))
    ident = scenario.identification
    if ident is None or ident.kind != kind:
        what = "no identification" if ident is None else f"identification kind {ident.kind!r}"
        command = command or ("run" if kind == "plan" else "whirl")
        raise UsageError(f"--scenario {name_or_path}: has {what}; `identify {command}` needs kind {kind!r}")
    return scenario


def scenario_plan(scenario: Scenario):
    """The scenario's ``ExperimentPlan``: the default plan, or its ``plan:`` validated, an error
    naming the file and line of the plan."""
    from amb_ident.errors import ExcitationError
    from amb_ident.experiment_plan import ExperimentPlan, default_plan

    ident = scenario.identification
    if ident.plan is None:
        return default_plan()
    try:
        return ExperimentPlan.from_mapping(ident.plan)
    except ExcitationError as err:
        raise ScenarioError(f"{ident.plan_at}: identification.plan: {err}") from None


def scenario_controller(scenario: Scenario, given: str | None) -> Path:
    """``--controller``, else the scenario's file, else the commissioning LQGi (designed if missing)."""
    if given:
        return Path(given)
    if scenario.controller.endswith(".npz"):
        return Path(scenario.controller)
    return ensure_controller(default_controller_file())


def identify_on_graph(out: Path, controller: Path, *, seed: int = 0, rig_file: str = "",
                      order: int | None = None, reduce: int | None = None, study: bool = False,
                      plan=None) -> dict[str, Any]:
    """Every experiment of ``plan`` (default: ``default_plan()``) on its own lockstep graph, then
    the pipeline on the bags."""
    from amb_ident.experiment_plan import default_plan

    bags = out / "bags"
    if bags.exists() and any(bags.iterdir()):
        raise UsageError(f"--out: {bags} holds bags already; choose a new directory")
    planned = (plan or default_plan()).expanded(seed)
    total = sum(record_samples(p) for p in planned)
    log(f"{len(planned)} experiments, {total} samples, on the graph in lockstep; stabilizer {controller}")
    records = []
    for i, p in enumerate(planned):
        log(f"experiment {i + 1}/{len(planned)}: {p.name} ({p.signal}, {record_samples(p)} samples)")
        bag = record_on_graph(controller, recorder_parameters(p), record_samples(p), bags / p.name,
                              seed=seed + i, rig_file=rig_file, log_dir=out / "logs" / p.name)
        records.append(record_from_bag(bag))
    provenance = {"tool": "identify run", "controller_file": str(controller), "rig_file": rig_file,
                  "seed": seed, "bags": [str(bags / p.name) for p in planned]}
    result = run_pipeline(records, out, order=order, reduce=reduce, provenance=provenance, study=study)
    result["bags"] = provenance["bags"]
    return result


def run(args: argparse.Namespace) -> dict[str, Any]:
    scenario = identification_scenario(args.scenario, "plan")
    ident = scenario.identification
    plan = scenario_plan(scenario)
    result = identify_on_graph(Path(args.out), scenario_controller(scenario, args.controller),
                               seed=ident.seed if args.seed is None else args.seed,
                               rig_file=args.rig or scenario.rig, order=args.order or ident.order,
                               reduce=args.reduce or ident.reduce, study=args.study, plan=plan)
    result["scenario"] = scenario.name
    return result


def from_bags(args: argparse.Namespace) -> dict[str, Any]:
    records = []
    for path in args.bags:
        log(f"reading {path}")
        records.append(record_from_bag(path))
    provenance = {"tool": "identify bag", "bags": [str(p) for p in args.bags]}
    return run_pipeline(records, Path(args.out), order=args.order, reduce=args.reduce, provenance=provenance,
                        study=args.study)


def whirl(args: argparse.Namespace) -> dict[str, Any]:
    """Forward and backward whirl of the first bending mode at each ``--speeds`` (figs. 2.13-2.15)."""
    from amb_ident.whirl import plot_whirl, whirl_pairs, whirl_plan

    scenario = identification_scenario(args.scenario, "whirl")
    ident = scenario.identification
    speeds = args.speeds or list(ident.speeds_hz)
    mode_hz = ident.mode_hz if args.mode_hz is None else args.mode_hz
    seed = ident.seed if args.seed is None else args.seed
    out = Path(args.out)
    controller = scenario_controller(scenario, args.controller)
    planned = whirl_plan(mode_hz).expanded(seed)
    by_speed = {}
    for spin in speeds:
        log(f"spin {spin:g} Hz: {len(planned)} multisines around {mode_hz:g} Hz on the graph")
        by_speed[spin] = [record_from_bag(record_on_graph(
            controller, recorder_parameters(p), record_samples(p), out / "bags" / f"{p.name}_{spin:g}Hz",
            seed=seed, rig_file=args.rig or scenario.rig, spin_hz=spin, log_dir=out / "logs" / f"{spin:g}Hz"))
            for p in planned]
    pairs, freqs, responses = whirl_pairs(by_speed, mode_hz)
    plots = plot_whirl(pairs, freqs, responses, out)
    return {"scenario": scenario.name, "bag": str(out / "bags"),
            "whirl": [{"spin_hz": p.spin_hz, "backward_hz": p.backward_hz, "forward_hz": p.forward_hz}
                      for p in pairs], "plots": [str(p) for p in plots]}


def _speeds(text: str) -> list[float]:
    try:
        speeds = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"--speeds: {text!r} is not a list of spin speeds in Hz, e.g. 0,200,400") from None
    if not speeds or any(not 0.0 <= v <= 833.0 for v in speeds):
        raise UsageError(f"--speeds: {text!r}; each speed must be in [0, 833] Hz (the rig's rated speed)")
    return speeds


def build_parser() -> argparse.ArgumentParser:
    parser = CliParser(prog="identify", description="Closed-loop identification (sec. 2.3-2.4).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=CliParser)
    w = sub.add_parser("whirl", help="forward/backward whirl of a bending mode at several spin speeds")
    w.add_argument("--scenario", default="whirl", help="identification scenario, kind whirl (default the shipped whirl)")
    w.add_argument("--speeds", type=_speeds, help="spin speeds, Hz (the scenario's; shipped 0,200,400)")
    w.add_argument("--mode-hz", type=float, help="the bending mode, Hz (the scenario's; shipped 1100)")
    w.add_argument("--rig", help="rig YAML file (default: the scenario's, else the built-in spindle)")
    w.add_argument("--controller", help="stabilizing LQGi file (default: the scenario's, else designed from the rig)")
    w.add_argument("--seed", type=int, help="run seed (the scenario's; shipped 0)")
    w.add_argument("--out", default="results/whirl", help="output directory")
    w.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    for name, helptext in (("run", "run the experiments on the ROS graph, then the offline pipeline"),
                           ("bag", "the offline pipeline on recorded bags")):
        p = sub.add_parser(name, help=helptext)
        if name == "run":
            p.add_argument("--scenario", default="identification",
                           help="identification scenario (default the shipped identification: the default plan)")
            p.add_argument("--rig", help="rig YAML file (default: the scenario's, else the built-in spindle)")
            p.add_argument("--controller", help="stabilizing LQGi file (default: the scenario's, else designed "
                           "from the rig)")
            p.add_argument("--seed", type=int, help="run seed (the scenario's; shipped 0)")
        else:
            p.add_argument("bags", nargs="+", help="experiment bag directories written by the recorder")
        p.add_argument("--order", type=int, help="high-order ARX lags (default 120)")
        p.add_argument("--reduce", type=int, help="states of the reduced model")
        p.add_argument("--out", default="results/identification", help="output directory")
        p.add_argument("--study", action="store_true",
                       help="also the error against data length and ARX order (figs. 2.5, 2.6, 2.8; slow)")
        p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    pl = sub.add_parser("plan", help="print a scenario's excitation plan as YAML (the layout plan: takes)")
    pl.add_argument("--scenario", default="identification", help="identification scenario (default the shipped one)")
    return parser


def print_plan(args: argparse.Namespace) -> int:
    import yaml

    plan = scenario_plan(identification_scenario(args.scenario, "plan", "plan"))
    print(yaml.safe_dump({"plan": plan.to_mapping()}, sort_keys=False), end="")
    return 0


def run_command_line(argv: list[str] | None) -> int:
    """The subcommand ``argv`` names, its arguments checked first (UsageError)."""
    args = build_parser().parse_args(argv)
    if args.command == "plan":
        return print_plan(args)
    if args.command == "whirl":
        result = whirl(args)
        print("\n".join(f"spin {p['spin_hz']:5g} Hz: backward {p['backward_hz']:.1f} Hz, forward "
                         f"{p['forward_hz']:.1f} Hz" for p in result["whirl"]))
        if args.json:
            print(json.dumps(result))
        return 0
    if args.order is not None and not 1 <= args.order <= 1000:
        raise UsageError("--order: accepted range [1, 1000] lags")
    if args.reduce is not None and not 4 <= args.reduce <= 500:
        raise UsageError("--reduce: accepted range [4, 500] states (at least the 4 unstable ones)")
    result = run(args) if args.command == "run" else from_bags(args)
    (Path(args.out) / "identification.json").write_text(json.dumps(result, indent=2, default=float))
    print_report(result)
    if args.json:
        print(json.dumps({k: result[k] for k in ("model_file", "samples", "order_high", "order_reduced",
                                                 "unstable_poles")} | {"summary": result["summary"]}
                         | ({"scenario": result["scenario"], "bag": str(Path(args.out) / "bags")}
                            if "scenario" in result else {}),
                         default=float))
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_command("identify", lambda: run_command_line(argv), bad_input=(ScenarioError, BagError),
                       failures=(NodeStartError, AmbIdentError))


if __name__ == "__main__":
    sys.exit(main())
