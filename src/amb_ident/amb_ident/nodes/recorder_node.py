"""The `amb_ident_recorder` node: excites the stabilized loop and records it into a rosbag2 bag.

Closed-loop identification (sec. 2.3-2.4): the rotor is open-loop unstable, so the excitation x_k is
added to the stabilizer's reference on /amb/excitation, and the recorder writes excitation,
reference, currents and sensors, every message of the experiment's samples, into an MCAP bag. A
hammer test (sec. 2.4.3) instead asks the driver for a hit on the tip force input; the tip and
feedback sensors and the hammer's load cell (``BearingSensors.tip_force``) are recorded.

Lockstep: the recorder publishes x_j for every sample j (zero while idle), ``lead_samples`` ahead of
the sensor sample it has just received; with the stabilizer's ``excitation_lockstep`` on, the loop
cannot run ahead of the recorder by more than that, so no message of the experiment is lost and the
excitation applied is the one recorded. An experiment starts through ``~/start`` (std_srvs/Trigger)
at the first sample whose excitation is not yet published, or at ``start_sample`` with
``autostart``; it ends after ``duration_s`` (the bag is finalized) or through ``~/stop``.
"""

from __future__ import annotations

import dataclasses
import json
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.serialization import serialize_message
from std_srvs.srv import Trigger

from amb_msgs.msg import BearingSensors, CoilCurrents, Excitation, PositionReference
from amb_driver.framework.diagnostics import OK, Health, NodeDiagnostics, create_counted_publisher
from amb_driver.framework.executor import run_node
from amb_driver.framework.qos import MONITOR_QOS, SAMPLE_QOS
from amb_driver.framework.ros_parameters import RemoteParameters, StartupParameterError, declare_specs
from amb_driver.framework.wire import sample_of
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.framework.bags import BagRecorder
from amb_driver.framework.sample_inputs import sample_stamp
from amb_ident.errors import AmbIdentError, BagError
from amb_ident.experiment_bag import EXPERIMENT_KEY, TOPICS
from amb_ident.excitation import ExcitationSettings, excitation_signal

SIGNALS = ("prbs", "multisine", "noise", "hammer")
FLUSH_EVERY = 2000  # samples: what a SIGKILL can lose is bounded by this many samples' messages

RECORDER_PARAMETERS = [
    ParameterSpec("signal", str, "prbs", "excitation: prbs, multisine (eq. 2.9), band-limited noise, "
                  "or hammer (a hit on the tip force input through the driver)", choices=SIGNALS),
    ParameterSpec("amplitude_m", float, 2e-6, "excitation amplitude per channel (PRBS level, multisine "
                  "and noise RMS), m; up to 50 um flat, up to 0.1 m with a spectral shape", lo=1e-9, hi=0.1),
    ParameterSpec("shape", str, "", "multisine, noise: amplitude-density breakpoints 'f_hz:a,f_hz:a,...' "
                  "(log-log interpolated); empty: flat"),
    ParameterSpec("avoid_hz", str, "", "multisine: frequencies whose lines are left out, 'f,f,...' Hz "
                  "(mains hum)"),
    ParameterSpec("ramp_s", float, 0.0, "fade-in and fade-out of the excitation (raised cosine), s",
                  lo=0.0, hi=1800.0),
    ParameterSpec("band_low_hz", float, 10.0, "lowest excited frequency (multisine, noise), Hz",
                  lo=0.1, hi=4999.0),
    ParameterSpec("band_high_hz", float, 2500.0, "highest excited frequency (PRBS clock, multisine, "
                  "noise), Hz", lo=1.0, hi=5000.0),
    ParameterSpec("multisine_lines", int, 60, "multisine: log-spaced frequency lines in the band",
                  lo=1, hi=2000),
    ParameterSpec("multisine_period_samples", int, 10_000,
                  "multisine: samples per period (its frequency resolution is 1/(period Ts))",
                  lo=16, hi=1_000_000),
    ParameterSpec("channel", int, -1, "reference channel excited: -1 all four together, "
                  "0-3 one of V13, W13, V24, W24", lo=-1, hi=3),
    ParameterSpec("duration_s", float, 1.0, "length of the experiment, s", lo=1e-3, hi=3600.0),
    ParameterSpec("seed", int, 0, "seed of the PRBS and noise sequences", lo=0, hi=2**31 - 1),
    ParameterSpec("bag_path", str, "", "bag directory to create (must not exist); "
                  "empty: bags/ident_<signal>_<date-time>"),
    ParameterSpec("hammer_peak_force_n", float, 200.0, "hammer: peak of the half-sine hit, N",
                  lo=1e-3, hi=5000.0),
    ParameterSpec("hammer_duration_s", float, 3e-4, "hammer: length of the hit, s", lo=1e-4, hi=0.1),
    ParameterSpec("hammer_direction_deg", float, 0.0, "hammer: direction in the V-W plane, deg",
                  lo=-360.0, hi=360.0),
    ParameterSpec("hammer_delay_s", float, 0.05, "hammer: quiet time recorded before the hit, s",
                  lo=0.0, hi=60.0),
    ParameterSpec("hammer_period_s", float, 0.0, "hammer: time between hits, s; 0 hits once",
                  lo=0.0, hi=3600.0),
    ParameterSpec("discard_periods", int, 1, "multisine, hammer: leading periods the analysis drops "
                  "(the loop's transient); stored with the bag", lo=0, hi=1000),
    ParameterSpec("experiment_name", str, "", "label stored with the bag (e.g. multisine_V13)"),
    ParameterSpec("driver_node", str, "amb_driver", "the driver whose tip force input the hammer hits"),
    ParameterSpec("autostart", bool, False, "start the experiment at start_sample without a service call",
                  runtime=False),
    ParameterSpec("start_sample", int, 0, "autostart: first sample of the experiment", lo=0, hi=2**62,
                  runtime=False),
    ParameterSpec("exit_when_done", bool, False, "shut the node down once the experiment's bag is "
                  "finalized", runtime=False),
    ParameterSpec("lead_samples", int, 4, "excitation published this many samples ahead of the "
                  "sensors (below the loop's reader depth of 10)", lo=1, hi=8, runtime=False),
    ParameterSpec("sample_time_s", float, 1e-4, "the loop's sample time", lo=1e-6, hi=1.0, runtime=False),
]


def _number_list(text: str, name: str, pairs: bool = False) -> tuple:
    """'1,2,3' as numbers, or 'f:a,f:a' as (f, a) pairs; ValueError naming the parameter."""
    if not text.strip():
        return ()
    try:
        items = [item.strip() for item in text.split(",")]
        if pairs:
            return tuple(tuple(float(v) for v in item.split(":", 1)) for item in items)
        return tuple(float(item) for item in items)
    except ValueError:
        form = "'f_hz:a,f_hz:a,...'" if pairs else "'f,f,...' (Hz)"
        raise ValueError(f"{name}: {text!r} is not of the form {form}") from None


@dataclass
class Experiment:
    """One running experiment: its samples [first, last], its signal and its bag."""

    first: int
    last: int
    settings: ExcitationSettings
    signal: Any
    bag: BagRecorder
    hammer_sample: int | None = None
    hammer_requested: bool = False
    sensors_seen: int = -1
    currents_seen: int = -1
    description: dict[str, Any] = dataclasses.field(default_factory=dict)


class RecorderNode(Node):
    """Publishes the excitation of every sample and records the experiments' samples."""

    def __init__(self) -> None:
        super().__init__("amb_ident_recorder")
        self.params = declare_specs(self, RECORDER_PARAMETERS, self._apply_parameters)
        self.Ts = self.params["sample_time_s"]
        self.lead = self.params["lead_samples"]
        try:
            self._settings()  # cross-field checks of the start-up values
        except ValueError as err:
            raise StartupParameterError(str(err)) from err
        self.experiment: Experiment | None = None
        self.pending_start: int | None = self.params["start_sample"] if self.params["autostart"] else None
        self.finished = 0            # experiments whose bag was finalized
        self.last_bag = ""
        self.published_until = -1    # the last sample whose excitation is published
        self._last_reference: bytes | None = None
        self._template = Excitation()
        self._template.header.frame_id = "amb_rotor"

        self.pub = create_counted_publisher(self, Excitation, "/amb/excitation", SAMPLE_QOS)
        self.create_subscription(BearingSensors, "/amb/sensors", self._on_sensors, MONITOR_QOS, raw=True)
        self.create_subscription(CoilCurrents, "/amb/currents", self._on_currents, MONITOR_QOS, raw=True)
        self.create_subscription(PositionReference, "/amb/reference", self._on_reference, MONITOR_QOS,
                                 raw=True)
        self.create_service(Trigger, "~/start", self._on_start)
        self.create_service(Trigger, "~/stop", self._on_stop)
        self.driver = RemoteParameters(self, self.params["driver_node"])
        # Excitation for the first samples of a graph that has not started yet.
        self._publish_until(self.lead - 1)
        self.diagnostics = NodeDiagnostics(self, "identification recorder", self._health)

    def _health(self) -> Health:
        exp = self.experiment
        values = {"experiments_finished": self.finished, "last_bag": self.last_bag,
                  "excitation_published_until": self.published_until,
                  "recording": exp is not None}
        if exp is None:
            return Health(OK, f"idle; {self.finished} experiment(s) recorded", values)
        values.update(signal=exp.settings.signal, first_sample=exp.first, last_sample=exp.last,
                      sensors_seen=exp.sensors_seen, currents_seen=exp.currents_seen, bag=str(exp.bag.path),
                      **{f"recorded_{t}": c for t, c in exp.bag.counts.items()})
        return Health(OK, f"recording {exp.settings.signal} into {exp.bag.path}", values)

    # --- parameters ---------------------------------------------------------------------------

    def _settings(self, changes: dict[str, Any] | None = None) -> ExcitationSettings:
        p = {**self.params, **(changes or {})}
        try:
            return ExcitationSettings(
                signal=p["signal"], amplitude_m=p["amplitude_m"],
                band_hz=(p["band_low_hz"], p["band_high_hz"]), channel=p["channel"],
                duration_s=p["duration_s"], seed=p["seed"], lines=p["multisine_lines"],
                period_samples=p["multisine_period_samples"], Ts=self.Ts,
                shape=_number_list(p["shape"], "shape", pairs=True), ramp_s=p["ramp_s"],
                avoid_hz=_number_list(p["avoid_hz"], "avoid_hz"))
        except AmbIdentError as err:
            raise ValueError(str(err)) from err

    def _apply_parameters(self, changes: dict[str, Any]) -> None:
        if self.experiment is not None:
            raise ValueError(f"an experiment is recording into {self.experiment.bag.path} "
                             f"(samples {self.experiment.first}-{self.experiment.last}); "
                             "call ~/stop before changing its parameters")
        self._settings(changes)
        self.params.update(changes)

    # --- experiments --------------------------------------------------------------------------

    def _bag_path(self) -> Path:
        if self.params["bag_path"]:
            return Path(self.params["bag_path"])
        return Path("bags") / f"ident_{self.params['signal']}_{time.strftime('%Y%m%d-%H%M%S')}"

    def _begin(self, first: int) -> Experiment:
        settings = self._settings()
        signal = None if settings.signal == "hammer" else excitation_signal(settings)
        n = max(1, int(round(settings.duration_s / self.Ts)))
        path = self._bag_path()
        description = {**dataclasses.asdict(settings), "first_sample": first, "last_sample": first + n - 1,
                       "sample_time_s": self.Ts, "discard_periods": self.params["discard_periods"],
                       "name": self.params["experiment_name"] or settings.signal}
        if settings.signal == "hammer":
            description.update({k: self.params[k] for k in (
                "hammer_peak_force_n", "hammer_duration_s", "hammer_direction_deg", "hammer_delay_s",
                "hammer_period_s")})
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            bag = BagRecorder(path, TOPICS, custom_data={EXPERIMENT_KEY: json.dumps(description)})
        except (AmbIdentError, BagError, OSError) as err:
            raise ValueError(f"bag_path: {err}") from err
        hammer = None
        if settings.signal == "hammer":
            hammer = first + int(round(self.params["hammer_delay_s"] / self.Ts))
        exp = Experiment(first, first + n - 1, settings, signal, bag, hammer_sample=hammer,
                         description=description)
        if self._last_reference is not None:
            bag.write("/amb/reference", first * self._ts_ns(), self._last_reference)  # the one in force
        self.get_logger().info(f"{settings.signal} experiment: samples {exp.first}-{exp.last} into {path}")
        return exp

    def _end(self, reason: str, stop_hits: bool = True) -> None:
        exp = self.experiment
        if exp is None:
            return
        self.experiment = None
        if stop_hits and exp.hammer_sample is not None and exp.hammer_requested:
            self._stop_hammer()
        complete = min(exp.sensors_seen, exp.currents_seen)  # the last sample with every topic
        if complete < exp.last:  # stopped early: the bag says how far it got
            exp.description.update(last_sample=max(complete, exp.first - 1), stopped_early=True)
            exp.bag.set_custom_data(EXPERIMENT_KEY, json.dumps(exp.description))
        exp.bag.close()
        self.finished += 1
        self.last_bag = str(exp.bag.path)
        self.get_logger().info(f"{exp.settings.signal} experiment {reason}; bag {exp.bag.path}: "
                               + ", ".join(f"{t} {c}" for t, c in exp.bag.counts.items()))

    def _on_start(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.experiment is not None or self.pending_start is not None:
            response.success, response.message = False, "an experiment is already running"
            return response
        first = self.published_until + 1
        try:
            self.experiment = self._begin(first)
        except ValueError as err:
            response.success, response.message = False, str(err)
            return response
        response.success = True
        response.message = (f"{self.experiment.settings.signal} from sample {first} to "
                            f"{self.experiment.last}, bag {self.experiment.bag.path}")
        return response

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        exp = self.experiment
        if exp is None:
            response.success, response.message = False, "no experiment is running"
            return response
        self._end(f"stopped at sample {exp.sensors_seen}")
        response.success, response.message = True, f"bag {self.last_bag} finalized"
        return response

    # --- per sample ---------------------------------------------------------------------------

    def _ts_ns(self) -> int:
        return int(round(self.Ts * 1e9))

    def _value(self, j: int) -> tuple[np.ndarray | None, str]:
        exp = self.experiment
        if exp is None or exp.signal is None or not exp.first <= j <= exp.last:
            return None, "none" if exp is None else exp.settings.signal
        return exp.signal.value(j - exp.first), exp.settings.signal

    def _publish_until(self, last: int) -> None:
        msg = self._template
        zero = np.zeros(4)
        ts = self._ts_ns()
        for j in range(self.published_until + 1, last + 1):
            if self.pending_start is not None and j >= self.pending_start:
                try:
                    self.experiment = self._begin(j)
                except ValueError as err:
                    self.get_logger().error(f"autostart: {err}")
                self.pending_start = None
            value, name = self._value(j)
            msg.header.stamp.sec, msg.header.stamp.nanosec = sample_stamp(j, self.Ts)
            msg.sample = j
            msg.excitation = zero if value is None else value
            msg.signal = name
            raw = serialize_message(msg)
            self.pub.publish(raw)
            exp = self.experiment
            if exp is not None and exp.first <= j <= exp.last:
                exp.bag.write("/amb/excitation", j * ts, raw)
        self.published_until = max(self.published_until, last)

    def _on_sensors(self, raw: bytes) -> None:
        try:
            k = sample_of(raw)
        except struct.error:
            self.get_logger().error(f"undecodable BearingSensors message ({len(raw)} bytes)",
                                    throttle_duration_sec=1.0)
            return
        exp = self.experiment
        if exp is not None and exp.first <= k <= exp.last and k > exp.sensors_seen:
            exp.bag.write("/amb/sensors", k * self._ts_ns(), raw)
            exp.sensors_seen = k
            if (k - exp.first) % FLUSH_EVERY == FLUSH_EVERY - 1:
                exp.bag.flush()
            # Asked for ahead, the hit lands exactly at its sample (disturbances.impulse.start_sample).
            if exp.hammer_sample is not None and not exp.hammer_requested and self.driver.ready():
                self._request_hammer(exp)
        self._publish_until(k + self.lead)
        self._maybe_finish()

    def _on_currents(self, raw: bytes) -> None:
        try:
            k = sample_of(raw)
        except struct.error:
            return
        exp = self.experiment
        if exp is not None and exp.first <= k <= exp.last and k > exp.currents_seen:
            exp.bag.write("/amb/currents", k * self._ts_ns(), raw)
            exp.currents_seen = k
            self._maybe_finish()

    def _on_reference(self, raw: bytes) -> None:
        self._last_reference = raw
        exp = self.experiment
        if exp is None:
            return
        try:
            k = sample_of(raw)
        except struct.error:
            return
        if k <= exp.last:
            exp.bag.write("/amb/reference", max(k, exp.first) * self._ts_ns(), raw)

    def _maybe_finish(self) -> None:
        exp = self.experiment
        if exp is not None and exp.sensors_seen >= exp.last and exp.currents_seen >= exp.last:
            self._end(f"done after {exp.last - exp.first + 1} samples")

    def _request_hammer(self, exp: Experiment) -> None:
        """Ask the driver for half-sine hits on the tip (its disturbances.impulse parameters) from
        the experiment's hammer sample: one, or one every ``hammer_period_s`` until it ends."""
        exp.hammer_requested = True
        values = {
            "disturbances.impulse.start_sample": int(exp.hammer_sample),
            "disturbances.impulse.peak_force_n": float(self.params["hammer_peak_force_n"]),
            "disturbances.impulse.duration_s": float(self.params["hammer_duration_s"]),
            "disturbances.impulse.direction_deg": float(self.params["hammer_direction_deg"]),
            "disturbances.impulse.period_s": float(self.params["hammer_period_s"]),
            "disturbances.impulse.enabled": True,
        }
        self._set_driver(values, "hit requested")

    def _stop_hammer(self) -> None:
        """Disarm repeated hits at the end of a hammer experiment."""
        if self.params["hammer_period_s"] > 0 and self.driver.ready():
            self._set_driver({"disturbances.impulse.enabled": False}, "hits stopped")

    def _set_driver(self, values: dict[str, Any], what: str) -> None:
        future = self.driver.set(values)
        future.add_done_callback(lambda f: self._driver_answered(f, what))

    def _driver_answered(self, future, what: str) -> None:
        outcome = self.driver.outcome(future)
        if not outcome[0]:
            self.get_logger().error(f"hammer: the driver refused: {outcome[1]}")
        else:
            self.get_logger().info(f"hammer: {what}")

    def shutdown(self) -> None:
        """Finalize a bag still being written (SIGINT, SIGTERM, end of the node)."""
        self._end("interrupted", stop_hits=False)  # the graph is going down; no service calls


def _done(node: RecorderNode) -> bool:
    return bool(node.params["exit_when_done"]) and node.finished > 0 and node.experiment is None


def main(argv: list[str] | None = None) -> int:
    return run_node("amb_ident_recorder", RecorderNode, argv, done=_done, on_exit=RecorderNode.shutdown)


if __name__ == "__main__":
    sys.exit(main())
