"""An experiment's timeline: parameter calls that take effect exactly at their sample in lockstep.

An operator's ``ros2 param set`` lands wherever the loop happens to be when it arrives. A scripted
experiment must land where it is asked, or the same seed does not give the same run. In lockstep
the driver owns time, so the timeline makes it wait: its ``hold_at_sample`` parameter
(``plant_driver.py``) is the sample of the next group of calls, the driver steps to that sample and
holds it unpublished, the runner makes the group's calls once every node has finished the sample
before (``ready``), and when all are answered it moves the hold on to the next group, which releases
the sample. A change made while sample k is held is in place before any node sees k: a disturbance
acts from the step that starts at k, an add-on's or a stabilizer's switch applies at k.

This module is the bookkeeping, pure Python: which calls are due, what the hold is, what came back.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

NO_HOLD = -1  # hold_at_sample when nothing is left to hold for


@dataclass(frozen=True)
class ParameterAction:
    """Set ``values`` on node ``node`` in one atomic call, to take effect at ``sample``."""

    sample: int
    node: str
    values: Mapping[str, Any]


@dataclass(frozen=True)
class ActionResult:
    """What the node answered to one action."""

    sample: int
    node: str
    values: Mapping[str, Any]
    successful: bool
    reason: str


@dataclass
class Timeline:
    """The actions of one run, grouped by sample, in order; ``driver`` is the node that holds.

    Calls to the driver itself go first in their group, each on its own: the call that moves the
    hold on must not be refused with a driver action that was."""

    actions: Iterable[ParameterAction]
    driver: str
    results: list[ActionResult] = field(default_factory=list)

    def __post_init__(self) -> None:
        ordered = sorted(self.actions, key=lambda a: a.sample)  # stable: same-sample order kept
        if ordered and ordered[0].sample < 0:
            raise ValueError(f"timeline: sample {ordered[0].sample} is negative; accepted: samples >= 0")
        self._groups: list[list[ParameterAction]] = []
        for action in ordered:
            if self._groups and self._groups[-1][0].sample == action.sample:
                self._groups[-1].append(action)
            else:
                self._groups.append([action])
        for group in self._groups:
            group.sort(key=lambda a: a.node != self.driver)  # stable within each side
        self._in_flight: list[tuple[ParameterAction, Any]] = []
        self._releasing: Any = None

    @property
    def nodes(self) -> set[str]:
        """Every node the timeline calls, the driver included when anything is to be held."""
        return {a.node for g in self._groups for a in g} | ({self.driver} if self._groups else set())

    @property
    def hold(self) -> int:
        """The sample the driver is to hold now: the next group's, or ``NO_HOLD``."""
        return self._groups[0][0].sample if self._groups else NO_HOLD

    @property
    def done(self) -> bool:
        return not self._groups and not self._in_flight and self._releasing is None

    def step(self, ready: Callable[[int], bool], call: Callable[[ParameterAction], Any],
             answer: Callable[[Any], tuple[bool, str] | None], release: Callable[[int], Any]) -> None:
        """Advance the timeline; called from the runner's spin loop.

        ``ready(k)``: every node has finished sample k - 1 and the called nodes can answer.
        ``call(action)`` starts an atomic parameter call and returns its future; ``answer(future)``
        is None while it runs, else (successful, reason). ``release(k)`` sets the driver's
        ``hold_at_sample`` to k and returns that call's future (its answer is not an action's)."""
        if self._releasing is not None:
            if answer(self._releasing) is None:
                return
            self._releasing = None
        for item in list(self._in_flight):
            outcome = answer(item[1])
            if outcome is not None:
                self._in_flight.remove(item)
                action = item[0]
                self.results.append(ActionResult(action.sample, action.node, action.values, *outcome))
        if self._in_flight or not self._groups:
            return
        group = self._groups[0]
        if not group:  # every call for this sample answered: move the hold on, which releases it
            self._groups.pop(0)
            self._releasing = release(self.hold)
            return
        if not ready(group[0].sample):
            return
        # The driver's own calls first, one by one; then every other node's at once.
        if group[0].node == self.driver:
            action = group.pop(0)
            self._in_flight.append((action, call(action)))
        else:
            self._in_flight.extend((a, call(a)) for a in group)
            group.clear()
