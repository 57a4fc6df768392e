"""One definition of the graph (``amb_bringup.graph``): its lockstep links, and the two products it
yields, the runner's node processes and the launch files' nodes, which must start the same
executables under the same node names with the same parameters. No DDS: nothing is started."""

from __future__ import annotations

import importlib.util

import pytest
import yaml

from amb_bringup.graph import (ORBIT_TRACKING_ARGUMENTS, SIDE_CHANNEL_TIMEOUTS_S, LaunchArgumentError, amb_graph,
                               levitate_arguments, levitate_graph, orbit_tracking_graph, read_launch_arguments,
                               target_arguments, target_graph)

ORBIT_ARGS = {"controller_file": "/designs/lqgi.npz", "design_file": "/designs/addon.npz", "mode": "off",
              "spin_hz": "100", "orbit_hz": "200.0", "seed": "3"}

needs_launch = pytest.mark.skipif(
    importlib.util.find_spec("launch_ros") is None,
    reason="launch_ros is not importable: neither a stock ROS 2 Jazzy install nor the upstream command line "
           "wheels (../shared/clients/install.sh) are present")


def test_the_graph_links_its_side_channels_in_lockstep_and_widens_the_watchdogs():
    """Exact: the links and counts are the graph's definition, not measurements."""
    bare = amb_graph("c.npz")
    assert [n.name for n in bare.nodes] == ["amb_driver", "amb_stabilizer"]
    assert bare.driver.parameters["wait_for_subscribers"] == 1 and "command_timeout_s" not in bare.driver.parameters
    assert not any(bare.stabilizer.parameters[k] for k in ("correction_lockstep", "reference_lockstep",
                                                          "excitation_lockstep"))

    full = amb_graph("c.npz", addon={"mode": "peak"}, orbit={"frequency_hz": 200.0}, monitor={},
                     excitation={"signal": "prbs"}, record="bag", listeners=1, n_samples=7)
    assert [n.name for n in full.nodes] == ["amb_bag_recorder", "amb_driver", "amb_stabilizer", "amb_addon",
                                            "amb_reference", "amb_fault_monitor", "amb_ident_recorder"]
    assert full.stop_last == 2 and bare.stop_last == 1
    # every node but the driver reads /amb/sensors, and the listener outside the graph
    assert full.driver.parameters["wait_for_subscribers"] == 6 + 1
    assert full.driver.parameters["command_timeout_s"] == SIDE_CHANNEL_TIMEOUTS_S["driver"]
    assert full.driver.parameters["max_samples"] == 7
    s = full.stabilizer.parameters
    assert s["correction_lockstep"] and s["reference_lockstep"] and s["excitation_lockstep"]
    assert s["input_timeout_s"] == s["excitation_timeout_s"] == SIDE_CHANNEL_TIMEOUTS_S["stabilizer"]
    addon, _, monitor, recorder = full.side
    assert addon.parameters["reference_lockstep"] and addon.parameters["input_timeout_s"] == 2.5
    assert monitor.parameters["sensor_timeout_s"] == monitor.parameters["command_timeout_s"] == 10.0
    assert monitor.parameters["controller_file"] == "c.npz"
    assert recorder.parameters["autostart"] and not recorder.parameters["exit_when_done"]
    # the caller's own parameters win
    assert amb_graph("c.npz", driver_parameters={"wait_for_subscribers": 9}).driver.parameters[
        "wait_for_subscribers"] == 9


def test_the_target_graph_runs_the_driver_on_the_target_in_real_time_and_every_node_on_wall_time():
    """A real-time driver publishes no /clock: a node on simulated time would wait for ever."""
    g = target_graph(read_launch_arguments(target_arguments(), {"controller_file": "c.npz", "target_port": "5000"}))
    d = g.driver.parameters
    assert (d["backend"], d["mode"], d["target.address"], d["target.port"], d["target.local_port"]) == (
        "target", "realtime", "127.0.0.1", 5000, 47411)
    assert g.stabilizer.parameters["use_sim_time"] is False
    assert amb_graph("c.npz").stabilizer.parameters["use_sim_time"] is True  # lockstep: the driver's clock


def test_launch_arguments_are_read_as_their_kinds_and_a_malformed_one_is_named():
    values = read_launch_arguments(ORBIT_TRACKING_ARGUMENTS, ORBIT_ARGS)
    assert values["spin_hz"] == 100.0 and isinstance(values["spin_hz"], float) and values["seed"] == 3
    assert values["amplitude_m"] == 7.5e-6  # a default
    with pytest.raises(LaunchArgumentError, match=r"^spin_hz: got 'fast'; accepted: a number$"):
        read_launch_arguments(ORBIT_TRACKING_ARGUMENTS, {**ORBIT_ARGS, "spin_hz": "fast"})


def _launched(description, arguments: dict[str, str]) -> list:
    """The launch_ros Nodes ``description`` starts with ``arguments``, their substitutions performed
    as ``Node.execute`` performs them first (without starting anything)."""
    from launch import LaunchContext
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    context = LaunchContext()
    for entity in description.entities:
        if isinstance(entity, DeclareLaunchArgument):
            default = arguments.get(entity.name)
            if default is None and entity.default_value is not None:
                from launch.utilities import perform_substitutions
                default = perform_substitutions(context, entity.default_value)
            context.launch_configurations[entity.name] = default
    (opaque,) = [e for e in description.entities if isinstance(e, OpaqueFunction)]
    nodes = opaque.execute(context)
    for node in nodes:
        node._perform_substitutions(context)  # what Node.execute does before it starts the process
    return nodes


def _command_line(node) -> list[str]:
    """The launched node's command line, as Node.execute expands it (its name and namespace
    remappings are locals of the launch context there)."""
    from launch import LaunchContext
    from launch.utilities import perform_substitutions

    context = LaunchContext()
    context.extend_locals({"ros_specific_arguments": {"name": f"__node:={node.node_name.rsplit('/', 1)[1]}",
                                                      "ns": "__ns:=/"}})
    return [perform_substitutions(context, part) for part in node.cmd]


def _parameters_given(cmd: list[str]) -> dict:
    """The parameters a launched node gets: the parameter files on its command line, in order."""
    values: dict = {}
    args = list(cmd)
    for flag, path in zip(args, args[1:]):
        if flag == "--params-file":
            with open(path) as f:
                for section in yaml.safe_load(f).values():
                    values.update(section["ros__parameters"])
    return values


@needs_launch
@pytest.mark.parametrize("which", ["levitate", "orbit_tracking", "target"])
def test_the_launch_files_start_the_graphs_processes(which, tmp_path):
    """The two products of one graph agree exactly: executable, package, node name and every parameter,
    value and type, as the parameter file launch_ros writes for the node holds it (the runner passes
    the same values as ``-p name:=value``, ``node_processes.ros_parameter_value``)."""
    from amb_bringup.graph import (levitate_launch_description, orbit_tracking_launch_description,
                                   target_launch_description)

    if which == "target":
        arguments = {"controller_file": "/designs/lqgi.npz", "target_port": "5000", "params_file": ""}
        graph = target_graph(read_launch_arguments(target_arguments(), arguments))
        description = target_launch_description()
    elif which == "levitate":
        arguments = {"controller_file": "/designs/lqgi.npz", "spin_hz": "50", "params_file": ""}
        graph = levitate_graph(read_launch_arguments(levitate_arguments(), arguments))
        description = levitate_launch_description()
    else:
        arguments = {**ORBIT_ARGS, "params_file": ""}
        graph = orbit_tracking_graph(read_launch_arguments(ORBIT_TRACKING_ARGUMENTS, arguments))
        description = orbit_tracking_launch_description()
    launched = _launched(description, arguments)
    processes = graph.processes().all
    assert len(launched) == len(processes) == len(graph.nodes)
    for node, process, defined in zip(launched, processes, graph.nodes):
        assert (node.node_package, node.node_executable) == (process.package, process.executable)
        assert node.node_name.rsplit("/", 1)[1] == defined.name  # under any namespace an includer gives
        given = _parameters_given(_command_line(node))
        assert given == process.parameters and all(type(given[k]) is type(v) for k, v in process.parameters.items())
    if which == "orbit_tracking":
        addon = next(n for n in graph.nodes if n.name == "amb_addon")
        assert addon.parameters["mode"] == "off"  # a string, not YAML's false


@needs_launch
def test_a_params_file_is_applied_after_the_graphs_parameters(tmp_path):
    """Its values win (exact: a file on the command line after the graph's)."""
    from amb_bringup.graph import levitate_launch_description

    params = tmp_path / "p.yaml"
    params.write_text("amb_driver:\n  ros__parameters:\n    command_timeout_s: 4.0\n")
    launched = _launched(levitate_launch_description(), {"controller_file": "c.npz", "params_file": str(params)})
    cmd = _command_line(launched[0])
    files = [path for flag, path in zip(cmd, cmd[1:]) if flag == "--params-file"]
    assert files[-1] == str(params) and len(files) == 2


@needs_launch
def test_the_loop_launch_file_starts_the_hosts_process_with_each_nodes_parameters(tmp_path):
    """``realtime_loop.launch.py`` starts one process with no node-name remap (it would rename the
    three nodes it hosts) and a parameter file with a section per node holding exactly the
    parameters the runner passes as ``-p node:name:=value``, with their types ('off' a string);
    a params file given comes after it; a malformed argument is refused naming it."""
    from amb_bringup.graph import realtime_loop_arguments, realtime_loop_host, realtime_loop_launch_description

    params = tmp_path / "p.yaml"
    params.write_text("amb_loop:\n  ros__parameters:\n    target.timeout_s: 2.0\n")
    arguments = {"controller_file": "/designs/lqgi.npz", "design_file": "/designs/addon.npz", "mode": "off",
                 "target_port": "5000", "rt_poll": "true", "params_file": str(params)}
    host = realtime_loop_host(read_launch_arguments(realtime_loop_arguments(), arguments))
    (node,) = _launched(realtime_loop_launch_description(), arguments)
    cmd = _command_line(node)
    assert not any(part.startswith("__node:=") for part in cmd), cmd
    files = [path for flag, path in zip(cmd, cmd[1:]) if flag == "--params-file"]
    assert files[-1] == str(params) and len(files) == 2
    with open(files[0]) as f:
        sections = yaml.safe_load(f)
    given = {f"{name}:{k}": v for name, section in sections.items() for k, v in section["ros__parameters"].items()}
    assert given == host.parameters and all(type(given[k]) is type(v) for k, v in host.parameters.items())
    assert given["amb_addon:mode"] == "off" and given["amb_loop:rt_poll"] is True
    with pytest.raises(LaunchArgumentError, match="rt_poll"):
        read_launch_arguments(realtime_loop_arguments(), {**arguments, "rt_poll": "yes"})
