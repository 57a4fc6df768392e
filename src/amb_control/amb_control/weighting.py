"""The input weighting filter of the frequency-weighted LQGi (eq. 2.27, fig. 2.27).

The control current ``u`` is filtered, ``w_{k+1} = A_w w_k + B_w u_k``, ``u'_k = C_w w_k + D_w u_k``
(eq. 2.27), and the LQR penalizes ``u'`` instead of ``u`` (eq. 2.29). A weight that grows with
frequency makes control action expensive where the model is poor, which lowers the controller
gain there and with it the robust-stability function T of eq. 2.36 (fig. 2.29).

The default follows fig. 2.27: a broad high-pass (a first-order lead, DC gain 1, rising to
``highpass_gain`` above ``highpass_corner_hz``) times a narrow peak filter at the second bending
mode (2.0 kHz). The DC gain of the whole weight is 1, so the low-frequency behaviour of the
design, set by ``R_w``, is the same with and without weighting (fig. 2.28).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla

from amb_control.errors import DesignParamsError, DesignParamsFieldError
from amb_driver.framework import records

if TYPE_CHECKING:  # imported by the two design functions below: loading a controller file needs neither
    import control


@dataclass(frozen=True)
class InputWeightingParams:
    """Shape of the scalar input weight ``W(z)``, applied identically to every current input.

    Attributes:
        enabled: False gives ``W = I`` (no filter states): the unweighted LQGi of fig. 2.29.
        highpass_gain: high-frequency over DC gain of the broad high-pass (>= 1, linear).
        highpass_corner_hz: geometric mean of the high-pass zero and pole frequencies, Hz.
        peak_hz: centre of the narrow peak filter, Hz (the second bending mode).
        peak_gain: gain of the peak filter at ``peak_hz`` (>= 1, linear; 1 disables the peak).
        peak_width_hz: half-power width of the peak filter's pole pair, Hz.

    Checked when used (``validate``, at design), so a record may be built and changed freely; the
    frequencies' upper limit, the Nyquist frequency, is known only then.
    """

    record_error = DesignParamsFieldError

    enabled: bool = True
    highpass_gain: float = records.number(1.0, 1e4, default=30.0)
    highpass_corner_hz: float = records.number(0.0, None, lo_open=True, unit="Hz", default=300.0)
    peak_hz: float = records.number(0.0, None, lo_open=True, unit="Hz", default=2000.0)
    peak_gain: float = records.number(1.0, 1e4, default=20.0)
    peak_width_hz: float = records.number(0.0, None, lo_open=True, unit="Hz", default=300.0)

    def validate(self, Ts: float | None = None) -> None:
        """Raise ``DesignParamsFieldError`` naming the first field outside its accepted range.

        The frequencies must lie below the Nyquist frequency ``0.5 / Ts``; without ``Ts`` only
        their sign and finiteness are checked.
        """
        records.check_fields(self, "weighting", normalize=False)
        if Ts is not None:
            nyq = 0.5 / Ts
            for name in ("highpass_corner_hz", "peak_hz", "peak_width_hz"):
                value = getattr(self, name)
                if value >= nyq:
                    raise DesignParamsFieldError(f"weighting.{name}", f"{value!r} is outside the accepted range "
                                                 f"(0, {nyq:g}) Hz (below the Nyquist frequency)")
        if self.peak_width_hz >= self.peak_hz:
            raise DesignParamsFieldError("weighting.peak_width_hz", f"{self.peak_width_hz:g} Hz must be below "
                                         f"weighting.peak_hz = {self.peak_hz:g} Hz (a narrow peak)")

    @classmethod
    def from_mapping(cls, data: dict) -> "InputWeightingParams":
        """Build from a YAML mapping (``records.from_mapping``): unknown keys and values outside
        their ranges are refused, naming the field."""
        return records.from_mapping(cls, data, "weighting")

    def to_mapping(self) -> dict:
        return records.to_mapping(self)


def _prewarped(f_hz: float, Ts: float) -> float:
    """Analog frequency (rad/s) that the bilinear transform maps onto ``f_hz``."""
    return 2.0 / Ts * math.tan(math.pi * f_hz * Ts)


def scalar_weight(params: InputWeightingParams, Ts: float) -> control.StateSpace:
    """The scalar discrete-time weight ``W(z)`` (SISO) of fig. 2.27.

    High-pass: ``(1 + s/w_z) / (1 + s/w_p)`` with ``w_p / w_z = highpass_gain`` placed
    symmetrically (in log frequency) about ``highpass_corner_hz``. Peak:
    ``(s^2 + 2 zeta_z w_0 s + w_0^2) / (s^2 + 2 zeta_p w_0 s + w_0^2)`` with
    ``zeta_p = peak_width_hz / (2 peak_hz)`` and ``zeta_z = peak_gain * zeta_p``, whose gain is
    exactly ``peak_gain`` at ``w_0`` and 1 far from it. Both sections go to discrete time by the
    bilinear transform with their characteristic frequency pre-warped, so the corner and the peak
    sit at the stated frequencies.
    """
    import control

    params.validate(Ts)
    if not params.enabled:
        return control.ss([], [], [], [[1.0]], Ts)
    s = control.tf("s")
    parts = []
    if params.highpass_gain > 1.0:
        wc = 2 * math.pi * params.highpass_corner_hz
        wz, wp = wc / math.sqrt(params.highpass_gain), wc * math.sqrt(params.highpass_gain)
        hp = (1 + s / wz) / (1 + s / wp)
        parts.append(control.c2d(hp, Ts, method="tustin", prewarp_frequency=wc))
    if params.peak_gain > 1.0:
        w0 = 2 * math.pi * params.peak_hz
        zp = params.peak_width_hz / (2 * params.peak_hz)
        zz = params.peak_gain * zp
        pk = (s**2 + 2 * zz * w0 * s + w0**2) / (s**2 + 2 * zp * w0 * s + w0**2)
        parts.append(control.c2d(pk, Ts, method="tustin", prewarp_frequency=w0))
    sys = control.ss([], [], [], [[1.0]], Ts)
    for part in parts:
        sys = sys * control.ss(part)
    return sys


def input_weighting(params: InputWeightingParams, Ts: float, n_inputs: int) -> control.StateSpace:
    """The ``n_inputs`` x ``n_inputs`` diagonal weight ``W(z) I`` as the state space of eq. 2.27.

    ``D_w`` must be invertible: the LQR of eq. 2.30 then has the positive definite input weight
    ``D_w^T R_w D_w``. A bilinear-transformed biproper filter always has ``D_w != 0``.
    """
    import control

    if not isinstance(n_inputs, int) or n_inputs < 1:
        raise DesignParamsError(f"n_inputs = {n_inputs!r}: must be a positive integer")
    w = scalar_weight(params, Ts)
    A = sla.block_diag(*([np.asarray(w.A)] * n_inputs)) if w.nstates else np.zeros((0, 0))
    B = sla.block_diag(*([np.asarray(w.B)] * n_inputs)) if w.nstates else np.zeros((0, n_inputs))
    C = sla.block_diag(*([np.asarray(w.C)] * n_inputs)) if w.nstates else np.zeros((n_inputs, 0))
    D = float(np.asarray(w.D)[0, 0]) * np.eye(n_inputs)
    return control.ss(A, B, C, D, Ts)
