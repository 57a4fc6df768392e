"""Parameter descriptors tools can read (``amb_driver.framework.ros_parameters``): the spec's range as
``floating_point_range``/``integer_range`` and ``read_only`` for a parameter fixed at start-up, while
every refusal still carries the spec's reason, reaches the ``rejected`` hook once and leaves the
descriptor at the spec's type. One in-process node, no other process: what ``ros2 param describe``
and ``ros2 param set`` reach through the parameter services is this node's own answer."""

from __future__ import annotations

import math

import pytest
import rclpy
from rclpy.parameter import Parameter

from amb_driver.framework.parameter_spec import ParameterSpec
from amb_driver.framework.ros_parameters import StartupParameterError, declare_specs, descriptor_of

pytestmark = pytest.mark.ros

SPECS = [ParameterSpec("timeout_s", float, 0.5, "t", lo=1e-3, hi=60.0),
         ParameterSpec("count", int, 3, "c", lo=1),
         ParameterSpec("seed", int, 0, "s", lo=0, hi=2**31 - 1, runtime=False),
         ParameterSpec("mode", str, "off", "m", choices=("off", "peak"))]


@pytest.fixture
def node():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("test_ros_parameters", context=context,
                             parameter_overrides=[Parameter("count", value=5)])
    yield node
    node.destroy_node()
    rclpy.shutdown(context=context)


def test_descriptors_carry_the_specs_range_and_read_only_flag():
    """Exact: the bounds are the spec's; an open side is the type's limit."""
    t, c, s, m = (descriptor_of(x) for x in SPECS)
    (r,) = t.floating_point_range
    assert (r.from_value, r.to_value, r.step) == (1e-3, 60.0, 0.0) and not t.read_only and not t.integer_range
    (r,) = c.integer_range
    assert (r.from_value, r.to_value) == (1, 2**63 - 1)
    assert s.read_only and (s.integer_range[0].from_value, s.integer_range[0].to_value) == (0, 2**31 - 1)
    assert not m.floating_point_range and not m.integer_range and m.additional_constraints == "one of 'off', 'peak'"
    open_float = descriptor_of(ParameterSpec("x", float, 0.0, "x", hi=1.0)).floating_point_range[0]
    assert open_float.from_value == -math.inf and open_float.to_value == 1.0


def test_refusals_keep_the_specs_reason_with_rclpys_range_and_read_only_checks(node):
    applied, refused = [], []
    values = declare_specs(node, SPECS, applied.append, lambda changes, reason: refused.append((changes, reason)))
    assert values["count"] == 5  # a start-up value within the range
    described = node.describe_parameter("timeout_s")
    assert described.floating_point_range[0].to_value == 60.0
    assert node.describe_parameter("seed").read_only

    # out of range: the spec's reason, not rclpy's "out of range Min: ..."; the type stays double
    (res,) = node.set_parameters([Parameter("timeout_s", value=100.0)])
    assert not res.successful and res.reason == "timeout_s: got 100.0; accepted: a number in [0.001, 60]"
    assert node.get_parameter("timeout_s").value == 0.5
    assert node.describe_parameter("timeout_s").type == Parameter.Type.DOUBLE.value
    (res,) = node.set_parameters([Parameter("count", value=0)])
    assert not res.successful and res.reason == "count: got 0; accepted: an integer >= 1"
    # a wrong type: still the spec's reason (dynamic typing lets it reach the check)
    (res,) = node.set_parameters([Parameter("timeout_s", value="long")])
    assert not res.successful and res.reason.startswith("timeout_s: got 'long' (str)")
    assert node.describe_parameter("timeout_s").type == Parameter.Type.DOUBLE.value
    # read-only: refused by rclpy before any callback, and still reported to the node once
    (res,) = node.set_parameters([Parameter("seed", value=4)])
    assert not res.successful and res.reason == "Trying to set a read-only parameter: seed."
    assert node.get_parameter("seed").value == 0
    # atomically with a valid change: nothing applied, the read-only one refused first
    res = node.set_parameters_atomically([Parameter("mode", value="peak"), Parameter("seed", value=4)])
    assert not res.successful and "read-only" in res.reason and node.get_parameter("mode").value == "off"
    assert node.describe_parameter("mode").type == Parameter.Type.STRING.value
    # in range: taken (an integer for a float is that float)
    (res,) = node.set_parameters([Parameter("timeout_s", value=2)])
    assert res.successful and node.get_parameter("timeout_s").value == 2.0
    assert applied == [{"timeout_s": 2.0}]
    assert [c for c, _ in refused] == [{"timeout_s": 100.0}, {"count": 0}, {"timeout_s": "long"}, {"seed": 4},
                                       {"seed": 4}]
    assert refused[3][1] == "seed: fixed at start-up; restart the node to change it"


def test_a_start_up_value_out_of_range_is_named_by_the_spec():
    """rclpy would refuse it at declaration with its own exception; the spec's reason comes first."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("test_ros_parameters_startup", context=context,
                                 parameter_overrides=[Parameter("timeout_s", value=100.0)])
        with pytest.raises(StartupParameterError, match=r"^timeout_s: got 100.0; accepted: a number in \[0.001, 60\]$"):
            declare_specs(node, SPECS, lambda changes: None)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
