"""One identification experiment's samples as plain arrays (``ExcitationRecord``): what the bag
adapter and the offline experiments produce and ``pipeline.identify`` takes, checked before
anything runs."""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np

from amb_ident.errors import IdentificationError
from amb_ident.excitation import SIGNALS


@dataclass(frozen=True, eq=False)
class ExcitationRecord:
    """One experiment's samples as arrays (row i is sample ``first_sample + i``).

    Attributes:
        kind: ``prbs`` / ``noise`` (broadband, for the ARX), ``multisine`` (frequency response),
            ``hammer`` (tip impulses).
        y: feedback sensors (N, 4) m; u: control currents (N, 4) A; x: the excitation added to
            the reference (N, 4) m; r: the reference in force besides it (N, 4) m, None = zero.
        tip: tip probes (N, 2) m; tip_force: the hammer's load cell (N, 2) N.
        Ts: sample time, s.
        channels: excited reference channels (multisine: the one channel), or the tip axis hit.
        period: multisine and hammer: samples per period (None: found from the data).
        discard_periods: leading periods to drop (the loop's transient).
        freqs_hz: multisine: the excited frequencies (None: found from x over one period).
        controller: hammer: the stabilizer's feedback ``K(z)`` (``u = -K y`` at r = 0,
            ``LQGiDesign.feedback_controller()``); None: the measured currents stand in for it.
        name, first_sample: label and the first sample's index.
    """

    kind: str
    y: np.ndarray
    u: np.ndarray
    x: np.ndarray
    Ts: float
    r: np.ndarray | None = None
    tip: np.ndarray | None = None
    tip_force: np.ndarray | None = None
    channels: tuple[int, ...] = ()
    period: int | None = None
    discard_periods: int = 0
    freqs_hz: np.ndarray | None = None
    controller: control.StateSpace | None = None
    name: str = ""
    first_sample: int = 0

    @property
    def n_samples(self) -> int:
        return int(np.asarray(self.y).shape[0])

    @property
    def reference(self) -> np.ndarray:
        """What the stabilizer's reference input got: r + x."""
        x = np.asarray(self.x, dtype=float)
        return x if self.r is None else x + np.asarray(self.r, dtype=float)

    def validate(self) -> None:
        """Raise ``IdentificationError`` naming the record and the offending field."""
        label = f"record {self.name or self.kind!r}"
        if self.kind not in SIGNALS:
            raise IdentificationError(f"{label}: kind = {self.kind!r}; must be one of {', '.join(SIGNALS)}")
        if not (isinstance(self.Ts, (int, float)) and math.isfinite(self.Ts) and self.Ts > 0):
            raise IdentificationError(f"{label}: Ts = {self.Ts!r}; must be a sample time > 0 s")
        n = self.n_samples
        for name, width, required in (("y", 4, True), ("u", 4, True), ("x", 4, True), ("r", 4, False),
                                      ("tip", 2, self.kind == "hammer"),
                                      ("tip_force", 2, self.kind == "hammer")):
            a = getattr(self, name)
            if a is None:
                if required:
                    raise IdentificationError(f"{label}: {name} is required for a {self.kind} record")
                continue
            a = np.asarray(a)
            if a.shape != (n, width):
                raise IdentificationError(f"{label}: {name} has shape {a.shape}; expected ({n}, {width})")
            if not np.all(np.isfinite(a)):
                raise IdentificationError(f"{label}: {name} contains NaN or infinite samples")
        if self.period is not None and (isinstance(self.period, bool) or not isinstance(self.period, (int, np.integer))
                                        or not 4 <= self.period <= n):
            raise IdentificationError(f"{label}: period = {self.period!r}; must be an integer in [4, {n}] samples")
        if isinstance(self.discard_periods, bool) or not isinstance(self.discard_periods, (int, np.integer)) \
                or self.discard_periods < 0:
            raise IdentificationError(f"{label}: discard_periods = {self.discard_periods!r}; must be >= 0")
        if self.kind == "multisine" and len(self.channels) != 1:
            raise IdentificationError(f"{label}: channels = {self.channels!r}; a multisine record excites "
                                      "exactly one reference channel (eq. 2.10-2.11)")
        if self.kind == "hammer" and (len(self.channels) != 1 or self.channels[0] not in (0, 1)):
            raise IdentificationError(f"{label}: channels = {self.channels!r}; a hammer record hits one "
                                      "tip axis, 0 (V) or 1 (W)")
        if self.controller is not None:
            c = self.controller
            if not isinstance(c, control.StateSpace) or c.ninputs != 4 or c.noutputs != 4 \
                    or c.dt in (None, True, 0) or not math.isclose(float(c.dt), self.Ts, rel_tol=1e-9):
                raise IdentificationError(f"{label}: controller must be the stabilizer's 4x4 discrete "
                                          f"feedback K(z) with dt = Ts = {self.Ts}")
