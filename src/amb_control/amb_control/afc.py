"""Adaptive feedforward compensation of the synchronous disturbance and its harmonics (ch. 5).

The AFC adds to the stabilized loop's reference the correction of eq. 5.12-5.13,
``c = sum_h a_h sin(h theta) + b_h cos(h theta)``, with theta the encoder angle, and adapts the
Fourier weights so as to minimize ``J = e'e`` (eq. 5.2) with ``e = u`` (inertial balancing: least
current, least housing vibration) or ``e = y`` (geometric centering).

- ``CorrectionLoop``: the LQGi's closed loop from the correction to u and to y, whose responses are
  T of eq. 5.7 (``T = S C_2`` for u, ``S P C_2`` for y, both with the sample of computation delay
  the rig has).
- ``TransferGrid``: T on a uniform frequency grid, interpolated linearly at the present frequency
  (eq. 5.22-5.23), as the design file stores it.
- ``AdaptiveFeedforward``: the runtime, eq. 5.11 in its steady-state form discretized by eq. 5.21,
  with the sign that descends (eq. 5.8 as printed ascends): in complex form, with the weights
  ``C_h = b_h - j a_h``, ``C_h <- C_h - mu Ts T_h^H e_k e^{-j h theta_k}``; the SISO variant of
  eq. 5.14 takes ``T = I``.
- ``equivalent_loop``: the LTI equivalent of eq. 5.15-5.19 in discrete time, exact for the
  discretized law at a constant spin: with ``X_k = C_k e^{j h theta_k}``,
  ``X_{k+1} = e^{j h Omega Ts} (X_k - mu Ts T^H e_k)`` and ``c_k = Re X_k``, closed with the
  correction loop. Its poles give stability and the convergence rate (eq. 5.20); its S and T the
  sensitivity peaks of figs. 5.4-5.8.

Plain numpy: the add-on node builds and checks an AFC without python-control.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from amb_control.errors import DesignError
from amb_control.state_views import StateViews

TWO_PI = 2.0 * math.pi
OBJECTIVES = ("u", "y")
COUPLINGS = ("mimo", "siso")
#: An AFC pole this close to |z| = 1 counts as unstable: the law must converge, not merely hold
#: (the smallest gains ``max_stable_gain`` tries move the poles by about 1e-10).
STABILITY_MARGIN = 1e-13


@dataclass(frozen=True)
class CorrectionLoop:
    """The stabilized loop seen from the add-on's correction c (m): ``x+ = A x + B c``, ``u = C_u x``,
    ``y = C_y x`` (states: plant, then LQGi). Built from a plant (the identified model or the rig's
    linearization) and the LQGi's 2-DOF matrices (inputs ``[y; r - y]``, eq. 2.33)."""

    A: np.ndarray
    B: np.ndarray
    C_u: np.ndarray
    C_y: np.ndarray
    Ts: float

    @classmethod
    def of(cls, plant_A, plant_B, plant_C, plant_D, Ac, Bc, Cc, Ts: float) -> CorrectionLoop:
        """``plant_*``: current (first p inputs) to sensors (first p outputs) with its delay; the
        LQGi is strictly proper (``u_k = C_c x_k``), so c_k first moves u_{k+1}."""
        Bc = np.asarray(Bc, float)
        p = Bc.shape[1] // 2
        Ap = np.asarray(plant_A, float)
        Bp = np.asarray(plant_B, float)[:, :p]
        Cp = np.asarray(plant_C, float)[:p]
        Dp = np.asarray(plant_D, float)[:p, :p]
        Ac, Cc = np.asarray(Ac, float), np.asarray(Cc, float)
        By, Be = Bc[:, :p], Bc[:, p:]
        n, nc = Ap.shape[0], Ac.shape[0]
        Cy = np.hstack([Cp, Dp @ Cc])                         # y = Cp x + Dp Cc xc
        A = np.block([[Ap, Bp @ Cc], [np.zeros((nc, n)), Ac]])
        A[n:] += (By - Be) @ Cy                                # xc+ = Ac xc + By y + Be (c - y)
        B = np.vstack([np.zeros((n, p)), Be])
        Cu = np.hstack([np.zeros((p, n)), Cc])
        return cls(A, B, Cu, Cy, float(Ts))

    @classmethod
    def of_controller(cls, cf) -> CorrectionLoop:
        """The loop of a controller file on its own design model (``ControllerFile``)."""
        P = cf.plant_matrices
        return cls.of(P.A, P.B, P.C, P.D, cf.Ac, cf.Bc, cf.Cc, cf.Ts)

    @property
    def p(self) -> int:
        return self.B.shape[1]

    def output(self, objective: str) -> np.ndarray:
        """The output rows of ``e`` (eq. 5.7): ``C_u`` for ``u``, ``C_y`` for ``y``."""
        check_choice(objective, OBJECTIVES, "objective")
        return self.C_u if objective == "u" else self.C_y

    def response(self, freqs_hz, objective: str) -> np.ndarray:
        """``T(e^{j 2 pi f Ts})`` of eq. 5.7, ``(nf, p, p)``: from c to e."""
        C = self.output(objective)
        # one eigendecomposition serves every frequency: T = C V (zI - L)^-1 V^-1 B
        lam, V = np.linalg.eig(self.A)
        left, right = C @ V, np.linalg.solve(V, self.B)
        z = np.exp(1j * TWO_PI * np.asarray(freqs_hz, float) * self.Ts)
        return np.einsum("ik,fk,kj->fij", left, 1.0 / (z[:, None] - lam[None, :]), right)

    def spectral_radius(self) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.A))))


def check_choice(value: str, choices: Sequence[str], name: str) -> None:
    if value not in choices:
        raise DesignError(f"{name}: got {value!r}; accepted: {', '.join(map(repr, choices))}")


@dataclass(frozen=True)
class TransferGrid:
    """T of eq. 5.7 at ``0, step_hz, 2 step_hz, ...`` (``values``: ``(nf, p, p)`` complex), read by
    linear interpolation between the two nodes around a frequency (eq. 5.22-5.23)."""

    step_hz: float
    values: np.ndarray
    _nodes: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def of_loop(cls, loop: CorrectionLoop, objective: str, step_hz: float, top_hz: float) -> TransferGrid:
        if not step_hz > 0 or not top_hz > step_hz:
            raise DesignError(f"grid: step {step_hz} Hz and top {top_hz} Hz must satisfy 0 < step < top")
        nf = int(math.ceil(top_hz / step_hz)) + 1
        return cls(float(step_hz), loop.response(np.arange(nf) * step_hz, objective))

    @property
    def top_hz(self) -> float:
        return (len(self.values) - 1) * self.step_hz

    def _blend(self, f_hz: float) -> tuple[int, float]:
        if not 0.0 <= f_hz <= self.top_hz:
            raise DesignError(f"frequency {f_hz:g} Hz is outside the grid 0 to {self.top_hz:g} Hz")
        x = f_hz / self.step_hz
        node = min(int(x), len(self.values) - 2)
        return node, (node + 1) - x    # alpha = (w_{l+1} - w) / delta_w, l = node

    def gradient_nodes(self, coupling: str) -> tuple[np.ndarray, np.ndarray]:
        """The gradient's direction at each node, normalized: ``N = T^H / sigma_max(T)^2`` (MIMO)
        or ``I / sigma_max(T)`` (SISO), ``(nf, p, p)``, and the step to the next node,
        ``N_l - N_{l+1}``; computed once per coupling."""
        cached = self._nodes.get(coupling)
        if cached is None:
            sigma = np.linalg.norm(self.values, ord=2, axis=(1, 2))
            if coupling == "siso":
                nodes = np.eye(self.values.shape[1])[None] / sigma[:, None, None] + 0j
            else:
                nodes = self.values.conj().transpose(0, 2, 1) / (sigma * sigma)[:, None, None]
            cached = self._nodes[coupling] = (nodes, nodes[:-1] - nodes[1:])
        return cached

    def gradient_at(self, freqs_hz, coupling: str) -> np.ndarray:
        """``gradient_nodes`` interpolated at each of ``freqs_hz`` as eq. 5.22-5.23 interpolates T:
        ``alpha N_l + (1 - alpha) N_{l+1} = N_{l+1} + alpha (N_l - N_{l+1})``, ``(len(freqs), p, p)``."""
        nodes, steps = self.gradient_nodes(coupling)
        node, alpha = self.nodes_of(freqs_hz)
        return nodes[node + 1] + alpha[:, None, None] * steps[node]

    def nodes_of(self, freqs_hz) -> tuple[np.ndarray, np.ndarray]:
        """The node l below each frequency and its alpha (eq. 5.23)."""
        x = np.asarray(freqs_hz, float) / self.step_hz
        if np.any(x < 0) or np.any(x > len(self.values) - 1 + 1e-9):
            raise DesignError(f"frequencies {np.asarray(freqs_hz)} Hz: outside the grid 0 to {self.top_hz:g} Hz")
        node = np.minimum(x.astype(int), len(self.values) - 2)
        return node, node + 1 - x

    def at(self, f_hz: float) -> np.ndarray:
        """Eq. 5.22 with alpha of eq. 5.23: ``alpha T(w_l) + (1 - alpha) T(w_{l+1})``."""
        node, alpha = self._blend(f_hz)
        return alpha * self.values[node] + (1.0 - alpha) * self.values[node + 1]

    def interpolation_error(self, loop: CorrectionLoop, objective: str) -> float:
        """The largest error of eq. 5.22 halfway between nodes, relative to the largest ``sigma(T)``
        there: what the grid spacing costs."""
        mid = (np.arange(len(self.values) - 1) + 0.5) * self.step_hz
        exact = loop.response(mid, objective)
        approx = 0.5 * (self.values[:-1] + self.values[1:])
        err = np.linalg.norm(exact - approx, ord=2, axis=(1, 2))
        return float(np.max(err) / np.max(np.linalg.norm(exact, ord=2, axis=(1, 2))))


@dataclass(frozen=True)
class AfcSettings:
    """One AFC setting: the objective (``u`` or ``y``, eq. 5.7), the harmonics of the encoder angle
    (1 is the spin), the learning gain mu of eq. 5.11 (1/s, normalized: ``gradient_map``), the coupling
    (``mimo``: eq. 5.11 with T; ``siso``: eq. 5.14, T = I) and the spin band (Hz) in which it
    adapts; outside it the weights are held."""

    objective: str = "u"
    harmonics: tuple[int, ...] = (1,)
    gain: float = 50.0
    coupling: str = "mimo"
    band_hz: tuple[float, float] = (30.0, 520.0)

    def __post_init__(self) -> None:
        check_choice(self.objective, OBJECTIVES, "afc.objective")
        check_choice(self.coupling, COUPLINGS, "afc.coupling")
        h = self.harmonics
        if not h or any(not isinstance(x, int) or isinstance(x, bool) or x < 1 for x in h) or len(set(h)) != len(h):
            raise DesignError(f"afc.harmonics: got {list(h)}; accepted: distinct integers >= 1 (1 is the spin)")
        if not (isinstance(self.gain, (int, float)) and math.isfinite(self.gain) and self.gain > 0):
            raise DesignError(f"afc.gain: got {self.gain!r}; accepted: a finite number > 0")
        lo, hi = self.band_hz
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            raise DesignError(f"afc.band_low_hz, afc.band_high_hz: got {lo:g} and {hi:g} Hz; accepted: "
                              "0 < afc.band_low_hz < afc.band_high_hz")

    def frequencies(self, spin_hz: float) -> np.ndarray:
        return np.asarray(self.harmonics, float) * spin_hz


def gradient_map(grid: TransferGrid, settings: AfcSettings, freqs_hz, Ts: float) -> np.ndarray:
    """What multiplies ``e_k e^{-j h theta_k}`` in one update of the weights (eq. 5.11, 5.21) at each
    of ``freqs_hz``: ``mu Ts T^H / sigma_max(T)^2`` (MIMO) or ``mu Ts I / sigma_max(T)`` (SISO,
    eq. 5.14), interpolated between the grid's nodes (eq. 5.22). The normalization by sigma_max(T)
    makes mu a rate in 1/s whatever the objective (T in A/m for u, m/m for y) and the spin: this
    rig's sigma_max(T_u) falls 12-fold from 100 to 500 Hz, so an unnormalized mu adapts about 150
    times slower at 500 Hz than at 100 Hz. At one frequency it is a positive factor on mu, so no verdict of sec.
    5.4 changes. ``(len(freqs), p, p)``."""
    return grid.gradient_at(freqs_hz, settings.coupling) * (settings.gain * Ts)


class AdaptiveFeedforward(StateViews):
    """Runs the AFC of eq. 5.11-5.13 (discretized by eq. 5.21) one sample per ``step()``.

    ``step(y_k, r_k, sample=...)`` takes sample k's encoder angle and spin and, for ``e = u``, the
    current u_k answering it; it updates the weights with e_k at the angle of k and returns the
    correction for k+1 at the angle the rotor will have then. ``grid`` is T for the setting's
    objective. The weights ``C_h = b_h - j a_h`` are ``weights``."""

    def __init__(self, grid: TransferGrid, settings: AfcSettings, Ts: float) -> None:
        top = max(settings.harmonics) * settings.band_hz[1]
        if top > grid.top_hz:
            raise DesignError(f"afc: harmonic {max(settings.harmonics)} at {settings.band_hz[1]:g} Hz is "
                              f"{top:g} Hz, beyond the design's grid (to {grid.top_hz:g} Hz)")
        self.settings = settings
        self.grid = grid
        self.Ts = float(Ts)
        p = grid.values.shape[1]
        m = len(settings.harmonics)
        self._h = np.asarray(settings.harmonics, float)
        self._harmonics = tuple(settings.harmonics)
        self._rot = np.zeros((m, 1), complex)   # e^{-j h theta_k}
        self._ahead = np.zeros(m, complex)      # e^{+j h theta_{k+1}}
        self._step_re = np.zeros(2 * m * p)     # mu Ts T^H e, real and imaginary parts interleaved
        self._c = np.zeros(p, complex)
        self._shape = (m, p)
        self._make_views()
        self._advance = TWO_PI * self.Ts
        self.weights = np.zeros((m, p), complex)
        self._spin = math.nan            # the spin of the cached map
        # mu Ts T_h^H per harmonic, stacked, with each row's real and imaginary parts interleaved:
        # its product with the real e_k, read as complex, is T^H e without a cast to complex
        self._M = np.zeros((2 * m * p, p))
        self._node_key: tuple = ()
        self._n_nodes, self._grid_step = len(grid.values), grid.step_hz
        self._lo, self._hi = settings.band_hz
        self._use_u = settings.objective == "u"
        self._e = np.zeros(p)
        self.held_samples = 0            # samples outside the band (weights held)

    _VIEWS = ("_step", "_c_re")

    def _make_views(self) -> None:
        self._step = self._step_re.view(complex).reshape(self._shape)
        self._c_re = self._c.real

    def reset(self) -> None:
        self.weights[:] = 0.0
        self._spin = math.nan
        self.held_samples = 0

    def _update_map(self, spin: float) -> None:
        """``gradient_map`` per harmonic at this spin (kept while the spin holds); the nodes around
        each harmonic are fetched only when the spin crosses one, as they do every few hundred
        samples on a run-up. The band lies inside the grid (checked at construction), so the
        nodes are found without ``nodes_of``'s checks: plain floats, a few harmonics."""
        last = self._n_nodes - 2
        x = [h * spin / self._grid_step for h in self.settings.harmonics]
        node = tuple(min(int(v), last) for v in x)
        if node != self._node_key:
            nodes, steps = self.grid.gradient_nodes(self.settings.coupling)
            scale = self.settings.gain * self.Ts
            index = np.asarray(node)
            self._upper, self._step_to = nodes[index + 1] * scale, steps[index] * scale
            self._node_key = node
        alpha = np.array([n + 1 - v for n, v in zip(node, x)])
        # the same sum as gradient_map: N_{l+1} + alpha (N_l - N_{l+1}), times mu Ts
        M = (self._upper + alpha[:, None, None] * self._step_to).reshape(-1, self._M.shape[1])
        self._M[0::2], self._M[1::2] = M.real, M.imag
        self._spin = spin

    def step(self, y, r=None, out: np.ndarray | None = None, sample=None) -> np.ndarray:
        """Take y_k, r_k and ``sample`` (``encoder_angle``, ``spin_hz``, ``currents``); return c_{k+1}."""
        if sample is None:
            raise DesignError("afc: step needs the sample's encoder angle and spin (sample=)")
        if self._use_u:
            e = sample.currents
        elif r is None:
            e = y
        else:
            e = self._e
            np.subtract(y, r, out=e)   # centering about the commanded position
        theta, spin = sample.encoder_angle, sample.spin_hz
        rot, ahead = self._rot, self._ahead
        ahead_angle = theta + self._advance * spin
        for i, h in enumerate(self._harmonics):   # a few scalars: cheaper than numpy's exp
            rot[i, 0] = complex(math.cos(h * theta), -math.sin(h * theta))
            ahead[i] = complex(math.cos(h * ahead_angle), math.sin(h * ahead_angle))
        if self._lo <= spin <= self._hi:
            if spin != self._spin:
                self._update_map(spin)
            # C_h <- C_h - mu Ts T_h^H e e^{-j h theta} (eq. 5.11, 5.21, descending), in place
            np.dot(self._M, e, out=self._step_re)
            step = self._step          # the complex view of _step_re, (harmonics, p)
            np.multiply(step, rot, out=step)
            np.subtract(self.weights, step, out=self.weights)
        else:
            self.held_samples += 1
        np.dot(ahead, self.weights, out=self._c)   # eq. 5.12-5.13 at theta_{k+1}
        if out is None:
            return self._c.real.copy()
        out[:] = self._c_re
        return out

    def fourier_weights(self) -> tuple[np.ndarray, np.ndarray]:
        """``(a, b)`` of eq. 5.6, each ``(harmonics, p)``: the sine and cosine weights (fig. 5.10)."""
        return -self.weights.imag.copy(), self.weights.real.copy()


# --- the LTI equivalent (sec. 5.2) -----------------------------------------------------------------

def _afc_matrices(grid: TransferGrid, settings: AfcSettings, spin_hz: float, Ts: float):
    """The discretized law at a constant spin as an LTI system from e to c (module docstring):
    per harmonic the states ``[Re X; Im X]``, ``x+ = R (x + G e)``, ``c = Re X``."""
    p = grid.values.shape[1]
    m = len(settings.harmonics)
    A = np.zeros((2 * p * m, 2 * p * m))
    B = np.zeros((2 * p * m, p))
    C = np.zeros((p, 2 * p * m))
    eye = np.eye(p)
    maps = gradient_map(grid, settings, settings.frequencies(spin_hz), Ts)
    for i, f in enumerate(settings.frequencies(spin_hz)):
        M = maps[i]
        G = np.vstack([-M.real, -M.imag])                   # -mu Ts T^H e, split into Re and Im
        w = TWO_PI * f * Ts
        R = np.block([[math.cos(w) * eye, -math.sin(w) * eye], [math.sin(w) * eye, math.cos(w) * eye]])
        s = slice(2 * p * i, 2 * p * (i + 1))
        A[s, s] = R
        B[s] = R @ G
        C[:, 2 * p * i:2 * p * i + p] = eye
    return A, B, C


def equivalent_loop(loop: CorrectionLoop, grid: TransferGrid, settings: AfcSettings, spin_hz: float) -> np.ndarray:
    """The state matrix of the correction loop closed by the LTI equivalent (fig. 5.2); the loop's
    states first, then the AFC's. ``grid`` is what the AFC runs (its interpolated T), ``loop`` the
    plant it runs on: the design model, or the rig at that spin for the truth."""
    Aa, Ba, Ca = _afc_matrices(grid, settings, spin_hz, loop.Ts)
    return np.block([[loop.A, loop.B @ Ca], [Ba @ loop.output(settings.objective), Aa]])


@dataclass(frozen=True)
class Convergence:
    """The AFC's poles at one spin: ``stable`` when every closed-loop pole is inside |z| = 1;
    ``rate_per_s`` the decay rate of the slowest AFC pole (eq. 5.20 in discrete time, the poles
    followed from the internal model's e^{+-j w Ts} as mu grows), ``time_s`` = ln(20) / rate,
    the time to 95 % of the converged correction (inf if unstable)."""

    spin_hz: float
    stable: bool
    spectral_radius: float
    rate_per_s: float
    time_s: float


def convergence(loop: CorrectionLoop, grid: TransferGrid, settings: AfcSettings, spin_hz: float,
                steps: int = 24) -> Convergence:
    """Stability and the convergence rate of the LTI equivalent at ``spin_hz`` (sec. 5.2.1)."""
    from scipy.optimize import linear_sum_assignment

    p = loop.p
    w = TWO_PI * settings.frequencies(spin_hz) * loop.Ts
    poles = np.concatenate([np.repeat(np.exp(1j * w), p), np.repeat(np.exp(-1j * w), p)])
    ev = None
    # follow the AFC's poles from mu ~ 0 (where they sit on the internal model's) to mu
    for mu in np.geomspace(settings.gain * 1e-6, settings.gain, steps):
        ev = np.linalg.eigvals(equivalent_loop(loop, grid, replace(settings, gain=float(mu)), spin_hz))
        _, cols = linear_sum_assignment(np.abs(poles[:, None] - ev[None, :]))
        poles = ev[cols]
    rho = float(np.max(np.abs(ev)))
    slowest = float(np.max(np.abs(poles)))
    rate = -math.log(slowest) / loop.Ts if slowest < 1.0 else -math.inf
    stable = rho < 1.0 - STABILITY_MARGIN
    return Convergence(float(spin_hz), stable, rho, rate,
                       math.log(20.0) / rate if stable and rate > 0 else math.inf)


def is_stable(loop: CorrectionLoop, grid: TransferGrid, settings: AfcSettings, spin_hz: float) -> bool:
    """Whether the LTI equivalent at ``spin_hz`` has every pole inside |z| = 1 (sec. 5.2.1)."""
    ev = np.linalg.eigvals(equivalent_loop(loop, grid, settings, spin_hz))
    return bool(np.max(np.abs(ev)) < 1.0 - STABILITY_MARGIN)


def band_speeds(settings: AfcSettings, step_hz: float) -> np.ndarray:
    """The spins at which a setting is checked: its band, both ends included, every ``step_hz``."""
    lo, hi = settings.band_hz
    n = int(math.ceil((hi - lo) / step_hz)) + 1
    return np.linspace(lo, hi, max(n, 2))


def first_unstable_spin(loop: CorrectionLoop, grid: TransferGrid, settings: AfcSettings,
                        step_hz: float) -> float | None:
    """The lowest spin of the band (checked every ``step_hz``) where the LTI equivalent is unstable,
    or None: what the add-on node refuses a setting for."""
    for spin in band_speeds(settings, step_hz):
        if not is_stable(loop, grid, settings, float(spin)):
            return float(spin)
    return None


def max_stable_gain(loop: CorrectionLoop, grid: TransferGrid, settings: AfcSettings, spin_hz: float,
                    rel_tol: float = 0.02) -> float:
    """The largest mu (1/s, ``gradient_map``) below which the LTI equivalent is stable at
    ``spin_hz`` (bisection on log mu to ``rel_tol``, from 1e-3 to 1e6 1/s: a mu of 1/Ts moves the
    weights by their own size in one sample), 0 if it is unstable at 1e-3 1/s already: unstable
    for every gain there."""
    def stable(mu: float) -> bool:
        return is_stable(loop, grid, replace(settings, gain=mu), spin_hz)
    lo, hi = 1e-3, 1e6
    if not stable(lo):
        return 0.0
    if stable(hi):
        return hi
    a, b = math.log(lo), math.log(hi)
    while b - a > math.log1p(rel_tol):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if stable(math.exp(mid)) else (a, mid)
    return math.exp(a)


def sensitivity_peaks(loop: CorrectionLoop, grid: TransferGrid, settings: AfcSettings, spin_hz: float,
                      freqs_hz) -> tuple[np.ndarray, np.ndarray]:
    """``sigma_max`` of the equivalent loop's sensitivity ``S = (I + T K)^-1`` and complementary
    sensitivity ``I - S`` at ``freqs_hz`` (sec. 5.2.2, figs. 5.4-5.8), with K the LTI equivalent
    from e to -c and T the design's."""
    Aa, Ba, Ca = _afc_matrices(grid, settings, spin_hz, loop.Ts)
    z = np.exp(1j * TWO_PI * np.asarray(freqs_hz, float) * loop.Ts)
    T = loop.response(freqs_hz, settings.objective)
    eye = np.eye(Aa.shape[0])
    K = np.stack([-(Ca @ np.linalg.solve(zi * eye - Aa, Ba)) for zi in z])
    S = np.linalg.inv(np.eye(loop.p) + T @ K)
    return np.linalg.norm(S, ord=2, axis=(1, 2)), np.linalg.norm(np.eye(loop.p) - S, ord=2, axis=(1, 2))


def synchronous_phasor(signal: np.ndarray, angle: np.ndarray, harmonic: int = 1) -> np.ndarray:
    """Each column's component at ``harmonic`` times the encoder angle as the phasor
    ``2/N sum x_k e^{-j h theta_k}`` over the samples given (whole revolutions): ``b - j a`` for
    ``x = a sin(h theta) + b cos(h theta)``, the convention of the weights (eq. 5.6)."""
    x = np.asarray(signal, float)
    rot = np.exp(-1j * harmonic * np.asarray(angle, float))
    return 2.0 / len(rot) * (rot @ x.reshape(len(rot), -1))


def lock_in(signal: np.ndarray, angle: np.ndarray, harmonic: int = 1) -> np.ndarray:
    """The amplitude of each column's component at ``harmonic`` times the encoder angle (a lock-in
    over the samples given, whole revolutions): ``|synchronous_phasor|``."""
    return np.abs(synchronous_phasor(signal, angle, harmonic))


def whole_revolutions(angle: np.ndarray) -> slice:
    """The longest leading span of ``angle`` (rad, wrapped to [0, 2 pi)) that holds whole revolutions."""
    wraps = np.flatnonzero(np.diff(np.asarray(angle, float)) < -math.pi) + 1
    if len(wraps) < 2:
        raise DesignError("lock-in: fewer than one whole revolution in the record")
    return slice(int(wraps[0]), int(wraps[-1]))


def decay_rate(signal: np.ndarray, angle: np.ndarray, rev_samples: int, Ts: float, harmonic: int = 1,
               floor_factor: float = 3.0) -> float:
    """The decay rate (1/s) of a synchronous component after an AFC is switched on: the amplitude
    over all columns of ``lock_in`` per block of ``rev_samples`` (whole revolutions), its log fitted
    by least squares from the first block to the last before it falls to ``floor_factor`` times the
    converged level (the median of the last third, the noise's share of a block)."""
    n = len(angle) // rev_samples
    if n < 6:
        raise DesignError(f"decay rate: {n} blocks of {rev_samples} samples; need at least 6")
    amp = np.array([np.linalg.norm(lock_in(signal[i * rev_samples:(i + 1) * rev_samples],
                                           angle[i * rev_samples:(i + 1) * rev_samples], harmonic))
                    for i in range(n)])
    floor = float(np.median(amp[-(n // 3):]))
    below = np.flatnonzero(amp < floor_factor * floor)
    end = int(below[0]) if len(below) else n
    if end < 3:
        raise DesignError("decay rate: the component is within the noise after two blocks; nothing to fit")
    t = (np.arange(end) + 0.5) * rev_samples * Ts
    slope = np.polyfit(t, np.log(amp[:end]), 1)[0]
    return float(-slope)
