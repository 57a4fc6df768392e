"""A scenario's run offline, as the graph runs it: the simulator with the run's seed, spin and
driver settings, the LQGi of the controller file, the add-on's runtime through the same
``AddonHandover`` the add-on node switches with, and the timeline's driver and add-on actions
applied at their samples, in one process (``amb_driver.closed_loop``).

The graph holds each action until the sample it is for is measured (the runner's hold,
docs/architecture.md), so an action at sample k changes the driver before it measures k, and the
add-on node answers sample k with the new configuration: the outgoing add-on starts fading, the
incoming one starts from rest on y_k, and its ``applied`` event is for sample k + 1. The experiments
that use this (``experiment afc|adaptive_im --offline``) hold it to the graph in their tests.

What the graph has beside the loop is not here: an orbit reference, the fault monitor, the cutting
process, faults, excitations and stabilizer actions are refused (``ScenarioError``) rather than
left out.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from amb_bringup.run_metrics import RunArrays, SwitchEvent
from amb_bringup.scenario import Run, ScenarioError

DRIVER = "amb_driver"
ADDON = "amb_addon"
ESTIMATES_EVERY = 100   # the add-on node's period of /amb/addon/estimates, samples
FADE_S = 0.02           # the add-on node's default fade_s


class _AddonSettings:
    """The add-on node's parameters as a run sets them: the mode, its design file, the fade and
    every kind's own ``<kind>.<name>`` settings (kept per kind, as the node keeps them)."""

    def __init__(self, run: Run, Ts: float) -> None:
        self.run, self.Ts = run, Ts
        self.mode, self.design_file, self.fade_s = "off", "", FADE_S
        self.values: dict[str, dict[str, Any]] = {}

    def update(self, values: dict[str, Any]) -> bool:
        """Take ``values``; whether they switch the add-on (the node's rule: ``mode`` or
        ``design_file``, or a setting of the kind that runs or is asked for)."""
        switch = False
        for name, value in values.items():
            if name == "mode":
                self.mode, switch = str(value), True
            elif name == "design_file":
                self.design_file, switch = str(value), True
            elif name == "fade_s":
                self.fade_s = float(value)
            elif "." in name:
                kind, setting = name.split(".", 1)
                self.values.setdefault(kind, {})[setting] = value
            else:
                raise ScenarioError(f"{self.run.name}: the offline run knows no add-on parameter {name!r}")
        return switch or any(name.startswith(f"{self.mode}.") for name in values)

    def kind_values(self, kind: str) -> dict[str, Any]:
        from amb_control.addons.registry import addon_plugin

        return {**addon_plugin(kind).default_values(), **self.values.get(kind, {})}

    def in_place(self, running, mode: str, values: dict[str, Any]) -> dict[str, Any] | None:
        """The node's in-place rule (``AddonNode._in_place``): the running kind's values when
        ``values`` only set its settings and its runtime takes them without a handover."""
        if running is None or not hasattr(running, "can_retune") or mode != self.mode or \
                any(name in ("mode", "design_file") for name in values) or \
                not all(name.startswith(f"{mode}.") for name in values):
            return None
        merged = self.kind_values(mode)
        return merged if running.can_retune(merged) else None

    def runtime(self, controller_sha256: str, controller: Path):
        """The runtime the node would build now (None for ``off``), with the node's checks."""
        from amb_control.addon_file import require_controller_pairing
        from amb_control.addons.registry import addon_plugin

        if self.mode == "off":
            return None
        if not self.design_file:
            raise ScenarioError(f"{self.run.name}: mode {self.mode!r} needs a design_file")
        plugin = addon_plugin(self.mode)
        design = plugin.load(self.design_file, expected_Ts=self.Ts)
        plugin.require_live(design, self.design_file)
        require_controller_pairing(design, self.design_file, controller_sha256, str(controller))
        return plugin.runtime(design, self.kind_values(self.mode))


def offline_run(run: Run, controller: Path, rate_hz: float) -> RunArrays:
    """``run`` offline (module docstring), every sample as ``RunArrays`` with the encoder angle,
    the housing's acceleration, the add-on's ``applied`` switch events and its estimates."""
    from amb_control.addon_runtime import AddonHandover
    from amb_control.stabilizer import LQGiController, file_sha256
    from amb_driver.closed_loop import simulate_closed_loop
    from amb_driver.rig import load_rig
    from amb_driver.simulator import Simulator

    unsupported = [what for what, present in (
        ("an orbit", run.orbit is not None), ("the fault monitor", run.monitor is not None),
        ("a fault", run.fault is not None), ("an excitation", run.excitation is not None),
        ("references", bool(run.references)), ("stabilizer settings", bool(run.stabilizer))) if present]
    if unsupported:
        raise ScenarioError(f"{run.name}: the offline run has no {', '.join(unsupported)}")
    Ts = 1.0 / rate_hz
    sim = Simulator(load_rig(), seed=run.seed)
    if run.spin_hz:
        sim.set_spin(float(run.spin_hz), math.inf)
    lqgi = LQGiController.from_file(controller)
    sha = file_sha256(controller)
    n = int(round((run.settle_s + run.duration_s) * rate_hz))
    settings = _AddonSettings(run, Ts)
    handover = None
    if run.addon is not None:
        settings.update(dict(run.addon))
        handover = AddonHandover(settings.runtime(sha, controller), max(1, int(round(settings.fade_s / Ts))))
    ramp, setpoint = sim.rig.spin.default_ramp_hz_per_s, float(run.spin_hz)

    def apply_driver(values: dict) -> None:
        nonlocal ramp, setpoint
        grouped: dict[str, dict] = {}
        for name, value in values.items():
            if name == "spin_ramp_hz_per_s":
                ramp = float(value)
            elif name == "spin_setpoint_hz":
                setpoint = float(value)
            elif name.startswith("disturbances."):
                _, dist, fld = name.split(".", 2)
                grouped.setdefault(dist, {})[fld] = value
            else:
                raise ScenarioError(f"{run.name}: the offline run knows no driver parameter {name!r}")
        if "spin_ramp_hz_per_s" in values or "spin_setpoint_hz" in values:
            sim.set_spin(setpoint, ramp)
        for dist, fields in grouped.items():
            sim.set_disturbance(dist, **fields)

    switches: list[SwitchEvent] = []

    def apply_addon(k: int, values: dict) -> None:
        if handover is None:
            raise ScenarioError(f"{run.name}: an add-on action, but the run has no add-on")
        running, mode = handover.active, settings.mode
        switch = settings.update(values)
        names = tuple(values)
        in_place = settings.in_place(running, mode, values)
        if in_place is not None:   # the node's rule: the running add-on takes it at this sample
            running.retune(in_place)
            switches.append(SwitchEvent(k + 1, ADDON, "applied", names, tuple(str(values[x]) for x in names), "",
                                        f"{settings.mode} from {settings.design_file}"))
        elif switch:
            handover.fade_samples = max(1, int(round(settings.fade_s / Ts)))
            new = settings.runtime(sha, controller)
            handover.switch(None)   # the node: the outgoing add-on fades, the incoming starts from rest
            handover.switch(new)
            switches.append(SwitchEvent(k + 1, ADDON, "applied", names, tuple(str(values[x]) for x in names), "",
                                        "off" if new is None else f"{settings.mode} from {settings.design_file}"))

    if run.driver:
        apply_driver(dict(run.driver))
    events: dict[int, list] = {}
    for action in run.timeline:
        if action.node not in (DRIVER, ADDON):
            raise ScenarioError(f"{run.name}: the offline run takes driver and add-on actions, not {action.node}'s")
        events.setdefault(int(round(action.at_s * rate_hz)), []).append(action)
    # the node publishes its estimates after answering sample j, j % 100 == 0, as sample j + 1
    stops = sorted({k for k in events if 0 < k < n} | set(range(1, n, ESTIMATES_EVERY)) | {n})
    estimates: dict[int, tuple[float, ...]] = {}
    parts, k = [], 0
    for stop in stops:
        for action in events.get(k, ()):
            if action.node == DRIVER:
                apply_driver(action.values)
            else:
                apply_addon(k, action.values)
        parts.append(simulate_closed_loop(sim, lqgi, stop - k, addon=handover))
        k = stop
        estimate = getattr(getattr(handover, "active", None), "estimates", None)
        if estimate is not None and (k - 1) % ESTIMATES_EVERY == 0:
            estimates[k] = tuple(float(x) for v in estimate().values() for x in v)

    def cat(name):
        return np.concatenate([getattr(p, name) for p in parts])

    return RunArrays(np.arange(n), cat("positions"), cat("currents"), cat("references"), cat("corrections"),
                     cat("tip"), cat("spin_hz"), Ts, touchdown=any(p.touchdown for p in parts),
                     switches=tuple(switches), encoder_angle=cat("encoder_angle"), tip_force=cat("tip_force"),
                     housing_accel=cat("housing_accel"), estimates=estimates)
