"""An experiment plan run offline on the simulated rig in closed loop (``amb_driver.closed_loop``):
the records the identification graph would record, sample for sample the same excitation."""

from __future__ import annotations

import math

import control
import numpy as np

from amb_ident.errors import IdentificationError
from amb_ident.excitation import reference_block
from amb_ident.experiment_plan import ExperimentPlan, default_plan
from amb_ident.excitation_record import ExcitationRecord
from amb_ident.pipeline import Progress, no_progress


def simulate_identification_experiments(rig, controller, seed: int = 0, plan: ExperimentPlan | None = None,
                                        *, feedback: control.StateSpace | None = None,
                                        progress: Progress | None = None) -> list[ExcitationRecord]:
    """Run a plan's experiments on the simulated rig in closed loop and return its records.

    ``rig`` is an ``amb_driver.rig.Rig``; ``controller`` the stabilizer object the node runs (e.g.
    ``LQGiController``), stepped by ``amb_driver.closed_loop.simulate_closed_loop`` on one
    ``Simulator(rig, seed)``: it levitates for ``plan.settle_s``, then takes the plan's records in
    order with ``plan.gap_s`` between them. The excitation of each record is the plan's generator
    read from the record's first sample (what the recorder node publishes); a hammer record's hits
    are applied with ``Simulator.set_tip_force`` sample by sample. ``feedback`` is the
    stabilizer's ``K(z)`` (``LQGiDesign.feedback_controller()``), stored in the hammer records for
    the closed-loop tip fit. Raises ``IdentificationError`` if the rotor touches down.
    """
    from amb_driver.closed_loop import simulate_closed_loop
    from amb_driver.simulator import Simulator

    plan = default_plan() if plan is None else plan
    progress = progress or no_progress
    planned = plan.expanded(seed)
    sim = Simulator(rig, seed=seed)
    Ts = float(sim.Ts)
    if not math.isclose(Ts, plan.Ts, rel_tol=1e-9):
        raise IdentificationError(f"plan.Ts = {plan.Ts} differs from the rig's sample time {Ts}")
    if hasattr(controller, "reset"):
        controller.reset()
    settle = int(round(plan.settle_s / Ts))
    gap = int(round(plan.gap_s / Ts))
    if settle:
        simulate_closed_loop(sim, controller, settle)
    records: list[ExcitationRecord] = []
    total = sum(p.n_samples for p in planned)
    done = 0
    for i, p in enumerate(planned):
        if i and gap:
            simulate_closed_loop(sim, controller, gap)
        progress(f"experiment {p.name}", done / total)
        n = p.n_samples
        x = reference_block(p.excitation(), n)
        k0 = sim.k
        if p.signal != "hammer":
            run = simulate_closed_loop(sim, controller, n, reference=lambda k, x=x, k0=k0: x[k - k0])
            parts = [run]
            w = np.zeros((n, 2))
        else:
            hammer = p.hammer()
            w = hammer.block(n)
            parts = []
            j = 0
            for s in hammer.hit_samples(n):
                if s > j:
                    parts.append(simulate_closed_loop(sim, controller, s - j))
                for m in range(min(hammer.pulse.size, n - s)):
                    sim.set_tip_force(w[s + m])
                    parts.append(simulate_closed_loop(sim, controller, 1))
                sim.set_tip_force(np.zeros(2))
                j = s + min(hammer.pulse.size, n - s)
            if j < n:
                parts.append(simulate_closed_loop(sim, controller, n - j))
        y = np.vstack([r.positions for r in parts])
        u = np.vstack([r.currents for r in parts])
        tip = np.vstack([r.tip for r in parts])
        if any(r.touchdown for r in parts) or sim.touchdown:
            raise IdentificationError(f"experiment {p.name}: the rotor touched down (max |y| "
                                      f"{np.max(np.abs(y)) * 1e6:.0f} um); lower its amplitude")
        records.append(ExcitationRecord(
            kind=p.signal, y=y, u=u, x=x, Ts=Ts, r=np.zeros((n, 4)), tip=tip, tip_force=w,
            channels=p.channels, period=p.period, discard_periods=p.discard_periods,
            freqs_hz=p.frequencies_hz, controller=feedback if p.signal == "hammer" else None,
            name=p.name, first_sample=k0))
        done += n
    progress("experiments", 1.0)
    return records
