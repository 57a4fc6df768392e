"""How far the input inductance may stray from the design's before the add-ons' sufficient stability
conditions (eq. 8.11 for the repetitive, eq. 8.22 for the resonator) no longer hold: the nominal
gains' closed current loop H on other chokes (``DQControllerDesign.current_loop_on``), scanned and
bisected. The figures it gives for the default design are in docs/architecture.md."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from rectifier_control.controller_design import RectifierControllerDesign
from rectifier_control.errors import SetpointError
from rectifier_control.repetitive import small_gain_norm as repetitive_small_gain
from rectifier_control.resonator import small_gain_norm as resonator_small_gain


@dataclass(frozen=True)
class ChokeTolerance:
    """The input inductances for which each add-on's sufficient stability condition (eq. 8.11 for the
    repetitive, eq. 8.22 for the resonator) still holds with the design made for ``nominal_h``.

    Each range is (lowest, highest) in H, to 0.1 %; a bound of None lies beyond the scan (``limits``
    times the nominal), a range of None means the condition fails at the nominal value itself.
    """

    nominal_h: float
    limits: tuple[float, float]
    repetitive_h: tuple[float | None, float | None] | None
    resonator_h: tuple[float | None, float | None] | None


def choke_tolerance(design: RectifierControllerDesign, limits: tuple[float, float] = (0.2, 5.0),
                    step: float = 1.1) -> ChokeTolerance:
    """How far the choke may stray before eq. 8.11 / 8.22 no longer guarantee the add-on's loop.

    The inductance is the circuit value the add-ons depend on (the load, the capacitor and the
    winding's resistance move the norms far less; docs/architecture.md). The loop's H on
    another choke is the nominal gains' (``DQControllerDesign.current_loop_on``). From the nominal
    value the scan steps outward by ``step`` until the norm reaches 1 (or the setpoint leaves the
    boost condition, eq. 8.9), then bisects that step. A scan, not a proof: a band narrower than
    one step could be missed.
    """
    nominal = design.circuit.inductance_h

    def norm(norm_of, inductance: float) -> float:
        try:
            H = design.dq.current_loop_on(replace(design.circuit, inductance_h=inductance))
        except SetpointError:
            return math.inf
        return norm_of(H)

    def bound(norm_of, direction: int) -> float | None:
        good, edge = nominal, nominal * (limits[1] if direction > 0 else limits[0])
        while True:
            trial = good * step ** direction
            if (trial - edge) * direction > 0:
                return None if norm(norm_of, edge) < 1.0 else bisect(norm_of, good, edge)
            if norm(norm_of, trial) >= 1.0:
                return bisect(norm_of, good, trial)
            good = trial

    def bisect(norm_of, good: float, bad: float) -> float:
        while abs(math.log(bad / good)) > 1e-3:
            mid = math.sqrt(good * bad)
            good, bad = (mid, bad) if norm(norm_of, mid) < 1.0 else (good, mid)
        return good

    def tolerance(norm_of):
        if norm(norm_of, nominal) >= 1.0:
            return None
        return bound(norm_of, -1), bound(norm_of, +1)

    return ChokeTolerance(
        nominal_h=nominal, limits=(float(limits[0]), float(limits[1])),
        repetitive_h=tolerance(lambda H: repetitive_small_gain(design.repetitive, H)),
        resonator_h=tolerance(lambda H: resonator_small_gain(design.resonator, H)))
