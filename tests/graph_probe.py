"""A test-side rclpy node that listens to and talks to the graph under test."""

from __future__ import annotations

import time
from collections.abc import Callable

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from amb_driver.framework.ros_parameters import RemoteParameters


class GraphProbe:
    """One node in its own rclpy context, with helpers to wait for conditions and set parameters."""

    def __init__(self, name: str = "test_probe") -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._parameter_clients: dict = {}

    def spin_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def parameter_client(self, node_name: str, timeout_s: float = 20.0):
        """The AsyncParameterClient of a remote node, once its services can answer
        (``RemoteParameters.ready``); kept for the probe's life, so later calls go over links
        already matched."""
        remote = self._parameter_clients.get(node_name)
        if remote is None:
            remote = self._parameter_clients[node_name] = RemoteParameters(self.node, node_name)
        assert self.spin_until(remote.ready, timeout_s), f"parameter services of {node_name} not ready"
        return remote.client

    def set_parameters(self, node_name: str, values: dict, timeout_s: float = 20.0,
                       atomically: bool = False):
        """Set parameters of a remote node through its rcl parameter service, as `ros2 param set`
        does (or all as one change with ``atomically``); returns the list of SetParametersResult."""
        client = self.parameter_client(node_name, timeout_s)
        params = [Parameter(k, value=v) for k, v in values.items()]
        if atomically:
            future = client.set_parameters_atomically(params)
        else:
            future = client.set_parameters(params)
        assert self.spin_until(future.done, timeout_s), "set_parameters timed out"
        result = future.result()
        return [result.result] if atomically else result.results

    def get_parameters(self, node_name: str, names: list[str], timeout_s: float = 20.0) -> dict:
        """The current values of parameters of a remote node, by name (as `ros2 param get` reads them)."""
        from rclpy.parameter import parameter_value_to_python

        future = self.parameter_client(node_name, timeout_s).get_parameters(names)
        assert self.spin_until(future.done, timeout_s), "get_parameters timed out"
        return {n: parameter_value_to_python(v) for n, v in zip(names, future.result().values)}

    def close(self) -> None:
        self.executor.shutdown()  # a pytest worker makes many probes: none may outlive its test
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
