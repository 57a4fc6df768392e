"""The add-on plug-in interface: what one kind of add-on controller brings (figs. 3.1, 5.1, 6.1, 7.2).

An add-on shapes the reference of the stabilized loop: it sees ``y_k`` and ``r_k`` and answers with
the correction ``c_{k+1}`` (DESIGN.md, "One sample, k"). A kind is found by name through the
registry (``amb_control.addons.registry``) and brings:

- ``kind``: the name of the add-on node's ``mode`` and of ``design <kind>``;
- ``parameters``: node parameters of its own, if any, declared by the add-on node as
  ``<kind>.<name>`` and handed to ``runtime`` (a change while the kind runs or is asked for is a
  switch: validated, then applied at a sample boundary without a bump);
- its design: ``add_design_arguments`` (the command line of ``design <kind>``) and ``design``
  (runs it and writes the design file through ``save``);
- ``save`` and ``load``: write, and read and validate, its design file, without python-control (the node loads while the
  rotor spins); the design it returns carries the file's ``metadata``, whose ``provenance`` names
  the controller it was designed for (``controller_sha256``);
- ``require_live``: the kind's own checks before a design goes live (for the plug-in repetitive
  family the small-gain condition of eq. 3.2/3.11 as recorded and the robust peak against W_r of
  eq. 3.8); the pairing with the stabilizer's controller is not the plug-in's to skip: the node
  checks it for every kind (``addon_file.require_controller_pairing`` on that provenance), since
  an add-on shapes the reference of one LQGi's loop;
- ``runtime``: the object that runs, with the runtime protocol ``step(y, r, out=, sample=)`` and
  ``reset()``; it may refuse ``values`` (``AmbControlError`` with the reason: the AFC's LTI
  equivalent unstable somewhere in its band), and the node rejects the change;
- ``needs_currents``: whether the runtime reads the stabilizer's current u_k;
- optionally, on the runtime, ``estimates()``: named arrays (the adaptive internal model's
  frequencies and their spreads) that the add-on node publishes on /amb/addon/estimates and in its
  diagnostics.

Plug-in modules are algorithm modules: no rclpy, and python-control only inside functions.
"""

from __future__ import annotations

import argparse
import os
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np

from amb_driver.framework.parameter_spec import ParameterSpec

Progress = Callable[[str], None]


class AddonRuntime(Protocol):
    """A running add-on: ``step(y_k, r_k, sample=)`` returns ``c_{k+1}`` from data up to k (into
    ``out`` when given, preallocated by the caller); ``sample`` (``amb_driver.closed_loop.LoopSample``)
    carries sample k's encoder angle, spin and the current u_k answering it, for the kinds that
    adapt to them (``AddonPlugin.needs_currents``); ``reset()`` returns it to rest."""

    def step(self, y: np.ndarray, r: np.ndarray | None = None, out: np.ndarray | None = None,
             sample: Any = None) -> np.ndarray: ...

    def reset(self) -> None: ...


@dataclass(frozen=True)
class DesignOutcome:
    """What ``design <kind>`` reports: ``figures`` (the JSON object of ``--json``, with the written
    file under ``addon_file``) and ``text`` (the one-line summary otherwise)."""

    figures: dict[str, Any]
    text: str


class AddonPlugin(ABC):
    """One kind of add-on (module docstring). Subclasses set ``kind`` and ``summary`` and may set
    ``parameters``; a module registers one instance, ``PLUGIN``, in setup.py's entry points."""

    kind: ClassVar[str]
    summary: ClassVar[str]
    parameters: ClassVar[tuple[ParameterSpec, ...]] = ()
    #: The runtime reads u_k (``sample.currents``): the add-on node then waits for the stabilizer's
    #: command for sample k before answering it, as the offline loop computes it.
    needs_currents: ClassVar[bool] = False

    def parameter_name(self, spec: ParameterSpec) -> str:
        """The node parameter of ``spec``: ``<kind>.<name>``."""
        return f"{self.kind}.{spec.name}"

    def default_values(self) -> dict[str, Any]:
        """This kind's ``parameters`` at their defaults, by spec name (what ``runtime`` takes)."""
        return {spec.name: spec.default for spec in self.parameters}

    @abstractmethod
    def add_design_arguments(self, parser: argparse.ArgumentParser) -> None:
        """Add the arguments of ``design <kind>``; ``design`` itself adds ``--out`` (the file to
        write) and ``--json`` to every kind."""

    @abstractmethod
    def design(self, args: argparse.Namespace, log: Progress) -> DesignOutcome:
        """Run ``design <kind>`` with the parsed ``args``: design, write ``args.out``, report.

        Raises ``UsageError`` for unusable arguments or input files, an ``AmbControlError`` when
        the design fails."""

    @abstractmethod
    def save(self, path: str | os.PathLike, design: Any) -> Path:
        """Write ``design`` as this kind's design file (what ``load`` reads back), sealed or checked
        as the kind requires, with its provenance; returns the path written."""

    @abstractmethod
    def load(self, path: str | os.PathLike, expected_Ts: float | None = None) -> Any:
        """The design file at ``path``, validated, as ``runtime`` takes it; ``AmbControlError``
        (naming the file and the field) if it is malformed, has another sample time or holds no
        design of this kind."""

    @abstractmethod
    def require_live(self, design: Any, path: str | os.PathLike) -> None:
        """Refuse (``AmbControlError`` with the reason) a loaded design that must not go live."""

    @abstractmethod
    def runtime(self, design: Any, values: Mapping[str, Any]) -> AddonRuntime:
        """The runtime object for ``design``, from rest; ``values`` are this kind's ``parameters``
        by their spec names."""


def load_design_pair(model_file: str, controller_file: str):
    """What every add-on design starts from: the LQGi controller file, checked, and the model file
    it was designed from at its sample time; ``UsageError`` when the model is not that controller's."""
    from amb_control.stabilizer import load_controller_checked
    from amb_driver.framework.arguments import UsageError
    from amb_ident.model_file import load_model

    cf = load_controller_checked(controller_file)
    model = load_model(model_file, expected_Ts=cf.Ts)
    if model.plant.nstates != cf.plant.nstates or not np.allclose(model.plant.A, cf.plant.A):
        raise UsageError(f"--model {model_file}: not the model the controller {controller_file} was "
                         "designed from (its plant differs)")
    return cf, model
