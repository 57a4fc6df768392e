"""The `amb_stabilizer` node: the only node that closes the loop on every sample.

For each /amb/sensors sample k it forms the reference r_k + c_k + x_k (reference, add-on correction
and identification excitation, each matched to k by its sample index), calls the LQGi controller's
``step()`` and publishes the /amb/currents message answering k (DESIGN.md, "One sample, k").

``controller_file`` may change while the rotor spins. Before a controller goes live, at start-up
and at run time alike, it must pass ``amb_control.stabilizer.load_controller_robust``: format,
dimensions, sample time, eq. 2.33 consistency, closed-loop stability against its nominal model, and
robust stability against the file's W_r (the robust peak of eq. 2.36 recorded by the writer, under
the file's seal, below 1; a file without W_r or without an intact seal is refused). At run time a
swap is also refused while the add-on is active (the latest /amb/addon/correction, heard within
the last 0.5 s of wall time or 1000 samples, came from a mode other than off): the add-on's
inversion filter was designed for the live LQGi (eq. 3.5), so it must be switched off first. A
rejected change goes back to the parameter client with the reason, and the running controller, the
parameter value and any pending switch stay as they were. A valid one first runs in the shadow of
the live controller, fed the same measurements and the applied currents, for ``shadow_samples``
so its observer converges; then, at a sample boundary, its integrators are set so that its first
output equals the live controller's next output, and it takes over without a bump.

Every switch is published on /amb/switch (amb_msgs/ControllerSwitch, ``nodes/switch_events.py``):
``started`` at start-up, ``accepted`` when the shadowing begins, ``applied`` with the first sample
the new controller answers, ``rejected`` with the reason; ``change_reason`` set in the same atomic
call says why (the add-on node pairs its designs with the ``active_sha256`` of these events). Health
goes to /diagnostics about once a second: samples answered, late inputs, stale samples, refused
inputs, switches, the active file and the shadowing (WARN when inputs were late or refused since
the last report).

With ``correction_lockstep`` and ``reference_lockstep`` it answers sample k only once the add-on's
c_k and the reference r_k have arrived (from the second sample on: both are computed from sample
k-1), so a graph with an add-on and a sensor-driven reference reproduces the offline loop exactly;
after ``input_timeout_s`` of wall time (counted only once the input has published at all) it goes on
with the held value, reports it, and stops waiting for that input until it publishes ahead of the
loop again, so a dead add-on costs one pause, not the rotor.

With ``excitation_lockstep`` (set by the identification runs) the node answers sample k only once
the excitation x_k has arrived, so the excitation applied is exactly the one recorded, whatever
the timing of the processes (DESIGN.md, "Time"). Until the first excitation message arrives it
waits without limit (the driver's start-up timeout judges a source that never comes); after that,
if none arrives within ``excitation_timeout_s`` (wall time) it answers with the held excitation,
reports it, and stops waiting until the excitation source publishes again.

With ``reference_source``, ``correction_source`` or ``excitation_source`` set (a node's fully
qualified name; the graph sets them), only that node may publish the input: the node looks at the
publisher list every 0.2 s (``framework.topic_authority``), logs an error naming any other
publisher, reports it in diagnostics (ERROR) and refuses every message of that topic while it is
there, the value in force standing in for it (its messages cannot be told apart from the allowed
node's: Jazzy's rclpy gives no publisher per message here).

Hosted by the real-time loop (``amb_bringup.loop_host``, ``hosted=True``), the node does not read
/amb/sensors or /amb/addon/correction nor publish /amb/currents: the same ``StabilizerCore`` runs in
the loop's own process (``amb_bringup.loop_process``), which answers every sample with the add-on's
correction in memory, and the host publishes decimated topics. Its parameters, services, events and
diagnostics are the same: a controller swap is loaded and checked here and sent to the loop, which
starts shadowing it at its next sample and reports the sample it took over at (``loop_switched``);
references and excitations are checked here and sent on (``loop``: the host's ``LoopProcess``).
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from amb_msgs.msg import BearingSensors, CoilCurrents, Excitation, PositionReference, ReferenceCorrection
from amb_control.addons.registry import OFF
from amb_control.errors import ControllerFileError
from amb_ident.errors import ModelFileError
from amb_control.stabilizer import BumplessTransfer, LQGiController, StabilizerCore, file_sha256, load_controller_robust
from amb_control.nodes.switch_events import CHANGE_REASON, SwitchEvents, SwitchRequest
from amb_driver.framework.diagnostics import ERROR, OK, WARN, Health, NodeDiagnostics, create_counted_publisher
from amb_driver.framework.executor import run_node
from amb_driver.framework.qos import LOCKSTEP_QOS, MONITOR_QOS, SAMPLE_QOS
from amb_driver.framework.wire import (CommandEncoder, decode_or_report, header_bytes, unpack_correction,
                                   unpack_reference, unpack_sensors)
from amb_driver.framework.ros_parameters import StartupParameterError, declare_specs
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.rig import AXES
from amb_driver.framework.lockstep_gate import GatedInput, LockstepGate, Released
from amb_driver.framework.sample_inputs import SampleAlignedInput
from amb_driver.framework.topic_authority import TopicAuthority

SHADOW_SAMPLES = 500  # 50 ms at 10 kHz: many observer time constants of a ~50 Hz design
# The add-on counts as active while its latest correction, from a mode other than off, is this recent.
ADDON_ACTIVE_WALL_S = 0.5
ADDON_ACTIVE_SAMPLES = 1000

#: The default bound on a reference: half the default rig's backup clearance, so that no reference
#: an outside node publishes can ask the rotor into the backup bearings.
MAX_REFERENCE_M = 112.5e-6

#: The stabilizer's per-sample inputs and their topics.
INPUT_TOPICS = {"reference": "/amb/reference", "correction": "/amb/addon/correction", "excitation": "/amb/excitation"}
SOURCE_CHECK_S = 0.2   # how often the publisher lists of the inputs are looked at

STABILIZER_PARAMETERS = [
    ParameterSpec("controller_file", str, "", "LQGi design file (npz) written by `design lqgi`"),
    ParameterSpec("sample_time_s", float, 1e-4, "the loop's sample time; a controller file must match",
                  lo=1e-6, hi=1.0, runtime=False),
    ParameterSpec("shadow_samples", int, SHADOW_SAMPLES,
                  "samples a new controller runs in the shadow of the live one before it takes over",
                  lo=1, hi=1_000_000),
    ParameterSpec("excitation_lockstep", bool, False,
                  "answer sample k only once the excitation for k has arrived (identification runs)"),
    ParameterSpec("excitation_timeout_s", float, 1.0,
                  "wall time to wait for a sample's excitation before going on without it",
                  lo=1e-3, hi=60.0),
    ParameterSpec("correction_lockstep", bool, False,
                  "answer sample k only once the add-on's correction for k has arrived (from the "
                  "second sample on: the add-on answers sample k-1 with it)"),
    ParameterSpec("reference_lockstep", bool, False,
                  "answer sample k only once the reference for k has arrived (from the second sample "
                  "on, for a reference source driven by the sensors)"),
    ParameterSpec("input_timeout_s", float, 1.0,
                  "wall time to wait for a lockstep correction or reference before going on with "
                  "the held value (and without waiting until that input publishes again); below the "
                  "driver's command_timeout_s, so a dead add-on does not stop the loop", lo=1e-3, hi=60.0),
    ParameterSpec("max_reference_m", float, MAX_REFERENCE_M,
                  "largest reference taken on any axis, m (half the rig's 225 um backup clearance by "
                  "default); a larger one is refused and counted, the reference in force kept", lo=1e-7, hi=1e-3),
    *(ParameterSpec(f"{name}_source", str, "", f"the only node (fully qualified name) that may publish {topic}; "
                    "another publisher's presence refuses the topic's messages ('' : anyone)", runtime=False)
      for name, topic in INPUT_TOPICS.items()),
    ParameterSpec(CHANGE_REASON, str, "",
                  "why the controller_file change set in the same (atomic) call is made; reported in its "
                  "/amb/switch event and used by that change only"),
]


class StabilizerNode(Node):
    """Hosts one LQGiController and answers every sensor sample with a current command."""

    def __init__(self, hosted: bool = False) -> None:
        super().__init__("amb_stabilizer")
        self.hosted = hosted
        # The executor's thread and the host's loop reader share the switch bookkeeping.
        self._lock = threading.RLock()
        self.core: StabilizerCore | None = None  # the live LQGi, a pending one shadowing it, the inputs
        self.loop = None  # hosted: the loop process the host attaches (``send``), where the core runs
        self.loop_figures: dict[str, Any] = {}   # hosted: the loop's latest figures of the core
        self.pending_file = ""
        self.pending_sha256 = ""
        self.pending_request: SwitchRequest | None = None
        self._switched: SwitchRequest | None = None  # applied at the sample just answered
        params = declare_specs(self, STABILIZER_PARAMETERS, self._apply_parameters, self._on_rejected)
        self.Ts = params["sample_time_s"]
        self.shadow_samples = params["shadow_samples"]
        self.max_reference_m = params["max_reference_m"]
        self.late_inputs = 0
        if not params["controller_file"]:
            raise StartupParameterError("controller_file: required; give the LQGi design file (npz)")
        try:
            controller, self.controller_sha256 = self._load(params["controller_file"])
        except ValueError as err:
            raise StartupParameterError(str(err)) from err
        self.controller_file = params["controller_file"]
        self.core = StabilizerCore(controller)
        self._addon_mode = ""          # the controller field of the latest add-on correction
        self._addon_heard = (0.0, 0)   # its wall time (monotonic s) and sample

        n = len(AXES)
        self.reference = self.core.reference
        self.correction = SampleAlignedInput(n)
        self.excitation = self.core.excitation
        # The correction and the reference are computed from sample k - 1 (none for the first
        # sample); the excitation is published ahead of the loop, for every sample.
        self.gate = LockstepGate([
            GatedInput("correction", self.correction, params["correction_lockstep"], params["input_timeout_s"]),
            GatedInput("reference", self.reference, params["reference_lockstep"], params["input_timeout_s"]),
            GatedInput("excitation", self.excitation, params["excitation_lockstep"],
                       params["excitation_timeout_s"], from_second_sample=False)], keep_latest=True)
        self.last_answered = -1
        self.answered = 0
        self.stale_samples = 0
        self.refused_inputs = 0
        self.late_excitations = 0
        self.refused_parameter_changes = 0
        self._reported = (0, 0)  # late inputs (lockstep inputs and excitation), refused inputs
        self._told_waiting = False
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._wire = CommandEncoder()
        self._source = self.get_fully_qualified_name()  # what a driver's command_source checks
        self._last_answer = b""
        self.pub = create_counted_publisher(self, CoilCurrents, "/amb/currents", SAMPLE_QOS)
        # The lockstep path takes and publishes serialized messages (see amb_driver/framework/wire.py).
        if not hosted:
            self.create_subscription(BearingSensors, "/amb/sensors", self._on_sensors, LOCKSTEP_QOS, raw=True)
            self.create_subscription(ReferenceCorrection, "/amb/addon/correction", self._on_correction,
                                     MONITOR_QOS, raw=True)
        self.create_subscription(PositionReference, "/amb/reference", self._on_reference, MONITOR_QOS, raw=True)
        self.create_subscription(Excitation, "/amb/excitation", self._on_excitation, MONITOR_QOS)
        # Wall-time timer: in lockstep, simulated time stands still while the loop waits (a hosted
        # node gates nothing, and each callback of the executor's thread costs the loop thread).
        if not hosted:
            self.create_timer(0.05, self._check_deferred, clock=self._steady)
        # In a hosted loop the correction comes in memory; the host publishes the topic itself.
        self._authorities = {name: TopicAuthority(topic, "" if hosted and name == "correction"
                                                  else params[f"{name}_source"])
                             for name, topic in INPUT_TOPICS.items()}
        self.foreign_inputs = 0
        self.create_timer(SOURCE_CHECK_S, self._check_sources, clock=self._steady)
        self.events = SwitchEvents(self, self.Ts)
        self.diagnostics = NodeDiagnostics(self, "stabilizer", self._health)
        self.get_logger().info(f"LQGi from {self.controller_file} ({controller.n_states} states)")
        self.events.publish("started", 0, SwitchRequest.startup({"controller_file": self.controller_file}),
                            self.controller_file, self.controller_sha256)

    @property
    def transfer(self) -> BumplessTransfer | None:
        """The live LQGi and a pending one shadowing it (hosted: as sent to the loop)."""
        return self.core.transfer if self.core is not None else None

    # --- controller files ---------------------------------------------------------------------

    def _load(self, path: str) -> tuple[LQGiController, str]:
        """The controller of ``path`` and the file's SHA-256, if it may go live (module docstring)."""
        if not Path(path).is_file():
            raise ValueError(f"controller_file: {path!r} does not exist")
        try:
            return LQGiController(load_controller_robust(path, expected_Ts=self.Ts)), file_sha256(path)
        except (ControllerFileError, ModelFileError) as err:
            raise ValueError(f"controller_file: {err}") from err
        except Exception as err:  # noqa: BLE001 - whatever a damaged file raises, the node stays up
            raise ValueError(f"controller_file: {path} could not be loaded ({type(err).__name__}: {err})") from err

    def _addon_active(self) -> str:
        """The add-on's mode if it is active (module docstring), else ""."""
        mode = self._addon_mode
        if not mode or mode == OFF:
            return ""
        wall, sample = self._addon_heard
        recent = time.monotonic() - wall < ADDON_ACTIVE_WALL_S or self.last_answered - sample < ADDON_ACTIVE_SAMPLES
        return mode if recent else ""

    def _values(self) -> dict[str, Any]:
        g = self.gate
        return {"controller_file": self.controller_file, "shadow_samples": self.shadow_samples,
                "excitation_lockstep": g["excitation"].lockstep, "excitation_timeout_s": g["excitation"].timeout_s,
                "correction_lockstep": g["correction"].lockstep, "reference_lockstep": g["reference"].lockstep,
                "input_timeout_s": g["correction"].timeout_s}

    def _on_rejected(self, changes: dict[str, Any], reason: str) -> None:
        self.refused_parameter_changes += 1
        if "controller_file" in changes:
            self.events.publish("rejected", self.last_answered, SwitchRequest.of(changes, self._values()),
                                self.controller_file, self.controller_sha256, reason=reason)

    def _apply_parameters(self, changes: dict[str, Any]) -> None:
        """Validate the controller file first, then apply: a rejected change leaves the node as it was."""
        candidate = None
        if "controller_file" in changes and self.transfer is not None:
            path = changes["controller_file"]
            controller, sha = self._load(path)  # raises ValueError: change rejected
            addon = self._addon_active()
            if addon:
                raise ValueError(
                    f"controller_file: the add-on (mode {addon}) was designed for the live LQGi; switch it "
                    "off (ros2 param set /amb_addon mode off) before swapping the stabilizer")
            candidate = (controller, path, sha, SwitchRequest.of(changes, self._values()))
        if "shadow_samples" in changes:
            self.shadow_samples = changes["shadow_samples"]
        if "max_reference_m" in changes:
            self.max_reference_m = changes["max_reference_m"]
        g = self.gate
        if "excitation_timeout_s" in changes:
            g["excitation"].timeout_s = changes["excitation_timeout_s"]
        for name in ("correction", "reference", "excitation"):
            if f"{name}_lockstep" in changes:
                g[name].lockstep = g[name].waiting = changes[f"{name}_lockstep"]
        if "input_timeout_s" in changes:
            g["correction"].timeout_s = g["reference"].timeout_s = changes["input_timeout_s"]
        if candidate is not None:
            if self.transfer.pending is not None:
                self.get_logger().info(f"replaces the pending switch to {self.pending_file}")
            with self._lock:  # at a sample boundary of a hosting loop
                controller, self.pending_file, self.pending_sha256, self.pending_request = candidate
                self.transfer.request(controller, self.shadow_samples)
                if self.loop is not None:
                    self.loop.send("controller", controller, self.shadow_samples)
            self.events.publish("accepted", self.last_answered, self.pending_request, self.controller_file,
                                self.controller_sha256)
            self.get_logger().info(f"controller_file {self.pending_file}: shadowing for "
                                   f"{self.shadow_samples} samples before it takes over")

    # --- per-sample inputs --------------------------------------------------------------------

    def _checked(self, sample: int, values, what: str) -> np.ndarray | None:
        v = np.asarray(values, dtype=float)
        if v.shape != (len(AXES),) or not np.all(np.isfinite(v)):
            self.refused_inputs += 1
            self.get_logger().warning(f"refused {what} for sample {sample}: values must be "
                                      f"{len(AXES)} finite numbers", throttle_duration_sec=1.0)
            return None
        if what == "reference":
            # Corrections are not bounded so: an add-on's passes through its inversion filter, the
            # loop's inverse, and legitimately exceeds the clearance (-192 um in a table-3 run of
            # the repetitive add-on) while the rotor moves by microns.
            limit = self.max_reference_m
            axis = int(np.argmax(np.abs(v)))
            if abs(v[axis]) > limit:
                self.refused_inputs += 1
                self.get_logger().warning(
                    f"refused {what} for sample {sample}: {v[axis] * 1e6:.1f} um on {AXES[axis]}; accepted: "
                    f"within +/-{limit * 1e6:g} um (max_reference_m)", throttle_duration_sec=1.0)
                return None
        return v

    def _on_reference(self, raw: bytes) -> None:
        decoded = decode_or_report(unpack_reference, raw, "PositionReference", self.get_logger())
        if decoded is None:
            self.refused_inputs += 1
            return
        self._on_input(*decoded, "reference")

    def _on_correction(self, raw: bytes) -> None:
        decoded = decode_or_report(unpack_correction, raw, "ReferenceCorrection", self.get_logger())
        if decoded is None:
            self.refused_inputs += 1
            return
        sample, correction, controller = decoded
        if not self._authorities["correction"].foreign:  # a stranger's says nothing of the add-on
            self._addon_mode, self._addon_heard = controller, (time.monotonic(), sample)
        self._on_input(sample, correction, "correction")

    def _on_excitation(self, m: Excitation) -> None:
        self._on_input(m.sample, m.excitation, "excitation")

    def _check_sources(self) -> None:
        for name, authority in self._authorities.items():
            for stranger in sorted(authority.check(self)):
                self.get_logger().error(f"foreign publisher {stranger} on {authority.topic} (only {authority.allowed} "
                                        f"may publish it): every {name} is refused while it is there")

    def _on_input(self, sample: int, values, what: str) -> None:
        foreign = self._authorities[what].foreign
        if foreign:
            self.foreign_inputs += 1
            self.get_logger().warning(f"refused {what} for sample {sample}: {', '.join(sorted(foreign))} also "
                                      f"publishes {INPUT_TOPICS[what]}", throttle_duration_sec=1.0)
            values = None
        v = None if values is None else self._checked(sample, values, what)
        if self.loop is not None:  # hosted: the core in the loop's process takes it (none refused)
            if v is not None:
                self.loop.send("input", what, sample, v)
            return
        with self._lock:
            if v is None:
                # A refused input never acts: the value in force stands in for it, at once, so a
                # lockstep loop does not wait out input_timeout_s for the sample.
                v = self.gate[what].buffer.at(sample - 1)
            self._answer_released(self.gate.put(what, sample, v))

    def _check_deferred(self) -> None:
        now = self._steady.now().nanoseconds * 1e-9
        k = self.gate.waiting
        if k is None:
            return
        released = self.gate.expire(now)
        if not released and "excitation" in self.gate.missing(k) and not self.gate["excitation"].seen \
                and not self._told_waiting:
            self._told_waiting = True
            self.get_logger().warning(f"sample {k}: waiting for the excitation source's first message "
                                      "(excitation_lockstep)")
        self._answer_released(released)

    def _answer_released(self, released: list[Released]) -> None:
        for r in released:
            if r.late:
                self._report_late(r.sample, r.late)
            self._answer(*r.payload)

    def _report_late(self, k: int, late: tuple[str, ...]) -> None:
        g = self.gate
        if "excitation" in late:
            self.late_excitations += 1
            self.get_logger().error(
                f"sample {k}: no excitation within excitation_timeout_s = {g['excitation'].timeout_s:g} s; "
                "going on with the held excitation and not waiting until the excitation source publishes again")
        others = [n for n in late if n != "excitation"]
        if others:
            self.late_inputs += 1
            self.get_logger().error(
                f"sample {k}: no {' or '.join(others)} within input_timeout_s = {g['correction'].timeout_s:g} s; "
                "going on with the held value, not waiting until it publishes ahead of the loop again",
                throttle_duration_sec=1.0)

    def _on_sensors(self, raw: bytes) -> None:
        decoded = decode_or_report(unpack_sensors, raw, "BearingSensors", self.get_logger())
        if decoded is None:
            self.refused_inputs += 1
            return
        k, positions = decoded
        if k <= self.last_answered:
            self._answer(raw, k, positions)  # a repeat of the sample just answered, or stale
            return
        # Lockstep inputs: the answer waits for them (it then comes from their callbacks).
        self._answer_released(self.gate.offer(k, (raw, k, positions), self._steady.now().nanoseconds * 1e-9))

    def _answer(self, raw: bytes, k: int, positions) -> None:
        if k <= self.last_answered:
            if k == self.last_answered:
                self.pub.publish(self._last_answer)  # a repeat of the sample just answered
            else:
                self.stale_samples += 1
            return
        self._control(k, positions, self.correction.at(k))
        self._last_answer = self._wire.pack(header_bytes(raw), k, self.core.u, self._source)
        self.pub.publish(self._last_answer)
        self._answered_sample(k)

    def _control(self, k: int, positions, correction: np.ndarray) -> None:
        """One step of the live controller on y_k and r_k + c_k + x_k into ``core.u``."""
        with self._lock:
            self.core.answer(k, positions, correction)
        if self.core.refused:
            # Never into the observer: the last command is held; the driver's and the fault
            # monitor's watchdogs judge the sensor.
            self.refused_inputs += 1
            what = ("non-finite sensor values; holding the last command" if self.core.refused == "sensor"
                    else "a non-finite correction; taken as zero")
            self.get_logger().error(f"sample {k}: {what}", throttle_duration_sec=1.0)
        if self.transfer.switched:  # from the next sample on the new controller answers
            self._took_over()

    def _took_over(self) -> None:
        self.controller_file, self.controller_sha256 = self.pending_file, self.pending_sha256
        self._switched, self.pending_request = self.pending_request, None

    def loop_switched(self, k: int) -> None:
        """Hosted: the loop's core answered sample k with the live controller's last command."""
        with self._lock:
            t = self.transfer
            t.live, t.pending, t.shadow_left = t.pending, None, 0
            self._took_over()
            self._answered_sample(k)

    def _answered_sample(self, k: int) -> None:
        if self.loop is None:
            self.last_answered = k
            self.answered += 1
        if self._switched is not None:  # after the answer: the event is not on the loop's path
            request, self._switched = self._switched, None
            self.events.publish("applied", k + 1, request, self.controller_file, self.controller_sha256)

    def loop_report(self, figures: dict[str, Any]) -> None:
        """Hosted: the loop core's counts (``amb_bringup.loop_process``, about every 0.1 s) and the
        mode of the add-on's latest correction (what ``_addon_active`` judges a swap by)."""
        with self._lock:
            self.loop_figures = figures
            self.answered, self.last_answered = figures["answered"], figures["last_sample"]
            if figures["addon_mode"]:
                self._addon_mode, self._addon_heard = figures["addon_mode"], (time.monotonic(), self.last_answered)

    # --- health ---------------------------------------------------------------------------------

    def _health(self) -> Health:
        counts = (self.late_inputs + self.late_excitations, self.refused_inputs + self.loop_figures.get("refused", 0) + self.foreign_inputs)
        troubled = counts != self._reported
        strangers = {name: sorted(a.foreign) for name, a in self._authorities.items() if a.foreign}
        self._reported = counts
        message = f"LQGi from {self.controller_file}, sample {self.last_answered}"
        shadowing = self.transfer.pending is not None
        shadow_left = self.loop_figures.get("shadow_left", 0) if self.loop is not None else self.transfer.shadow_left
        refused = self.refused_inputs + self.loop_figures.get("refused", 0)
        if shadowing:
            message += f"; shadowing {self.pending_file} ({shadow_left} samples left)"
        if troubled:
            message += " (inputs late or refused)"
        for name, who in strangers.items():
            message += f"; foreign publisher of {INPUT_TOPICS[name]}: {', '.join(who)}"
        return Health(ERROR if strangers else WARN if troubled else OK, message, {
            "foreign_inputs": self.foreign_inputs,
            **{f"foreign_{name}_publishers": ",".join(sorted(a.foreign)) for name, a in self._authorities.items()},
            "controller_file": self.controller_file, "controller_sha256": self.controller_sha256,
            "samples_answered": self.answered, "last_sample": self.last_answered,
            "late_inputs": self.late_inputs, "late_excitations": self.late_excitations,
            "stale_samples": self.stale_samples + self.gate.overtaken, "refused_inputs": refused,
            "refused_parameter_changes": self.refused_parameter_changes,
            "switches_applied": self.events.counts["applied"], "switches_rejected": self.events.counts["rejected"],
            "shadowing": shadowing, "shadow_file": self.pending_file if shadowing else "",
            "shadow_samples_left": shadow_left if shadowing else 0,
            "addon_active": self._addon_active() or "off"})


def main(argv: list[str] | None = None) -> int:
    return run_node("amb_stabilizer", StabilizerNode, argv)


if __name__ == "__main__":
    sys.exit(main())
