"""Receding-horizon adaptive control (sec. 7.1-7.4): the finite-horizon gains of eq. 7.3-7.14 on
the closed loop G of the LQGi (reference to output, eq. 2.34), the adaptive prediction of their
non-causal part by an FIR Q(z) adapted with the multichannel lattice (eq. 7.15-7.16, fig. 7.4),
and the analysis of eq. 7.24.

The add-on's plant is G with state x: x_{k+1} = A x_k + B c_k, e_k = C x_k + w_k, where c is the
add-on's correction and w the output disturbance as the LQGi alone leaves it (eq. 7.2). Since G is
the model the correction runs through, the open-loop observer x^ driven by c is G's state, and
w^_k = (y_k - r_k) - C x^_k is the disturbance estimate (fig. 7.2).

**The gains, with the printed solution corrected.** Over the horizon h, from a decision time j,
e = O_x x_j + H_x u + w (eq. 7.6) with e = [e_{j+1}; ...; e_{j+h}], u = [c_j; ...; c_{j+h-1}],
O_x = [CA; CA^2; ...; CA^h] (eq. 7.8 starts at C, but e starts at j + 1) and H_x the block Toeplitz
matrix of the Markov parameters CA^(i-1-l) B (eq. 7.9). The terminal state x_{j+h} = A^h x_j +
[A^(h-1) B ... B] u, so Q_f^(1/2) x_{j+h} = Q_f^(1/2) A^h x_j + H_f u with H_f = Q_f^(1/2) [A^(h-1) B
... B] (eq. 7.10-7.11 print C in place of Q_f^(1/2)). Setting dJ/du = 0 in eq. 7.12:

    u = -(H_x' H_x + H_f' H_f + I (x) R)^-1 [(H_x' O_x + H_f' Q_f^(1/2) A^h) x_j + H_x' w]

(eq. 7.14 omits R, Q_f^(1/2) and the sign). The receding horizon applies the first block:
c_j = -K_x x_j - K_w w with w = [w_{j+1}; ...; w_{j+h}] (eq. 7.4).

**The terminal weight.** Q_f = q P with P solving A' P A - P + C' C = 0, the cost of G's free
response after the horizon (G is stable: the LQGi's loop), so that at q = 1 the finite-horizon cost
is the infinite-horizon cost of a correction that stops at j + h. That is the stabilizing choice
for an unstable plant; on G it keeps the correction from exciting G's slow modes and so keeps it
from cancelling anything (eq. 7.24 at most 20 dB down at q = 1 on the add-on pair's loop, against
60 dB at 350 Hz with q = 0). The default is q = 0: the receding horizon re-optimizes every sample,
and the design checks that A - B K_x is stable.

**The prediction.** The add-on answers y_k with c_{k+1}, so the term it needs at k is
v_{k+1} = K_w [w_{k+2}; ...; w_{k+h+1}], h + 1 samples past the newest estimate. The latest term it
can compute is v_{k-h} = K_w [w^_{k-h+1}; ...; w^_k]; the lattice adapts Q on the pair (regressor
from w^_{k-h-1}, target v_{k-h}) and applies it to the regressor from w^_k (eq. 7.15-7.16:
``MultichannelLattice.filter``), which predicts v_{k+1}. With adaptation off the lattice stops
adapting and goes on predicting with the filter it has.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from amb_control.addon_runtime import deliver
from amb_control.disturbance_prediction import DisturbancePrediction, PredictiveAddon
from amb_control.errors import DesignError
from amb_control.lattice_rls import LatticeSettings


@dataclass(frozen=True)
class RhacSettings:
    """The design's ``horizon`` h (samples), ``input_weight`` R = r I on the correction (against
    the error's identity: the correction runs through a loop 30-60 dB down in the spin band, so r
    is small) and ``terminal_weight`` q, Q_f = q times the free response's cost (module docstring;
    0: none). Defaults: ``design rhac`` and the README say why."""

    horizon: int = 10
    input_weight: float = 1e-11
    terminal_weight: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.horizon, int) or isinstance(self.horizon, bool) or not 1 <= self.horizon <= 100:
            raise DesignError(f"RhacSettings.horizon: {self.horizon!r}; accepted: an integer in [1, 100] samples")
        for name in ("input_weight", "terminal_weight"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 0.0 <= value < 1e6):
                raise DesignError(f"RhacSettings.{name}: {value!r}; accepted: [0, 1e6)")


@dataclass(frozen=True)
class RhacGains:
    """K_x (p x n) and K_w (p x h p) of eq. 7.4 for the model (A, B, C)."""

    K_x: np.ndarray
    K_w: np.ndarray
    horizon: int


def stacked_matrices(A: np.ndarray, B: np.ndarray, C: np.ndarray, h: int):
    """O_x (h p x n), H_x (h p x h m) and the terminal map [A^(h-1) B ... B] (n x h m), A^h of
    eq. 7.6-7.11 (O_x from CA: module docstring)."""
    n, m = B.shape
    p = C.shape[0]
    powers = [np.eye(n)]
    for _ in range(h):
        powers.append(A @ powers[-1])
    O_x = np.vstack([C @ powers[i] for i in range(1, h + 1)])
    markov = [C @ powers[i] @ B for i in range(h)]          # CA^i B
    H_x = np.zeros((h * p, h * m))
    for i in range(h):            # row block i: e_{j+i+1}
        for j in range(i + 1):    # column block j: the correction j samples on
            H_x[i * p:(i + 1) * p, j * m:(j + 1) * m] = markov[i - j]
    terminal = np.hstack([powers[h - 1 - j] @ B for j in range(h)])
    return O_x, H_x, terminal, powers[h]


def rhac_gains(A, B, C, settings: RhacSettings = RhacSettings()) -> RhacGains:
    """The receding-horizon gains (module docstring): the first block of the stacked solution."""
    A, B, C = (np.asarray(x, float) for x in (A, B, C))
    h, m = settings.horizon, B.shape[1]
    O_x, H_x, terminal, Ah = stacked_matrices(A, B, C, h)
    if settings.terminal_weight > 0.0:
        from scipy.linalg import solve_discrete_lyapunov

        if np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
            raise DesignError("RHAC: the model G is not stable, so the free response's cost does not exist")
        Q_f = settings.terminal_weight * solve_discrete_lyapunov(A.T, C.T @ C)
        vals, vecs = np.linalg.eigh(0.5 * (Q_f + Q_f.T))
        root = (vecs * np.sqrt(np.clip(vals, 0.0, None))).T   # Q_f = root' root
    else:
        root = np.zeros((0, len(A)))
    H_f = root @ terminal
    M = H_x.T @ H_x + H_f.T @ H_f + settings.input_weight * np.eye(h * m)
    rhs_x = H_x.T @ O_x + H_f.T @ (root @ Ah)
    try:
        gain = np.linalg.solve(M, np.hstack([rhs_x, H_x.T]))
    except np.linalg.LinAlgError:
        raise DesignError("RHAC: H_x' H_x + H_f' H_f + R is singular; give the input a weight (input_weight > 0)") from None
    n = len(A)
    return RhacGains(gain[:m, :n], gain[:m, n:], h)


def delayed_inverse_sensitivity(A, B, C, gains: RhacGains, freqs_hz, Ts: float) -> np.ndarray:
    """sigma_max of eq. 7.24 on ``freqs_hz``: with the disturbance's future known (ideal
    prediction), e = (I + G U F z^h) w, where U maps the predicted term v to c (fig. 7.3: the state
    feedback on the observer) and F(z) = sum_i K_w,i z^(i-h) is the causal form of K_w w (eq. 7.15).
    |z^-h I + G U F| is that sensitivity, the "delayed inverse" error (small where G U F inverts
    z^-h)."""
    A, B, C = (np.asarray(x, float) for x in (A, B, C))
    p, n = C.shape[0], A.shape[0]
    m = B.shape[1]
    h = gains.horizon
    Acl = A - B @ gains.K_x
    out = np.empty(len(freqs_hz))
    Kw = gains.K_w.reshape(m, h, p)
    for i, f in enumerate(freqs_hz):
        z = np.exp(2j * math.pi * f * Ts)
        G = C @ np.linalg.solve(z * np.eye(n) - A, B)
        U = gains.K_x @ np.linalg.solve(z * np.eye(n) - Acl, B) - np.eye(m)
        F = sum(Kw[:, j, :] * z ** (j + 1 - h) for j in range(h))   # K_w,j multiplies w_{j+1}
        out[i] = np.linalg.norm(z ** (-h) * np.eye(p) + G @ U @ F, 2)
    return out


class RecedingHorizonAddon(PredictiveAddon):
    """The RHAC add-on's runtime (module docstring): ``step(y_k, r_k)`` returns c_{k+1}; the
    estimate, the lattice and the in-place switch of adaptation are ``DisturbancePrediction``'s."""

    def __init__(self, G, gains: RhacGains, lattice: LatticeSettings, adapting: bool = True) -> None:
        m = gains.K_x.shape[0]
        if lattice.outputs != m:
            raise DesignError(f"RHAC: the lattice has {lattice.outputs} outputs; the correction has {m}")
        self.prediction = DisturbancePrediction(G, gains.horizon + 1, lattice, adapting)
        self._Kx = np.ascontiguousarray(gains.K_x)
        self._Kw = np.ascontiguousarray(gains.K_w)
        self.horizon = gains.horizon
        self._c = np.zeros(m)

    def reset(self) -> None:
        self.prediction.reset()
        self._c[:] = 0.0

    def step(self, y, r=None, out: np.ndarray | None = None, sample=None) -> np.ndarray:
        """Take y_k and r_k (m); return c_{k+1} (m). ``sample`` is not needed (no encoder)."""
        pred = self.prediction
        window = pred.estimate(y, r)                       # w^_{k-h-1} .. w^_k
        v_next = pred.predict(window, self._Kw @ window[2:].ravel())   # target v_{k-h}; v^_{k+1}
        x_next = pred.advance(self._c)
        c = -(self._Kx @ x_next) - v_next
        self._c = c
        return deliver(c, out)
