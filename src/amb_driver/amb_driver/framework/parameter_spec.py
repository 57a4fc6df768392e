"""Declarative node parameters: name, type, default, accepted range, and whether it may change at run
time. Nodes declare ROS parameters from these and validate every change against them, so a
malformed value is rejected with a reason that names the parameter and the accepted range."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


def _number(x: float) -> str:
    """A bound as people write it: 2147483647 rather than 2.14748e+09, 0.001 rather than 0.0010."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e16 else f"{x:g}"


@dataclass(frozen=True)
class ParameterSpec:
    """One node parameter. ``kind`` is one of bool, int, float, str, or list (an array of strings);
    ``lo``/``hi`` bound numbers,
    ``choices`` bound strings (each entry of a list); ``runtime`` says whether it may change after
    start-up."""

    name: str
    kind: type
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    runtime: bool = True

    def accepted(self) -> str:
        """The accepted values in words, for error messages and the parameter descriptor."""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind is bool:
            return "true or false"
        noun = {int: "an integer", float: "a number", str: "a string", list: "a list of strings"}[self.kind]
        if self.lo is not None and self.hi is not None:
            return f"{noun} in [{_number(self.lo)}, {_number(self.hi)}]"
        if self.lo is not None:
            return f"{noun} >= {_number(self.lo)}"
        if self.hi is not None:
            return f"{noun} <= {_number(self.hi)}"
        return noun

    def check(self, value: Any) -> str | None:
        """None if ``value`` is acceptable, else the reason it is not."""
        if self.kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if self.kind is list:
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                return f"{self.name}: got {value!r}; accepted: {self.accepted()}"
            wrong = [v for v in value if self.choices is not None and v not in self.choices]
            return f"{self.name}: got {wrong[0]!r}; accepted entries: {self.accepted()}" if wrong else None
        if not isinstance(value, self.kind) or (self.kind is int and isinstance(value, bool)):
            return f"{self.name}: got {value!r} ({type(value).__name__}); accepted: {self.accepted()}"
        if self.kind is float and not math.isfinite(value):
            return f"{self.name}: got {value!r}; accepted: {self.accepted()} (finite)"
        if self.choices is not None and value not in self.choices:
            return f"{self.name}: got {value!r}; accepted: {self.accepted()}"
        if self.lo is not None and value < self.lo or self.hi is not None and value > self.hi:
            return f"{self.name}: got {value!r}; accepted: {self.accepted()}"
        return None


def check_parameters(specs: dict[str, ParameterSpec], changes: dict[str, Any],
                     started: bool) -> str | None:
    """Validate a set of changes as one: None if all are acceptable, else the first reason."""
    for name, value in changes.items():
        spec = specs.get(name)
        if spec is None:
            return f"{name}: unknown parameter; known: {', '.join(sorted(specs))}"
        if started and not spec.runtime:
            return f"{name}: fixed at start-up; restart the node to change it"
        reason = spec.check(value)
        if reason:
            return reason
    return None
