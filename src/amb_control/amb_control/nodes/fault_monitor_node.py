"""The `amb_fault_monitor` node: fault detection of sec. 4.4 (fig. 4.14) and the loop's watchdogs.

It pairs every /amb/sensors sample k with the /amb/currents command answering it and steps the
low-gain observer residual filtered through the nominal sensitivity
(``amb_control.fault_detection``), built from the LQGi design file the stabilizer runs; when that
file carries its model's tip input B_w, the observer also takes the load cell's tip force (the
cut's, a hammer's) as a known input. Beside it:
touchdown, non-finite values and current saturation lasting longer than ``saturation_time_s``
(per sample, simulated time), and stale sensor samples and stale commands (wall time, from a
steady-clock timer, so a loop that stands still is noticed).

Verdicts go out on /amb/fault (amb_msgs/FaultStatus) when a check's level changes. The first FAULT
latches until the ``~/reset`` service (std_srvs/Trigger) is called; on it the monitor turns the
add-on off through ``/amb_addon``'s parameter service (``mode off`` with ``change_reason``) and asks
the driver to retract the cut (``cutting.enabled false``, sec. 4.4: the cut stops when the fault
detector fires) and to spin down (``spin_setpoint_hz 0``); the LQGi alone keeps the rotor levitated.
Health goes out on /diagnostics.

Chatter (``amb_control.chatter``): while the tool cuts (the load cell reads a force), once per
revolution the tip probes' non-synchronous vibration over the last ``chatter_window_s`` (whole
revolutions) of the cut is compared with ``chatter_threshold_m``; past it
a FAULT ``chatter`` goes out with the vibration's frequency (``frequency_hz``) and whirl, and the
fallback above takes the tool out of the cut. Another check's FAULT during a cut while that
vibration is already past ``onset_m`` (its forces are more than the model explains, so the
residual can fire first) is put down to chatter the same way.

The observer starts at rest, like the rotor at sample 0; the node therefore subscribes to the
sensors only once its commands link is matched, so that a lockstep driver waiting for its sensor
subscribers starts with the monitor fully connected. A monitor that joins a loop already running
starts from a wrong state, which the low-gain observer corrects only in its unstable modes, so it
judges the residual only after ``OBSERVER_SETTLE_S`` (1 s, a few of the model's slowest time
constants on the rig).

The residual follows the stabilizer's controller swaps (/amb/switch, the same events the add-on
pairs with): S of eq. 2.35 belongs to the controller that answers the sample, so from the
``applied`` event's sample on the monitor judges against the new file's model and S, and re-arms
(after ``arm_s``, or after ``OBSERVER_SETTLE_S`` if the nominal model changed too). Between the
``accepted`` and ``applied`` events (the stabilizer's shadowing) it holds its judgement, so that no
sample is judged against the wrong S; a hold longer than ``SWITCH_HOLD_SAMPLES`` is given up with
an error. The threshold belongs to the controller too (its clean peaks differ): with
``residual_thresholds_file`` (``amb_control.residual_thresholds``, written by `experiment swap|faults
--record`) each controller is judged against the threshold calibrated for its file's SHA-256, and
``residual_threshold_m`` serves a controller the table does not list (with a WARN in the log) and
overrides the current one's when set at runtime; a table set at runtime (recalibrated) applies to the
running controller at once. A file the monitor cannot load turns the residual
check off, with a WARN on /amb/fault, until a controller it can load runs again; the watchdogs go on.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_srvs.srv import Trigger

from amb_msgs.msg import BearingSensors, CoilCurrents, ControllerSwitch, FaultStatus
from amb_control.addons.registry import OFF
from amb_control.chatter import ChatterDetector, ChatterSettings
from amb_control.errors import AmbControlError, ControllerFileError, ThresholdFileError
from amb_control.fault_detection import (FAULT, LEVEL_NAMES, OBSERVER_SETTLE_S, OK, WARN, FaultLatch,
                                         ResidualDesign, ResidualDetector, ResidualSettings, Verdict,
                                         Watchdogs, WatchdogSettings, residual_verdict)
from amb_control.stabilizer import file_sha256, load_controller_checked
from amb_control.residual_thresholds import ResidualThresholds, load_residual_thresholds
from amb_control.nodes.switch_events import STABILIZER_NODE, SWITCH_TOPIC
from amb_driver.framework.diagnostics import ERROR, Health, NodeDiagnostics, create_counted_publisher
from amb_driver.framework.diagnostics import OK as DIAG_OK
from amb_driver.framework.diagnostics import WARN as DIAG_WARN
from amb_driver.framework.executor import run_node
from amb_driver.framework.qos import EVENT_QOS, MONITOR_QOS
from amb_driver.framework.ros_parameters import RemoteParameters, StartupParameterError, declare_specs
from amb_driver.framework.wire import decode_or_report, unpack_currents, unpack_sensor_sample
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.framework.sample_inputs import sample_stamp
from amb_ident.errors import ModelFileError

MONITOR_PARAMETERS = [
    ParameterSpec("controller_file", str, "", "the LQGi design file the stabilizer starts with (its nominal "
                  "model and controller give the observer and S); the monitor follows the stabilizer's "
                  "swaps on /amb/switch from then on", runtime=False),
    ParameterSpec("sample_time_s", float, 1e-4, "the loop's sample time", lo=1e-6, hi=1.0, runtime=False),
    ParameterSpec("residual_threshold_m", float, 3e-6,
                  "threshold on the filtered residual, m (calibrate it: `experiment faults` prints one); "
                  "with residual_thresholds_file, for a controller the file does not list", lo=1e-9, hi=1e-3),
    ParameterSpec("residual_thresholds_file", str, "", "YAML of calibrated thresholds per controller file "
                  "(SHA-256), followed through the stabilizer's swaps; '' for residual_threshold_m alone; a "
                  "file set at runtime is read and checked first, and refused whole if malformed"),
    ParameterSpec("warn_fraction", float, 0.5, "WARN above this fraction of the threshold", lo=0.0, hi=1.0),
    ParameterSpec("arm_s", float, 0.2, "simulated time before the residual is judged (observer settling)",
                  lo=0.0, hi=60.0, runtime=False),
    ParameterSpec("min_spin_hz", float, 5.0, "spin rate above which the residual is compared over "
                  "one revolution (unbalance and runout removed)", lo=0.1, hi=1000.0, runtime=False),
    ParameterSpec("current_limit_a", float, 0.0, "control current treated as saturated, A; 0: 98 % of "
                  "the controller file's limit", lo=0.0, hi=100.0),
    ParameterSpec("saturation_time_s", float, 0.005, "saturation lasting longer than this is a FAULT, s",
                  lo=1e-4, hi=10.0),
    ParameterSpec("sensor_timeout_s", float, 1.0, "wall time without a sensor sample (while the driver "
                  "is on the graph) before a FAULT; WARN at half", lo=1e-3, hi=600.0),
    ParameterSpec("command_timeout_s", float, 1.0, "wall time a sensor sample may wait for its command "
                  "before a FAULT; WARN at half", lo=1e-3, hi=600.0),
    ParameterSpec("addon_node", str, "amb_addon", "node whose `mode` is set to off on a FAULT ('' for none)"),
    ParameterSpec("driver_node", str, "amb_driver", "node asked to retract the cut and spin down on a FAULT ('' for none)"),
    ParameterSpec("spin_down_on_fault", bool, True, "set the driver's spin_setpoint_hz to 0 on a FAULT"),
    ParameterSpec("retract_on_fault", bool, True, "set the driver's cutting.enabled to false on a FAULT"),
    ParameterSpec("chatter_threshold_m", float, ChatterSettings().threshold_m,
                  "chatter: RMS non-synchronous tip vibration over the window, m", lo=1e-8, hi=1e-3),
    ParameterSpec("chatter_window_s", float, ChatterSettings().window_s,
                  "chatter: the window's shortest span, s (whole revolutions covering it)", lo=0.02, hi=1.0,
                  runtime=False),
]


SWITCH_HOLD_SAMPLES = 10_000  # longest hold between a swap's accepted and applied events (below MAX_PENDING)
GAP_SAMPLES = 1000         # a sample still missing with this many newer ones complete is lost
MAX_PENDING = 20_000       # unjudged samples kept per topic
CLEAR_HOLD_SAMPLES = 1000  # 0.1 s at 10 kHz below a level before it is cleared
CLEAR_HOLD_TICKS = 2       # wall-time checks: two timer periods (0.1 s)


class FaultMonitorNode(Node):
    """Judges every sample; latches the first FAULT and falls back to the robust stabilizer."""

    def __init__(self) -> None:
        super().__init__("amb_fault_monitor")
        params = declare_specs(self, MONITOR_PARAMETERS, self._apply_parameters)
        self.params = params
        self.Ts = params["sample_time_s"]
        path = params["controller_file"]
        if not path:
            raise StartupParameterError("controller_file: required; give the LQGi design file the stabilizer runs")
        try:
            design, limit, sha = self._residual_design(path)  # says so if the file does not exist
        except ValueError as err:
            raise StartupParameterError(str(err)) from err
        self.thresholds: ResidualThresholds | None = None
        if params["residual_thresholds_file"]:
            try:
                self.thresholds = load_residual_thresholds(params["residual_thresholds_file"])
            except ThresholdFileError as err:
                raise StartupParameterError(f"residual_thresholds_file: {err}") from err
        threshold, self.threshold_source = self._threshold_for(path, sha)
        self.residual_settings = ResidualSettings(
            threshold_m=threshold, warn_fraction=params["warn_fraction"],
            arm_samples=int(round(params["arm_s"] / self.Ts)), min_spin_hz=params["min_spin_hz"])
        self.detector = ResidualDetector(design, self.residual_settings, self.Ts)
        self._controller_limit = limit
        self.residual_file, self.residual_sha256 = path, sha   # the controller the residual is judged for
        self.residual_off = ""        # why the residual is not judged ('' while it is)
        self._hold_after: int | None = None  # judge no sample past this one (a swap is being shadowed)
        self._newest_sensor = self._newest_command = -1  # newest sample index heard on each topic
        self._switch_at: tuple[int, str, str] | None = None  # (first sample, file, sha) of a swap to apply
        self.residual_swaps = 0
        self.late_swap_samples = 0    # samples judged against the old S because an applied event came late
        self.watchdogs = Watchdogs(self._watchdog_settings(params), self.Ts)
        self.chatter = ChatterDetector(ChatterSettings(threshold_m=params["chatter_threshold_m"],
                                                       window_s=params["chatter_window_s"]), self.Ts)
        self._spin = 0.0   # the spin at the last sample judged
        self.latch = FaultLatch()
        self._levels: dict[str, int] = {}       # the last level published per check code
        self._quiet: dict[str, int] = {}        # judgements below that level since
        self._sensors: dict[int, tuple] = {}    # k -> (y, spin, touchdown, wall s) not judged yet
        self._commands: dict[int, np.ndarray] = {}  # k -> u_k not judged yet
        self.lost_samples = 0
        self.judged = 0
        self.refused_inputs = 0
        self.last_sample = -1
        self.peak_signal = 0.0
        self._last_sensor_at: float | None = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.actions: list[str] = []
        self.pub = create_counted_publisher(self, FaultStatus, "/amb/fault", EVENT_QOS)
        # The sensors are subscribed to only once the commands' link is matched: a driver waiting
        # for its sensor subscribers then starts with both links up, and the observer sees the
        # loop from sample 0, as it was designed to (it starts at rest, like the rotor).
        self._currents_sub = self.create_subscription(CoilCurrents, "/amb/currents", self._on_currents, MONITOR_QOS,
                                                     raw=True)
        self._sensors_sub = None
        self._subscribe_timer = self.create_timer(0.02, self._subscribe_sensors, clock=self._steady)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_subscription(ControllerSwitch, SWITCH_TOPIC, self._on_switch, EVENT_QOS)
        # Clients made now and polled, so the remote services are discovered (and their answers'
        # direction matched) before a fault needs them.
        self._parameter_clients: dict[str, RemoteParameters] = {}
        for node in (params["addon_node"], params["driver_node"]):
            if node:
                name = node if node.startswith("/") else f"/{node}"
                self._parameter_clients[name] = RemoteParameters(self, name)
        self.create_timer(0.1, lambda: [c.ready() for c in self._parameter_clients.values()], clock=self._steady)
        self.create_timer(0.05, self._check_stale, clock=self._steady)
        self.diagnostics = NodeDiagnostics(self, "fault monitor", self._health)
        self.get_logger().info(f"fault monitor on {path}: low-gain observer of {design.plant.nstates} states, "
                               f"S of {design.S.nstates}, threshold {self.residual_settings.threshold_m * 1e6:.3g} um "
                               f"({self.threshold_source})")

    def _residual_design(self, path: str) -> tuple[ResidualDesign, float, str]:
        """The observer and S of a controller file, its current limit and SHA-256; ValueError naming
        ``controller_file`` if the file cannot serve."""
        if not Path(path).is_file():
            raise ValueError(f"controller_file: {path!r} does not exist")
        try:
            cf = load_controller_checked(path, expected_Ts=self.Ts)
            return ResidualDesign.from_controller_file(cf), float(np.min(cf.current_limit_a)), file_sha256(path)
        except (ControllerFileError, ModelFileError, AmbControlError, OSError, KeyError) as err:
            raise ValueError(f"controller_file: {err}") from err

    def _threshold_for(self, path: str, sha: str) -> tuple[float, str]:
        """The residual threshold of the controller file with SHA-256 ``sha``, and where it came from."""
        entry = self.thresholds.for_controller(sha) if self.thresholds is not None else None
        if entry is not None:
            return entry.threshold_m, "thresholds file"
        if self.thresholds is not None:
            self.get_logger().warning(
                f"{self.params['residual_thresholds_file']} has no threshold for {path} (SHA-256 {sha[:12]}); "
                f"judging it against residual_threshold_m = {self.params['residual_threshold_m']:.3g} m")
        return self.params["residual_threshold_m"], "parameter"

    # --- the stabilizer's swaps -----------------------------------------------------------------

    def _on_switch(self, m: ControllerSwitch) -> None:
        """Hold judgement while the stabilizer shadows a new controller; follow it once it answers."""
        if m.node != STABILIZER_NODE:
            return
        if m.event == "accepted" and "controller_file" in m.parameters:
            self._hold_after = max(int(m.sample), self.last_sample)
        elif m.event in ("started", "applied"):
            self._hold_after = None
            if m.active_sha256 == self.residual_sha256 and not self.residual_off:
                self._switch_at = None  # e.g. the started event of the file the monitor began with
            else:
                # started: the monitor was given another file than the stabilizer runs (or joined late)
                self._switch_at = (int(m.sample) if m.event == "applied" else 0, m.active, m.active_sha256)
        self._drain()

    def _apply_switch(self, k: int) -> None:
        """From sample ``k`` on, judge against the controller of the pending swap."""
        first, path, sha = self._switch_at
        self._switch_at = None
        if first == 0:
            self.get_logger().warning(f"the stabilizer runs {path}, not {self.residual_file}: following it")
        elif k > first and self.judged:
            self.late_swap_samples += k - first
            self.get_logger().error(f"the stabilizer's swap to {path} at sample {first} was heard only at "
                                    f"sample {k}; samples {first}-{k - 1} were judged against the old S")
        try:
            design, limit, loaded_sha = self._residual_design(path)
            if sha and loaded_sha != sha:
                raise ValueError(f"controller_file: {path} is not the file the stabilizer loaded "
                                 f"(SHA-256 {loaded_sha[:12]}, the stabilizer's {sha[:12]})")
        except ValueError as err:
            self.residual_off = f"the stabilizer runs {path}, which the monitor cannot use: {err}"
            self.residual_file, self.residual_sha256 = path, sha
            self.get_logger().error(f"{self.residual_off}; the residual check is off until it can")
            return
        threshold, self.threshold_source = self._threshold_for(path, loaded_sha)
        self.residual_settings = replace(self.residual_settings, threshold_m=threshold)
        if self.judged == 0:
            self.detector = ResidualDetector(design, self.residual_settings, self.Ts)
            kept = False
        else:
            self.detector.settings = self.residual_settings
            kept = self.detector.change_design(design)
        self.residual_off = ""
        self.residual_file, self.residual_sha256 = path, loaded_sha
        self.residual_swaps += 1
        self._controller_limit = limit
        self.watchdogs.settings = self._watchdog_settings(self.params)
        self.get_logger().info(
            f"residual follows the stabilizer from sample {k}: {path} (observer of {design.plant.nstates} "
            f"states{' kept' if kept else ' from rest'}, S of {design.S.nstates}), threshold "
            f"{threshold * 1e6:.3g} um ({self.threshold_source}); re-arming")

    def _subscribe_sensors(self) -> None:
        if self._currents_sub.get_publisher_count() < 1:
            return
        self._subscribe_timer.cancel()
        self._sensors_sub = self.create_subscription(BearingSensors, "/amb/sensors", self._on_sensors, MONITOR_QOS,
                                                    raw=True)

    def _watchdog_settings(self, params: dict) -> WatchdogSettings:
        limit = params["current_limit_a"] or 0.98 * self._controller_limit
        return WatchdogSettings(current_limit_a=limit, saturation_time_s=params["saturation_time_s"])

    def _apply_parameters(self, changes: dict[str, Any]) -> None:
        if not hasattr(self, "watchdogs"):
            return
        if "residual_thresholds_file" in changes:  # read first: a malformed table changes nothing
            path = changes["residual_thresholds_file"]
            try:
                table = load_residual_thresholds(path) if path else None
            except ThresholdFileError as err:
                raise ValueError(f"residual_thresholds_file: {err}") from err
        merged = {**self.params, **changes}
        self.params = merged
        if "residual_thresholds_file" in changes:
            self.thresholds = table
            threshold, self.threshold_source = self._threshold_for(self.residual_file, self.residual_sha256)
            self.residual_settings = replace(self.residual_settings, threshold_m=threshold)
        if "residual_threshold_m" in changes:  # set now: it overrides the table for this controller
            self.threshold_source = "parameter"
            self.residual_settings = replace(self.residual_settings, threshold_m=changes["residual_threshold_m"])
        self.residual_settings = replace(self.residual_settings, warn_fraction=merged["warn_fraction"])
        self.detector.settings = self.residual_settings
        self.watchdogs.settings = self._watchdog_settings(merged)
        if "chatter_threshold_m" in changes:
            self.chatter.settings = replace(self.chatter.settings, threshold_m=changes["chatter_threshold_m"])

    # --- samples --------------------------------------------------------------------------------

    def _on_sensors(self, raw: bytes) -> None:
        m = decode_or_report(unpack_sensor_sample, raw, "BearingSensors", self.get_logger())
        if m is None:
            self.refused_inputs += 1
            return
        self._last_sensor_at = time.monotonic()
        self._newest_sensor = max(self._newest_sensor, m.sample)
        if m.sample > self.last_sample:
            y = np.array(m.positions, dtype=float)
            self._sensors[m.sample] = (y, m.spin_hz, m.touchdown, self._last_sensor_at, m.tip, m.tip_force)
            if len(self._sensors) > MAX_PENDING:  # no commands for long: command_stale has said so
                del self._sensors[next(iter(self._sensors))]
            self._drain()

    def _on_currents(self, raw: bytes) -> None:
        decoded = decode_or_report(unpack_currents, raw, "CoilCurrents", self.get_logger())
        if decoded is None:
            self.refused_inputs += 1
            return
        sample, currents = decoded
        self._newest_command = max(self._newest_command, sample)
        if sample > self.last_sample:
            self._commands[sample] = np.array(currents, dtype=float)
            if len(self._commands) > MAX_PENDING:
                del self._commands[next(iter(self._commands))]
            self._drain()

    def _drain(self) -> None:
        """Judge samples in order, each once both its sensors and its command are in.

        The two topics come from different processes, so a command may arrive before the sensor
        sample it answers; a sample is never skipped for that (the observer needs every u_k). Only a
        sample missing while ``GAP_SAMPLES`` newer ones are complete counts as lost: the detector
        restarts from the next complete one (re-arming as after a late join)."""
        while True:
            k = self.last_sample + 1
            if self._switch_at is not None and (k >= self._switch_at[0] or not self.judged):
                self._apply_switch(k)
            if self._hold_after is not None and k > self._hold_after:
                # (the newest sample of both topics bounds the newest complete one, at no cost per message)
                if min(self._newest_sensor, self._newest_command) - self._hold_after <= SWITCH_HOLD_SAMPLES:
                    return  # the swap's applied event says which S judges k
                self.get_logger().error(f"no applied event within {SWITCH_HOLD_SAMPLES} samples of the stabilizer's "
                                        f"accepted swap at sample {self._hold_after}; judging on with {self.residual_file}")
                self._hold_after = None
            if k in self._sensors and k in self._commands:
                self._step_sample(k, self._sensors.pop(k), self._commands.pop(k))
                continue
            complete = [j for j in self._sensors if j in self._commands]
            if not complete:
                return
            first = min(complete)
            if max(complete) - k < GAP_SAMPLES:
                return  # k may still come
            if self.judged:
                self.lost_samples += first - k
                self.get_logger().error(f"samples {k}-{first - 1} never came complete; the residual "
                                        f"restarts at sample {first}", throttle_duration_sec=1.0)
            self._restart_at(first)
            for j in [j for j in self._sensors if j < first]:
                del self._sensors[j]
            for j in [j for j in self._commands if j < first]:
                del self._commands[j]
            self._step_sample(first, self._sensors.pop(first), self._commands.pop(first))

    def _restart_at(self, k: int) -> None:
        if k == 0:
            return
        self.detector.restart()
        self.chatter.restart()
        arm = max(self.residual_settings.arm_samples * self.Ts, OBSERVER_SETTLE_S)
        self.get_logger().warning(f"judging from sample {k}, not from the loop's start: the observer starts "
                                  f"from rest, so the residual is judged only after {arm:g} s")

    def _step_sample(self, k: int, entry: tuple, u: np.ndarray) -> None:
        y, spin, touchdown, _, tip, tip_force = entry
        verdicts = self.watchdogs.step(k, y, u, touchdown)
        cutting = tip_force[0] != 0.0 or tip_force[1] != 0.0
        self._spin = spin
        if math.isfinite(tip[0]) and math.isfinite(tip[1]) and math.isfinite(spin):
            reading = self.chatter.step(k, tip, spin, cutting=cutting)
            if reading is not None and reading.chatter:
                verdicts.append(self._chatter_verdict(reading, self.chatter.settings.threshold_m))
        if np.all(np.isfinite(y)) and np.all(np.isfinite(u)) and np.isfinite(spin):
            force = tip_force if math.isfinite(tip_force[0]) and math.isfinite(tip_force[1]) else None
            value = self.detector.step(y, u, spin, force)
            if self.residual_off:  # a WARN for as long as it lasts (cleared like any check)
                verdicts.append(Verdict("residual_model", WARN, 0.0, 0.0, self.residual_off))
            elif self.detector.armed:
                self.peak_signal = max(self.peak_signal, value)
                v = residual_verdict(k, value, self.residual_settings)
                if v is not None:
                    verdicts.append(v)
        else:
            self.refused_inputs += 1
        self.judged += 1
        self.last_sample = k
        self._judge(k, verdicts)

    def _chatter_verdict(self, reading, threshold: float, cause: str = "") -> Verdict:
        at = (f"at {reading.frequency_hz:.1f} Hz ({reading.whirl} whirl)" if math.isfinite(reading.frequency_hz)
              else "its frequency not yet resolved from the spin's harmonics")
        return Verdict("chatter", FAULT, reading.rms_m, threshold,
                       f"non-synchronous tip vibration {reading.rms_m * 1e6:.2f} um RMS over "
                       f"{self.chatter.revolutions(reading.spin_hz)} revolutions at {reading.spin_hz:.1f} Hz spin, "
                       f"{at}{cause}", reading.frequency_hz)

    def _check_stale(self) -> None:
        now = time.monotonic()
        verdicts = []
        driver_up = self.count_publishers("/amb/sensors") > 0
        if self._last_sensor_at is not None and driver_up:
            waited = now - self._last_sensor_at
            limit = self.params["sensor_timeout_s"]
            if waited > 0.5 * limit:
                verdicts.append(Verdict("sensor_stale", FAULT if waited > limit else WARN, waited, limit,
                                        f"no sensor sample for {waited:.3f} s after sample {self.last_sample}"))
        waiting = [k for k in self._sensors if k not in self._commands]
        if waiting:
            k = min(waiting)
            waited = now - self._sensors[k][3]
            limit = self.params["command_timeout_s"]
            if waited > 0.5 * limit:
                verdicts.append(Verdict("command_stale", FAULT if waited > limit else WARN, waited, limit,
                                        f"sample {k} has waited {waited:.3f} s for its current command"))
        self._judge(self.last_sample, verdicts, wall_checks=("sensor_stale", "command_stale"))

    # --- verdicts and actions ---------------------------------------------------------------------

    def _judge(self, k: int, verdicts: list[Verdict], wall_checks: tuple[str, ...] | None = None) -> None:
        """Publish level changes per check: up at once, down only after ``CLEAR_HOLD`` quiet
        judgements (so a value hovering at the WARN line does not flood /amb/fault)."""
        by_code = {v.code: v for v in verdicts}
        codes = wall_checks if wall_checks is not None else tuple(
            c for c in self._levels if c not in ("sensor_stale", "command_stale"))
        hold = CLEAR_HOLD_TICKS if wall_checks is not None else CLEAR_HOLD_SAMPLES
        for code in set(codes) | set(by_code):
            v = by_code.get(code)
            level = v.level if v is not None else OK
            current = self._levels.get(code, OK)
            if level >= current:
                self._quiet[code] = 0
                if level > current:
                    self._publish(k, v)
                continue
            self._quiet[code] = self._quiet.get(code, 0) + 1
            if self._quiet[code] >= hold:
                self._quiet[code] = 0
                self._publish(k, v if v is not None else Verdict(code, OK, 0.0, 0.0, f"{code}: back to normal"))
        latched = self.latch.update(k, verdicts)
        if latched is not None:
            self._on_fault(k, latched)

    def _publish(self, k: int, v: Verdict) -> None:
        self._levels[v.code] = v.level
        msg = FaultStatus(sample=max(k, 0), level=v.level, code=v.code, source=self.get_name(),
                          residual=float(v.value), threshold=float(v.threshold), detail=v.detail,
                          frequency_hz=float(v.frequency_hz))
        msg.header.stamp.sec, msg.header.stamp.nanosec = sample_stamp(max(k, 0), self.Ts)
        self.pub.publish(msg)
        log = self.get_logger()
        text = f"{LEVEL_NAMES[v.level]} {v.code}: {v.detail}"
        # rclpy wants one severity per call site.
        if v.level == FAULT:
            log.error(text)
        elif v.level == WARN:
            log.warning(text)
        else:
            log.info(text)

    def _on_fault(self, k: int, v: Verdict) -> None:
        if v.code != "chatter":
            # an alarm during a cut while the tip whirls off the spin's harmonics: the cause is chatter.
            # judge_now judges while the tool cut within the last revolution, not only at this sample:
            # a chattering tool leaves the material on part of every wave, and an alarm may fall there
            reading = self.chatter.judge_now(k, self._spin)
            if reading is not None and reading.chatter:
                self._publish(k, self._chatter_verdict(reading, self.chatter.settings.onset_m,
                                                       f", past the onset level when {v.code} raised the alarm"))
        reason = f"fault_monitor: {v.code} at sample {k}"
        self.get_logger().error(f"FAULT latched at sample {k} ({v.code}); falling back to the LQGi alone")
        if self.params["addon_node"]:
            self._set_remote(self.params["addon_node"], {"mode": OFF, "change_reason": reason})
        driver = {}
        if self.params["retract_on_fault"]:
            driver["cutting.enabled"] = False
        if self.params["spin_down_on_fault"]:
            driver["spin_setpoint_hz"] = 0.0
        if self.params["driver_node"] and driver:
            self._set_remote(self.params["driver_node"], driver)

    def _set_remote(self, node: str, values: dict[str, Any]) -> None:
        name = node if node.startswith("/") else f"/{node}"
        client = self._parameter_clients.get(name)
        if client is None:
            client = self._parameter_clients[name] = RemoteParameters(self, name)
        what = ", ".join(f"{k} = {v!r}" for k, v in values.items())
        if not client.client.services_are_ready():
            self.actions.append(f"{name}: not reachable ({what})")
            self.get_logger().error(f"{name} has no parameter service on the graph; could not set {what}")
            return
        future = client.set(values)

        def done(f) -> None:
            ok, reason = client.outcome(f)
            text = f"{name}: {what} " + ("set" if ok else f"refused ({reason})")
            self.actions.append(text)
            if ok:
                self.get_logger().info(text)
            else:
                self.get_logger().error(text)

        future.add_done_callback(done)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        was, at = self.latch.first_fault, self.latch.fault_sample
        self.latch.reset()
        self.detector.restart()  # the loop runs on: the observer restarts from rest on it
        self.chatter.restart()
        self.watchdogs.reset()
        self._levels.clear()
        self._quiet.clear()
        self.peak_signal = 0.0
        self._publish(self.last_sample, Verdict("reset", OK, 0.0, 0.0, "fault latch reset; residual re-arming"))
        response.success = True
        response.message = f"reset; cleared {was.code} latched at sample {at}" if was else "reset; no fault was latched"
        return response

    def _health(self) -> Health:
        level = {OK: DIAG_OK, WARN: DIAG_WARN, FAULT: ERROR}[self.latch.level]
        first = self.latch.first_fault
        residual = "off" if self.residual_off else "held (swap shadowed)" if self._hold_after is not None else \
            "armed" if self.detector.armed else "arming"
        message = (f"FAULT latched: {first.code} at sample {self.latch.fault_sample}" if first
                   else f"{LEVEL_NAMES[self.latch.level]}, residual {residual} for {self.residual_file}")
        if self.residual_off and level == DIAG_OK:
            level = DIAG_WARN
        return Health(level, message, {
            "residual_controller": self.residual_file, "residual_controller_sha256": self.residual_sha256,
            "residual_swaps": self.residual_swaps, "late_swap_samples": self.late_swap_samples,
            "residual_off": self.residual_off,
            "samples_judged": self.judged, "last_sample": self.last_sample, "level": LEVEL_NAMES[self.latch.level],
            "latched_code": first.code if first else "", "residual_peak_m": self.peak_signal,
            "residual_threshold_m": self.residual_settings.threshold_m, "residual_threshold_source": self.threshold_source,
            "armed": self.detector.armed,
            "refused_inputs": self.refused_inputs, "lost_samples": self.lost_samples,
            "actions": "; ".join(self.actions)})


def main(argv: list[str] | None = None) -> int:
    return run_node("amb_fault_monitor", FaultMonitorNode, argv)


if __name__ == "__main__":
    sys.exit(main())
