"""The internal models of the plug-in add-ons (ch. 3): ``v = X (e + z^-m v)`` with a SISO ``X`` on
every axis alike, whose transfer function ``D = X / (1 - z^-m X)`` is the internal model with the
preview ``z^m`` folded in (eq. 3.4, 3.7, 3.9, 3.17). The add-on plug-ins build them
(``amb_control.addons.repetitive``, ``.peak``, ``.phase_comp``); the add-on file stores them and
``amb_control.addon_runtime.RepetitiveAddon`` runs them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from amb_control.errors import DesignError
from amb_control.inversion import N_AXES, delay_state_space, diagonal

if TYPE_CHECKING:
    import control


@dataclass(frozen=True)
class InternalModel:
    """``v = X (e + z^-m v)`` with ``X = z^-delay X0``, X0 SISO on every axis (module docstring).

    ``kind`` is the add-on plug-in that built it (its name in ``amb_control.addons.registry``);
    ``parameters`` is the JSON description a design file keeps (period, q order, peaks, ...).
    """

    kind: str
    preview: int
    delay: int
    x0: control.StateSpace
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def Ts(self) -> float:
        return float(self.x0.dt)

    def weight(self) -> control.StateSpace:
        """The SISO weight of the small-gain condition: ``|X0|`` is ``|q|`` or ``|L|``."""
        return self.x0

    def response(self, freqs_hz) -> np.ndarray:
        """``D(e^{jw}) = X / (1 - z^-m X)`` (complex, per frequency)."""
        from amb_ident.error_bound import frequency_response

        f = np.asarray(freqs_hz, float)
        z = np.exp(2j * math.pi * f * self.Ts)
        x = frequency_response(self.x0, f)[:, 0, 0] * z ** (-self.delay)
        return x / (1.0 - z ** (-self.preview) * x)

    def state_space(self, n_ch: int = N_AXES) -> control.StateSpace:
        """D as a diagonal ``n_ch x n_ch`` state space (for closed-loop stability checks)."""
        import control

        X = control.series(delay_state_space(self.delay, self.Ts), self.x0)
        D = control.feedback(X, delay_state_space(self.preview, self.Ts), sign=+1)
        return diagonal(D, n_ch)


def check_period(period: int, preview: int, extra: int, what: str) -> None:
    """Refuse (``DesignError``) a period of N samples that leaves no delay after the preview m and
    ``extra`` samples of the model's own lag: the output for k+1 may use data up to k only."""
    if not isinstance(period, int) or isinstance(period, bool) or period - preview - extra < 1:
        raise DesignError(f"{what}: the period N = {period!r} samples must exceed the preview m = {preview} "
                          f"plus {extra} (the add-on's output for k+1 may use data up to k only)")

