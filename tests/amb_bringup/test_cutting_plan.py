"""How ``experiment cutting`` matches each run's add-on to its spin, before any graph runs: a
repetitive internal model on another base is refused with the reason, an add-on that holds the spin
is run as the scenario names it, and a run with its add-on off is the LQGi's."""

from __future__ import annotations

from pathlib import Path

import pytest

from amb_bringup.cutting_experiment import LQGI, _addon_for_spin, loop_kind
from amb_bringup.experiment_designs import matched_period_samples
from amb_bringup.scenario import Run, ScenarioError
from amb_driver.framework.node_processes import NodeStartError

pytestmark = pytest.mark.slow  # the add-on designs, when no other test built them first


def test_a_repetitive_model_on_another_base_is_refused_and_one_on_the_spin_is_kept(addon_file):
    path, controller = Path(addon_file["path"]), Path(addon_file["controller"])
    at_150 = Run("repetitive/150", spin_hz=150.0, addon={"mode": "repetitive"})
    with pytest.raises(ScenarioError, match=r"repetitive internal model of .* does not hold 150 Hz; use mode peak"):
        _addon_for_spin(at_150, controller, path)
    at_200 = _addon_for_spin(Run("repetitive/200", spin_hz=200.0, addon={"mode": "repetitive"}), controller, path)
    assert at_200.addon == {"mode": "repetitive", "design_file": str(path)}      # 200 Hz: the 2nd harmonic of 100
    peak = _addon_for_spin(Run("peak/100", spin_hz=100.0, addon={"mode": "peak"}), controller, path)
    assert peak.addon["design_file"] == str(path)                                 # the shipped peaks hold 100 Hz
    off = Run("off/150", spin_hz=150.0, addon={"mode": "off"})
    assert loop_kind(off) == LQGI and _addon_for_spin(off, controller, path) is off


def test_the_matched_period_is_the_fewest_samples_with_the_spin_as_a_harmonic():
    """At 10 kHz: 100 Hz is fs / 100; 150 Hz is no fs / N, but the 3rd harmonic of fs / 200; 137 Hz
    needs 10000 samples, past the 2000 allowed, and is refused with the reason."""
    assert matched_period_samples(100.0, 1e-4) == 100
    assert matched_period_samples(150.0, 1e-4) == 200
    with pytest.raises(NodeStartError, match="spin 137 Hz: no period of up to 2000 samples has it as a harmonic"):
        matched_period_samples(137.0, 1e-4)
