"""Per-sample inputs that arrive on their own topics (reference, add-on correction, excitation) and
must be matched to the sensor sample they belong to by index, never by arrival order."""

from __future__ import annotations

import bisect
from collections.abc import Sequence

import numpy as np


def sample_stamp(k: int, Ts: float) -> tuple[int, int]:
    """The header stamp (sec, nanosec) of sample k at sample time Ts, as the drivers stamp it (and
    a replay restamps a recorded sample renumbered to k)."""
    t = k * Ts
    sec = int(t)
    nanosec = int(round((t - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return sec, nanosec


class SampleAlignedInput:
    """Values tagged with the sample they apply to. ``at(k)`` gives the value for sample k, holding
    the latest earlier value when none was sent for k (a reference is piecewise constant)."""

    def __init__(self, width: int, keep: int = 4096) -> None:
        self.width = width
        self.keep = keep
        self._samples: list[int] = []
        self._values: list[np.ndarray] = []
        self._zero = np.zeros(width)

    def put(self, sample: int, value) -> None:
        v = np.array(value, dtype=float).reshape(self.width)
        i = bisect.bisect_left(self._samples, sample)
        if i < len(self._samples) and self._samples[i] == sample:
            self._values[i] = v
        else:
            self._samples.insert(i, sample)
            self._values.insert(i, v)

    def has(self, sample: int) -> bool:
        i = bisect.bisect_left(self._samples, sample)
        return i < len(self._samples) and self._samples[i] == sample

    def at(self, sample: int) -> np.ndarray:
        """The value for ``sample`` (held from the latest earlier one), zero before the first."""
        i = bisect.bisect_right(self._samples, sample)
        if i == 0:
            return self._zero
        # Entries older than the one in force are never needed again.
        if i - 1 > self.keep:
            del self._samples[: i - 1]
            del self._values[: i - 1]
            i = 1
        return self._values[i - 1]


def held(samples_of_messages: Sequence[int] | np.ndarray, values: Sequence | np.ndarray, n: int,
         ) -> np.ndarray:
    """Per-sample values 0..n-1 from messages that apply from their sample on until the next one.

    ``values`` is (m, k), one row per message of ``samples_of_messages`` (m,). Zero before the first
    message; of several messages for one sample the later in the given order wins (as a dict filled
    in arrival order). Messages for samples at or beyond ``n`` are ignored. Returns (n, k).
    """
    ks = np.asarray(samples_of_messages, dtype=np.int64).reshape(-1)
    vals = np.asarray(values, dtype=float)
    if vals.shape[:1] != ks.shape:
        raise ValueError(f"held: {len(ks)} sample indices for {vals.shape[0] if vals.ndim else 0} "
                         "value rows")
    out = np.zeros((int(n),) + vals.shape[1:])
    if len(ks) == 0 or n <= 0:
        return out
    order = np.argsort(ks, kind="stable")
    last = np.searchsorted(ks[order], np.arange(int(n)), side="right") - 1
    have = last >= 0
    out[have] = vals[order[last[have]]]
    return out
