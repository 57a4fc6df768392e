"""Excitation signals (sec. 2.3, eq. 2.9) and the experiment plan: spectra, periods, determinism, checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from amb_driver.disturbances import half_sine_pulse_samples
from amb_ident.excitation import (
    ExcitationError,
    ExcitationSettings,
    Ramped,
    ShapedNoise,
    excitation_signal,
    m_sequence,
    multisine_frequencies,
    reference_block,
    spectral_shape,
)
from amb_ident.experiment_plan import ExperimentPlan, ExperimentSpec, default_plan
from amb_ident.hammer import HammerImpulses

TS = 1e-4


def _spectrum(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.fft.rfftfreq(x.shape[0], TS), np.abs(np.fft.rfft(x, axis=0))


# -- PRBS -------------------------------------------------------------------------------------------


def test_prbs_is_plus_minus_amplitude_with_a_flat_spectrum_to_its_band():
    # Clock = sample rate (band 2.5 kHz: divider 1): an m-sequence's DFT over its period is flat at
    # every bin but DC, |X_k|^2 = N + 1, to rounding.
    s = ExcitationSettings(signal="prbs", amplitude_m=3e-6, band_hz=(10.0, 2500.0), duration_s=4.0)
    x = reference_block(excitation_signal(s), 32767)
    assert set(np.unique(x)) == {-3e-6, 3e-6}
    _, X = _spectrum(x / 3e-6)
    np.testing.assert_allclose(X[1:] ** 2, 32768.0, rtol=1e-9)
    # The four channels read shifted copies: uncorrelated over a period (-1/N off the peak).
    c = (x / 3e-6).T @ (x / 3e-6) / 32767
    assert np.allclose(np.diag(c), 1.0) and np.max(np.abs(c - np.diag(np.diag(c)))) <= 1.0 / 32767 + 1e-12
    # Held chips (band 500 Hz: divider 8): sinc^2 is within 3 dB of its low-frequency level up to
    # the band's edge, averaged over third-octave bands to smooth the line-by-line scatter.
    s = dataclasses.replace(s, band_hz=(10.0, 500.0))
    gen = excitation_signal(s)
    assert gen.divider == 8
    x = reference_block(gen, 8 * 32767)[:, 0]
    f, X = _spectrum(x)
    low = np.mean(X[(f > 5) & (f < 50)] ** 2)
    edge = np.mean(X[(f > 450) & (f <= 500)] ** 2)
    assert 10 * np.log10(edge / low) > -3.0
    assert 10 * np.log10(np.mean(X[(f > 1200) & (f < 1300)] ** 2) / low) < -10.0


def test_m_sequence_has_its_length_and_balance():
    seq = m_sequence()
    assert seq.size == 2**15 - 1 and np.sum(seq) == 1.0  # one more +1 than -1


# -- multisine (eq. 2.9) ------------------------------------------------------------------------------


def test_multisine_has_energy_only_at_its_lines_and_repeats_every_period():
    P = 5000
    s = ExcitationSettings(signal="multisine", amplitude_m=4e-6, band_hz=(10.0, 2500.0), channel=2,
                           duration_s=4 * P * TS, lines=120, period_samples=P)
    gen = excitation_signal(s)
    x = reference_block(gen, 3 * P)
    assert np.all(x[:, [0, 1, 3]] == 0)
    np.testing.assert_array_equal(x[:P], x[P:2 * P])  # periodic (eq. 2.9 on the period's grid)
    f, X = _spectrum(x[:, 2])  # three whole periods: lines at multiples of 3 bins only
    bins3 = np.rint(gen.design.freqs_hz * 3 * P * TS).astype(int)
    others = np.delete(X, bins3)
    assert np.max(others) < 1e-9 * np.max(X)
    assert np.sqrt(np.mean(x[:, 2] ** 2)) == pytest.approx(4e-6, rel=1e-9)
    assert gen.design.freqs_hz.size == 120 and gen.design.freqs_hz.min() >= 10.0


def test_shaped_multisine_follows_its_shape_and_avoids_the_hum():
    P = 5000
    shape = ((10.0, 1.0), (60.0, 1.0), (2500.0, 1736.0))
    hum = tuple(60.0 * k for k in range(1, 11))
    s = ExcitationSettings(signal="multisine", amplitude_m=0.04, band_hz=(10.0, 2500.0), channel=0,
                           duration_s=2.0, lines=200, period_samples=P, shape=shape, avoid_hz=hum)
    gen = excitation_signal(s)
    f = gen.design.freqs_hz
    assert not np.any(np.min(np.abs(f[:, None] - np.array(hum)[None, :]), axis=1) <= 1.5 / (P * TS) + 1e-9)
    a = gen.design.amplitudes
    np.testing.assert_allclose(a / a[0], spectral_shape(f, shape) / spectral_shape(f[:1], shape), rtol=1e-9)
    # f^2 above 60 Hz (1736 = 41.67^2, rounded): at 2 kHz (2000/60)^2 times the level below 60 Hz
    assert spectral_shape([2000.0], shape)[0] == pytest.approx((2000.0 / 60.0) ** 2, rel=1e-4)
    assert spectral_shape([5.0, 30.0], shape) == pytest.approx([1.0, 1.0])
    assert np.sqrt(np.mean(gen.design.signal ** 2)) == pytest.approx(0.04, rel=1e-9)


def test_multisine_frequencies_are_distinct_bins_in_the_band():
    f = multisine_frequencies(10.0, 2500.0, 60, 10_000, TS)
    assert f.size == 60 and np.all(np.diff(f) > 0) and f[0] >= 10.0 and f[-1] <= 2500.0
    assert np.allclose(f * 10_000 * TS, np.rint(f * 10_000 * TS))


# -- noise --------------------------------------------------------------------------------------------


def test_shaped_noise_is_exactly_band_limited_with_its_rms():
    s = ExcitationSettings(signal="noise", amplitude_m=0.0474, band_hz=(5.0, 4800.0), duration_s=4.0,
                           shape=((5.0, 1.0), (60.0, 1.0), (60.5, 0.0777), (2500.0, 132.6), (4800.0, 132.6)))
    gen = excitation_signal(s)
    assert isinstance(gen, ShapedNoise)
    x = reference_block(gen, 40_000)
    np.testing.assert_allclose(np.sqrt(np.mean(x**2, axis=0)), 0.0474, rtol=1e-12)
    f, X = _spectrum(x)
    outside = (f < 5.0) | (f > 4800.0)
    assert np.max(X[outside]) < 1e-9 * np.max(X)
    # The spectrum follows the shape: per-band RMS ratios (the default plan's design figures,
    # 50 um below 60 Hz, 20 mm at 60-2500 Hz, 43 mm above) within 10 %.
    def band(lo, hi):  # RMS of the part of channel 0 in [lo, hi) (Parseval, one-sided)
        sel = (f >= lo) & (f < hi)
        return np.sqrt(2 * np.sum(X[sel, 0] ** 2)) / x.shape[0]
    r_low, r_mid, r_top = band(5, 60.2), band(60.2, 2500), band(2500, 4801)
    assert r_mid / r_low == pytest.approx(0.02 / 50e-6, rel=0.10)
    assert r_top / r_mid == pytest.approx(0.043 / 0.02, rel=0.10)
    # Channels are independent draws; the same seed gives the same signal, another one not.
    assert abs(np.corrcoef(x[:, 0], x[:, 1])[0, 1]) < 0.05
    np.testing.assert_array_equal(reference_block(excitation_signal(s), 1000), x[:1000])
    other = reference_block(excitation_signal(dataclasses.replace(s, seed=1)), 1000)
    assert not np.allclose(other, x[:1000])
    assert np.array_equal(gen.value(39_999 + 40_000), x[39_999])  # periodic, any order


def test_flat_noise_is_a_band_pass_and_deterministic():
    s = ExcitationSettings(signal="noise", amplitude_m=2e-6, band_hz=(100.0, 1000.0), duration_s=2.0, seed=5)
    x = reference_block(excitation_signal(s), 20_000)
    y = reference_block(excitation_signal(s), 20_000)
    np.testing.assert_array_equal(x, y)
    f, X = _spectrum(x[:, 0])
    inside = np.mean(X[(f > 200) & (f < 800)] ** 2)
    assert np.mean(X[(f > 3000) & (f < 4000)] ** 2) < 1e-3 * inside  # 4th order: > 30 dB down
    assert np.sqrt(np.mean(x**2)) == pytest.approx(2e-6, rel=0.1)


def test_ramp_fades_the_excitation_in_and_out():
    s = ExcitationSettings(signal="noise", amplitude_m=0.01, band_hz=(10.0, 4000.0), duration_s=1.0,
                           shape=((10.0, 1.0), (4000.0, 1.0)), ramp_s=0.05)
    gen = excitation_signal(s)
    assert isinstance(gen, Ramped) and gen.n_ramp == 500
    x = reference_block(gen, 10_000)
    inner = reference_block(gen.inner, 10_000)
    assert abs(x[0, 0]) < 1e-5 * np.max(np.abs(inner)) and np.array_equal(x[5000], inner[5000])
    assert abs(x[-1, 0]) < 1e-5 * np.max(np.abs(inner))
    assert np.all(gen.value(10_000) == 0)
    g = np.array([gen.gain(j) for j in range(500)])
    assert np.all(np.diff(g) > 0) and g[-1] < 1.0


# -- hammer -------------------------------------------------------------------------------------------


def test_hammer_hits_are_periodic_half_sines_with_their_impulse():
    h = HammerImpulses(600.0, 3e-4, axis=1, period=2083, Ts=TS, hits=3)
    assert h.pulse.size == 3 and h.impulse_ns == pytest.approx(2 * 600.0 * 3e-4 / np.pi, rel=1e-12)
    w = h.block(8000)
    assert np.all(w[:, 0] == 0) and h.hit_samples(8000) == [0, 2083, 4166]
    np.testing.assert_array_equal(w[2083:2086, 1], half_sine_pulse_samples(600.0, 3e-4, TS))
    assert np.count_nonzero(w[:, 1]) == 9 and np.all(w[6249:, 1] == 0)
    assert np.array_equal(np.array([h.force(k) for k in range(8000)]), w)


# -- the plan -----------------------------------------------------------------------------------------


def test_default_plan_expands_into_the_records_the_pipeline_needs():
    plan = default_plan()
    recs = plan.expanded(0)
    assert [r.name for r in recs] == ["noise", "multisine_V13", "multisine_W13", "multisine_V24",
                                      "multisine_W24", "hammer_V", "hammer_W"]
    assert [r.channels for r in recs[1:5]] == [(0,), (1,), (2,), (3,)]
    assert recs[0].settings.channel == -1 and recs[1].settings.channel == 0
    assert recs[1].n_samples == 4 * 5000 + 500 and recs[1].period == 5000 and recs[1].discard_periods == 1
    assert recs[5].settings is None and recs[5].hammer().axis == 0 and recs[6].hammer().axis == 1
    # 15.6 s of 10 kHz samples: about a minute on the lockstep ROS graph at ~3000 samples/s.
    assert plan.total_duration_s() == pytest.approx(15.6162, abs=1e-4)
    # The multisine records of one plan share their lines (eq. 2.12 inverts point by point).
    np.testing.assert_array_equal(recs[1].frequencies_hz, recs[4].frequencies_hz)
    # Seeds: the run seed changes the noise, not the multisine.
    a, b = recs[0].excitation(), plan.expanded(1)[0].excitation()
    assert not np.allclose(reference_block(a, 100), reference_block(b, 100))


def test_plan_round_trips_through_a_mapping_and_yaml(tmp_path):
    plan = default_plan()
    again = ExperimentPlan.from_mapping(plan.to_mapping())
    assert again == plan
    import yaml

    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump({"plan": plan.to_mapping()}))
    assert ExperimentPlan.from_yaml(path) == plan


def test_plan_and_settings_errors_name_the_field_and_range(tmp_path):
    def spec(**kw):
        base = dict(name="x", signal="noise", amplitude_m=1e-6, duration_s=1.0)
        base.update(kw)
        return ExperimentPlan(experiments=(ExperimentSpec(**base),))

    cases = (
        (dict(signal="chirp"), r"^experiments\[0\]\.signal: 'chirp' is not one of prbs, .* \(experiment 'x'\)$"),
        (dict(amplitude_m=1e-3), r"amplitude_m: 0.001 m; accepted range \(0, 5e-05\] m for a flat spectrum"),
        (dict(signal="multisine"), "one_at_a_time: a multisine record excites one channel"),
        (dict(channels=(0, 5), one_at_a_time=True), r"channels\[1\]: 5 is outside the accepted range \[0, 3\]"),
        (dict(signal="hammer", channels=(0, 2), one_at_a_time=True), r"channels: \(0, 2\); accepted distinct integers in \[0, 1\]"),
        (dict(channels=(0, 1)), "together means all four"),
        (dict(duration_s=-1.0), r"duration_s: -1.0 is outside the accepted range \(0, 3600\] s"),
        (dict(band_hz=(10.0, 6000.0)), "band_hz.*Nyquist"),
        (dict(shape=((100.0, 1.0), (50.0, 2.0))), "must increase strictly"),
        (dict(signal="prbs", shape=((1.0, 1.0),)), "only a multisine or a noise signal has a spectral shape"),
        (dict(ramp_s=0.9), r"ramp_s: 0.9 s; accepted range \[0, duration_s / 2"),
        (dict(signal="multisine", one_at_a_time=True, channels=(0,), period_s=0.5, ramp_s=0.6),
         "fade-in must fit in its discarded periods"),
        (dict(signal="hammer", one_at_a_time=True, channels=(0,), hammer_peak_force_n=1e5),
         r"hammer_peak_force_n: 100000.0 is outside the accepted range \(0, 5000\] N"),
        (dict(name="a b"), "name: 'a b'"),
    )
    for kw, match in cases:
        with pytest.raises(ExcitationError, match=match):
            spec(**kw).validate()
    with pytest.raises(ExcitationError, match="used twice"):
        ExperimentPlan(experiments=(ExperimentSpec(name="a", signal="prbs"),) * 2).validate()
    with pytest.raises(ExcitationError, match=r"^experiments\[0\]\.gain: unknown key; accepted keys here: amplitude_m"):
        ExperimentPlan.from_mapping({"experiments": [{"name": "a", "signal": "prbs", "gain": 2}]})
    with pytest.raises(ExcitationError, match=r"^speed: unknown key; accepted keys here: Ts, experiments, gap_s, settle_s$"):
        ExperimentPlan.from_mapping({"speed": 1})
    with pytest.raises(ExcitationError, match="settle_s"):
        dataclasses.replace(default_plan(), settle_s=-1.0).validate()
    bad = tmp_path / "bad.yaml"
    bad.write_text("experiments: [{name: a, signal: noise, amplitude_m: 2.0}]\n")
    with pytest.raises(ExcitationError, match=r"bad.yaml:1: experiments\[0\]\.amplitude_m: 2.0 is outside the accepted range \(0, 0.1\] m"):
        ExperimentPlan.from_yaml(bad)
    # Excitation errors are ValueErrors too (the recorder node reports them as parameter errors).
    assert issubclass(ExcitationError, ValueError)
    with pytest.raises(ExcitationError, match="avoid_hz"):
        ExcitationSettings(signal="multisine", channel=0, avoid_hz=(-60.0,))
    with pytest.raises(ExcitationError, match=r"axis: 2; accepted 0 \(V\) or 1 \(W\)"):
        HammerImpulses(100.0, 3e-4, axis=2, period=100, Ts=TS)


def test_plan_file_errors_name_the_line_of_the_field(tmp_path):
    """A range the field carries and one that depends on the experiment (a fade-in longer than the
    record allows) are both reported at their own line of the file, with the experiment's name."""
    path = tmp_path / "plan.yaml"
    path.write_text("plan:\n  experiments:\n    - name: a\n      signal: prbs\n    - name: b\n"
                    "      signal: noise\n      duration_s: 1.0\n      ramp_s: 0.8\n")
    with pytest.raises(ExcitationError, match=rf"^{path}:8: experiments\[1\]\.ramp_s: 0.8 s; accepted range "
                                              r"\[0, duration_s / 2 = 0.5\] s \(experiment 'b'\)$"):
        ExperimentPlan.from_yaml(path)
    path.write_text("plan:\n  gap_s: 0.1\n  settle_s: -2\n")
    with pytest.raises(ExcitationError, match=rf"^{path}:3: settle_s: -2 is outside the accepted range \[0, 3600\] s"):
        ExperimentPlan.from_yaml(path)
