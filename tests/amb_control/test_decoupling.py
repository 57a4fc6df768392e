"""Decoupling adaptive control (sec. 7.5): the delayed inverse of eq. 7.27 for the add-on pair's
loop, the robust and aggressive inverses compared as figs. 7.22-7.24 do (eq. 7.30, eq. 7.31, the
inverse's gain), the refusal of a design that breaks eq. 7.25, and the runtime on the exact
model."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from amb_control.errors import AmbControlError, DesignError


def test_the_robust_inverse_trades_matching_for_gain_against_the_aggressive_one(prediction_files, addon_file):
    """Eq. 7.30 with the robust inverse: at least 15 dB down to 350 Hz (measured 23.6 at 150 Hz,
    18.7 at 350) and back to 0 dB from 1 kHz; the aggressive one matches better (at least 30 dB
    down at 350 Hz; measured 37) and pays with gain where the model is not known: at 1 kHz at
    least 10 dB more (fig. 7.24; measured 86.6 against 106 dB). Eq. 7.31 peaks far below 1 for
    both against this model's W_r, which bounds the standstill model's error only (module
    docstring of ``amb_control.decoupling``)."""
    from amb_control.addon_analysis import lqgi_closed_loop
    from amb_control.addons.plugin import load_design_pair
    from amb_control.decoupling import PRESETS, design_inverse, matching_error, robustness
    from amb_ident.error_bound import frequency_response

    robust = prediction_files["decoupling_figures"]
    err = robust["matching_error_db"]
    assert err["150"] <= -15.0 and err["350"] <= -15.0 and err["1000"] >= -1.0, err
    assert robust["robust_peak"] < 1.0 and robust["robust_margin"] == pytest.approx(1.0 - robust["robust_peak"])
    cf, model = load_design_pair(str(addon_file["model"]), str(addon_file["controller"]))
    G = lqgi_closed_loop(cf)
    F, _ = design_inverse(G, PRESETS["aggressive"])
    assert 20 * np.log10(matching_error(G, F, 10, [350.0])[0]) <= -30.0
    gain = 20 * np.log10(np.linalg.norm(frequency_response(F, [1000.0])[0], 2))
    assert gain >= robust["inverse_gain_db"]["1000"] + 10.0, (gain, robust["inverse_gain_db"])
    assert np.max(robustness(G, F, model.error_bound, np.arange(10.0, 5000.0, 10.0))) < 1.0


def test_a_design_breaking_eq_7_25_is_refused_by_the_node_with_the_margin(prediction_files, tmp_path):
    """A file recording a robustness peak of 1.2 (sealed, as a design against a larger W_r would
    write it) loads, but ``require_live`` (what the add-on node runs before a design goes live)
    refuses it with the peak, where and the margin."""
    from amb_control.addons.decoupling import PLUGIN, load_decoupling_design, save_decoupling_design

    design = load_decoupling_design(prediction_files["decoupling"])
    bad = save_decoupling_design(tmp_path / "bad.npz", dataclasses.replace(design, robust_peak=1.2, robust_peak_hz=180.0))
    loaded = PLUGIN.load(bad)
    with pytest.raises(AmbControlError, match=r"breaks eq\. 7\.25 .* peaks at 1\.200 at 180 Hz, margin -0\.200"):
        PLUGIN.require_live(loaded, bad)
    PLUGIN.require_live(design, prediction_files["decoupling"])   # the real one passes


def test_on_the_exact_model_the_line_falls_as_eq_7_30_says(prediction_files):
    """The plant is G itself with a 2 um line at 350 Hz: after 0.5 s the line is down by eq. 7.30
    at 350 Hz within 3 dB (a perfect d + 1-step prediction leaves the matching error; measured
    within 1 dB)."""
    from amb_control.addons.decoupling import PLUGIN, load_decoupling_design

    design = load_decoupling_design(prediction_files["decoupling"])
    addon = PLUGIN.runtime(design, PLUGIN.default_values())
    G, n = design.G, 6000
    w = 2e-6 * np.sin(2 * np.pi * 350.0 * 1e-4 * np.arange(n)[:, None] + np.array([0.0, 1.6, 0.3, 1.9]))
    x, c = np.zeros(len(G.A)), np.zeros(4)
    y = np.empty((n, 4))
    for i in range(n):
        y[i] = G.C @ x + w[i]
        c_next = addon.step(y[i])
        x = G.A @ x + G.B @ c
        c = c_next
    left = 20 * np.log10(np.sqrt(np.mean(y[5000:] ** 2, axis=0)) / np.sqrt(np.mean(w[5000:] ** 2, axis=0)))
    ideal = prediction_files["decoupling_figures"]["matching_error_db"]["350"]
    assert np.all(left <= ideal + 3.0), (left, ideal)


def test_weights_out_of_range_are_refused_naming_the_field():
    from amb_control.decoupling import InverseWeights

    with pytest.raises(DesignError, match=r"delay: 0; accepted: an integer in \[1, 100\]"):
        InverseWeights(delay=0)
    with pytest.raises(DesignError, match=r"alpha: 0.0; accepted: \[1e-09, 1000\]"):
        InverseWeights(alpha=0.0)
