"""The lockstep input gate of a node that answers sensor samples with inputs from other nodes.

A node in lockstep answers sample k only once each of its lockstep inputs for k has arrived (the
stabilizer waits for the add-on's c_k, the reference r_k and the excitation x_k; the add-on for
r_k), so the graph reproduces the offline loop whatever the timing of the processes. The gate holds
the samples that wait, releases them in order as their inputs arrive, and lets one go with the held
input when an input is later than its timeout, after which it stops waiting for that input until
the input is ahead of the node again: a dead source costs one pause, not the rotor.

- An input computed from sample k - 1 (a correction, a sensor-driven reference) cannot exist for
  the first sample the node sees: it is waited for from the second on (``from_second_sample``).
- No timeout runs before an input's first message: its link may still be matching, and the
  driver's start-up timeout judges a source that never comes.
- The node may ``pause`` the gate for a condition of its own (the add-on's first sample waits for
  the stabilizer's pairing to be judged): nothing is released or timed out until ``resume``, and
  the samples waiting then start their timeouts afresh.

Pure Python: the node passes wall time in, so the gate is tested without DDS."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from amb_driver.framework.sample_inputs import SampleAlignedInput


@dataclass
class GatedInput:
    """One per-sample input a node may wait for; ``lockstep`` and ``timeout_s`` can change at run time."""

    name: str
    buffer: SampleAlignedInput
    lockstep: bool
    timeout_s: float
    from_second_sample: bool = True
    seen: bool = False      # a message has arrived: its timeout runs from now on
    waiting: bool = True    # False after a timeout, until the input is ahead of the node again
    late: int = 0           # samples let go without it


@dataclass
class Released:
    """A sample the node is to answer now, with the inputs it went on without (late)."""

    sample: int
    payload: Any
    late: tuple[str, ...] = ()


@dataclass
class LockstepGate:
    """Samples waiting for their lockstep inputs, released in order.

    ``keep_latest``: a sample that arrives while another waits replaces it (counted in
    ``overtaken``), as a stabilizer that answers only the newest sample does; otherwise every
    sample waits its turn."""

    inputs: Iterable[GatedInput]
    keep_latest: bool = False
    overtaken: int = 0
    last_done: int = -1
    first: int | None = None
    paused: bool = False
    _queue: deque = field(default_factory=deque)

    def __post_init__(self) -> None:
        self.inputs = {i.name: i for i in self.inputs}

    def __getitem__(self, name: str) -> GatedInput:
        return self.inputs[name]

    @property
    def waiting(self) -> int | None:
        """The first sample waiting, or None."""
        return self._queue[0][0] if self._queue else None

    def stale(self, k: int) -> bool:
        """Sample k was answered already, or is waiting: a repeat."""
        return k <= self.last_done or bool(self._queue) and k <= self._queue[-1][0]

    def pause(self) -> None:
        """Hold every sample, whatever its inputs, until ``resume``."""
        self.paused = True

    def resume(self, now_s: float) -> list[Released]:
        """End a pause at wall time ``now_s``: what waits is released, or times out from now on."""
        self.paused = False
        self._queue = deque((k, payload, now_s) for k, payload, _ in self._queue)
        return self._drain()

    def missing(self, k: int) -> list[str]:
        """The lockstep inputs sample k still waits for."""
        out = []
        for i in self.inputs.values():
            if not (i.lockstep and i.waiting) or i.buffer.has(k):
                continue
            if i.from_second_sample and (self.first is None or k <= self.first):
                continue
            if not i.from_second_sample and k <= self.last_done:
                continue
            out.append(i.name)
        return out

    def offer(self, k: int, payload: Any, now_s: float) -> list[Released]:
        """A sensor sample arrived at wall time ``now_s``; returns what can be answered now."""
        if self.first is None:
            self.first = k
        if self.keep_latest and self._queue:
            self.overtaken += len(self._queue)
            self._queue.clear()
        self._queue.append((k, payload, now_s))
        return self._drain()

    def put(self, name: str, sample: int, value) -> list[Released]:
        """An input for ``sample`` arrived (already checked by the node); returns what it releases."""
        i = self.inputs[name]
        i.seen = True
        if sample > self.last_done:
            i.waiting = True  # in time for a sample not yet answered: back in step
        i.buffer.put(sample, value)
        return self._drain()

    def expire(self, now_s: float) -> list[Released]:
        """Let the first waiting sample go with the held inputs whose timeout has run out (only
        inputs that have published at all time out); returns what is answered now."""
        if not self._queue or self.paused:
            return []
        k, payload, since = self._queue[0]
        missing = [self.inputs[n] for n in self.missing(k)]
        late = [i for i in missing if i.seen and now_s - since >= i.timeout_s]
        if not missing or len(late) < len(missing):
            return []  # still within every timeout, or an input that never published yet
        self._queue.popleft()
        for i in late:
            i.waiting = False
            i.late += 1
        self.last_done = max(self.last_done, k)
        return [Released(k, payload, tuple(i.name for i in late))] + self._drain()

    def _drain(self) -> list[Released]:
        out = []
        while self._queue and not self.paused and not self.missing(self._queue[0][0]):
            k, payload, _ = self._queue.popleft()
            self.last_done = max(self.last_done, k)
            out.append(Released(k, payload))
        return out
