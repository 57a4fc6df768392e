"""The `rectifier_driver` node: the boost rectifier's measurement out on /rectifier/measurement, the
duty in from /rectifier/duty, one sample per PWM carrier period (sec. 8.2.1).

The same lockstep and real-time machinery as `amb_driver` (``PlantDriverNode``: the driver owns
time in lockstep, a missing duty past ``command_timeout_s`` is a fault on /rectifier/fault and the
safe state, refused duties are counted and reported). The safe state is every gate off: the bridge
becomes a diode rectifier (``step_gates_off``). The plant is the switched circuit of eq. 8.3
or the averaged model of eq. 8.4 (``fidelity``). The capacitor starts precharged through the bridge
diodes, as it is at power-on. A finite duty beyond [-1, 1] saturates, as the PWM does.
"""

from __future__ import annotations

import sys

import numpy as np

from amb_msgs.msg import RectifierDuty, RectifierMeasurement
from amb_driver.framework.executor import run_node
from amb_driver.framework.plant_driver import PlantDriverNode
from amb_driver.framework.ros_parameters import StartupParameterError
from amb_driver.framework.wire import CurrentsEncoder, stamped_header, unpack_duty
from amb_driver.framework.parameter_spec import ParameterSpec
from rectifier_control.circuit import load_circuit
from rectifier_control.simulator import make_plant
from rectifier_control.errors import RectifierError

RECTIFIER_DRIVER_PARAMETERS = [
    ParameterSpec("circuit_file", str, "", "rectifier YAML file; empty for table 8.1's circuit",
                  runtime=False),
    ParameterSpec("fidelity", str, "switched", "switched: eq. 8.3 with PWM, dead time and diode drops; "
                  "averaged: eq. 8.4", choices=("switched", "averaged"), runtime=False),
]


class RectifierDriverNode(PlantDriverNode):
    """Publishes the rectifier's measurement and applies the controller's duty."""

    safe_state_text = "all gates off (the bridge a diode rectifier)"

    def __init__(self) -> None:
        super().__init__("rectifier_driver", RECTIFIER_DRIVER_PARAMETERS,
                         measurement_topic="/rectifier/measurement", measurement_type=RectifierMeasurement,
                         command_topic="/rectifier/duty", command_type=RectifierDuty,
                         fault_topic="/rectifier/fault", command_width=1)
        try:
            self.circuit = load_circuit(self.params["circuit_file"] or None)
        except (OSError, RectifierError, ValueError) as err:
            raise StartupParameterError(f"circuit_file: {err}") from err
        self.plant = make_plant(self.circuit, self.params["fidelity"])
        self.plant.reset(dc_voltage=max(0.0, self.circuit.source_peak_v - self.circuit.bridge_drop_v))
        self.Ts = self.plant.Ts
        self.safe_command = np.zeros(1)
        self._wire = CurrentsEncoder()  # a RectifierMeasurement has the CoilCurrents layout
        self.start_machinery()
        self.get_logger().info(
            f"{self.params['fidelity']} rectifier, {1.0 / self.Ts:.0f} Hz carrier, {self.mode} mode, "
            f"waiting for {self.params['wait_for_subscribers']} measurement subscriber(s)")

    def measure_and_encode(self, sec: int, nanosec: int) -> bytes:
        s = self.plant.measure()
        return self._wire.pack(stamped_header(sec, nanosec, "rectifier"), s.k,
                               (s.source_voltage, s.input_current, s.dc_voltage, s.source_angle))

    def decode_command(self, raw: bytes) -> tuple[int, tuple[float, ...], str | None]:
        sample, duty = unpack_duty(raw)  # struct.error for a malformed buffer: refused and counted
        return sample, (duty,), None     # a RectifierDuty names no source

    def apply(self, values: np.ndarray) -> None:
        self.plant.step(float(values[0]))

    def apply_safe(self) -> None:
        self.plant.step_gates_off()


def main(argv: list[str] | None = None) -> int:
    return run_node("rectifier_driver", RectifierDriverNode, argv,
                    done=lambda node: node.finished and bool(node.max_samples),
                    on_exit=lambda node: node.finish())


if __name__ == "__main__":
    sys.exit(main())
