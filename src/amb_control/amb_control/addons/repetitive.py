"""The classical plug-in repetitive add-on (sec. 3.1): ``X = z^(-N+m) q(z)`` with ``q`` the zero-phase
low-pass of eq. 3.3, so ``D = z^(-N+m) q / (1 - z^-N q)`` (eq. 3.4 with the preview): infinite gain at
the harmonics of fs/N inside q's pass band. Its small-gain condition is eq. 3.2 (``|X0| = |q|``)."""

from __future__ import annotations

import argparse
from typing import Any

from amb_control.addons.plug_in_repetitive import InternalModelPlugin, add_period_argument, period_option
from amb_control.internal_model import InternalModel, check_period
from amb_control.inversion import fir_state_space, zero_phase_lowpass


def classical_internal_model(period_samples: int, preview: int, q_order: int, Ts: float) -> InternalModel:
    """Eq. 3.4 with the preview: ``X = z^(-N+m) q = z^-(N-m-Nq) [z^-Nq q]``."""
    check_period(period_samples, preview, q_order, "repetitive")
    x0 = fir_state_space(zero_phase_lowpass(q_order), Ts)
    return InternalModel("repetitive", preview, period_samples - preview - q_order, x0,
                         {"period_samples": period_samples, "base_hz": 1.0 / (period_samples * Ts),
                          "q_order": q_order})


class RepetitivePlugin(InternalModelPlugin):
    kind = "repetitive"
    summary = "classical plug-in repetitive control (sec. 3.1)"

    def internal_model(self, preview: int, q_order: int, Ts: float, *, period_samples: int = 100) -> InternalModel:
        return classical_internal_model(period_samples, preview, q_order, Ts)

    def add_model_arguments(self, parser: argparse.ArgumentParser) -> None:
        add_period_argument(parser)

    def model_options(self, args: argparse.Namespace) -> dict[str, Any]:
        return {"period_samples": period_option(args)}


PLUGIN = RepetitivePlugin()
