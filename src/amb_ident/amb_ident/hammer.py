"""The impulse hammer of sec. 2.4.3 as an identification signal: a periodic train of half-sine hits
on one tip axis, held per sample like the driver's impulse disturbance (whose pulse it uses,
``amb_driver.disturbances.half_sine_pulse_samples``), so a planned hammer record and the driver's
hit carry the same impulse."""

from __future__ import annotations

import numpy as np

from amb_driver.disturbances import half_sine_pulse_samples
from amb_driver.framework import records
from amb_ident.errors import ExcitationFieldError
from amb_ident.excitation import TIP_AXES


class HammerImpulses:
    """A periodic train of half-sine hits on one tip axis: the impulse hammer of sec. 2.4.3.

    Every ``period`` samples from ``first`` on (``hits`` times; ``None``: without end), a half-sine
    of ``peak_n`` newtons and ``duration_s`` acts on tip axis ``axis`` (0 = V, 1 = W), held per
    sample like the driver's impulse disturbance. ``force(k)`` is the force (V, W) in N acting over
    [t_k, t_k+1] (``Simulator.set_tip_force`` semantics); ``block(n)`` all of them at once.
    """

    def __init__(self, peak_n: float, duration_s: float, axis: int, period: int, Ts: float, *,
                 first: int = 0, hits: int | None = None) -> None:
        err = ExcitationFieldError
        peak_n = records.check_number(peak_n, "hammer_peak_force_n", {"lo": 0.0, "hi": 5000.0, "lo_open": True,
                                                                      "unit": "N"}, error=err)
        Ts = records.check_number(Ts, "Ts", {"lo": 0.0, "hi": 1.0, "lo_open": True, "unit": "s"}, error=err)
        duration_s = records.check_number(duration_s, "hammer_duration_s", {"lo": Ts * 1e-3, "hi": 0.1,
                                                                            "lo_open": True, "unit": "s"}, error=err)
        if isinstance(axis, bool) or axis not in (0, 1):
            raise err("axis", f"{axis!r}; accepted 0 (V) or 1 (W)")
        self.pulse = half_sine_pulse_samples(peak_n, duration_s, Ts)
        period = records.check_number(period, "period", {"lo": self.pulse.size, "hi": 100_000_000, "lo_open": True,
                                                         "unit": "samples (longer than the pulse)"},
                                      integer=True, error=err)
        first = records.check_number(first, "first", {"lo": 0}, integer=True, error=err)
        if hits is not None:
            hits = records.check_number(hits, "hits", {"lo": 1}, integer=True, error=err)
        self.peak_n, self.duration_s, self.axis = peak_n, duration_s, int(axis)
        self.period, self.first, self.hits, self.Ts = period, first, hits, Ts

    @property
    def impulse_ns(self) -> float:
        """The impulse of one hit, N s."""
        return float(np.sum(self.pulse) * self.Ts)

    def force(self, k: int) -> np.ndarray:
        out = np.zeros(len(TIP_AXES))
        j = int(k) - self.first
        if j >= 0 and (self.hits is None or j // self.period < self.hits):
            i = j % self.period
            if i < self.pulse.size:
                out[self.axis] = self.pulse[i]
        return out

    def block(self, n: int) -> np.ndarray:
        """Forces for samples 0 .. n-1, shape (n, 2)."""
        out = np.zeros((n, len(TIP_AXES)))
        for s in self.hit_samples(n):
            m = min(self.pulse.size, n - s)
            out[s:s + m, self.axis] = self.pulse[:m]
        return out

    def hit_samples(self, n: int) -> list[int]:
        """Samples below ``n`` at which a hit starts."""
        last = n if self.hits is None else min(n, self.first + self.hits * self.period)
        return list(range(self.first, max(self.first, last), self.period))
