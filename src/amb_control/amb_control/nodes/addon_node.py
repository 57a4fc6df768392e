"""The `amb_addon` node: the plug-in add-on controllers of ch. 3 beside the stabilizer.

For each /amb/sensors sample k it takes y_k and the reference r_k, steps the active add-on
(``amb_control.repetitive.RepetitiveAddon``) and publishes the correction c_{k+1} on
/amb/addon/correction, tagged with sample k+1 (DESIGN.md, "One sample, k"). In ``off`` it publishes
zeros, so a stabilizer in ``correction_lockstep`` always gets its answer.

``mode`` (off, repetitive, peak, phase_comp) and ``design_file`` are validated together: the file
must load (format, stable F and internal models, the small-gain condition of eq. 3.2/3.11
recomputed) and hold the mode's internal model; otherwise the change is rejected with the reason
and the running add-on stays. An accepted change takes effect at the next sample boundary; an add-on
that goes live starts from rest (a zero correction), so switching one in is bumpless.

With ``reference_lockstep`` sample k is processed only once r_k has arrived (from the second sample
on, as the stabilizer does), so the add-on's error is the one the offline loop sees; after
``input_timeout_s`` (counted once the reference source has published at all) it goes on with the
held reference and stops waiting until the source is back in step. Its timeout is below the
stabilizer's, so a dead reference source does not make the stabilizer give up on the add-on too.
"""

from __future__ import annotations

import sys
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from amb_msgs.msg import BearingSensors, PositionReference, ReferenceCorrection
from amb_control.addon_file import AddonDesign, AddonFileError, load_addon_design
from amb_control.repetitive import MODES, RepetitiveAddon
from amb_driver.nodes.executor import run_node
from amb_driver.nodes.qos import MONITOR_QOS, SAMPLE_QOS
from amb_driver.nodes.ros_parameters import StartupParameterError, declare_specs
from amb_driver.nodes.wire import unpack_sensors_or_report
from amb_driver.parameter_spec import ParameterSpec
from amb_driver.rig import AXES
from amb_driver.sample_inputs import SampleAlignedInput

ADDON_PARAMETERS = [
    ParameterSpec("mode", str, "off", "the active add-on", choices=("off",) + MODES),
    ParameterSpec("design_file", str, "", "add-on design file (npz) written by `design repetitive|peak|phase_comp`"),
    ParameterSpec("sample_time_s", float, 1e-4, "the loop's sample time; a design file must match",
                  lo=1e-6, hi=1.0, runtime=False),
    ParameterSpec("reference_lockstep", bool, False,
                  "process sample k only once the reference for k has arrived (from the second sample on)"),
    ParameterSpec("input_timeout_s", float, 0.5,
                  "wall time to wait for a lockstep reference before going on with the held one (and "
                  "without waiting until the reference source is back in step)", lo=1e-3, hi=60.0),
]


class AddonNode(Node):
    """Hosts one add-on design and publishes the correction for the next sample."""

    def __init__(self) -> None:
        super().__init__("amb_addon")
        params = declare_specs(self, ADDON_PARAMETERS, self._apply_parameters)
        self.Ts = params["sample_time_s"]
        self.reference_lockstep = params["reference_lockstep"]
        self.input_timeout_s = params["input_timeout_s"]
        try:
            self.design, self.addon = self._configure(params["mode"], params["design_file"])
        except ValueError as err:
            raise StartupParameterError(str(err)) from err
        self.mode, self.design_file = params["mode"], params["design_file"]
        self._pending: tuple | None = None  # (mode, file, design, addon) at the next sample boundary
        n = len(AXES)
        self.reference = SampleAlignedInput(n)
        self._reference_seen = False
        self._reference_waiting = True  # False after a timeout
        self._queue: deque = deque()  # (k, y, wall ns) waiting for r_k
        self._first_k: int | None = None
        self.last_k = -1
        self.refused_inputs = 0
        self.late_references = 0
        self.switches: list[tuple[int, str]] = []
        self._c = np.zeros(n)
        self._zero = np.zeros(n)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.pub = self.create_publisher(ReferenceCorrection, "/amb/addon/correction", SAMPLE_QOS)
        self.create_subscription(BearingSensors, "/amb/sensors", self._on_sensors, MONITOR_QOS, raw=True)
        self.create_subscription(PositionReference, "/amb/reference", self._on_reference, MONITOR_QOS)
        self.create_timer(0.05, self._check_queue, clock=self._steady)
        self.get_logger().info(f"add-on mode {self.mode}" + (f" from {self.design_file}" if self.design_file else ""))

    # --- designs ------------------------------------------------------------------------------

    def _configure(self, mode: str, path: str) -> tuple[AddonDesign | None, RepetitiveAddon | None]:
        design = None
        if path:
            if not Path(path).is_file():
                raise ValueError(f"design_file: {path!r} does not exist")
            try:
                design = load_addon_design(path, expected_Ts=self.Ts)
            except AddonFileError as err:
                raise ValueError(f"design_file: {err}") from err
            except Exception as err:  # noqa: BLE001 - whatever a damaged file raises, the node stays up
                raise ValueError(f"design_file: {path} could not be loaded ({type(err).__name__}: {err})") from err
        if mode == "off":
            return design, None
        if design is None:
            raise ValueError(f"mode {mode!r} needs a design_file holding a {mode} design")
        if mode not in design.models:
            raise ValueError(f"mode {mode!r}: design_file {path} holds no {mode} design; it holds "
                             f"{', '.join(sorted(design.models))}")
        return design, RepetitiveAddon(design.F, design.models[mode])

    def _apply_parameters(self, changes: dict[str, Any]) -> None:
        """Validate everything first, then apply: a rejected change leaves the node as it was."""
        pending = None
        if "mode" in changes or "design_file" in changes:
            mode = changes.get("mode", self.mode)
            path = changes.get("design_file", self.design_file)
            design, addon = self._configure(mode, path)  # raises ValueError: change rejected
            pending = (mode, path, design, addon)
        if "input_timeout_s" in changes:
            self.input_timeout_s = changes["input_timeout_s"]
        if "reference_lockstep" in changes:
            self.reference_lockstep = changes["reference_lockstep"]
        if pending is not None:
            self._pending = pending

    # --- per sample -----------------------------------------------------------------------------

    def _on_reference(self, m: PositionReference) -> None:
        v = np.asarray(m.positions, dtype=float)
        if v.shape != (len(AXES),) or not np.all(np.isfinite(v)):
            self.refused_inputs += 1
            self.get_logger().warning(f"refused reference for sample {m.sample}: values must be "
                                      f"{len(AXES)} finite numbers", throttle_duration_sec=1.0)
            return
        self._reference_seen = True
        if m.sample > self.last_k:
            self._reference_waiting = True  # in time for a sample not yet processed: back in step
        self.reference.put(m.sample, v)
        self._drain()

    def _on_sensors(self, raw: bytes) -> None:
        decoded = unpack_sensors_or_report(raw, self.get_logger())
        if decoded is None:
            self.refused_inputs += 1
            return
        k, positions = decoded
        if k <= self.last_k or (self._queue and k <= self._queue[-1][0]):
            return  # a repeat of a sample processed or waiting
        if self._first_k is None:
            self._first_k = k
        self._queue.append((k, np.array(positions, dtype=float), self._steady.now().nanoseconds))
        self._drain()

    def _ready(self, k: int) -> bool:
        return not (self.reference_lockstep and self._reference_waiting and k > self._first_k
                    and not self.reference.has(k))

    def _drain(self) -> None:
        while self._queue and self._ready(self._queue[0][0]):
            k, y, _ = self._queue.popleft()
            self._process(k, y)

    def _check_queue(self) -> None:
        # No timeout before the first reference: its link may still be matching.
        if self._queue and self._reference_seen and \
                (self._steady.now().nanoseconds - self._queue[0][2]) * 1e-9 > self.input_timeout_s:
            k, y, _ = self._queue.popleft()
            self.late_references += 1
            self._reference_waiting = False
            self.get_logger().error(f"sample {k}: no reference within input_timeout_s = "
                                    f"{self.input_timeout_s:g} s; going on with the held reference",
                                    throttle_duration_sec=1.0)
            self._process(k, y)
            self._drain()

    def _process(self, k: int, y: np.ndarray) -> None:
        if self._pending is not None:
            self.mode, self.design_file, self.design, self.addon = self._pending
            self._pending = None
            self.switches.append((k, self.mode))
            self.get_logger().info(f"sample {k}: add-on now {self.mode}"
                                   + (f" from {self.design_file}" if self.design_file else ""))
        if self.addon is None:
            c = self._zero
        elif not np.all(np.isfinite(y)):
            self.refused_inputs += 1
            self.get_logger().error(f"sample {k}: non-finite sensor values; holding the correction",
                                    throttle_duration_sec=1.0)
            c = self._c
        else:
            c = self.addon.step(y, self.reference.at(k), out=self._c)
        msg = ReferenceCorrection(sample=k + 1, controller=self.mode)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(round((k + 1) * self.Ts * 1e9)), 10**9)
        msg.correction = c.tolist()
        self.pub.publish(msg)
        self.last_k = k


def main(argv: list[str] | None = None) -> int:
    return run_node("amb_addon", AddonNode, argv)


if __name__ == "__main__":
    sys.exit(main())
