"""Driver backends: what the driver node reads sensors from and writes currents to, and the
registry that finds them by name.

A backend stands where the rig stands, so the node and its partners cannot tell one from another.
Every backend does five things (``DriverBackend``): it is opened from its own validated parameters
(``BackendType.open``), reads the sensors of the present sample (``read``), writes the command
answering it and advances (``write``), spends a sample in its safe state (``write_safe``: for the
simulator zero control currents, the coils at their bias), and commands the spin drive or refuses
to with the reason (``set_spin``). What only some backends can do is a capability, an attribute
that is None when the backend lacks it and that the node looks at instead of asking which backend
it has: ``disturbances`` (``DisturbanceInput``: the simulator's), ``faults`` (``FaultInput``: the
simulator's), ``cutting`` (``CuttingInput``: the simulator's boring cut), ``side_topics`` (``SideTopics``: the recorded per-sample topics a replay
republishes), ``paced`` (``PacedBackend``: a target that owns time; False or absent otherwise). A change that needs what the backend lacks is refused by the node with
``refusal(...)``: the backend's own reason (``refusal_reason``, a replay's "cannot change the
recorded run") or one naming the backend and what it lacks, after the parameter's name.

The registry (``BackendRegistry``) reads the Python entry points of group ``amb_driver.backends``,
the form of a pluginlib manifest: each names a ``BackendType`` (name, description, its own
``ParameterSpec`` list, the function that opens one). amb_driver's ``setup.py`` registers the
simulator and bag replay; a package of its own (a real-time I/O target) adds a line to its own
``setup.py`` and the driver offers it without a change. An entry is loaded only when it is asked
for, so a backend that fails to import costs only the runs that choose it.

This module does not import rclpy.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from amb_driver.errors import BackendError
from amb_driver.framework.parameter_spec import ParameterSpec, check_parameters
from amb_driver.rig import Rig

if TYPE_CHECKING:
    from amb_driver.cutting import CuttingProcess, CuttingSettings
    from amb_driver.fault_injection import InjectedFault
    from amb_driver.simulator import SensorSample

#: The entry-point group of driver backends; each entry's name is the ``backend`` parameter's value.
ENTRY_POINT_GROUP = "amb_driver.backends"


class DisturbanceInput(Protocol):
    """A backend's disturbance sources, changed by name (the rig file's ``disturbances``)."""

    def set_disturbance(self, name: str, **settings: Any) -> None:
        """Change one source's settings from the next unread sample on; a ValueError naming the
        field and its range when a value is refused (nothing changes then)."""


class FaultInput(Protocol):
    """A backend that takes injected faults (``amb_driver.fault_injection``)."""

    def inject_fault(self, fault: InjectedFault) -> None:
        """Inject ``fault`` from its ``at_sample`` on; a ValueError naming the field when refused."""

    def clear_faults(self) -> None:
        """Remove every injected fault from the next unread sample on."""


class CuttingInput(Protocol):
    """A backend that bores (``amb_driver.cutting``): the cut of the present settings, or none."""

    cut: CuttingProcess | None

    def start_cut(self, settings: CuttingSettings) -> None:
        """Start a new cut (the engage ramp, a fresh surface) from the next unread sample."""

    def retract_cut(self) -> None:
        """Take the tool out of the running cut over its retract ramp (nothing without a cut)."""


class SideTopics(Protocol):
    """Per-sample messages besides the sensors that a backend supplies (a replay's recorded
    /amb/reference, say), published just before the sensors of their sample."""

    #: Topic -> message type name ("amb_msgs/msg/PositionReference"), what the node publishes.
    side_types: Mapping[str, str]
    #: The backend parameter that selected them, named when one cannot be published.
    side_parameter: str

    def side_messages(self, k: int) -> list[tuple[str, bytes]]:
        """``(topic, serialized message)`` for sample k, in the order they are to go out."""


class PacedBackend(Protocol):
    """A backend whose target owns time (a real-time I/O target, ``amb_driver.target_backend``):
    ``paced`` is True, the driver runs it in ``mode realtime`` only, waits for each sample with
    ``next_sample`` instead of its own clock, and reports the wire's fault events."""

    paced: bool

    def start(self) -> None:
        """The driver's loop starts: what came before is stale, the next sample is sample 0."""

    def next_sample(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the target's next sample; False when none came."""

    def take_events(self) -> list[tuple[str, str]]:
        """The wire's fault events since the last call, as (class, detail)."""

    def sample_waiting(self) -> bool:
        """Whether a newer sample has come after the one read (an answer sent now is late)."""


class DriverBackend(Protocol):
    """What the driver node drives (module docstring): sensors per sample, the command answering
    them, the safe state, the spin drive, and the optional capabilities (None when lacking)."""

    Ts: float                             # s, the sample time
    safe_state_text: str                  # what the plant gets in the safe state, for the log
    description: str                      # what runs, for the start-up log ("rig 'x'", "replay of ...")
    notes: tuple[str, ...]                # what opening found, logged as information
    warnings: tuple[str, ...]             # what opening found wanting, logged as warnings
    samples_available: int | None         # samples it can give (None: no end of its own)
    refusal_reason: str | None            # why it refuses what it cannot take (None: the generic reason)
    disturbances: DisturbanceInput | None
    faults: FaultInput | None
    cutting: CuttingInput | None
    side_topics: SideTopics | None

    @property
    def spin_hz(self) -> float:
        """The spin speed at the present sample, Hz."""

    def read(self) -> SensorSample:
        """The sensors of the present sample (the same values when read again before ``write``)."""

    def write(self, currents: np.ndarray) -> None:
        """Apply the control currents (A, axis order) answering the present sample; advance."""

    def write_safe(self) -> None:
        """Spend the present sample in the safe state (``safe_state_text``) and advance."""

    def set_spin(self, setpoint_hz: float, ramp_hz_per_s: float) -> None:
        """Ask the spin drive for a setpoint at a ramp rate (``math.inf``: at once); a ValueError
        naming the field when out of range, a ``BackendError`` with the reason when this backend
        cannot command the spin at all."""

    def health(self) -> dict[str, Any]:
        """What the backend adds to the driver's diagnostics (values by key)."""


@dataclass(frozen=True)
class BackendContext:
    """What the driver hands every backend it opens besides the backend's own parameters: the
    rig file (sample time, rated speed, axes), the seed of every random source, and the driver's
    ``max_samples`` (0: no limit), which a backend with an end of its own checks against it."""

    rig: Rig
    seed: int = 0
    max_samples: int = 0


@dataclass(frozen=True)
class BackendType:
    """One kind of backend as the registry knows it: its ``name`` (the ``backend`` parameter's
    value), a one-line ``description``, its own ``parameters`` (each named ``<name>.<field>``, a
    start-up value: ``runtime=False``), and ``opener(context, values)``, which makes one from the
    validated values of its parameters and raises ``BackendError`` (a ValueError) naming the
    parameter when it cannot."""

    name: str
    description: str
    parameters: tuple[ParameterSpec, ...]
    opener: Callable[[BackendContext, Mapping[str, Any]], DriverBackend]

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise BackendError("backend", f"got the name {self.name!r}; accepted: a Python identifier "
                                          "(it prefixes the backend's parameters)")
        object.__setattr__(self, "parameters", tuple(self.parameters))
        for spec in self.parameters:
            if not spec.name.startswith(f"{self.name}."):
                raise BackendError(spec.name, f"a parameter of backend {self.name} must be named "
                                              f"'{self.name}.<field>'")
            if spec.runtime:
                raise BackendError(spec.name, f"a parameter of backend {self.name} is a start-up "
                                              "value; accepted: runtime=False")

    def open(self, context: BackendContext, values: Mapping[str, Any] | None = None) -> DriverBackend:
        """A backend of this type from ``values`` of its parameters (defaults for those left
        out), each checked against its spec first: ``BackendError`` naming the parameter and
        its accepted range, an unknown one, or whatever ``opener`` refuses."""
        specs = {s.name: s for s in self.parameters}
        merged = {**{s.name: s.default for s in self.parameters}, **dict(values or {})}
        reason = check_parameters(specs, merged, started=False)
        if reason is not None:
            field, _, why = reason.partition(": ")
            raise BackendError(field, why)
        return self.opener(context, merged)


def refusal(backend: DriverBackend, name: str, parameters: Iterable[str], lacking: str) -> BackendError:
    """The error refusing a change of ``parameters`` that backend ``name`` cannot take, because it
    lacks ``lacking`` ("disturbances", "fault injection", "a spin drive"): its own reason when it
    gives one, else one naming it and what it lacks."""
    reason = backend.refusal_reason or f"backend {name} has no {lacking}; the change is refused"
    return BackendError(", ".join(sorted(parameters)), reason)


class BackendRegistry:
    """The driver backends installed, by name: the entry points of ``ENTRY_POINT_GROUP`` (or the
    ones given), each loaded when first asked for (module docstring)."""

    def __init__(self, entry_points: Iterable[importlib.metadata.EntryPoint]) -> None:
        self._entries: dict[str, list[importlib.metadata.EntryPoint]] = {}
        for ep in entry_points:
            self._entries.setdefault(ep.name, []).append(ep)
        self._loaded: dict[str, BackendType] = {}

    @classmethod
    def installed(cls) -> BackendRegistry:
        """The backends every installed distribution registers (what the driver node offers)."""
        return cls(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP))

    @property
    def names(self) -> tuple[str, ...]:
        """The registered names, sorted: the ``backend`` parameter's choices."""
        return tuple(sorted(self._entries))

    def get(self, name: str) -> BackendType:
        """The ``BackendType`` registered as ``name``; ``BackendError`` on ``backend`` for a name
        not registered, registered twice, or whose entry does not load as a BackendType of that
        name."""
        if name in self._loaded:
            return self._loaded[name]
        entries = self._entries.get(name)
        if not entries:
            raise BackendError("backend", f"got {name!r}; accepted: one of "
                                          + ", ".join(repr(n) for n in self.names))
        if len(entries) > 1:
            raise BackendError("backend", f"{name!r} is registered more than once ("
                                          + ", ".join(ep.value for ep in entries) + ")")
        ep = entries[0]
        try:
            found = ep.load()
        except Exception as err:  # noqa: BLE001 - whatever a plug-in raises on import is reported
            raise BackendError("backend", f"{name!r} ({ep.value}) could not be loaded: "
                                          f"{type(err).__name__}: {err}") from err
        if not isinstance(found, BackendType):
            raise BackendError("backend", f"{name!r} ({ep.value}) is a {type(found).__name__}, "
                                          "not an amb_driver.backends.BackendType")
        if found.name != name:
            raise BackendError("backend", f"{name!r} ({ep.value}) is registered under another "
                                          f"name than its own, {found.name!r}")
        self._loaded[name] = found
        return found
