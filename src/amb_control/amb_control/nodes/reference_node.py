"""The `amb_reference` node: circle and oval position references for machining (eq. 4.2, sec. 3.4.4).

For every /amb/sensors sample k it publishes on /amb/reference the reference for sample k + 1,
computed from the data of k (encoder angle predicted one sample on), so it runs beside the loop's
critical path (DESIGN.md, "One sample, k"); it never publishes one for sample 0. The amplitude
ramps in from the first sample it answers with an orbit (at start, when ``enabled`` turns on, and
after zeros for a spin that does not fit an encoder-synced orbit). A runtime change of the orbit's
parameters is validated as one set and takes effect from the next sample published.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np
from rclpy.node import Node

from amb_msgs.msg import BearingSensors, PositionReference
from amb_control.errors import OrbitError
from amb_control.orbits import MOTIONS, SHAPES, SYNCS, OrbitReference, OrbitSettings
from amb_driver.framework.diagnostics import OK, WARN, Health, NodeDiagnostics, create_counted_publisher, publication_counts
from amb_driver.framework.executor import run_node
from amb_driver.framework.qos import MONITOR_QOS, SAMPLE_QOS
from amb_driver.framework.ros_parameters import StartupParameterError, declare_specs
from amb_driver.framework.wire import CurrentsEncoder, decode_or_report, stamped_header, unpack_sensor_sample
from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.framework.sample_inputs import sample_stamp

REFERENCE_PARAMETERS = [
    ParameterSpec("enabled", bool, True, "publish the orbit; false publishes zeros"),
    ParameterSpec("shape", str, "circle", "circle, or oval (semi-axes a on V, oval_ratio * a on W)",
                  choices=SHAPES),
    ParameterSpec("frequency_hz", float, 100.0, "orbit frequency, Hz, in (0, Nyquist); with "
                  "sync=encoder a whole multiple of the spin"),
    ParameterSpec("amplitude_m", float, 5e-6, "V semi-axis a of eq. 4.2, m, in (0, 1e-4]"),
    ParameterSpec("oval_ratio", float, 0.5, "oval: b / a, in (0, 10]; ignored for a circle"),
    ParameterSpec("motion", str, "rotational", "rotational: front follows, rear held at zero; "
                  "translational: front and rear follow", choices=MOTIONS),
    ParameterSpec("sync", str, "time", "encoder: angle from the encoder (spinning); time: from "
                  "the sample time (at rest)", choices=SYNCS),
    ParameterSpec("phase_deg", float, 0.0, "phase of the orbit, deg, in [-360, 360]"),
    ParameterSpec("ramp_s", float, 0.05, "amplitude ramp from zero, s, in [0, 3600]"),
    ParameterSpec("sample_time_s", float, 1e-4, "the loop's sample time", lo=1e-6, hi=1.0, runtime=False),
]
ORBIT_KEYS = ("shape", "frequency_hz", "amplitude_m", "oval_ratio", "motion", "sync", "phase_deg", "ramp_s")


class ReferenceNode(Node):
    """Answers every sensor sample k with the orbit reference for sample k + 1."""

    def __init__(self) -> None:
        super().__init__("amb_reference")
        self.params = declare_specs(self, REFERENCE_PARAMETERS, self._apply_parameters)
        self.Ts = self.params["sample_time_s"]
        try:
            self.orbit = self._orbit(self.params)
        except OrbitError as err:
            raise StartupParameterError(str(err)) from err
        self._ramp_from: float | None = None   # ramp origin; None while publishing zeros
        self.refused_samples = 0               # non-finite sensor fields: nothing published
        self.spin_mismatches = 0               # encoder sync with an unfit spin: zeros published
        self._wire = CurrentsEncoder()  # a PositionReference has the CoilCurrents layout
        self._zero = np.zeros(4)
        self._reported = (0, 0)
        self.pub = create_counted_publisher(self, PositionReference, "/amb/reference", SAMPLE_QOS)
        self.create_subscription(BearingSensors, "/amb/sensors", self._on_sensors, MONITOR_QOS, raw=True)
        self.diagnostics = NodeDiagnostics(self, "orbit reference", self._health)

    def _health(self) -> Health:
        troubles = (self.refused_samples, self.spin_mismatches)
        level = WARN if troubles != self._reported else OK
        self._reported = troubles
        p = self.params
        return Health(level, f"{p['shape']} {p['frequency_hz']:g} Hz, {p['motion']}, sync {p['sync']}"
                      + ("" if p["enabled"] else " (disabled: zeros)")
                      + (" (refused samples or spin mismatches)" if level == WARN else ""),
                      {"published": publication_counts(self)["/amb/reference"], "refused_samples": self.refused_samples,
                       "spin_mismatches": self.spin_mismatches, "enabled": p["enabled"]})

    def _orbit(self, params: dict[str, Any]) -> OrbitReference:
        settings = OrbitSettings.from_mapping({k: params[k] for k in ORBIT_KEYS}, Ts=self.Ts)
        return OrbitReference(settings, self.Ts)

    def _apply_parameters(self, changes: dict[str, Any]) -> None:
        params = {**self.params, **changes}
        orbit = self._orbit(params)  # OrbitError (a ValueError) rejects the whole set
        orbit.start_s = self.orbit.start_s
        self.orbit, self.params = orbit, params

    def _on_sensors(self, raw: bytes) -> None:
        m = decode_or_report(unpack_sensor_sample, raw, "BearingSensors", self.get_logger())
        if m is None:
            self.refused_samples += 1
            return
        k, angle, spin = m.sample, m.encoder_angle, m.spin_hz
        if not (math.isfinite(angle) and math.isfinite(spin)):
            self.refused_samples += 1
            self.get_logger().warning(f"sample {k}: non-finite encoder_angle ({angle!r}) or spin_hz "
                                      f"({spin!r}); no reference for sample {k + 1} "
                                      f"({self.refused_samples} refused)", throttle_duration_sec=1.0)
            return
        t_k = k * self.Ts
        positions = self._zero
        if self.params["enabled"]:
            if self._ramp_from is None:
                self._ramp_from = self.orbit.start_s = t_k
            try:
                positions = self.orbit.next_reference(k, t_k, angle, spin, self.Ts)
            except OrbitError as err:
                self.spin_mismatches += 1
                self._ramp_from = None  # ramp in again once the spin fits
                self.get_logger().error(f"sample {k}: {err}; publishing zeros",
                                        throttle_duration_sec=1.0)
        else:
            self._ramp_from = None  # ramp in again when enabled
        header = stamped_header(*sample_stamp(k + 1, self.Ts), "amb_rotor")
        self.pub.publish(self._wire.pack(header, k + 1, positions))


def main(argv: list[str] | None = None) -> int:
    return run_node("amb_reference", ReferenceNode, argv)


if __name__ == "__main__":
    sys.exit(main())
