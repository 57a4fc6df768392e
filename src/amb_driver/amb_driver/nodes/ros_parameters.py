"""ROS parameters declared from ParameterSpec records, validated on every change.

A change is checked against its spec and then handed to the node's ``apply`` function, which may
reject it too by raising ValueError; either way the reason goes back to the caller (``ros2 param
set`` prints it) and the running configuration stays as it was. Changes requested together in one
call are validated and applied together."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from amb_driver.parameter_spec import ParameterSpec, check_parameters

_ROS_TYPES = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER,
              float: Parameter.Type.DOUBLE, str: Parameter.Type.STRING}


class StartupParameterError(ValueError):
    """A parameter given at start-up (command line or parameters file) is malformed."""


def declare_specs(node: Node, specs: list[ParameterSpec],
                  apply: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    """Declare ``specs`` on ``node``, check their start-up values, and route later changes through
    validation and ``apply``. Returns the start-up values by name."""
    by_name = {s.name: s for s in specs}
    values: dict[str, Any] = {}
    for spec in specs:
        descriptor = ParameterDescriptor(
            description=spec.description, additional_constraints=spec.accepted(),
            read_only=False, dynamic_typing=False)
        param = node.declare_parameter(spec.name, spec.default, descriptor)
        values[spec.name] = param.value
    reason = check_parameters(by_name, values, started=False)
    if reason:
        raise StartupParameterError(reason)

    def on_set(params: list[Parameter]) -> SetParametersResult:
        # A node may declare several groups; each callback judges only its own parameters
        # (rclpy itself refuses undeclared names).
        params = [p for p in params if p.name in by_name]
        if not params:
            return SetParametersResult(successful=True)
        changes = {p.name: p.value for p in params}
        # An integer sent for a float parameter is a float the caller wrote without a dot.
        for p in params:
            spec = by_name.get(p.name)
            if spec is not None and spec.kind is float and p.type_ == Parameter.Type.INTEGER:
                changes[p.name] = float(p.value)
        reason = check_parameters(by_name, changes, started=True)
        if reason is None:
            try:
                apply(changes)
            except ValueError as err:
                reason = str(err)
        if reason is not None:
            node.get_logger().warning(f"parameter change rejected: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        node.get_logger().info("parameters set: " + ", ".join(f"{k}={v!r}" for k, v in changes.items()))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return values
