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
so ``ros2 param set /amb_addon mode off`` sends a boolean)."""

from __future__ import annotations

import time
import weakref
from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from amb_driver.framework.parameter_spec import ParameterSpec, check_parameters

_ROS_TYPES = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER,
              float: Parameter.Type.DOUBLE, str: Parameter.Type.STRING, list: Parameter.Type.STRING_ARRAY}

# Per node, its specs over every declare_specs group: one pre-set callback per node reads them
# (rclpy concatenates what several pre-set callbacks return).
_SPECS: "weakref.WeakKeyDictionary[Node, dict[str, ParameterSpec]]" = weakref.WeakKeyDictionary()


class StartupParameterError(ValueError):
    """A parameter given at start-up (command line or parameters file) is malformed."""


def _meant(spec: ParameterSpec | None, value: Any) -> Any:
    """The value a command line meant (module docstring), else ``value`` unchanged."""
    if spec is None or isinstance(value, bool) and spec.kind is not str:
        return value
    if spec.kind is float and isinstance(value, int):
        return float(value)
    if spec.kind is str and value is False and spec.choices and "off" in spec.choices:
        return "off"
    return value


def _as_meant(specs: dict[str, ParameterSpec], param: Parameter) -> Parameter:
    value = _meant(specs.get(param.name), param.value)
    return param if value is param.value else Parameter(param.name, value=value)


def _node_specs(node: Node) -> dict[str, ParameterSpec]:
    specs = _SPECS.get(node)
    if specs is None:
        specs = _SPECS[node] = {}
        node.add_pre_set_parameters_callback(lambda params: [_as_meant(specs, p) for p in params])
    return specs


def declare_specs(node: Node, specs: list[ParameterSpec],
                  apply: Callable[[dict[str, Any]], None],
                  rejected: Callable[[dict[str, Any], str], None] | None = None) -> dict[str, Any]:
    """Declare ``specs`` on ``node``, check their start-up values, and route later changes through
    validation and ``apply``; ``rejected(changes, reason)`` is called for every refused change.
    Returns the start-up values by name."""
    by_name = {s.name: s for s in specs}
    _node_specs(node).update(by_name)
    values: dict[str, Any] = {}
    for spec in specs:
        descriptor = ParameterDescriptor(
            description=spec.description, additional_constraints=spec.accepted(),
            read_only=False, dynamic_typing=True)
        value = node.declare_parameter(spec.name, spec.default, descriptor).value
        values[spec.name] = _meant(spec, value)  # `-p name:=1` for a float means 1.0
        if values[spec.name] is not value:
            node.set_parameters([Parameter(spec.name, value=values[spec.name])])
    reason = check_parameters(by_name, values, started=False)
    if reason:
        raise StartupParameterError(reason)
    for spec in specs:
        _pin_type(node, spec)

    def on_set(params: list[Parameter]) -> SetParametersResult:
        # A node may declare several groups; each callback judges only its own parameters
        # (rclpy itself refuses undeclared names).
        params = [p for p in params if p.name in by_name]
        if not params:
            return SetParametersResult(successful=True)
        changes = {p.name: p.value for p in params}
        reason = check_parameters(by_name, changes, started=True)
        if reason is None:
            try:
                apply(changes)
            except ValueError as err:
                reason = str(err)
        for p in params:
            _pin_type(node, by_name[p.name])
        if reason is not None:
            node.get_logger().warning(f"parameter change rejected: {reason}")
            if rejected is not None:
                try:
                    rejected(changes, reason)
                except Exception as err:  # noqa: BLE001 - reporting a refusal must not fail it
                    node.get_logger().error(f"reporting the rejected change failed: {err!r}")
            return SetParametersResult(successful=False, reason=reason)
        node.get_logger().info("parameters set: " + ", ".join(f"{k}={v!r}" for k, v in changes.items()))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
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
