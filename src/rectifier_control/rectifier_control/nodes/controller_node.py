"""The `rectifier_controller` node: answers every /rectifier/measurement sample with a duty.

It hosts one ``RectifierController`` (the nominal LQR + PI loops of sec. 8.4.1 and 8.4.4 with the
add-on that ``mode`` selects), loaded from the ``design_file`` that ``rectifier_design`` writes (it
never designs at start-up; DESIGN.md, "Files"). ``mode`` and ``v_dc_setpoint`` may change while running: a change is
validated in the parameter callback (an unknown mode or a setpoint that violates the boost condition
of eq. 8.9 is rejected with the reason, and the running configuration stays) and takes effect at the
next sample, bumplessly (an add-on fades out over ``handover_periods``). ``open_loop`` applies the
equilibrium duty of eq. 8.8 open loop while the controller only observes (fig. 8.11's first second).

The add-ons need the sampling synchronized with the source (``SourceSynchronism``): one is refused
while the measured source frequency is off the design's, and a running one that loses synchronism
is faded out to ``pi`` at once; the node then sets its own ``mode`` parameter to ``pi``, logs the
reason and reports it on /diagnostics (WARN).
"""

from __future__ import annotations

import math
import sys
from typing import Any

from rclpy.node import Node
from rclpy.parameter import Parameter

from amb_msgs.msg import RectifierDuty, RectifierMeasurement
from amb_driver.framework.diagnostics import OK, WARN, Health, NodeDiagnostics, create_counted_publisher
from amb_driver.framework.executor import run_node
from amb_driver.framework.qos import LOCKSTEP_QOS, SAMPLE_QOS
from amb_driver.framework.ros_parameters import StartupParameterError, declare_specs
from amb_driver.framework.wire import decode_or_report, header_bytes, pack_duty, unpack_rectifier_measurement
from amb_driver.framework.parameter_spec import ParameterSpec
from rectifier_control.simulator import RectifierSample
from rectifier_control.controller import OpenLoopDuty, RectifierController
from rectifier_control.controller_design import MODES
from rectifier_control.design_file import load_rectifier_design
from rectifier_control.errors import RectifierError

NODE_MODES = ("open_loop", *MODES)


DESIGN_FILE = ParameterSpec("design_file", str, "", "controller design file (npz) written by "
                            "`rectifier_design`", runtime=False)


def controller_parameter_specs(v_dc_default: float) -> list[ParameterSpec]:
    """``mode`` and ``v_dc_setpoint``, the setpoint defaulting to the configuration's."""
    return [
        ParameterSpec("mode", str, "pi", "open_loop (eq. 8.8 duty), pi (LQR + PI), repetitive or "
                      "resonator add-on", choices=NODE_MODES),
        ParameterSpec("v_dc_setpoint", float, v_dc_default, "DC output voltage setpoint, V; must satisfy "
                      "the boost condition (eq. 8.9)", lo=0.0, hi=1000.0),
    ]


class RectifierControllerNode(Node):
    """Adapts measurements and parameters to one RectifierController."""

    def __init__(self) -> None:
        super().__init__("rectifier_controller")
        path = declare_specs(self, [DESIGN_FILE], lambda changes: None)["design_file"]
        if not path:
            raise StartupParameterError("design_file: required; write one with `rectifier_design --out FILE`")
        try:
            self.design = load_rectifier_design(path)
        except (OSError, RectifierError, ValueError) as err:
            raise StartupParameterError(f"design_file: {err}") from err
        self.circuit = self.design.circuit
        params = declare_specs(self, controller_parameter_specs(self.circuit.v_dc_setpoint_v), self._apply)
        self.controller = RectifierController(self.design, mode="pi")
        self.open_loop = OpenLoopDuty(self.circuit)
        self.mode = "pi"
        try:
            self._apply({"mode": params["mode"], "v_dc_setpoint": params["v_dc_setpoint"]})
        except ValueError as err:
            raise StartupParameterError(str(err)) from err
        self.last_answered = -1
        self.refused_inputs = 0
        self._duty = 0.0
        self._out = b""  # the serialized duty answering last_answered
        self.pub = create_counted_publisher(self, RectifierDuty, "/rectifier/duty", SAMPLE_QOS)
        # Taken and published serialized, like the AMB loop (amb_driver/framework/wire.py).
        self.create_subscription(RectifierMeasurement, "/rectifier/measurement", self._on_measurement,
                                 LOCKSTEP_QOS, raw=True)
        self.answered = 0
        self._reported_refused = 0
        self.fallbacks = 0
        self._reported_fallbacks = 0
        self.diagnostics = NodeDiagnostics(self, "rectifier controller", self._health)
        self.get_logger().info(f"rectifier controller, mode {self.mode}, V_dc setpoint "
                               f"{self.controller.v_dc_setpoint:g} V")

    def _apply(self, changes: dict[str, Any]) -> None:
        """Validate everything first, then apply: a rejected change leaves the controller as it was."""
        if "v_dc_setpoint" in changes:
            try:
                RectifierController.check_setpoint(self.circuit, changes["v_dc_setpoint"])
            except RectifierError as err:
                raise ValueError(f"v_dc_setpoint: {err}") from err
        if "v_dc_setpoint" in changes:
            self.controller.v_dc_setpoint = changes["v_dc_setpoint"]
        if "mode" in changes and changes["mode"] != self.mode:
            mode = changes["mode"]
            if mode != "open_loop":
                self.controller.set_mode(mode)
            self.get_logger().info(f"mode {self.mode} -> {mode} from the next sample")
            self.mode = mode

    def _on_measurement(self, raw: bytes) -> None:
        decoded = decode_or_report(unpack_rectifier_measurement, raw, "RectifierMeasurement", self.get_logger())
        if decoded is None:
            self.refused_inputs += 1
            return
        k, (v_s, i_l, v_c, angle) = decoded
        m = RectifierSample(k, k * self.circuit.Ts, v_s, i_l, v_c, angle)
        if k <= self.last_answered:
            if k == self.last_answered:
                self.pub.publish(self._out)  # a repeat of the sample just answered
            return
        if not all(math.isfinite(v) for v in (m.source_voltage, m.input_current, m.dc_voltage,
                                               m.source_angle)):
            self.refused_inputs += 1
            self.get_logger().error(f"sample {k}: non-finite measurement; holding the last duty",
                                    throttle_duration_sec=1.0)
        elif self.mode == "open_loop":
            self.controller.observe(m)
            self._duty = self.open_loop.step(m)
        else:
            self._duty = self.controller.step(m)
            if self.controller.mode != self.mode:
                self._fell_back(k)
        self._out = pack_duty(header_bytes(raw), k, float(self._duty))
        self.pub.publish(self._out)
        self.last_answered = k
        self.answered += 1

    def _fell_back(self, k: int) -> None:
        """The controller faded its add-on out on its own (synchronism lost): the ``mode`` parameter
        follows, so `ros2 param get` and the next change start from what runs."""
        reason = self.controller.fallback_reason
        self.get_logger().error(f"sample {k}: {reason}")
        self.fallbacks += 1
        self.mode = self.controller.mode
        self.set_parameters([Parameter("mode", Parameter.Type.STRING, self.mode)])

    def _health(self) -> Health:
        refused = self.refused_inputs != self._reported_refused
        fell_back = self.fallbacks != self._reported_fallbacks
        self._reported_refused, self._reported_fallbacks = self.refused_inputs, self.fallbacks
        level = WARN if refused or fell_back else OK
        freq = self.controller.sync.frequency_hz
        message = f"mode {self.mode}, V_dc setpoint {self.controller.v_dc_setpoint:g} V"
        if refused:
            message += " (measurements refused)"
        if fell_back:
            message += f" ({self.controller.fallback_reason})"
        return Health(level, message,
                      {"mode": self.mode, "samples_answered": self.answered, "last_sample": self.last_answered,
                       "refused_inputs": self.refused_inputs, "v_dc_setpoint_v": self.controller.v_dc_setpoint,
                       "addon_fallbacks": self.fallbacks,
                       "source_frequency_hz": "not measured" if freq is None else freq})


def main(argv: list[str] | None = None) -> int:
    return run_node("rectifier_controller", RectifierControllerNode, argv)


if __name__ == "__main__":
    sys.exit(main())
