"""The lockstep and real-time machinery every plant driver shares (amb_driver, rectifier_driver).

Lockstep (DESIGN.md, "Time"): the driver owns time. For each sample k it publishes /clock and the
plant's measurement, waits for the command answering k, applies it and steps to k+1. A command that
does not come within ``command_timeout_s`` (wall time) is a fault: the driver reports it on its
fault topic, goes to its safe state (the plant's safe command) and stops stepping.

Timeline holds (lockstep only): with ``hold_at_sample`` = k the driver steps to sample k and
holds it, unpublished, until the parameter is set to another value. An experiment runner uses it so
that its parameter calls for sample k (a hammer hit, a mode switch, a spin command) are in place
before any node sees sample k, and the same seed gives the same run (``framework/timeline.py``).
While it holds, nothing waits for a command, so no command timeout runs.

Real time: a fixed-rate loop applies the latest command with a zero-order hold; commands that
answer an older sample are late, samples with no answer at all are missing, and both are counted.

With ``command_source`` set, only that node may command: another publisher of the command topic
is a FAULT naming it, the driver does not start while one is there, and a command whose message
names another source is refused and counted (``foreign``).

In both modes the driver also watches the controller itself: once started, if no publisher of its
command topic is left on the graph (the controller process exited or was killed and DDS noticed),
it goes to its safe state at once with the fault ``controller_lost``, without waiting for the
command timeout. Health (mode, samples, command counters, safe state) goes out on /diagnostics.

A subclass names its topics and supplies the plant: ``measure_and_encode(sec, nanosec)`` returns
the serialized measurement of the present sample, ``decode_command(raw)`` the (sample, values,
source) of a
serialized command, ``apply(values)`` steps the plant, ``safe_command`` is what it applies in the
safe state.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from typing import Any

import numpy as np
import rclpy
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from amb_msgs.msg import FaultStatus
from amb_driver.framework.topic_authority import TopicAuthority
from amb_driver.framework.commands import CommandCounters, check_command
from amb_driver.framework.diagnostics import ERROR, OK, WARN, Health, NodeDiagnostics, create_counted_publisher
from amb_driver.framework.qos import CLOCK_QOS, COMMAND_QOS, EVENT_QOS, SAMPLE_QOS
from amb_driver.framework.ros_parameters import declare_specs
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.framework.sample_inputs import sample_stamp

PLANT_DRIVER_PARAMETERS = [
    ParameterSpec("seed", int, 0, "seed of every random disturbance", lo=0, hi=2**31 - 1, runtime=False),
    ParameterSpec("mode", str, "lockstep", "lockstep: the driver owns time; realtime: fixed-rate loop",
                  choices=("lockstep", "realtime"), runtime=False),
    ParameterSpec("command_timeout_s", float, 2.0,
                  "wall time without an answering command before the driver goes to its safe state",
                  lo=1e-3, hi=600.0),
    ParameterSpec("startup_timeout_s", float, 120.0,
                  "wall time to wait for the controller to come up and answer samples 0 and 1",
                  lo=0.1, hi=3600.0),
    ParameterSpec("wait_for_subscribers", int, 1,
                  "measurement subscribers (controller, recorders) to wait for before sample 0",
                  lo=0, hi=64, runtime=False),
    ParameterSpec("wait_for_start", bool, False,
                  "hold sample 0 until ~/start (std_srvs/Trigger) is called, besides the subscribers "
                  "(an experiment runner starts every process at once and presses start when ready)",
                  runtime=False),
    ParameterSpec("max_samples", int, 0, "stop after this many samples; 0 runs until shut down",
                  lo=0, hi=2**62, runtime=False),
    ParameterSpec("clock_divider", int, 10,
                  "publish /clock every N samples (1 kHz at 10 kHz sampling; header stamps are exact)",
                  lo=1, hi=10_000, runtime=False),
    ParameterSpec("hold_at_sample", int, -1,
                  "lockstep: step to this sample and hold it, unpublished, until this parameter changes "
                  "(an experiment runner's timeline); -1 holds nothing", lo=-1, hi=2**62),
    ParameterSpec("command_source", str, "",
                  "the node allowed to publish commands (its full name, /amb_stabilizer); any other "
                  "publisher of the command topic is a FAULT, and the driver does not start while one "
                  "is there; empty: any", runtime=False),
    ParameterSpec("realtime_rate_factor", float, 1.0,
                  "real-time mode: simulated seconds per wall second (above 1: faster than real time, "
                  "for a replay)", lo=1e-4, hi=100.0, runtime=False),
]


class PlantDriverNode(Node):
    """Publishes a plant's measurement per sample and applies the commands that answer it."""

    def __init__(self, name: str, extra_parameters: list[ParameterSpec], *, measurement_topic: str,
                 measurement_type: type, command_topic: str, command_type: type, fault_topic: str,
                 command_width: int) -> None:
        super().__init__(name)
        self.params: dict[str, Any] = declare_specs(self, PLANT_DRIVER_PARAMETERS + extra_parameters,
                                                    self._apply_driver_parameters)
        self.mode = self.params["mode"]
        self.command_timeout_s = self.params["command_timeout_s"]
        self.startup_timeout_s = self.params["startup_timeout_s"]
        self.max_samples = self.params["max_samples"]
        self.clock_divider = self.params["clock_divider"]
        self.hold_at_sample = self.params["hold_at_sample"]
        self.held = False                # holding sample k, unpublished (hold_at_sample)
        self.command_width = command_width
        self.counters = CommandCounters()
        self.k = 0                       # the sample whose answer the driver waits for
        self.started = False
        self.finished = False
        self._finish_logged = False
        self.safe_state = False
        self._created = time.monotonic()
        self._published_at = time.monotonic()
        self._first_published_at: float | None = None
        self._lock = threading.Lock()   # real-time loop vs. callbacks
        self._latest: tuple[int, np.ndarray] | None = None
        self._last_fault_publish: dict[str, float] = {}
        self._measurement_topic = measurement_topic
        self.pub_clock = create_counted_publisher(self, Clock, "/clock", CLOCK_QOS)
        self.pub_measurement = create_counted_publisher(self, measurement_type, measurement_topic, SAMPLE_QOS)
        self.pub_fault = create_counted_publisher(self, FaultStatus, fault_topic, EVENT_QOS)
        # The lockstep path publishes and takes serialized messages (see nodes/wire.py).
        self.sub_command = self.create_subscription(command_type, command_topic, self._on_command,
                                                    COMMAND_QOS, raw=True)
        self._start_requested = not self.params["wait_for_start"]
        self.create_service(Trigger, "~/start", self._on_start_request)
        self._clock_msg = Clock()
        self._rt_thread: threading.Thread | None = None
        self.safe_state_reason = ""
        self._controller_seen = False  # controller_lost needs a controller that was there
        self.command_source = self.params["command_source"]
        self._command_topic = command_topic
        self._authority = TopicAuthority(command_topic, self.command_source)  # who may command
        self._reported_counts = (0, 0, 0)
        self.diagnostics = NodeDiagnostics(self, "plant driver", self._health)

    def start_machinery(self) -> None:
        """Start waiting for subscribers and watching commands; call at the end of __init__."""
        self._start_timer = self.create_timer(0.02, self._try_start)
        self._watchdog = self.create_timer(0.05, self._check_watchdog)

    # --- what a plant supplies ----------------------------------------------------------------

    Ts: float
    safe_command: np.ndarray

    def measure_and_encode(self, sec: int, nanosec: int) -> bytes:
        raise NotImplementedError

    def decode_command(self, raw: bytes) -> tuple[int, tuple[float, ...], str | None]:
        """(sample, values, source) of a serialized command; source None when the message names none."""
        raise NotImplementedError

    def apply(self, values: np.ndarray) -> None:
        raise NotImplementedError

    def apply_safe(self) -> None:
        """One sample in the safe state (real-time mode); a plant whose safe state is not a
        command (a bridge with every gate off) overrides this."""
        self.apply(self.safe_command)

    def apply_parameters(self, changes: dict[str, Any]) -> None:
        """A plant's own runtime parameters (already validated against their specs)."""

    def publish_side_messages(self, k: int) -> None:
        """Publish what belongs to sample k and must be out before its measurement (a replay's
        recorded side topics); nothing by default."""

    # --- parameters ---------------------------------------------------------------------------

    def _apply_driver_parameters(self, changes: dict[str, Any]) -> None:
        if not hasattr(self, "_start_timer"):
            return  # start-up values, read by the constructors
        with self._lock:
            if "command_timeout_s" in changes:
                self.command_timeout_s = changes["command_timeout_s"]
            if "startup_timeout_s" in changes:
                self.startup_timeout_s = changes["startup_timeout_s"]
            self.apply_parameters(changes)
            if "hold_at_sample" in changes:
                self.hold_at_sample = changes["hold_at_sample"]
                if self.held and self.hold_at_sample != self.k:
                    self.held = False
                    self._published_at = time.monotonic()
                    self._publish_sample()

    def _publish_or_hold(self) -> None:
        """Publish sample k, or hold it while ``hold_at_sample`` asks for it (lockstep)."""
        if self.k == self.hold_at_sample and self.mode == "lockstep":
            self.held = True
            return
        self._publish_sample()

    # --- sample publication -------------------------------------------------------------------

    def _publish_sample(self) -> None:
        sec, nanosec = sample_stamp(self.k, self.Ts)
        if self.mode == "lockstep" and self.k % self.clock_divider == 0:
            self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = sec, nanosec
            self.pub_clock.publish(self._clock_msg)
        self.publish_side_messages(self.k)
        self.pub_measurement.publish(self.measure_and_encode(sec, nanosec))
        self._published_at = time.monotonic()
        if self._first_published_at is None:
            self._first_published_at = self._published_at

    def _on_start_request(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success = not self.started and not self.finished
        if self.started or self.finished:
            response.message = f"already {'finished' if self.finished else 'running'} (sample {self.k})"
        else:
            self._start_requested = True
            response.message = (f"starting once {self.params['wait_for_subscribers']} measurement "
                                "subscriber(s) and a controller are matched")
        return response

    def _try_start(self) -> None:
        if self.started:
            return
        waiting = self.params["wait_for_subscribers"]
        # Matched endpoints, not graph entries: a subscriber seen in the graph may not yet be
        # matched to this publisher, and samples published before matching would be its history.
        foreign = self._foreign_publishers()
        ready = (self._start_requested and self.pub_measurement.get_subscription_count() >= waiting
                 and (waiting == 0 or self.sub_command.get_publisher_count() >= 1) and not foreign)
        if not ready:
            if time.monotonic() - self._created > self.startup_timeout_s:
                self._fault("startup_timeout", time.monotonic() - self._created, self.startup_timeout_s,
                            "no controller came up within startup_timeout_s")
                self._start_timer.cancel()
            return
        self.started = True
        self._start_timer.cancel()
        self.get_logger().info("controller present; publishing sample 0")
        if self.mode == "lockstep":
            self._publish_or_hold()
        else:
            self._rt_thread = threading.Thread(target=self._realtime_loop, daemon=True)
            self._rt_thread.start()

    # --- commands -----------------------------------------------------------------------------

    def _on_command(self, raw: bytes) -> None:
        try:
            sample, values, source = self.decode_command(raw)
        except struct.error:
            self._refuse("malformed", f"a command message of {len(raw)} bytes could not be decoded", -1)
            return
        if self.command_source and source is not None and source != self.command_source:
            self._refuse("foreign", f"sent by {source or 'a node that does not name itself'}; only "
                                    f"{self.command_source} may command", sample)
            return
        if self.mode == "realtime":
            self._on_command_realtime(sample, values)
            return
        if self.finished or self.safe_state or not self.started:
            self.counters.refuse("not_running")
            return
        refusal = check_command(sample, values, self.k, self.command_width)
        if refusal is not None:
            self._refuse(refusal.kind, refusal.detail, sample)
            return
        self.counters.accepted += 1
        self.apply(np.array(values))
        self.k += 1
        if self.max_samples and self.k >= self.max_samples:
            self._finish()
            return
        self._publish_or_hold()

    def _on_command_realtime(self, sample: int, values: tuple[float, ...]) -> None:
        with self._lock:
            refusal = check_command(sample, values, sample, self.command_width)
            if refusal is not None:
                self._refuse(refusal.kind, refusal.detail, sample)
                return
            if sample < self.k - 1 or (self._latest is not None and sample <= self._latest[0]):
                self.counters.late += 1
                return
            self.counters.accepted += 1
            self._latest = (sample, np.array(values))

    def _refuse(self, kind: str, detail: str, sample: int) -> None:
        self.counters.refuse(kind)
        self.get_logger().warning(f"refused command for sample {sample}: {detail}",
                                  throttle_duration_sec=1.0)
        self._fault(kind, float(self.counters.refusals_by_reason[kind]), 0.0,
                    f"refused command for sample {sample}: {detail} "
                    f"({self.counters.refusals_by_reason[kind]} so far)",
                    level=FaultStatus.WARN, throttle_s=1.0)

    # --- real time ----------------------------------------------------------------------------

    def _realtime_loop(self) -> None:
        period = self.Ts / self.params["realtime_rate_factor"]
        hold = self.safe_command.copy()
        next_tick = time.monotonic()
        last_command_at = time.monotonic()
        self._publish_sample()
        while rclpy.ok() and not self.finished:
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            with self._lock:
                latest = self._latest
                if latest is not None and latest[0] == self.k:
                    hold = latest[1]
                    last_command_at = time.monotonic()
                else:
                    self.counters.missing += 1
                if not self.safe_state and time.monotonic() - last_command_at > self.command_timeout_s:
                    self._enter_safe_state(time.monotonic() - last_command_at)
                if self.safe_state:
                    self.apply_safe()
                else:
                    self.apply(hold)
                self.k += 1
                if self.max_samples and self.k >= self.max_samples:
                    self.finished = True
                    break
                self._publish_sample()
        self._finish()

    # --- faults -------------------------------------------------------------------------------

    safe_state_text = "safe command applied"

    def _foreign_publishers(self) -> set[str]:
        """Publishers of the command topic other than ``command_source`` (none when it is empty),
        each new one reported as a FAULT naming it (``framework.topic_authority``); their commands
        are refused one by one only if they name their source (``decode_command``)."""
        for name in sorted(self._authority.check(self)):
            what = "the driver does not start while it is there" if not self.started else \
                f"its commands are refused unless they name {self.command_source} as their source"
            self.get_logger().error(f"foreign publisher {name} on {self._command_topic} (only "
                                    f"{self.command_source} may command): {what}")
            self._fault("foreign_publisher", float(len(self._authority.foreign)), 0.0,
                        f"{name} publishes {self._command_topic}, where only {self.command_source} may; {what}")
        return self._authority.foreign

    def _check_watchdog(self) -> None:
        if self.command_source and not self.finished:
            self._foreign_publishers()
        if not self.started or self.safe_state or self.finished:
            return
        publishers = self.sub_command.get_publisher_count()
        if publishers:
            self._controller_seen = True
        elif self._controller_seen:
            with self._lock:
                if not self.safe_state:
                    self._enter_safe_state(time.monotonic() - self._published_at, code="controller_lost")
            return
        if self.mode != "lockstep" or self.held:
            return  # the real-time loop judges its own command timeout; a held sample awaits none
        waited = time.monotonic() - self._published_at
        # Samples 0 and 1 include discovery: the controller's answer to 0, and to 1 the inputs other
        # nodes compute from sample 0 (an add-on's correction, a sensor-driven reference), whose
        # links to the controller may still be matching.
        limit = self.command_timeout_s if self.k > 1 else max(self.command_timeout_s, self.startup_timeout_s)
        if waited > limit:
            self._enter_safe_state(waited)

    def _enter_safe_state(self, waited: float, code: str = "command_timeout") -> None:
        self.safe_state = True
        cause = ("no publisher of commands is left on the graph (the controller exited or was killed)"
                 if code == "controller_lost" else f"no command answered sample {self.k} within {waited:.3f} s")
        stepping = "stepping stops" if self.mode == "lockstep" else "the loop runs on in the safe state"
        self.safe_state_reason = cause
        self.get_logger().error(f"{cause}: safe state, {self.safe_state_text}; {stepping}")
        self._fault(code, waited, self.command_timeout_s,
                    f"{cause} at sample {self.k}; driver in safe state ({self.safe_state_text})")
        # The change of state goes out at once, not at the next diagnostics period: a supervisor
        # reading /diagnostics learns of the safe state as soon as the fault topic says so.
        self.diagnostics.publish()

    def _fault(self, code: str, residual: float, threshold: float, detail: str,
               level: int = FaultStatus.FAULT, throttle_s: float = 0.0) -> None:
        now = time.monotonic()
        if throttle_s and now - self._last_fault_publish.get(code, -math.inf) < throttle_s:
            return
        self._last_fault_publish[code] = now
        msg = FaultStatus(sample=self.k, level=level, code=code, source=self.get_name(),
                          residual=float(residual), threshold=float(threshold), detail=detail)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sample_stamp(self.k, self.Ts)
        self.pub_fault.publish(msg)

    def health_values(self) -> dict[str, Any]:
        """What a plant adds to the driver's diagnostics (a subclass extends it)."""
        return {}

    def _health(self) -> Health:
        c = self.counters
        counts = (c.refused, c.late, c.missing)
        troubled = counts != self._reported_counts
        self._reported_counts = counts
        if self.safe_state:
            level, message = ERROR, f"safe state: {self.safe_state_reason}"
        elif not self.started:
            level, message = OK, "waiting for the controller"
        elif self.finished:
            level, message = OK, f"finished after {self.k} samples"
        else:
            level = WARN if troubled else OK
            message = f"{self.mode}, sample {self.k}" + (" (commands refused, late or missing)" if troubled else "")
        return Health(level, message, {
            "mode": self.mode, "sample": self.k, "started": self.started, "finished": self.finished,
            "safe_state": self.safe_state, "held": self.held, "commands_accepted": c.accepted, "commands_refused": c.refused,
            "commands_late": c.late, "commands_missing": c.missing,
            **{f"refused_{kind}": n for kind, n in c.refusals_by_reason.items()}, **self.health_values()})

    def finish(self) -> None:
        """Log the command counters once (end of samples, shutdown). The real-time loop's thread
        is a daemon: wait for it to log its own end before the process goes."""
        thread = self._rt_thread
        if thread is not None and thread is not threading.current_thread():
            self.finished = True
            thread.join(timeout=2.0)
        self._finish()

    def _finish(self) -> None:
        self.finished = True
        if self._finish_logged:
            return
        self._finish_logged = True
        c = self.counters
        elapsed = time.monotonic() - self._first_published_at if self._first_published_at else 0.0
        rate = self.k / elapsed if elapsed > 0 else 0.0
        self.get_logger().info(
            f"done after {self.k} samples: {c.accepted} commands applied, {c.refused} refused, "
            f"{c.late} late, {c.missing} missing; {rate:.1f} steps/s")
