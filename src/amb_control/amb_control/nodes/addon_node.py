"""The `amb_addon` node: the add-on controllers (ch. 3 and 5) beside the stabilizer.

For each /amb/sensors sample k it takes y_k and the reference r_k, steps the active add-on (the
runtime object of its kind's plug-in, ``amb_control.addons``) and publishes the correction c_{k+1}
on /amb/addon/correction, tagged with sample k+1 and the mode (DESIGN.md, "One sample, k"). In
``off``, and while an add-on is held (below), it publishes zeros, so a stabilizer in
``correction_lockstep`` always gets its answer.

``mode`` (off or a registered kind: ``amb_control.addons.registry``, the ``amb_control.addons``
entry points) and ``design_file`` are validated together before a design goes live, at start-up and
at run time alike; a change that fails is rejected with the reason (back to the parameter client)
and the running add-on, the parameter values and any pending switch stay as they were:

- the kind's plug-in must load the file and accept it (``AddonPlugin.load`` and ``require_live``;
  for the plug-in repetitive family: format, stable F and internal models, the seal over its arrays
  and recorded figures, the small-gain condition of eq. 3.2/3.11 as recorded, the mode's internal
  model present, its recorded robust peak against W_r (eq. 3.8) finite and below 1);
- it must have been designed for the LQGi the stabilizer runs, whatever its kind: the file's
  provenance ``controller_sha256`` must be the ``active_sha256`` of the stabilizer's latest
  ``started`` or ``applied`` event on /amb/switch; and no add-on goes live while the stabilizer is
  shadowing a new controller it has accepted.

No check is skipped because the nodes start together. Until the stabilizer's event has been heard
the pairing is unproven, and the add-on's correction is held at zero (``stabilizer_pairing``
``waiting`` in diagnostics); it goes live, from rest at a sample boundary, once an event proves the
pairing. The first sensor sample waits for that judgement (as ``reference_lockstep`` waits for a
reference), up to ``pairing_timeout_s``: a lockstep stabilizer waits without limit for the add-on's
first correction, so on the graph the paired add-on runs from the first sample as it does offline,
whichever node's discovery came first; once it has published, a wait (a switch asked for before the
stabilizer was ever heard) publishes zeros. An event naming another controller refuses it: the add-on stays at zero (a running one
fades out) and a ``rejected`` event on /amb/switch and the diagnostics say why (``rejected``). No
event within ``pairing_timeout_s`` of wall time leaves it at zero too, reported the same way
(``timed out``). Either way it stays at zero until ``mode`` or ``design_file`` is set again.

A kind's own parameters (``AddonPlugin.parameters``) are declared as ``<kind>.<name>``; setting one
of the kind that runs, or with ``mode`` asking for it, is a switch like ``mode`` (validated by
building the add-on, applied at a sample boundary); one of another kind is kept for when it runs.
A setting the running add-on takes in place (its runtime's ``can_retune``: the adaptation and the
forgetting of ch. 7's predictors) is applied to it at the next sample boundary instead, with no
handover: the add-on goes on from where it is (``accepted`` and ``applied`` events as for a switch).

``mode = off`` needs no design and no check, so the add-on can always be switched off (the fault
monitor does so with ``change_reason = "fault_monitor: <code>"``). An accepted change takes effect at
the next sample boundary, with no correction lost or repeated, and without a bump
(``addon_runtime.AddonHandover``): the outgoing add-on's correction fades out over ``fade_s`` while
the incoming one starts from rest.

Every switch is published on /amb/switch (amb_msgs/ControllerSwitch, ``nodes/switch_events.py``):
``started`` at start-up, ``accepted``, ``applied`` with the first sample whose correction comes from
the new mode, ``rejected`` with the reason; ``change_reason`` set in the same atomic call says why.
Health goes to /diagnostics about once a second: samples processed, late references, stale and
refused inputs, switches, the active mode and file, the pairing (WARN when references were late or
inputs refused since the last report, ERROR while an add-on is held by a refused pairing).

A kind whose runtime reads the stabilizer's current (``AddonPlugin.needs_currents``: the AFC of ch.
5 on e = u) gets it from /amb/currents: while such a kind runs or is asked for, sample k is
answered only once u_k has arrived, as the offline loop computes c_{k+1} after u_k, and with the
encoder angle and spin of the sensor sample (``amb_driver.closed_loop.LoopSample``). A non-finite
current is refused and counted; past ``input_timeout_s`` it goes on with the held one.

With ``reference_lockstep`` sample k is processed only once r_k has arrived (from the second sample
on; the stabilizer's gate, ``amb_driver.framework.lockstep_gate``), so the add-on's error is the one
the offline loop sees; after ``input_timeout_s`` (counted once the reference source has published at
all) it goes on with the held reference and stops waiting until the source is back in step. Its timeout is below the
stabilizer's, so a dead reference source does not make the stabilizer give up on the add-on too.

Hosted by the real-time loop (``amb_bringup.loop_host``, ``hosted=True``), the node does not read
/amb/sensors, /amb/currents or /amb/reference (the stabilizer checks the references and sends them
to the loop, whose cores both take them) nor publish /amb/addon/correction: the same ``AddonCore`` runs in the
loop's own process (``amb_bringup.loop_process``), which computes c_{k+1} from sample k and u_k once
u_k is out. Parameters, pairing, events and diagnostics are the same: a design is loaded, checked
and paired here, and what a sample boundary would take (a switch, a retune, going live) is taken
at once and sent to the loop as handover operations; the loop applies them at its next boundary
and reports that sample (``loop_applied``), from which the events are published; the live add-on's
estimates come with the loop's figures and go out on /amb/addon/estimates with each (0.1 s).
"""

from __future__ import annotations

import sys
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from amb_msgs.msg import BearingSensors, CoilCurrents, ControllerSwitch, PositionReference, ReferenceCorrection
from amb_control.addon_file import AddonFileError, require_controller_pairing
from amb_control.addon_runtime import AddonCore, AddonHandover
from amb_control.addons.plugin import AddonPlugin, AddonRuntime
from amb_control.addons.registry import OFF, addon_kinds, addon_plugin, addon_plugins
from amb_control.errors import AddonPluginError, AmbControlError
from amb_control.stabilizer import file_sha256
from amb_control.nodes.switch_events import CHANGE_REASON, STABILIZER_NODE, SWITCH_TOPIC, SwitchEvents, SwitchRequest
from amb_driver.framework.diagnostics import ERROR, OK, WARN, Health, NodeDiagnostics, create_counted_publisher
from amb_driver.framework.executor import run_node
from amb_driver.framework.lockstep_gate import GatedInput, LockstepGate, Released
from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS, SAMPLE_QOS
from amb_driver.framework.ros_parameters import StartupParameterError, declare_specs
from amb_driver.framework.wire import (CorrectionEncoder, decode_or_report, stamped_header, unpack_currents,
                                       unpack_reference, unpack_sensor_sample)
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.rig import AXES
from amb_driver.framework.sample_inputs import SampleAlignedInput, sample_stamp

#: The parameters whose change is a switch of what runs (with every kind's own, ``<kind>.<name>``).
SWITCH_PARAMETERS = ("mode", "design_file")
#: A running add-on's estimates (the adaptive internal model's frequencies, ch. 6) go out every
#: this many samples (100 Hz at 10 kHz) on this topic: data = [sample, then each named block of
#: layout.dim in turn], so that a bag holds them beside the loop.
ESTIMATES_EVERY = 100
ESTIMATES_TOPIC = "/amb/addon/estimates"

#: Pairing states (module docstring): no add-on; held at zero waiting for the stabilizer's
#: announcement; live; held because the design is for another controller; held because none came.
PAIRING_STATES = ("off", "waiting", "paired", "rejected", "timed out")


def addon_parameters() -> list[ParameterSpec]:
    """The node's parameters: ``mode`` with the registered kinds (``amb_control.addons.registry``)
    and every kind's own parameters as ``<kind>.<name>``."""
    return [
        ParameterSpec("mode", str, OFF, "the active add-on", choices=(OFF,) + addon_kinds()),
        ParameterSpec("design_file", str, "", "add-on design file (npz) written by `design <mode>`"),
        ParameterSpec("sample_time_s", float, 1e-4, "the loop's sample time; a design file must match",
                      lo=1e-6, hi=1.0, runtime=False),
        ParameterSpec("reference_lockstep", bool, False,
                      "process sample k only once the reference for k has arrived (from the second sample on)"),
        ParameterSpec("input_timeout_s", float, 0.5,
                      "wall time to wait for a lockstep reference before going on with the held one (and "
                      "without waiting until the reference source is back in step)", lo=1e-3, hi=60.0),
        ParameterSpec("pairing_timeout_s", float, 30.0,
                      "wall time an add-on waits, its correction held at zero, for amb_stabilizer's "
                      "started/applied event on /amb/switch to prove the pairing; past it the add-on stays "
                      "at zero until it is asked for again. The first sample waits for it too: below the "
                      "driver's startup_timeout_s (120 s), which covers it", lo=0.1, hi=100.0),
        ParameterSpec("fade_s", float, 0.02, "an outgoing add-on's correction fades out over this time "
                      "(raised cosine), s; a cut would leave the LQGi's integrators a bump", lo=1e-4, hi=1.0),
        ParameterSpec(CHANGE_REASON, str, "",
                      "why the mode/design_file change set in the same (atomic) call is made, e.g. "
                      "'fault_monitor: residual'; reported in its /amb/switch event and used by that change only"),
    ] + [replace(spec, name=plugin.parameter_name(spec)) for plugin in addon_plugins() for spec in plugin.parameters]


@dataclass(frozen=True)
class AddonConfig:
    """What runs once paired: the mode, its design file, its plug-in, the loaded design, the runtime
    add-on with the kind's parameter values (None and empty in off)."""

    mode: str
    design_file: str
    plugin: AddonPlugin | None
    design: Any
    addon: AddonRuntime | None
    sha256: str  # of the design file, "" in off
    values: dict[str, Any] = field(default_factory=dict)

    @property
    def active(self) -> str:
        return self.mode if self.addon is None else f"{self.mode} from {self.design_file}"


class AddonNode(Node):
    """Hosts one add-on design and publishes the correction for the next sample."""

    def __init__(self, hosted: bool = False) -> None:
        super().__init__("amb_addon")
        self.hosted = hosted
        # The executor's thread and the host's loop reader share the handover and the pairing.
        self._lock = threading.RLock()
        self.loop = None  # hosted: the loop process the host attaches (``send``), where the core runs
        self._ops: list[tuple] = []       # hosted: handover operations not sent yet
        self._awaiting: dict[int, tuple] = {}   # hosted: sent boundaries by tag, until the loop reports them
        self._tag = 0
        try:
            specs = addon_parameters()
        except AddonPluginError as err:  # a registered plug-in that does not load: say which
            raise StartupParameterError(str(err)) from err
        self._plugin_parameters = tuple(plugin.parameter_name(spec) for plugin in addon_plugins()
                                        for spec in plugin.parameters)
        self._switch_parameters = SWITCH_PARAMETERS + self._plugin_parameters
        params = declare_specs(self, specs, self._apply_parameters, self._on_rejected)
        self.Ts = params["sample_time_s"]
        self.pairing_timeout_s = params["pairing_timeout_s"]
        self._plugin_values = {name: params[name] for name in self._plugin_parameters}
        # The stabilizer's active controller (path, sha256) from its latest started/applied event,
        # and the controller it is shadowing ("" for none).
        self._stabilizer: tuple[str, str] | None = None
        self._stabilizer_pending = ""
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        try:
            self.config = self._configure(params["mode"], params["design_file"], self._plugin_values)
        except ValueError as err:
            raise StartupParameterError(str(err)) from err
        self._pending: tuple[AddonConfig, SwitchRequest] | None = None  # at the next sample boundary
        self._pending_retune: tuple[dict[str, Any], SwitchRequest] | None = None   # likewise, in place
        # Nothing is live before its pairing is proven (module docstring): the handover starts empty.
        self.core = AddonCore(max(1, int(round(params["fade_s"] / self.Ts))), len(AXES))
        self.pairing, self.pairing_reason = "off", ""
        self._pairing_since = 0          # steady ns when the wait for the stabilizer began
        self._go_live = False            # paired: the config's add-on starts at the next sample
        self.live_from = -1              # the first sample whose correction came from the live add-on
        n = len(AXES)
        self.reference = self.core.reference
        self.currents = SampleAlignedInput(n)
        # Samples wait here for r_k (and, for a kind that reads it, u_k), and the first one for the
        # pairing (paused meanwhile).
        self.gate = LockstepGate([GatedInput("reference", self.reference, params["reference_lockstep"],
                                             params["input_timeout_s"]),
                                  GatedInput("currents", self.currents, False, params["input_timeout_s"],
                                             from_second_sample=False)])
        self._gate_currents()
        self.last_k = -1
        self.processed = 0
        self.refused_inputs = 0
        self.loop_refused = 0             # hosted: non-finite samples the loop's core refused
        self._loop_estimates: dict | None = None   # hosted: the live add-on's, as the loop reported them
        self.late_references = 0
        self.stale_samples = 0
        self.refused_parameter_changes = 0
        self._reported = (0, 0)  # late references, refused inputs at the last diagnostics report
        self.switches: list[tuple[int, str]] = []
        self.pub = create_counted_publisher(self, ReferenceCorrection, "/amb/addon/correction", SAMPLE_QOS)
        self._estimates_pub = create_counted_publisher(self, Float64MultiArray, ESTIMATES_TOPIC, SAMPLE_QOS)
        self._wire = CorrectionEncoder()  # published serialized (amb_driver/framework/wire.py)
        self.events = SwitchEvents(self, self.Ts)
        if not hosted:  # hosted, the loop's cores take these (the references from the stabilizer)
            self.create_subscription(BearingSensors, "/amb/sensors", self._on_sensors, MONITOR_QOS, raw=True)
            self.create_subscription(CoilCurrents, "/amb/currents", self._on_currents, MONITOR_QOS, raw=True)
            self.create_subscription(PositionReference, "/amb/reference", self._on_reference, MONITOR_QOS, raw=True)
        self.create_subscription(ControllerSwitch, SWITCH_TOPIC, self._on_switch, EVENT_QOS)
        self.create_timer(0.05, self._check_timeouts, clock=self._steady)
        self.diagnostics = NodeDiagnostics(self, "add-on", self._health)
        self.events.publish("started", 0, SwitchRequest.startup(
            {"mode": self.config.mode, "design_file": self.config.design_file}), self.config.active,
            self.config.sha256)
        self._hold_for_pairing()

    @property
    def handover(self) -> AddonHandover:
        """What is live and fading (hosted: as sent to the loop, which runs its own copies)."""
        return self.core.handover

    @property
    def mode(self) -> str:
        return self.config.mode

    @property
    def design_file(self) -> str:
        return self.config.design_file

    def _gate_currents(self) -> None:
        """Wait for u_k before answering sample k while the add-on running or asked for reads it
        (``AddonPlugin.needs_currents``: the AFC on u), as the offline loop computes it."""
        configs = [self.config] + ([self._pending[0]] if self._pending is not None else [])
        currents = self.gate["currents"]
        currents.lockstep = currents.waiting = any(c.plugin is not None and c.plugin.needs_currents
                                                   for c in configs)

    # --- designs ------------------------------------------------------------------------------

    def _configure(self, mode: str, path: str, plugin_values: dict[str, Any]) -> AddonConfig:
        """Load and check what ``mode`` with ``path`` would run (module docstring); ValueError if unsafe.

        The kind's plug-in loads the file and makes its own checks; the pairing with the
        stabilizer's controller is checked here for every kind, once the stabilizer has been heard."""
        if mode == OFF:
            return AddonConfig(mode, path, None, None, None, "")
        if not path:
            raise ValueError(f"mode {mode!r} needs a design_file holding a {mode} design")
        if not Path(path).is_file():
            raise ValueError(f"design_file: {path!r} does not exist")
        try:
            plugin = addon_plugin(mode)
            design = plugin.load(path, expected_Ts=self.Ts)
        except AmbControlError as err:
            raise ValueError(f"design_file: {err}") from err
        except Exception as err:  # noqa: BLE001 - whatever a damaged file raises, the node stays up
            raise ValueError(f"design_file: {path} could not be loaded ({type(err).__name__}: {err})") from err
        values = {spec.name: plugin_values[plugin.parameter_name(spec)] for spec in plugin.parameters}
        try:
            plugin.require_live(design, path)
            if self._stabilizer is not None:
                require_controller_pairing(design, path, self._stabilizer[1], self._stabilizer[0])
            sha = file_sha256(path)
            addon = plugin.runtime(design, values)
        except (AmbControlError, OSError) as err:
            raise ValueError(f"design_file: {err}") from err
        if self._stabilizer_pending:
            raise ValueError(f"mode {mode!r}: the stabilizer is shadowing controller {self._stabilizer_pending} "
                             "before it takes over; switch the add-on on once it has (its 'applied' event)")
        return AddonConfig(mode, path, plugin, design, addon, sha, values)

    def _pairing_of(self, config: AddonConfig) -> tuple[str, str]:
        """The pairing state of ``config`` with the stabilizer's controller as last heard, and why."""
        if config.addon is None:
            return "off", ""
        if self._stabilizer is None:
            return "waiting", ""
        try:
            require_controller_pairing(config.design, config.design_file, self._stabilizer[1], self._stabilizer[0])
        except AddonFileError as err:
            return "rejected", f"not paired with the stabilizer's controller: {err}"
        return "paired", ""

    def _hold_for_pairing(self) -> None:
        """Judge the pairing of the configured add-on: live at the next sample if proven, else held at
        zero (waiting for the stabilizer's announcement, or refused)."""
        state, reason = self._pairing_of(self.config)
        was = self.pairing
        self.pairing, self.pairing_reason = state, reason
        self._go_live = state == "paired" and self.handover.active is not self.config.addon  # not live yet
        if state == "waiting" and was != "waiting":
            self._pairing_since = self._steady.now().nanoseconds
            self.get_logger().info(f"{self.config.active}: correction held at zero until {STABILIZER_NODE}'s "
                                   f"controller is heard on {SWITCH_TOPIC} (pairing_timeout_s = "
                                   f"{self.pairing_timeout_s:g} s)")
        elif state == "rejected":
            self._refuse_pairing(reason)
        self._pause_for_pairing()
        self._forward()

    def _refuse_pairing(self, reason: str) -> None:
        """Hold the add-on at zero for good (until asked again) and report why on /amb/switch."""
        self._go_live = False
        if self.handover.active is not None:
            self._switch_handover(None)  # fades out from the next sample
        self.get_logger().error(f"{self.config.active} held at zero: {reason}")
        self.events.publish("rejected", self.last_k, SwitchRequest.of(
            {"mode": self.mode, "design_file": self.design_file}, {}), OFF, "", reason=reason)

    def _apply_parameters(self, changes: dict[str, Any]) -> None:
        """Validate everything first, then apply: a rejected change leaves the node as it was."""
        pending = None
        values = {**self._plugin_values, **{k: v for k, v in changes.items() if k in self._plugin_parameters}}
        mode = changes.get("mode", self.mode)
        in_place = self._in_place(changes, values)
        # a kind's own parameter switches only while that kind runs or is asked for; else it is kept
        if in_place is not None:
            self._pending_retune = (in_place, SwitchRequest.of(changes, self._values()))
        elif any(name in changes for name in SWITCH_PARAMETERS) or \
                any(name.startswith(f"{mode}.") for name in changes if name in self._plugin_parameters):
            config = self._configure(mode, changes.get("design_file", self.design_file),
                                     values)  # ValueError: rejected
            pending = (config, SwitchRequest.of(changes, self._values()))
        with self._lock:  # loaded and checked above; applied at a sample boundary of a hosting loop
            self._apply_checked(changes, values, in_place, pending)

    def _apply_checked(self, changes: dict[str, Any], values: dict[str, Any], in_place, pending) -> None:
        self._plugin_values = values
        reference = self.gate["reference"]
        if "input_timeout_s" in changes:
            reference.timeout_s = self.gate["currents"].timeout_s = changes["input_timeout_s"]
        if "pairing_timeout_s" in changes:
            self.pairing_timeout_s = changes["pairing_timeout_s"]
        if "fade_s" in changes:
            self.handover.fade_samples = max(1, int(round(changes["fade_s"] / self.Ts)))
            self._hosted_op("fade", self.handover.fade_samples)
        if "reference_lockstep" in changes:
            reference.lockstep = reference.waiting = changes["reference_lockstep"]
        if in_place is not None:
            self.events.publish("accepted", self.last_k, self._pending_retune[1], self.config.active,
                                self.config.sha256)
        if pending is not None:
            if self._pending is not None:
                self.get_logger().info(f"replaces the pending switch to {self._pending[0].active}")
            self._pending = pending
            self._gate_currents()
            self.events.publish("accepted", self.last_k, pending[1], self.config.active, self.config.sha256)
        self._forward()

    def _in_place(self, changes: dict[str, Any], values: dict[str, Any]) -> dict[str, Any] | None:
        """The running kind's values when ``changes`` are only settings its runtime takes in place
        (``can_retune``: the adaptation of ch. 7's predictors), applied at the next sample boundary
        without a handover; None when the change is a switch (or nothing for the running kind)."""
        runtime, plugin = self.config.addon, self.config.plugin
        if runtime is None or plugin is None or self._pending is not None or not hasattr(runtime, "can_retune") \
                or any(name in changes for name in SWITCH_PARAMETERS):
            return None
        own = [name for name in changes if name in self._plugin_parameters]
        if not own or any(not name.startswith(f"{self.mode}.") for name in own):
            return None
        kind_values = {spec.name: values[plugin.parameter_name(spec)] for spec in plugin.parameters}
        return kind_values if runtime.can_retune(kind_values) else None

    def _values(self) -> dict[str, Any]:
        reference = self.gate["reference"]
        return {"mode": self.mode, "design_file": self.design_file, "input_timeout_s": reference.timeout_s,
                "reference_lockstep": reference.lockstep, **self._plugin_values}

    def _on_rejected(self, changes: dict[str, Any], reason: str) -> None:
        self.refused_parameter_changes += 1
        if any(name in changes for name in self._switch_parameters):
            self.events.publish("rejected", self.last_k, SwitchRequest.of(changes, self._values()),
                                self.config.active, self.config.sha256, reason=reason)

    def _on_switch(self, m: ControllerSwitch) -> None:
        """Follow the stabilizer's controller: the pairing check of the add-on held or running."""
        if m.node != STABILIZER_NODE:
            return
        with self._lock:
            self._follow_stabilizer(m)

    def _follow_stabilizer(self, m: ControllerSwitch) -> None:
        if m.event in ("started", "applied"):
            changed = self._stabilizer != (m.active, m.active_sha256)
            self._stabilizer, self._stabilizer_pending = (m.active, m.active_sha256), ""
            if self.pairing == "waiting" or (changed and self.pairing == "paired"):
                self._hold_for_pairing()  # a first sample waiting for the pairing goes now
        elif m.event == "accepted" and "controller_file" in m.parameters:
            self._stabilizer_pending = m.new_values[list(m.parameters).index("controller_file")]

    def _check_timeouts(self) -> None:
        with self._lock:
            self._expire()

    def _expire(self) -> None:
        self._run(self.gate.expire(self._now_s()))
        if self.pairing == "waiting" and \
                (self._steady.now().nanoseconds - self._pairing_since) * 1e-9 > self.pairing_timeout_s:
            self.pairing = "timed out"
            self.pairing_reason = (f"no started/applied event from {STABILIZER_NODE} on {SWITCH_TOPIC} within "
                                   f"pairing_timeout_s = {self.pairing_timeout_s:g} s, so the pairing with its "
                                   "controller cannot be checked; set mode again once the stabilizer runs")
            self._refuse_pairing(self.pairing_reason)
            self._pause_for_pairing()
            self._forward()

    # --- per sample -----------------------------------------------------------------------------

    def _on_reference(self, raw: bytes) -> None:
        self._on_gated_input(raw, "reference", unpack_reference, "PositionReference")

    def _on_currents(self, raw: bytes) -> None:
        self._on_gated_input(raw, "currents", unpack_currents, "CoilCurrents")

    def _on_gated_input(self, raw: bytes, name: str, decode, type_name: str) -> None:
        """A per-sample input of the gate (r_k, u_k): decoded, refused and counted if malformed or
        not finite, else put in for its sample."""
        decoded = decode_or_report(decode, raw, type_name, self.get_logger())
        if decoded is None:
            self.refused_inputs += 1
            return
        sample, values = decoded
        v = np.array(values)
        if not np.all(np.isfinite(v)):
            self.refused_inputs += 1
            self.get_logger().warning(f"refused {name} for sample {sample}: values must be "
                                      f"{len(AXES)} finite numbers", throttle_duration_sec=1.0)
            return
        with self._lock:
            self._run(self.gate.put(name, sample, v))

    def _on_sensors(self, raw: bytes) -> None:
        decoded = decode_or_report(unpack_sensor_sample, raw, "BearingSensors", self.get_logger())
        if decoded is None:
            self.refused_inputs += 1
            return
        k = decoded.sample
        if self.gate.stale(k):
            self.stale_samples += 1
            return  # a repeat of a sample processed or waiting
        self._run(self.gate.offer(k, decoded, self._now_s()))

    def _now_s(self) -> float:
        return self._steady.now().nanoseconds * 1e-9

    def _pause_for_pairing(self) -> None:
        """Before its first correction the node waits for the pairing to be judged (module docstring):
        the gate is paused meanwhile, so no reference timeout runs either (pairing_timeout_s bounds it)."""
        if self.pairing == "waiting" and self.processed == 0:
            self.gate.pause()
        elif self.gate.paused:
            self._run(self.gate.resume(self._now_s()))

    def _run(self, released: list[Released]) -> None:
        for r in released:
            if r.late:
                self.late_references += 1
                self.get_logger().error(f"sample {r.sample}: no {' or '.join(r.late)} within input_timeout_s = "
                                        f"{self.gate['reference'].timeout_s:g} s; going on with the held "
                                        "value", throttle_duration_sec=1.0)
            self._process(r.sample, r.payload)

    def _process(self, k: int, s) -> None:
        after = self._take_boundary()
        c = self.core.correct(k, s, self.currents.at(k))
        if self.core.refused:
            self.refused_inputs += 1
            self.get_logger().error(f"sample {k}: non-finite sensor values; holding the correction",
                                    throttle_duration_sec=1.0)
        header = stamped_header(*sample_stamp(k + 1, self.Ts))
        self.pub.publish(self._wire.pack(header, k + 1, c, self.mode))
        if k % ESTIMATES_EVERY == 0:
            self._publish_estimates(k + 1)
        self.last_k = k
        self.processed += 1
        self._boundary_done(k, *after)

    def _take_boundary(self) -> tuple:
        """What this sample boundary takes (a pending retune or switch first, then going live once
        paired), applied to the handover; returns what ``_boundary_done`` reports once the boundary's
        sample is known."""
        retuned = self._pending_retune
        if retuned is not None:   # in place, at this sample boundary: the same runtime goes on
            self._pending_retune = None
            if self.handover.active is self.config.addon:
                self._hosted_op("retune", retuned[0])
            self.config.addon.retune(retuned[0])
            self.config = replace(self.config, values=retuned[0])
        switched, state = self._pending, ""
        if switched is not None:
            self.config, self._pending = switched[0], None
            self._gate_currents()
            self._switch_handover(None)  # the outgoing add-on fades out; the incoming one is judged
            self.pairing = "off"
            state, _ = self._pairing_of(self.config)
            self._go_live = state == "paired"
        went_live = self._go_live
        if went_live:  # proven paired: from rest at this sample boundary
            self._go_live = False
            self._switch_handover(self.config.addon)
            self.pairing, self.pairing_reason = "paired", ""
        return retuned, switched, state, went_live

    def _switch_handover(self, runtime: AddonRuntime | None) -> None:
        self.handover.switch(runtime)
        self._hosted_op("switch", runtime)

    def _hosted_op(self, *op) -> None:
        """Hosted: a handover operation for the loop's copy, sent by the next ``_forward``."""
        if self.loop is not None:
            self._ops.append(op)

    def _boundary_done(self, k: int, retuned, switched, state: str, went_live: bool) -> None:
        """The events of the boundary at sample k (c_{k+1} the first from what it took), after its
        correction has gone out."""
        if switched is not None:
            self.switches.append((k, switched[0].mode))
        if went_live:
            self.live_from = k + 1
            if switched is None:
                self.get_logger().info(f"{self.config.active} paired with {STABILIZER_NODE}'s controller "
                                       f"{self._stabilizer[0]}: live from sample {k + 1}")
        if retuned is not None:
            self.events.publish("applied", k + 1, retuned[1], self.config.active, self.config.sha256)
        if switched is not None:  # after the correction: the events are not on the loop's path
            self.events.publish("applied", k + 1, switched[1], self.config.active, self.config.sha256)
            if state in ("waiting", "rejected"):
                self._hold_for_pairing()  # starts the wait, or reports the refusal

    # --- hosted by the real-time loop -----------------------------------------------------------

    def _forward(self) -> None:
        """Hosted: what the next boundary would take is taken now and sent to the loop with the
        handover operations so far (module docstring); nothing without a loop."""
        if self.loop is None:
            return
        after = self._take_boundary() if self._pending is not None or self._pending_retune is not None \
            or self._go_live else None
        if not self._ops and after is None:
            return
        ops, self._ops = self._ops, []
        self._tag += 1
        if after is not None:
            self._awaiting[self._tag] = after
        self.loop.send("addon", self._tag, ops, self.mode)

    def loop_applied(self, tag: int, k: int) -> None:
        """Hosted: the loop applied the operations sent as ``tag`` at the boundary of sample k."""
        with self._lock:
            after = self._awaiting.pop(tag, None)
            if after is not None:
                self._boundary_done(k, *after)

    def loop_report(self, figures: dict[str, Any]) -> None:
        """Hosted: the loop core's counts (about every 0.1 s)."""
        with self._lock:
            self.processed, self.last_k = figures["corrected"], figures["last_sample"]
            self.loop_refused = figures["addon_refused"]
            self._loop_estimates = figures["estimates"]
        if self._loop_estimates is not None:  # every report (0.1 s), not every ESTIMATES_EVERY samples
            self._publish_estimates(self.last_k + 1)

    def _estimates(self) -> dict | None:
        """The running add-on's estimates (``AddonRuntime.estimates``: the adaptive internal
        model's frequencies and their spreads); hosted, as the loop last reported them."""
        if self.loop is not None:
            return self._loop_estimates
        estimates = getattr(self.handover.active, "estimates", None)
        return None if estimates is None else estimates()

    def _publish_estimates(self, k: int) -> None:
        """The running add-on's estimates for sample k on /amb/addon/estimates."""
        values = self._estimates()
        if values is None:
            return
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=name, size=len(v), stride=len(v)) for name, v in values.items()]
        msg.data = [float(k)] + [float(x) for v in values.values() for x in v]
        self._estimates_pub.publish(msg)

    # --- health ---------------------------------------------------------------------------------

    def _health(self) -> Health:
        counts = (self.late_references, self.refused_inputs + self.loop_refused)
        troubled = counts != self._reported
        self._reported = counts
        message = f"{self.config.active}, sample {self.last_k}"
        held = self.pairing in ("rejected", "timed out")
        if self.pairing == "waiting":
            message += f" (held at zero: waiting for {STABILIZER_NODE}'s controller)"
        elif held:
            message += f" (held at zero: {self.pairing_reason})"
        if troubled:
            message += " (references late or inputs refused)"
        return Health(ERROR if held else WARN if troubled else OK, message, {
            "mode": self.mode, "design_file": self.design_file, "design_sha256": self.config.sha256,
            "samples_processed": self.processed, "last_sample": self.last_k,
            "late_references": self.late_references, "stale_samples": self.stale_samples,
            "refused_inputs": self.refused_inputs + self.loop_refused, "refused_parameter_changes": self.refused_parameter_changes,
            "switches_applied": self.events.counts["applied"], "switches_rejected": self.events.counts["rejected"],
            "switch_pending": self._pending is not None, "stabilizer_pairing": self.pairing,
            "pairing_reason": self.pairing_reason, "live": self.handover.active is not None,
            "live_from_sample": self.live_from, **self._estimate_values()})

    def _estimate_values(self) -> dict[str, str]:
        values = self._estimates()
        return {} if values is None else {name: ",".join(f"{x:.3f}" for x in v) for name, v in values.items()}


def main(argv: list[str] | None = None) -> int:
    return run_node("amb_addon", AddonNode, argv)


if __name__ == "__main__":
    sys.exit(main())
