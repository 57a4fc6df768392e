"""ROS parameters declared from ParameterSpec records, validated on every change.

A change is checked against its spec and then handed to the node's ``apply`` function, which may
reject it too by raising ValueError; either way the reason goes back to the caller (``ros2 param
set`` prints it), ``rejected`` (if given) hears of it, and the running configuration stays as it was.
Changes requested together in one call are validated and applied together.

Types are judged by the spec, not by rclpy: the parameters are declared with dynamic typing, so a
value of the wrong type reaches the check and is refused with a reason naming the parameter and
what it accepts (rclpy's own refusal names neither). The descriptor keeps the spec's type after a
refused change. Two values the command line cannot help sending are read as what they mean: an
integer for a float parameter (``ros2 param set /amb_driver spin_setpoint_hz 200``), and ``false``
for a string parameter whose choices include ``off`` (YAML 1.1 reads an unquoted ``off`` as false,
so ``ros2 param set /amb_addon mode off`` sends a boolean).

The descriptors say what tools can read (``ros2 param describe``): the spec's description and
accepted values, its range as ``floating_point_range`` or ``integer_range``, and ``read_only`` for a
parameter fixed at start-up. rclpy checks a descriptor's range and read-only flag itself, before any
on-set callback and with its own words. A range refusal would then name neither what the spec
accepts nor reach ``rejected``, so the pre-set callback, which runs first, hands every value its spec
refuses on as a parameter without value (``RefusedValue``, which rclpy's range check does not judge)
and the on-set callback refuses it with the spec's reason. A read-only parameter is refused by rclpy
before anything else ("Trying to set a read-only parameter: NAME."); the pre-set callback reports
that refusal to the node (log, ``rejected``) and puts the read-only parameter first in the request,
so that rclpy refuses before it touches any other parameter's descriptor."""

from __future__ import annotations

import math
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from amb_driver.framework.parameter_spec import ParameterSpec, check_parameters

_ROS_TYPES = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER,
              float: Parameter.Type.DOUBLE, str: Parameter.Type.STRING, list: Parameter.Type.STRING_ARRAY}

# Per node, its parameters over every declare_specs group, by name: one pre-set callback per node
# reads them (rclpy concatenates what several pre-set callbacks return).
_GROUPS: "weakref.WeakKeyDictionary[Node, dict[str, _SpecGroup]]" = weakref.WeakKeyDictionary()

_INT64 = (-2**63, 2**63 - 1)


class StartupParameterError(ValueError):
    """A parameter given at start-up (command line or parameters file) is malformed."""


class RefusedValue(Parameter):
    """A value its spec refuses, on its way from the pre-set to the on-set callback: a parameter
    without value (rclpy judges no range on it), the value as ``offered``. The on-set callback
    always refuses it, so rclpy never stores it (which would undeclare the parameter)."""

    def __init__(self, name: str, offered: Any) -> None:
        super().__init__(name)
        self.offered = offered


@dataclass(frozen=True)
class _SpecGroup:
    """One ``declare_specs`` call: its specs and how it reports a refusal."""

    specs: dict[str, ParameterSpec]
    refused: Callable[[dict[str, Any], str], None]


def descriptor_of(spec: ParameterSpec) -> ParameterDescriptor:
    """What ``ros2 param describe`` shows for ``spec``: description, accepted values, range (an
    open side at the type's limit) and, for a parameter fixed at start-up, read-only."""
    descriptor = ParameterDescriptor(description=spec.description, additional_constraints=spec.accepted(),
                                     read_only=not spec.runtime, dynamic_typing=True)
    if spec.lo is None and spec.hi is None:
        return descriptor
    if spec.kind is float:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=-math.inf if spec.lo is None else float(spec.lo),
            to_value=math.inf if spec.hi is None else float(spec.hi), step=0.0)]
    elif spec.kind is int:
        descriptor.integer_range = [IntegerRange(
            from_value=_INT64[0] if spec.lo is None else max(_INT64[0], math.ceil(spec.lo)),
            to_value=_INT64[1] if spec.hi is None else min(_INT64[1], math.floor(spec.hi)), step=0)]
    return descriptor


def _meant(spec: ParameterSpec | None, value: Any) -> Any:
    """The value a command line meant (module docstring), else ``value`` unchanged."""
    if spec is None or isinstance(value, bool) and spec.kind is not str:
        return value
    if spec.kind is float and isinstance(value, int):
        return float(value)
    if spec.kind is str and value is False and spec.choices and "off" in spec.choices:
        return "off"
    return value


def _before_rclpy(groups: dict[str, _SpecGroup], params: list[Parameter]) -> list[Parameter]:
    """The pre-set callback (module docstring): values as meant, values their specs refuse as
    ``RefusedValue``, a read-only parameter first and its refusal reported."""
    out: list[Parameter] = []
    for param in params:
        group = groups.get(param.name)
        if group is None:
            out.append(param)
            continue
        spec = group.specs[param.name]
        value = _meant(spec, param.value)
        if not spec.runtime:
            group.refused({param.name: value}, check_parameters(group.specs, {param.name: value}, started=True))
            return [param] + [p for p in params if p is not param]
        if spec.check(value) is not None:
            out.append(RefusedValue(param.name, value))
        else:
            out.append(param if value is param.value else Parameter(param.name, value=value))
    return out


def _node_groups(node: Node) -> dict[str, _SpecGroup]:
    groups = _GROUPS.get(node)
    if groups is None:
        groups = _GROUPS[node] = {}
        node.add_pre_set_parameters_callback(lambda params: _before_rclpy(groups, params))
    return groups


def declare_specs(node: Node, specs: list[ParameterSpec],
                  apply: Callable[[dict[str, Any]], None],
                  rejected: Callable[[dict[str, Any], str], None] | None = None) -> dict[str, Any]:
    """Declare ``specs`` on ``node``, check their start-up values, and route later changes through
    validation and ``apply``; ``rejected(changes, reason)`` is called for every refused change.
    Returns the start-up values by name.

    Each is declared first without range or read-only flag, so that a malformed start-up value is
    judged by its spec (``StartupParameterError`` with the spec's reason) and an integer given for a
    float can be stored as the float it means; then it gets its full descriptor (``descriptor_of``)."""
    by_name = {s.name: s for s in specs}
    values: dict[str, Any] = {}
    for spec in specs:
        value = node.declare_parameter(spec.name, spec.default,
                                       ParameterDescriptor(description=spec.description, dynamic_typing=True)).value
        values[spec.name] = _meant(spec, value)  # `-p name:=1` for a float means 1.0
        if values[spec.name] is not value:
            node.set_parameters([Parameter(spec.name, value=values[spec.name])])
    reason = check_parameters(by_name, values, started=False)
    if reason:
        raise StartupParameterError(reason)
    for spec in specs:
        node.set_descriptor(spec.name, descriptor_of(spec))
        _pin_type(node, spec)

    def report(changes: dict[str, Any], reason: str) -> None:
        node.get_logger().warning(f"parameter change rejected: {reason}")
        if rejected is not None:
            try:
                rejected(changes, reason)
            except Exception as err:  # noqa: BLE001 - reporting a refusal must not fail it
                node.get_logger().error(f"reporting the rejected change failed: {err!r}")

    def on_set(params: list[Parameter]) -> SetParametersResult:
        # A node may declare several groups; each callback judges only its own parameters
        # (rclpy itself refuses undeclared names).
        params = [p for p in params if p.name in by_name]
        if not params:
            return SetParametersResult(successful=True)
        changes = {p.name: p.offered if isinstance(p, RefusedValue) else p.value for p in params}
        # a RefusedValue's offered value fails this check: it was refused by the same spec
        reason = check_parameters(by_name, changes, started=True)
        if reason is None:
            try:
                apply(changes)
            except ValueError as err:
                reason = str(err)
        for p in params:
            _pin_type(node, by_name[p.name])
        if reason is not None:
            report(changes, reason)
            return SetParametersResult(successful=False, reason=reason)
        node.get_logger().info("parameters set: " + ", ".join(f"{k}={v!r}" for k, v in changes.items()))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    # Only now the pre-set callback may hand these parameters on as RefusedValue: on_set refuses it.
    group = _SpecGroup(by_name, report)
    _node_groups(node).update({name: group for name in by_name})
    return values


def _pin_type(node: Node, spec: ParameterSpec) -> None:
    """Keep the descriptor at the spec's type: with dynamic typing rclpy sets it to the type of
    whatever was last offered, accepted or not (``describe_parameter`` returns the stored descriptor)."""
    node.describe_parameter(spec.name).type = _ROS_TYPES[spec.kind].value


#: How long another node's parameter services must have been seen before the first call to them.
#: ``services_are_ready()`` says that requests reach the node; its responses need the other
#: direction matched as well, and until then Fast DDS drops them ("failed to send response
#: (timeout)" in that node's log), so a call made at once may never be answered.
RESPONSE_DISCOVERY_S = 0.5


class RemoteParameters:
    """Another node's parameter services (``client``, an AsyncParameterClient), to be called once
    ``ready()``: they have been seen for ``RESPONSE_DISCOVERY_S`` of wall time. ``ready()`` is
    polled (from a spin loop); the wait counts from the first poll that saw the services. The one
    client every node and runner uses to change another node's parameters."""

    def __init__(self, node: Node, name: str) -> None:
        from rclpy.parameter_client import AsyncParameterClient

        self.client = AsyncParameterClient(node, name)
        self._seen_at: float | None = None

    def ready(self) -> bool:
        if not self.client.services_are_ready():
            self._seen_at = None  # gone (a restart): a new server must match our reply reader again
            return False
        now = time.monotonic()
        if self._seen_at is None:
            self._seen_at = now
        return now - self._seen_at >= RESPONSE_DISCOVERY_S

    def set(self, values: dict[str, Any]):
        """Set ``values`` in one atomic call (all or none); returns the call's future."""
        return self.client.set_parameters_atomically([Parameter(k, value=v) for k, v in values.items()])

    @staticmethod
    def outcome(future) -> tuple[bool, str]:
        """(successful, reason) of a finished ``set``; a call that got no answer is unsuccessful."""
        res = future.result()
        return (bool(res and res.result.successful), res.result.reason if res else "no answer")
