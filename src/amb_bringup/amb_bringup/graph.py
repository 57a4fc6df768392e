"""The AMB node graph, defined once: which nodes run, with which parameters and lockstep links.

``amb_graph`` says which nodes a run has (driver, stabilizer, and any of add-on, orbit reference,
fault monitor, identification recorder, bag recorder) and derives what follows from that choice:

- the stabilizer waits in lockstep for each side channel present (``correction_lockstep`` with an
  add-on, ``reference_lockstep`` with an orbit source, ``excitation_lockstep`` with an excitation),
  and the add-on for the orbit reference;
- the driver waits for every /amb/sensors reader of the graph (each node but itself, plus the
  ``listeners`` outside it: a runner, a test probe) before it publishes sample 0;
- with any side channel the wall-time watchdogs are widened (``SIDE_CHANNEL_TIMEOUTS_S``).

The same ``AmbGraph`` yields both products: ``processes()``, the ``NodeProcess`` list the in-process
runners start (``amb_bringup.cli.experiment.run_on_graph``, ``amb_bringup.cli.identify``), and
``launch_nodes()``, the ``launch_ros.actions.Node`` entities of the launch files, which resolve
their launch arguments and call ``levitate_graph`` or ``orbit_tracking_graph``
(``levitate_launch_description``, ``orbit_tracking_launch_description``). ``launch`` and
``launch_ros`` are imported only there: a stock Jazzy install has them, the pip wheels need the
upstream command line installed (``../shared/clients/install.sh``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, List

from amb_driver.framework.node_processes import NodeProcess
from amb_driver.framework.parameter_spec import ParameterSpec

# With side channels in lockstep (add-on, orbit reference, fault monitor, excitation) the wall-time
# watchdogs are widened, each below the one it protects: in simulated time a loaded machine may pause
# a process for seconds (an excitation source starting its experiment can be more than 1 s late,
# the stabilizer's default excitation_timeout_s), and a timeout would make the run differ from the
# offline loop. Seconds, by the node that waits.
SIDE_CHANNEL_TIMEOUTS_S = {"driver": 10.0, "stabilizer": 5.0, "addon": 2.5}


@dataclass(frozen=True)
class GraphNode:
    """One node of the graph: the executable that runs it, its node name (the name the executable
    gives itself, under which its parameters and diagnostics are found) and its start-up parameters.
    ``hosts``: a process of several nodes (the real-time loop's host), whose parameters are named
    ``node:parameter``; launch then names no node (a ``__node`` remap would rename them all)."""

    package: str
    executable: str
    name: str
    parameters: Mapping[str, Any] = field(default_factory=dict)
    hosts: tuple[str, ...] = ()

    def process(self) -> NodeProcess:
        """The node as a process of the in-process runner (``NodeGraph``)."""
        return NodeProcess(self.package, self.executable, dict(self.parameters))

    def launch_node(self, params_file: str = "", output: str = "screen"):
        """The node as a ``launch_ros.actions.Node``; ``params_file`` (a ROS parameters file) is
        applied after the graph's parameters, so its values win, as the runners' per-node
        overrides do."""
        from launch_ros.actions import Node
        from launch_ros.parameter_descriptions import ParameterValue

        # launch_ros reads a plain string as YAML ("off" would arrive as false, a JSON description
        # as a mapping); ParameterValue keeps strings and string lists as they are.
        def value(v: Any) -> Any:
            if isinstance(v, str):
                return ParameterValue(v, value_type=str)
            if isinstance(v, (list, tuple)):
                return ParameterValue([str(x) for x in v], value_type=List[str])
            return v

        if self.hosts:
            parameters: list[Any] = [self.hosted_parameters_file()]
            if params_file:
                parameters.append(params_file)
            return Node(package=self.package, executable=self.executable, parameters=parameters, output=output)
        parameters = [{k: value(v) for k, v in self.parameters.items()}]
        if params_file:
            parameters.append(params_file)
        return Node(package=self.package, executable=self.executable, name=self.name,
                    parameters=parameters, output=output)

    def hosted_parameters_file(self) -> str:
        """A ROS parameters file with a section per hosted node (``node: ros__parameters: ...``),
        written where launch_ros writes its own, for a launch of a hosting process."""
        import tempfile

        import yaml

        sections: dict[str, dict] = {name: {"ros__parameters": {}} for name in self.hosts}
        for key, v in self.parameters.items():
            node, _, name = key.partition(":")
            if node not in sections or not name:
                raise ValueError(f"{self.executable}: parameter {key!r} names none of the nodes it hosts "
                                 f"({', '.join(self.hosts)}): give it as node:parameter")
            sections[node]["ros__parameters"][name] = list(v) if isinstance(v, tuple) else v
        with tempfile.NamedTemporaryFile("w", prefix=f"{self.name}_", suffix=".yaml", delete=False) as f:
            yaml.safe_dump(sections, f)  # quotes a string YAML would read as another type ('off')
        return f.name


@dataclass(frozen=True)
class AmbGraph:
    """The nodes of one run: ``driver`` and ``stabilizer``, the ``side`` nodes beside the loop, and
    an optional bag ``recorder``."""

    driver: GraphNode
    stabilizer: GraphNode
    side: tuple[GraphNode, ...] = ()
    recorder: GraphNode | None = None

    @property
    def nodes(self) -> tuple[GraphNode, ...]:
        """In start order: the recorder first (it must hear everything), the driver, the
        stabilizer, the side nodes."""
        return ((self.recorder,) if self.recorder else ()) + (self.driver, self.stabilizer) + self.side

    @property
    def stop_last(self) -> int:
        """How many nodes from the front ``NodeGraph`` stops one by one after the rest: the driver,
        and before it (so after it) the recorder."""
        return 2 if self.recorder else 1

    def processes(self) -> "GraphProcesses":
        """One ``NodeProcess`` per node, by role."""
        return GraphProcesses(self.driver.process(), self.stabilizer.process(), [n.process() for n in self.side],
                              self.recorder.process() if self.recorder else None)

    def launch_nodes(self, params_file: str = "", output: str = "screen") -> list:
        """One ``launch_ros.actions.Node`` per node, in ``nodes`` order (``GraphNode.launch_node``)."""
        return [n.launch_node(params_file, output) for n in self.nodes]


@dataclass(frozen=True)
class GraphProcesses:
    """An ``AmbGraph``'s nodes as processes of the in-process runner, by role; ``all`` in the graph's
    ``nodes`` order, for ``NodeGraph(all, stop_last=graph.stop_last)``."""

    driver: NodeProcess
    stabilizer: NodeProcess
    side: list[NodeProcess]
    recorder: NodeProcess | None = None

    @property
    def all(self) -> list[NodeProcess]:
        return ([self.recorder] if self.recorder else []) + [self.driver, self.stabilizer] + self.side


def amb_graph(controller_file: Path | str, *, n_samples: int = 0, spin_hz: float = 0.0, seed: int = 0,
              addon: Mapping[str, Any] | None = None, orbit: Mapping[str, Any] | None = None,
              monitor: Mapping[str, Any] | None = None, excitation: Mapping[str, Any] | None = None,
              record: Path | str | None = None, description: Mapping[str, Any] | None = None,
              record_topics: tuple[str, ...] | None = None, listeners: int = 0, wait_for_start: bool = False,
              driver_parameters: Mapping[str, Any] | None = None,
              stabilizer_parameters: Mapping[str, Any] | None = None) -> AmbGraph:
    """The graph of a lockstep run of the built-in simulator under the LQGi in ``controller_file``.

    ``n_samples`` the driver's ``max_samples`` (0: until shut down); ``addon`` (parameters of
    ``amb_addon``), ``orbit`` (of ``amb_reference``), ``monitor`` (of ``amb_fault_monitor``) and
    ``excitation`` (of ``amb_ident_recorder``) add those nodes, linked in lockstep as the module
    says; ``record`` adds the bag recorder writing that bag directory, with ``description`` as its
    ``amb.run`` entry and ``record_topics`` (default the recorder's). ``listeners``: /amb/sensors
    readers outside the graph the driver waits for as well; ``wait_for_start``: the driver holds
    sample 0 until its ``~/start`` is called. ``driver_parameters`` and ``stabilizer_parameters``
    are applied last and win over the graph's own."""
    widened = any(x is not None for x in (addon, orbit, monitor, excitation))
    timeouts = SIDE_CHANNEL_TIMEOUTS_S if widened else {}
    # A lockstep driver publishes /clock, which the nodes follow; in real time there is none (the
    # rig's time is the wall's), and a node on simulated time would never see its clock move.
    sim = {"use_sim_time": (driver_parameters or {}).get("mode", "lockstep") == "lockstep"}
    side: list[GraphNode] = []
    if addon is not None:
        side.append(GraphNode("amb_control", "amb_addon_node", "amb_addon", {
            **addon, **sim, "reference_lockstep": orbit is not None, "input_timeout_s": timeouts["addon"]}))
    if orbit is not None:
        side.append(GraphNode("amb_control", "amb_reference_node", "amb_reference", {**orbit, **sim}))
    if monitor is not None:
        # Its wall-time stale checks judge dead nodes: above the loop's own waits, so a loop
        # that pauses for a slow process is not taken for one.
        stale = {"sensor_timeout_s": timeouts["driver"], "command_timeout_s": timeouts["driver"]}
        side.append(GraphNode("amb_control", "fault_monitor_node", "amb_fault_monitor", {
            "controller_file": str(controller_file), **sim, **stale, **monitor}))
    if excitation is not None:
        side.append(GraphNode("amb_ident", "ident_recorder_node", "amb_ident_recorder", {
            "exit_when_done": False, **excitation, "autostart": True, **sim}))
    recorder = None
    if record is not None:
        recorder = GraphNode("amb_driver", "amb_bag_recorder_node", "amb_bag_recorder", {
            "bag_path": str(record), "description": json.dumps(dict(description or {})), "use_sim_time": False,
            **({"topics": list(record_topics)} if record_topics else {})})
    readers = 1 + len(side) + (recorder is not None) + listeners  # the stabilizer, the side nodes, ...
    # Only the stabilizer may command the coils: any other publisher of /amb/currents is a FAULT,
    # and the driver does not start while one is on the graph.
    driver = GraphNode("amb_driver", "amb_driver_node", "amb_driver", {
        "seed": int(seed), "max_samples": int(n_samples), "wait_for_start": wait_for_start,
        "command_source": "/amb_stabilizer",
        "wait_for_subscribers": readers, "spin_setpoint_hz": float(spin_hz),
        **({"command_timeout_s": timeouts["driver"]} if timeouts else {}), **(driver_parameters or {})})
    # Only the graph's own node may publish each of the stabilizer's inputs (a replay's driver
    # publishes the recorded ones: then any is taken).
    replaying = (driver_parameters or {}).get("backend") == "replay"
    sources = {} if replaying else {
        "correction_source": "/amb_addon", "excitation_source": "/amb_ident_recorder",
        **({"reference_source": "/amb_reference"} if orbit is not None else {})}
    stabilizer = GraphNode("amb_control", "amb_stabilizer_node", "amb_stabilizer", {
        "controller_file": str(controller_file), **sim, **sources,
        "correction_lockstep": addon is not None, "reference_lockstep": orbit is not None,
        "excitation_lockstep": excitation is not None,
        **({"input_timeout_s": timeouts["stabilizer"]} if timeouts else {}),
        **({"excitation_timeout_s": timeouts["stabilizer"]} if excitation is not None else {}),
        **(stabilizer_parameters or {})})
    return AmbGraph(driver, stabilizer, tuple(side), recorder)


def loop_host(controller_file: Path | str, *, addon: Mapping[str, Any] | None = None, target_port: int = 47410,
              local_port: int = 47411, loop_parameters: Mapping[str, Any] | None = None) -> GraphNode:
    """The real-time loop's host (``amb_bringup.loop_host``) on a target: one process, whose
    nodes ``amb_loop``, ``amb_stabilizer`` and ``amb_addon`` get their parameters by node name
    (``-p amb_addon:mode:=repetitive``). ``addon``: parameters of ``amb_addon`` (off without);
    ``loop_parameters``: of ``amb_loop``, applied last."""
    loop = {"target.port": int(target_port), "target.local_port": int(local_port), **(loop_parameters or {})}
    return GraphNode("amb_bringup", "realtime_loop", "amb_loop", {
        "amb_stabilizer:controller_file": str(controller_file),
        **{f"amb_addon:{k}": v for k, v in (addon or {}).items()},
        **{f"amb_loop:{k}": v for k, v in loop.items()}}, hosts=("amb_loop", "amb_stabilizer", "amb_addon"))


# --- the launch files ---------------------------------------------------------------------------

class LaunchArgumentError(ValueError):
    """A launch argument's text is not a value of its kind; the message names the argument and what
    it accepts."""


# The launch files' arguments, as specs: their descriptions are what `ros2 launch -s` shows, their
# kinds how the text is read; the ``REQUIRED`` ones have no default (launch refuses to start without
# them). Ranges are the nodes' business: each refuses a value out of its own range at start-up with
# the reason (exit code 2), and launch reports that node's exit.
CONTROLLER_FILE = ParameterSpec("controller_file", str, "", "LQGi design file written by `design lqgi`")
PARAMS_FILE = ParameterSpec("params_file", str, "", "ROS parameters file applied after the graph's parameters "
                            "(node name: ros__parameters: ...); '' for none")
REQUIRED = frozenset({"controller_file", "design_file"})
SEED = ParameterSpec("seed", int, 0, "seed of the simulator's random disturbances")
ORBIT_TRACKING_ARGUMENTS = (
    CONTROLLER_FILE,
    ParameterSpec("design_file", str, "", "add-on design file written by `design repetitive|peak|phase_comp`"),
    ParameterSpec("mode", str, "repetitive", "the add-on that runs: off, or a kind the design file holds"),
    ParameterSpec("spin_hz", float, 200.0, "spin setpoint, Hz"),
    ParameterSpec("orbit_hz", float, 200.0, "orbit frequency, Hz (a multiple of the spin when synchronized "
                  "to the encoder)"),
    ParameterSpec("amplitude_m", float, 7.5e-6, "orbit amplitude, m"),
    ParameterSpec("shape", str, "circle", "circle or oval"),
    ParameterSpec("motion", str, "rotational", "rotational or translational"),
    ParameterSpec("sync", str, "encoder", "encoder (spinning) or time (standstill)"),
    ParameterSpec("residual_threshold_m", float, 3e-6, "fault monitor threshold, m (from `experiment faults`)"),
    ParameterSpec("residual_thresholds_file", str, "", "fault monitor thresholds per controller file ('' for "
                  "none)"),
    SEED,
    PARAMS_FILE,
)


def _shipped_levitate_params() -> str:
    from ament_index_python.packages import get_package_share_directory

    return str(Path(get_package_share_directory("amb_bringup")) / "config" / "levitate.yaml")


def levitate_arguments() -> tuple[ParameterSpec, ...]:
    """The arguments of ``levitate.launch.py``; ``params_file`` defaults to the shipped
    ``config/levitate.yaml``."""
    return (CONTROLLER_FILE, SEED,
            ParameterSpec("spin_hz", float, 0.0, "spin setpoint, Hz"),
            ParameterSpec(PARAMS_FILE.name, str, _shipped_levitate_params(), PARAMS_FILE.description))


def target_arguments() -> tuple[ParameterSpec, ...]:
    """The arguments of ``target.launch.py``: the controller, where the target is, and the spin."""
    return (CONTROLLER_FILE,
            ParameterSpec("target_address", str, "127.0.0.1", "the real-time I/O target's IPv4 address"),
            ParameterSpec("target_port", int, 47410, "the target's UDP port"),
            ParameterSpec("local_port", int, 47411, "the UDP port the driver listens on"),
            ParameterSpec("spin_hz", float, 0.0, "spin setpoint, Hz"),
            PARAMS_FILE)


def realtime_loop_arguments() -> tuple[ParameterSpec, ...]:
    """The arguments of ``realtime_loop.launch.py``: the controller and the add-on, where the
    target is, the decimation and the loop thread's scheduling."""
    return (CONTROLLER_FILE,
            ParameterSpec("design_file", str, "", "add-on design file ('' for none: the add-on off)"),
            ParameterSpec("mode", str, "repetitive", "the add-on that runs when a design_file is given: off, or a "
                          "kind the design file holds"),
            *target_arguments()[1:5],
            ParameterSpec("publish_every", int, 10, "publish one sample in this many (10: 1 kHz of a 10 kHz loop)"),
            ParameterSpec("rt_priority", int, 0, "SCHED_FIFO priority of the loop's thread where permitted (0: none)"),
            ParameterSpec("cpu_affinity", int, -1, "the CPU of the loop's thread (-1: any)"),
            ParameterSpec("rt_poll", bool, False, "true: the loop polls for samples (a CPU's worth) instead of "
                          "sleeping"),
            PARAMS_FILE)


def _launch_bool(text: str) -> bool:
    if text.lower() not in ("true", "false"):
        raise ValueError(text)
    return text.lower() == "true"


def read_launch_arguments(specs: tuple[ParameterSpec, ...], text: Mapping[str, str]) -> dict[str, Any]:
    """The launch arguments' texts as values of their specs' kinds (a missing one: its default)."""
    values: dict[str, Any] = {}
    for spec in specs:
        raw = text.get(spec.name)
        if raw is None:
            values[spec.name] = spec.default
            continue
        try:
            values[spec.name] = {float: float, int: int, str: str, bool: _launch_bool}[spec.kind](raw)
        except ValueError:
            raise LaunchArgumentError(f"{spec.name}: got {raw!r}; accepted: {spec.accepted()}") from None
    return values


def levitate_graph(values: Mapping[str, Any]) -> AmbGraph:
    """The graph of ``levitate.launch.py``: driver and stabilizer, running until shut down."""
    return amb_graph(values["controller_file"], spin_hz=values["spin_hz"], seed=values["seed"])


def target_graph(values: Mapping[str, Any]) -> AmbGraph:
    """The graph of ``target.launch.py``: the driver on a real-time I/O target (``backend target``,
    ``mode realtime``; docs/target_protocol.md) and the stabilizer, running until shut down."""
    return amb_graph(values["controller_file"], spin_hz=values["spin_hz"], driver_parameters={
        "backend": "target", "mode": "realtime", "target.address": values["target_address"],
        "target.port": values["target_port"], "target.local_port": values["local_port"]})


def orbit_tracking_graph(values: Mapping[str, Any]) -> AmbGraph:
    """The graph of ``orbit_tracking.launch.py`` (sec. 3.4): driver, stabilizer, add-on, orbit
    reference and fault monitor in lockstep, the graph ``experiment table3`` runs with a monitor."""
    return amb_graph(
        values["controller_file"], spin_hz=values["spin_hz"], seed=values["seed"],
        addon={"design_file": values["design_file"], "mode": values["mode"]},
        orbit={"frequency_hz": values["orbit_hz"], "amplitude_m": values["amplitude_m"], "shape": values["shape"],
               "motion": values["motion"], "sync": values["sync"]},
        monitor={"residual_threshold_m": values["residual_threshold_m"],
                 "residual_thresholds_file": values["residual_thresholds_file"]})


def realtime_loop_host(values: Mapping[str, Any]) -> GraphNode:
    """The process of ``realtime_loop.launch.py``: the real-time loop's host on a target, the
    add-on running the design file's ``mode`` (off without a design file)."""
    addon = {"design_file": values["design_file"], "mode": values["mode"]} if values["design_file"] else None
    return loop_host(values["controller_file"], addon=addon, target_port=values["target_port"],
                     local_port=values["local_port"], loop_parameters={
                         "target.address": values["target_address"], "spin_setpoint_hz": values["spin_hz"],
                         "publish_every": values["publish_every"], "rt_priority": values["rt_priority"],
                         "cpu_affinity": values["cpu_affinity"], "rt_poll": values["rt_poll"]})


def _launch_description(specs: tuple[ParameterSpec, ...], build) -> Any:
    """Declare ``specs`` as launch arguments; at launch time read them and start ``build(values)``'s
    nodes (a graph's, or one node's), with ``params_file`` applied after the graph's parameters."""
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    def nodes(context) -> list:
        values = read_launch_arguments(specs, context.launch_configurations)
        built = build(values)
        params_file = values.get(PARAMS_FILE.name, "")
        if isinstance(built, GraphNode):
            return [built.launch_node(params_file)]
        return built.launch_nodes(params_file)

    declared = [DeclareLaunchArgument(s.name, description=s.description,
                                      **({} if s.name in REQUIRED else {"default_value": str(s.default)}))
                for s in specs]
    return LaunchDescription(declared + [OpaqueFunction(function=nodes)])


def levitate_launch_description() -> Any:
    """What ``levitate.launch.py`` launches: ``levitate_graph`` from its arguments."""
    return _launch_description(levitate_arguments(), levitate_graph)


def target_launch_description() -> Any:
    """What ``target.launch.py`` launches: ``target_graph`` from its arguments."""
    return _launch_description(target_arguments(), target_graph)


def realtime_loop_launch_description() -> Any:
    """What ``realtime_loop.launch.py`` launches: ``realtime_loop_host`` from its arguments."""
    return _launch_description(realtime_loop_arguments(), realtime_loop_host)


def orbit_tracking_launch_description() -> Any:
    """What ``orbit_tracking.launch.py`` launches: ``orbit_tracking_graph`` from its arguments."""
    return _launch_description(ORBIT_TRACKING_ARGUMENTS, orbit_tracking_graph)
