"""Checks on incoming current commands, and the counters a driver reports about them.

A driver applies a command only if it answers the sample it is waiting for and has one finite value
per axis; anything else is refused with a reason and counted, and the driver keeps running (DESIGN.md:
a command carries the sample index it answers). A finite command beyond the amplifier's range is not
malformed: the amplifier saturates it, as hardware would, and the fault monitor watches for that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from collections.abc import Sequence


@dataclass
class CommandCounters:
    """What happened to the commands a driver received, for logs and diagnostics."""

    accepted: int = 0
    refused: int = 0
    late: int = 0
    missing: int = 0
    refusals_by_reason: dict[str, int] = field(default_factory=dict)

    def refuse(self, kind: str) -> None:
        self.refused += 1
        self.refusals_by_reason[kind] = self.refusals_by_reason.get(kind, 0) + 1


@dataclass(frozen=True)
class Refusal:
    """Why a command was not applied: a short machine-readable kind and a sentence for people."""

    kind: str
    detail: str


def check_command(sample: int, values: Sequence[float], expected_sample: int,
                  n_values: int) -> Refusal | None:
    """Return None if a command for ``expected_sample`` with ``n_values`` finite values is
    acceptable, otherwise the reason it is refused."""
    if len(values) != n_values:
        return Refusal("wrong_length", f"command has {len(values)} values, expected {n_values}")
    for i, v in enumerate(values):
        if not math.isfinite(v):
            return Refusal("non_finite", f"value {i} is {v}; every value must be finite")
    if sample != expected_sample:
        return Refusal("wrong_sample",
                       f"command answers sample {sample}, the driver is waiting for {expected_sample}")
    return None
