"""Receding-horizon adaptive control (sec. 7.1-7.4): the stacked solution of eq. 7.6-7.14 (as
corrected in ``amb_control.rhac``) against a direct least-squares minimization of the cost of
eq. 7.3, the design's checks and defaults on the add-on pair's loop (eq. 7.24), and the runtime on
the exact model, where the only error left is the prediction's."""

from __future__ import annotations

import numpy as np
import pytest

from amb_control.errors import DesignError
from amb_control.lattice_rls import LatticeSettings
from amb_control.rhac import RecedingHorizonAddon, RhacSettings, rhac_gains, stacked_matrices


def _random_stable(rng, n=6, m=2, p=3):
    A = rng.standard_normal((n, n))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n))


@pytest.mark.parametrize("terminal", [0.0, 1.0])
def test_the_gains_are_the_first_block_of_the_minimizer_of_eq_7_3(terminal):
    """For a random stable (A, B, C), state x_j and future disturbance w, c_j = -K_x x_j - K_w w
    equals the first block of argmin |e|^2 + r |u|^2 + x_h' Q_f x_h computed by least squares on
    the simulated response itself (not the stacked matrices), to 1e-9: the printed eq. 7.14
    (without R, Q_f^1/2 and the sign) would fail this."""
    from scipy.linalg import solve_discrete_lyapunov

    rng = np.random.default_rng(1)
    A, B, C = _random_stable(rng)
    h, r = 6, 0.3
    settings = RhacSettings(horizon=h, input_weight=r, terminal_weight=terminal)
    gains = rhac_gains(A, B, C, settings)
    x0, w = rng.standard_normal(6), rng.standard_normal(h * 3)
    Q_f = terminal * solve_discrete_lyapunov(A.T, C.T @ C)

    def residual(u):
        x, e = x0, []
        for i in range(h):
            x = A @ x + B @ u[2 * i:2 * i + 2]
            e.append(C @ x + w[3 * i:3 * i + 3])
        vals, vecs = np.linalg.eigh(Q_f)
        return np.concatenate(e + [np.sqrt(r) * u, (vecs * np.sqrt(np.clip(vals, 0, None))).T @ x])

    # the residual is affine in u: its Jacobian column by column, then one least-squares solve
    r0 = residual(np.zeros(2 * h))
    J = np.column_stack([residual(np.eye(2 * h)[i]) - r0 for i in range(2 * h)])
    u = np.linalg.lstsq(J, -r0, rcond=None)[0]
    np.testing.assert_allclose(-gains.K_x @ x0 - gains.K_w @ w, u[:2], atol=1e-9, rtol=0)


def test_the_stacked_response_starts_one_sample_on():
    """O_x's first block is CA (eq. 7.8 prints C, but e starts at j + 1) and H_x's diagonal CB."""
    rng = np.random.default_rng(2)
    A, B, C = _random_stable(rng)
    O_x, H_x, terminal, Ah = stacked_matrices(A, B, C, 4)
    np.testing.assert_allclose(O_x[:3], C @ A)
    np.testing.assert_allclose(H_x[3:6, 2:4], C @ B)
    np.testing.assert_allclose(H_x[:3, 2:], 0.0)
    np.testing.assert_allclose(terminal[:, -2:], B)
    np.testing.assert_allclose(Ah, np.linalg.matrix_power(A, 4))


def test_the_defaults_on_the_add_on_pairs_loop(prediction_files, addon_file):
    """Eq. 7.24 with the defaults (h = 30, R = 1e-9): at least 45 dB down at 350 Hz (measured
    53.2) and within 1 dB of 0 dB at 1 kHz (measured -0.1: no inversion where the model of a
    spinning rotor is not known); A - B K_x stable. A short horizon with a large R makes A - B K_x
    unstable (h = 5, R = 1e-7: radius 1.03), and the design refuses it with the radius."""
    from amb_control.addons.rhac import design_rhac

    figures = prediction_files["rhac_figures"]
    assert figures["delayed_inverse_db"]["350"] <= -45.0 and figures["delayed_inverse_db"]["1000"] >= -1.0, figures
    assert figures["feedback_spectral_radius"] < 1.0
    with pytest.raises(DesignError, match=r"A - B K_x has spectral radius 1\.0\d+"):
        design_rhac(str(addon_file["model"]), str(addon_file["controller"]), "/nonexistent/x.npz",
                    settings=RhacSettings(horizon=5, input_weight=1e-7))


def test_on_the_exact_model_only_the_prediction_error_is_left(prediction_files):
    """The plant is G itself (no model error) with a 2 um line at 350 Hz on every output: after
    0.5 s the line is at least 40 dB down (measured 45.5-46.7). Eq. 7.24 says 53 dB for a perfect
    prediction; what is left is the lattice's error predicting the line h + 1 = 31 samples ahead.
    Switching the adaptation off in place leaves the correction continuous: the step at the
    switch is no larger than the largest step before it."""
    from amb_control.addons.rhac import PLUGIN, load_rhac_design

    design = load_rhac_design(prediction_files["rhac"])
    addon = PLUGIN.runtime(design, PLUGIN.default_values())
    G = design.G
    n = 8000
    k = np.arange(n)
    w = 2e-6 * np.sin(2 * np.pi * 350.0 * 1e-4 * k[:, None] + np.array([0.0, 1.6, 0.3, 1.9]))
    x, c = np.zeros(len(G.A)), np.zeros(4)
    y, corrections = np.empty((n, 4)), np.empty((n, 4))
    for i in range(n):
        if i == 6000:
            assert addon.can_retune({"adapt": False}) and not addon.can_retune({"order": 4})
            addon.retune({"adapt": False})
        y[i] = G.C @ x + w[i]
        corrections[i] = c
        c_next = addon.step(y[i])
        x = G.A @ x + G.B @ c
        c = c_next
    left = np.sqrt(np.mean(y[5000:6000] ** 2, axis=0)) / np.sqrt(np.mean(w[5000:6000] ** 2, axis=0))
    assert np.all(20 * np.log10(left) <= -40.0), 20 * np.log10(left)
    steps = np.max(np.abs(np.diff(corrections, axis=0)), axis=1)
    assert steps[6000:6005].max() <= steps[5000:6000].max(), (steps[6000:6005], steps[5000:6000].max())


def test_settings_out_of_range_are_refused_naming_the_field():
    with pytest.raises(DesignError, match=r"horizon: 0; accepted: an integer in \[1, 100\]"):
        RhacSettings(horizon=0)
    with pytest.raises(DesignError, match=r"input_weight: -1; accepted: \[0, 1e6\)"):
        RhacSettings(input_weight=-1)
    A, B, C = _random_stable(np.random.default_rng(0), 4, 2, 2)
    gains = rhac_gains(A, B, C, RhacSettings(horizon=3, input_weight=1.0))
    with pytest.raises(DesignError, match="the lattice has 3 outputs; the correction has 2"):
        RecedingHorizonAddon(type("G", (), {"A": A, "B": B, "C": C})(), gains,
                             LatticeSettings(channels=2, outputs=3))
