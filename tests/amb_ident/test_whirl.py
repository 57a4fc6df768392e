"""Forward and backward whirl from measured responses (figs. 2.13-2.15): the multisines around the
first bending mode, run in closed loop on the rig at standstill and at 400 Hz spin, give the
truth's whirl frequencies to within the 2 Hz line spacing."""

from __future__ import annotations

import math

import numpy as np

from amb_driver.closed_loop import simulate_closed_loop
from amb_control.stabilizer import LQGiController
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator
from amb_ident.excitation import reference_block
from amb_ident.excitation_record import ExcitationRecord
from amb_ident.whirl import whirl_pairs, whirl_plan


def test_whirl_split_matches_the_rig(controller_file):
    rig = load_rig()
    planned = whirl_plan().expanded()
    by_speed = {}
    for spin in (0.0, 400.0):
        records = []
        for p in planned:
            sim = Simulator(rig, seed=0)
            sim.set_spin(spin, math.inf)
            ctrl = LQGiController.from_file(controller_file)
            simulate_closed_loop(sim, ctrl, 2000)
            x = reference_block(p.excitation(), p.n_samples)
            k0 = sim.k
            run = simulate_closed_loop(sim, ctrl, p.n_samples, reference=lambda k, x=x, k0=k0: x[k - k0])
            assert not run.touchdown and np.abs(run.positions).max() < 20e-6  # a gentle experiment
            records.append(ExcitationRecord(kind="multisine", y=run.positions, u=run.currents, x=x,
                                            Ts=sim.Ts, channels=p.channels, period=p.period,
                                            discard_periods=p.discard_periods, freqs_hz=p.frequencies_hz,
                                            name=p.name))
        by_speed[spin] = records
    pairs, freqs, _ = whirl_pairs(by_speed)
    spacing = float(np.median(np.diff(freqs)))
    truth = {spin: sorted(m.freq_hz for m in Simulator(rig).modes(spin) if 900 < m.freq_hz < 1300)
             for spin in (0.0, 400.0)}
    still, spinning = pairs
    assert still.forward_hz == still.backward_hz  # no split at standstill
    assert abs(still.forward_hz - truth[0.0][0]) <= spacing
    assert abs(spinning.backward_hz - truth[400.0][0]) <= spacing  # within one line of the grid
    assert abs(spinning.forward_hz - truth[400.0][-1]) <= spacing
    assert spinning.split_hz > 10.0  # 25 Hz of gyroscopic split, resolved
