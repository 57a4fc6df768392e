"""The rectifier's controller at run time, as one object a node hosts (``RectifierController``).

``step(measurement) -> duty`` once per sample, ``mode`` in ``pi``, ``repetitive``, ``resonator``
(:meth:`RectifierController.set_mode`, applied at the next sample boundary, bumplessly), and a
validated ``v_dc_setpoint``. The nominal LQR + PI loops (``pi_control.DQPIController``) always run;
an add-on (``repetitive.RepetitiveAddOn``, ``resonator.ResonatorAddOn``) corrects their current
reference (fig. 8.6). It runs from a design's arrays alone (``controller_design``, or a design file
loaded without python-control).

Order per sample k (the same on the graph in lockstep): measure y_k; duty_k =
controller.step(y_k) (which uses the add-on's correction computed at k-1 and computes the one for
k+1); plant.step(duty_k) to k+1.

**Synchronism.** Both add-ons assume that one source period is exactly the N samples they were
designed for (:class:`SourceSynchronism`); an add-on is refused while the measured source frequency is
off the design's by more than ``sync_tolerance_hz``, and one that is running is faded out to ``pi``
as soon as it is (``fallback_reason`` says why).

**Bumpless switching.** A new add-on starts from zero output, so turning one on changes nothing at
the switching sample. An add-on that is switched off is not cut: it keeps replaying what it has
learnt (its error input is set to zero, so the repetitive memory and the resonator's oscillators run
on) while its output is faded out linearly over ``handover_periods`` source periods.
"""

from __future__ import annotations

import math
from collections import deque

from rectifier_control.circuit import CircuitSpec
from rectifier_control.controller_design import RectifierControllerDesign, check_mode
from rectifier_control.dq import check_setpoint
from rectifier_control.errors import ModeError
from rectifier_control.pi_control import DQPIController
from rectifier_control.repetitive import RepetitiveAddOn
from rectifier_control.resonator import ResonatorAddOn


class SourceSynchronism:
    """Whether one source period is the N samples the add-ons were designed for.

    The repetitive add-on's period delay (eq. 8.16), the resonator's peaks at multiples of the design
    frequency (eq. 8.19) and the quarter-period delay of the beta signal (eq. 8.5) all assume it; the
    bench of sec. 8.5.1 made it so, its FPGA synchronizing the PWM and the sampling with the source.
    Off synchronism the add-ons lose stability, not only accuracy, while the PI loops do not care
    (``rectifier_sync`` measures how soon; docs/architecture.md has the figures). The frequency is
    measured from the source angle's advance over the last N samples.
    """

    def __init__(self, design_frequency_hz: float, Ts: float, samples: int, tolerance_hz: float) -> None:
        self.design_frequency_hz = float(design_frequency_hz)
        self.tolerance_hz = float(tolerance_hz)
        self._Ts = float(Ts)
        self._n = int(samples)
        self.reset()

    def reset(self) -> None:
        self._phase: deque[float] = deque(maxlen=self._n + 1)  # unwrapped source angle, newest last
        self._theta: float | None = None

    def update(self, theta: float) -> None:
        """Take the source angle of the present sample (rad, any branch)."""
        if self._theta is None:
            self._phase.append(0.0)
        else:
            step = (theta - self._theta + math.pi) % (2.0 * math.pi) - math.pi
            self._phase.append(self._phase[-1] + step)
        self._theta = theta

    @property
    def frequency_hz(self) -> float | None:
        """The source frequency over the last N samples; None before N + 1 angles were seen."""
        if len(self._phase) <= self._n:
            return None
        return (self._phase[-1] - self._phase[0]) / (2.0 * math.pi * self._n * self._Ts)

    def mismatch(self) -> str | None:
        """None while synchronized (or not measured yet), else why the add-ons may not run."""
        f = self.frequency_hz
        if f is None or abs(f - self.design_frequency_hz) <= self.tolerance_hz:
            return None
        return (f"the source is at {f:.6f} Hz, {f - self.design_frequency_hz:+.3g} Hz off the "
                f"{self.design_frequency_hz:g} Hz the add-ons were designed for; they need the sampling "
                f"synchronized with the source within {self.tolerance_hz:g} Hz (sec. 8.5.1)")


class RectifierController:
    """The composite controller: nominal DQ loops plus the add-on selected by ``mode``.

    Accepts any measurement with ``source_angle``, ``input_current`` and ``dc_voltage``.
    """

    def __init__(self, design: RectifierControllerDesign, mode: str | None = None) -> None:
        self.design = design
        self.nominal = DQPIController(design.dq)
        self._addons = {"repetitive": RepetitiveAddOn(design.repetitive),
                        "resonator": ResonatorAddOn(design.resonator)}
        self._handover = max(1, int(round(design.config.handover_periods * design.circuit.samples_per_period)))
        c = design.circuit
        self.sync = SourceSynchronism(c.source_frequency_hz, c.Ts, c.samples_per_period,
                                      design.config.sync_tolerance_hz)
        self._initial_mode = check_mode(mode if mode is not None else design.config.mode)
        self.reset()

    # -- mode and setpoint ----------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self._mode

    def set_mode(self, mode: str) -> None:
        """Switch the add-on at the next sample boundary (bumpless; see the module docstring).

        An add-on is refused with a ModeError while the source is out of synchronism."""
        mode = check_mode(mode)
        if mode == self._mode:
            return
        if mode != "pi":
            reason = self.sync.mismatch()
            if reason is not None:
                raise ModeError(f"mode {mode!r} refused: {reason}")
        if self._mode != "pi":
            old = self._addons[self._mode]
            self._fading = [f for f in self._fading if f[0] is not old]
            self._fading.append([old, self._handover])
        if mode != "pi":
            new = self._addons[mode]
            self._fading = [f for f in self._fading if f[0] is not new]  # a fading one taken back starts afresh
            new.reset()
            # its present output (for the next sample) is zero: only the fading ones contribute
            self._next = self._fading_sum_now()
        self._mode = mode

    def _fading_sum_now(self) -> tuple[float, float]:
        a = b = 0.0
        for addon, left in self._fading:
            w = left / self._handover
            a += w * addon.output[0]
            b += w * addon.output[1]
        return a, b

    @property
    def v_dc_setpoint(self) -> float:
        return self.nominal.v_dc_setpoint

    @v_dc_setpoint.setter
    def v_dc_setpoint(self, value: float) -> None:
        """Validated by the boost condition (eq. 8.8-8.9): SetpointError quoting the limit."""
        self.nominal.v_dc_setpoint = value

    @staticmethod
    def check_setpoint(circuit: CircuitSpec, value: float) -> float:
        """Validate a setpoint without applying it (for a parameter callback)."""
        return check_setpoint(circuit, value).v_c

    # -- run time -------------------------------------------------------------------------------
    def reset(self) -> None:
        """Nominal loops to their start, every add-on emptied, the configured mode."""
        self.nominal.reset()
        for addon in self._addons.values():
            addon.reset()
        self._fading: list[list] = []
        self._next = (0.0, 0.0)
        self._mode = self._initial_mode
        self.sync.reset()
        #: why the last running add-on was faded out to ``pi`` on its own (None: never)
        self.fallback_reason: str | None = None

    @property
    def correction(self) -> tuple[float, float]:
        """The add-on correction of the current reference that the next step will use."""
        return self._next

    @property
    def i_dq(self) -> tuple[float, float]:
        return self.nominal.i_dq

    @property
    def error(self) -> tuple[float, float]:
        return self.nominal.error

    def observe(self, measurement) -> None:
        """Follow the plant without controlling it (open loop): fills the DQ and ripple-filter buffers."""
        self.sync.update(measurement.source_angle)
        self.nominal.observe(measurement)

    def step(self, measurement) -> float:
        """The duty for this sample, in [-1, 1]; a running add-on is faded out if synchronism is lost."""
        self.sync.update(measurement.source_angle)
        if self._mode != "pi":
            reason = self.sync.mismatch()
            if reason is not None:
                self.fallback_reason = f"add-on {self._mode} faded out to pi: {reason}"
                self.set_mode("pi")
        duty = self.nominal.step(measurement, self._next)
        e_d, e_q = self.nominal.error
        if self._mode == "pi":
            a = b = 0.0
        else:
            a, b = self._addons[self._mode].step(e_d, e_q)
        if self._fading:
            keep = []
            for item in self._fading:
                addon, left = item
                left -= 1
                if left > 0:
                    oa, ob = addon.step(0.0, 0.0)  # replay what it learnt
                    w = left / self._handover
                    a += w * oa
                    b += w * ob
                    item[1] = left
                    keep.append(item)
            self._fading = keep
        self._next = (a, b)
        return duty


class OpenLoopDuty:
    """The open-loop sinusoidal duty of fig. 8.11: the design equilibrium D_d cos - D_q sin (eq. 8.8)."""

    def __init__(self, circuit: CircuitSpec, v_dc: float | None = None) -> None:
        self.equilibrium = check_setpoint(circuit, circuit.v_dc_setpoint_v if v_dc is None else v_dc)
        self._advance = 0.5 * circuit.omega * circuit.Ts

    def reset(self) -> None:
        pass

    def step(self, measurement) -> float:
        th = measurement.source_angle + self._advance
        eq = self.equilibrium
        return max(-1.0, min(1.0, math.cos(th) * eq.d_d - math.sin(th) * eq.d_q))
