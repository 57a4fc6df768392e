"""The rectifier controller's design: its configuration (the ``controller:`` section of
rectifier.yaml, a configuration record) and the design of the nominal LQR + PI loops (sec. 8.4.1,
8.4.4) with both add-ons (sec. 8.4.2-8.4.3) on their closed current loop H. The object that runs the
design per sample is ``rectifier_control.controller``; a design travels to the node in a design file
(``design_file``)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field

from amb_driver.framework import records
from amb_driver.framework.records import choice, number
from rectifier_control.circuit import CircuitSpec, RectifierRecord, config_section
from rectifier_control.errors import ModeError
from rectifier_control.pi_control import DQControllerDesign, DQLoopDesign, design_dq_controller
from rectifier_control.repetitive import RepetitiveDesign, RepetitiveFilters, design_repetitive
from rectifier_control.resonator import ResonatorDesign, ResonatorFilters, design_resonator


MODES = ("pi", "repetitive", "resonator")


def check_mode(mode: object) -> str:
    """``mode`` if it is one of MODES, else ModeError naming the accepted values."""
    if not isinstance(mode, str) or mode not in MODES:
        raise ModeError(f"unknown controller mode {mode!r}; accepted modes: {', '.join(MODES)}")
    return mode


@dataclass(frozen=True, kw_only=True)
class ControllerConfig(RectifierRecord):
    """Everything the controller design reads: the ``controller:`` section of rectifier.yaml."""

    dq_loops: DQLoopDesign = field(default_factory=DQLoopDesign)
    repetitive: RepetitiveDesign = field(default_factory=RepetitiveDesign)
    resonator: ResonatorDesign = field(default_factory=ResonatorDesign)
    mode: str = choice(*MODES, default="pi")
    handover_periods: float = number(0.0, 100.0, unit="periods", default=1.0)
    sync_tolerance_hz: float = number(0.0, 1.0, unit="Hz", default=1e-6)


def load_controller_config(path: str | os.PathLike | None = None) -> ControllerConfig:
    """Read the ``controller:`` section of a rectifier YAML file (None: the package's rectifier.yaml)."""
    return config_section(ControllerConfig, path, "controller")


def controller_config_from_mapping(sec: Mapping | None) -> ControllerConfig:
    """The ``controller:`` section (a parsed YAML mapping) as a validated ControllerConfig."""
    return records.from_mapping(ControllerConfig, sec, "controller")


@dataclass(frozen=True)
class RectifierControllerDesign:
    """The nominal loops and both add-ons, designed for one circuit and setpoint."""

    circuit: CircuitSpec
    config: ControllerConfig
    dq: DQControllerDesign
    repetitive: RepetitiveFilters
    resonator: ResonatorFilters


def design_controller(circuit: CircuitSpec | None = None, config: ControllerConfig | None = None) -> RectifierControllerDesign:
    """Design the LQR + PI loops (sec. 8.4.1, 8.4.4) and both add-ons (sec. 8.4.2-8.4.3) on their closed loop H."""
    circuit = circuit or CircuitSpec()
    config = config or ControllerConfig()
    dq = design_dq_controller(circuit, config.dq_loops)
    rep = design_repetitive(dq.current_loop, circuit.samples_per_period, config.repetitive)
    res = design_resonator(dq.current_loop, config.resonator)
    return RectifierControllerDesign(circuit, config, dq, rep, res)
