"""The phase-compensated peak-filter add-on (sec. 3.3): ``X = z^-1 AP(z) L(z)`` (eq. 3.14, 3.17).

No period delay: the all-pass ``AP`` supplies the phase of ``z^(m+1)`` at the target frequencies,
so they need not be harmonics (60 and 180 Hz hum with spin harmonics). Eq. 3.17 prints
``1 - z^m AP L`` in the denominator; with AP carrying the advance, the causal form is
``1 - z^-m AP L``. The extra ``z^-1`` makes the add-on's output for sample k+1 depend on data up to
k only (DESIGN.md, "One sample, k"). Its small-gain condition is eq. 3.11 (``|X0| = |L|``)."""

from __future__ import annotations

import argparse
from typing import Any

from amb_control.addons.plug_in_repetitive import InternalModelPlugin, frequency_list
from amb_control.internal_model import InternalModel

DEFAULT_TARGETS_HZ = (60.0, 180.0, 200.0, 300.0, 400.0)


def phase_comp_internal_model(preview: int, targets_hz, bandwidth_hz: float, Ts: float) -> InternalModel:
    """Eq. 3.17 in causal form: ``X = z^-1 AP L`` with AP the phase of ``z^(m+1)`` at the targets."""
    import control

    from amb_control.allpass import design_peak_filter, design_phase_compensator

    targets = [float(f) for f in targets_hz]
    L = design_peak_filter(targets, bandwidth_hz, 1.0 / Ts)
    AP = design_phase_compensator(targets, preview + 1, 1.0 / Ts)
    x0 = control.series(L.state_space(), AP.state_space())
    return InternalModel("phase_comp", preview, 1, x0,
                         {"targets_hz": targets, "bandwidth_hz": float(bandwidth_hz)})


class PhaseCompPlugin(InternalModelPlugin):
    kind = "phase_comp"
    summary = "peak filter with phase compensation (sec. 3.3)"

    def internal_model(self, preview: int, q_order: int, Ts: float, *, targets_hz=DEFAULT_TARGETS_HZ,
                       target_bandwidth_hz: float = 10.0) -> InternalModel:
        return phase_comp_internal_model(preview, targets_hz, target_bandwidth_hz, Ts)

    def add_model_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--targets-hz", default=",".join(f"{f:g}" for f in DEFAULT_TARGETS_HZ),
                            help="phase-compensation targets, Hz (need not be harmonics)")
        parser.add_argument("--target-bandwidth-hz", type=float, default=10.0)

    def model_options(self, args: argparse.Namespace) -> dict[str, Any]:
        return {"targets_hz": frequency_list(args.targets_hz, "--targets-hz"),
                "target_bandwidth_hz": args.target_bandwidth_hz}


PLUGIN = PhaseCompPlugin()
