"""The adaptive internal model (ch. 6) offline: the look-ahead notches against eq. 6.1-6.3, the
runtime against the frozen LTI internal model, the lattice estimator's bias and spread, eq. 6.4's
refusals, and geometric centering on the simulated rig at 250 Hz with the LQGi alone, the encoder's
frequency and the estimate, the estimate unchanged when the encoder reads garbage.

The design is the add-on pair's (the rig reduced to 32 states at standstill, with its LQGi); the
simulator has its noise, quantization, runout harmonics, hum and gyroscopics, so the observer and
F run on a plant they do not describe exactly.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from amb_control.adaptive_im import (AdaptiveImSettings, AdaptiveInternalModel, frozen_internal_model,
                                     lookahead_section, notch_radius, peak_response)
from amb_control.addons.adaptive_im import PLUGIN, load_adaptive_im_design
from amb_control.errors import DesignError
from amb_control.frequency_estimation import CascadedNotches, EstimatorSettings
from amb_control.stabilizer import LQGiController
from amb_driver.closed_loop import simulate_closed_loop
from amb_driver.rig import load_rig
from amb_driver.simulator import Simulator
from amb_ident.error_bound import frequency_response

FS = 10_000.0


def test_one_lookahead_notch_is_eq_6_3_and_more_notches_keep_their_zeros_and_relative_degree():
    w, rho = 2 * math.pi * 250.0 / FS, notch_radius(10.0, FS)
    # m = 0: L = (2 (1 - rho) cos w z^-1 + (rho^2 - 1) z^-2) / D (eq. 6.3), so a = -2(1-rho)cos w
    a, b = lookahead_section(w, rho, 0)
    assert a == pytest.approx(-2 * (1 - rho) * math.cos(w), rel=1e-12)
    assert b == pytest.approx(1 - rho * rho, rel=1e-12)
    for m in (0, 3, 10):
        for notches in ((250.0,), (250.0, 100.0), (120.0, 120.0)):
            # L = 1 exactly at every notch (the internal model's infinite gain, eq. 6.2)
            L = peak_response(list(notches), notches, rho, m, FS)
            np.testing.assert_allclose(L, 1.0, atol=1e-9)
            # relative degree m + 1: the first m + 1 taps of L's impulse response vanish; the
            # frozen state space (the analysis's X0 = z^(m+1) L) is biproper
            im = frozen_internal_model(notches, rho, m, 1.0 / FS)
            f = np.array([30.0, 200.0, 777.0])
            z = np.exp(2j * math.pi * f / FS)
            x0 = frequency_response(im.x0, f)[:, 0, 0]
            np.testing.assert_allclose(z ** -(m + 1) * x0, peak_response(f, notches, rho, m, FS), rtol=1e-6)
    # away from the notches the look-ahead changes |L| little (module docstring: a few per cent)
    f = np.arange(1.0, 5000.0, 1.0)
    far = (np.abs(f - 250.0) > 40) & (np.abs(f - 100.0) > 40)
    plain = np.abs(peak_response(f, (250.0, 100.0), rho, 0, FS))[far].max()
    ahead = np.abs(peak_response(f, (250.0, 100.0), rho, 10, FS))[far].max()
    assert abs(ahead - plain) < 0.1 * plain, (plain, ahead)


def test_the_runtime_with_its_frequencies_held_is_the_frozen_internal_model_on_f(adaptive_im_file):
    import control

    design = load_adaptive_im_design(adaptive_im_file["path"])
    F = control.ss(*design.F[:4], design.Ts)
    rng = np.random.default_rng(1)
    e = rng.standard_normal((3000, 4))
    for notches in ((250.0,), (250.0, 100.0)):
        s = AdaptiveImSettings(frequency_source="fixed", frequencies=len(notches), initial_hz=notches,
                               encoder_harmonics=(1,) * len(notches))
        rt = AdaptiveInternalModel(design.F, design.preview, None, s, design.Ts)
        c = np.array([rt.step(-e[k]).copy() for k in range(len(e))])     # y = -e: the error is e
        im = frozen_internal_model(notches, notch_radius(s.width_hz, FS), design.preview, design.Ts)
        lti = control.forced_response(control.series(im.state_space(4), F), T=np.arange(len(e)) * design.Ts,
                                      U=e.T).outputs.T
        # c_{k+1} from e up to k; the LTI's polynomial form of two notches is the worse conditioned
        # of the two (tf -> ss), so the tolerance is relative, 1e-6 of the largest correction
        np.testing.assert_allclose(c[:-1], lti[1:], atol=1e-6 * np.abs(lti).max(), rtol=0)


def test_the_lattice_tracks_one_and_two_lines_without_bias():
    rng = np.random.default_rng(2)
    n = 20000
    t = np.arange(n) / FS
    gains = np.array([1.0, 0.8, 0.5, 0.3])   # one frequency, different amplitudes on the axes
    one = np.sin(2 * math.pi * 180.0 * t)[:, None] * gains + 0.3 * rng.standard_normal((n, 4))
    est = CascadedNotches(EstimatorSettings(), FS, 4, 1, (120.0,))
    f = np.array([est.step(one[k])[0] for k in range(n)])
    # steady state (the last second): the bounds, bias <= 1 Hz, std <= 0.5 Hz, with margin
    assert abs(f[10000:].mean() - 180.0) < 0.1 and f[10000:].std() < 0.5, (f[10000:].mean(), f[10000:].std())
    assert est.std_hz[0] < 0.5
    two = one + 0.6 * np.sin(2 * math.pi * 70.0 * t)[:, None]
    est2 = CascadedNotches(EstimatorSettings(), FS, 4, 2, (150.0, 60.0))
    f2 = np.array([est2.step(two[k]).copy() for k in range(n)])
    # each notch locks onto one line (which one, the start decides); the cascade's bias <= 1 Hz
    np.testing.assert_allclose(np.sort(f2[10000:].mean(axis=0)), (70.0, 180.0), atol=1.0)


def test_settings_outside_eq_6_4_or_malformed_are_refused_with_the_reason(adaptive_im_file):
    design = load_adaptive_im_design(adaptive_im_file["path"])
    values = PLUGIN.default_values()
    with pytest.raises(DesignError, match="break eq. 6.4"):
        PLUGIN.runtime(design, {**values, "band_high_hz": 1500.0})
    with pytest.raises(DesignError, match="adaptive_im.initial_hz: got '100,x'"):
        PLUGIN.runtime(design, {**values, "initial_hz": "100,x"})
    with pytest.raises(DesignError, match="band_high_hz"):
        PLUGIN.runtime(design, {**values, "band_low_hz": 300.0, "band_high_hz": 200.0})
    # a count change alone is taken: the second estimator starts inside the band
    rt = PLUGIN.runtime(design, {**values, "frequencies": 2})
    assert rt.settings.initial_hz[0] == 100.0 and 30.0 < rt.settings.initial_hz[1] < 300.0


class _GarbledEncoder(Simulator):
    """The rig with its encoder reading noise: what an add-on must not depend on without it."""

    def measure(self):
        s = super().measure()
        rng = np.random.default_rng(s.k)
        return dataclasses.replace(s, encoder_angle=float(rng.uniform(0, 2 * math.pi)), spin_hz=float(rng.uniform(0, 900)))


def _centering(adaptive_im_file, source: str | None, n: int = 10000, settle: int = 3000, sim_class=Simulator):
    sim = sim_class(load_rig(), seed=1)
    sim.set_spin(250.0, math.inf)
    controller = LQGiController.from_file(adaptive_im_file["controller"])
    simulate_closed_loop(sim, controller, settle)
    addon, freqs = None, []
    if source is not None:
        addon = PLUGIN.runtime(load_adaptive_im_design(adaptive_im_file["path"]),
                               {**PLUGIN.default_values(), "frequency_source": source, "initial_hz": "200"})
        step = addon.step

        def recorded(y, r=None, out=None, sample=None):
            c = step(y, r, out, sample)
            freqs.append(addon.frequencies_hz[0])
            return c
        addon.step = recorded
    run = simulate_closed_loop(sim, controller, n, addon=addon)
    return run, np.array(freqs)


@pytest.fixture(scope="module")
def centering(adaptive_im_file, addon_file):
    files = {**adaptive_im_file, "controller": addon_file["controller"]}
    return {source: _centering(files, source) for source in (None, "encoder", "estimate")}, files


def test_geometric_centering_at_250_hz_with_the_estimate_is_the_encoders(centering):
    runs, _ = centering
    rms = {s: runs[s][0].rms_um(5000) for s in runs}     # the last 0.5 s of 1 s
    # the LQGi alone leaves the 1x runout and unbalance response: table 6.1's 2.2-4.1 um
    assert np.all(rms[None] > 2.0), rms[None]
    # the internal model takes the line out: <= 1.0 um on every axis (table 6.1: 0.66-0.79), and
    # the estimate within 15 % of the encoder's frequency
    assert np.all(rms["encoder"] <= 1.0) and np.all(rms["estimate"] <= 1.0), rms
    assert np.all(rms["estimate"] <= 1.15 * rms["encoder"]), rms
    f = runs["estimate"][1][5000:]
    assert abs(f.mean() - 250.0) <= 1.0 and f.std() <= 0.5, (f.mean(), f.std())
    assert not any(runs[s][0].touchdown for s in runs)


def test_the_estimate_reads_no_encoder(centering, adaptive_im_file):
    runs, files = centering
    garbled, freqs = _centering(files, "estimate", sim_class=_GarbledEncoder)
    # bit for bit: nothing the estimating add-on computes comes from the encoder
    np.testing.assert_array_equal(garbled.corrections, runs["estimate"][0].corrections)
    np.testing.assert_array_equal(freqs, runs["estimate"][1])
    # and the garbling reaches the add-on: the encoder-updated model is thrown off by it
    thrown, _ = _centering(files, "encoder", n=2000, sim_class=_GarbledEncoder)
    assert not np.array_equal(thrown.corrections, runs["encoder"][0].corrections[:2000])


def test_the_residuals_highpass_is_the_butterworth_it_names():
    """The estimators see the residual high-passed (DC passes every notch and would pull one to the
    band's end): the per-channel filter equals scipy's lfilter of the same design to rounding."""
    import scipy.signal

    from amb_control.frequency_estimation import HighPass

    u = np.random.default_rng(4).standard_normal((2000, 4)) + 3.0     # with an offset
    hp = HighPass(15.0, FS, 4)
    got = np.array([list(hp.step(row.tolist())) for row in u])
    b, a = scipy.signal.butter(2, 15.0, btype="highpass", fs=FS)
    np.testing.assert_allclose(got, scipy.signal.lfilter(b, a, u, axis=0), atol=1e-12)
    assert abs(got[-500:].mean()) < 0.05      # the offset is gone


def test_a_non_finite_current_holds_the_estimates_instead_of_poisoning_the_observer(adaptive_im_file):
    from amb_driver.closed_loop import LoopSample

    design = load_adaptive_im_design(adaptive_im_file["path"])
    rt = PLUGIN.runtime(design, PLUGIN.default_values())
    rng = np.random.default_rng(5)
    for k in range(3000):
        u = np.full(4, np.nan) if k == 1500 else 0.01 * rng.standard_normal(4)
        c = rt.step(1e-6 * rng.standard_normal(4), sample=LoopSample(k, 0.0, 0.0, u))
        assert np.all(np.isfinite(c)) and np.all(np.isfinite(rt.frequencies_hz)), k
    assert rt.skipped_samples == 1
