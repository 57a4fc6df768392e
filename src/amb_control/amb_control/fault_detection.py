"""Fault detection of sec. 4.4 (fig. 4.14): a low-gain observer of the identified plant, its
residual filtered through the nominal sensitivity, a threshold; and the watchdogs beside it.

The observer weights only the model: it is the Kalman predictor with no process noise, the
smallest observer gain that stabilizes the open-loop unstable plant (its unstable poles are
mirrored into the unit circle, the stable ones stay where they are). Its residual
``eps_k = y_k - C x_hat_k`` is what the measurements do that the model, driven by the applied
currents, does not; filtered through the nominal output sensitivity ``S = (I + P K_lq)^-1`` of
eq. 2.35 it is weighted by how much of it the loop leaves at the output.

One addition to fig. 4.14, on purpose: a spinning rotor's unbalance and runout are not in the
model (they are what the add-ons exist to cancel) and they dominate the filtered residual at the
spin frequency and its harmonics (about 7 um at 200 Hz, against 0.5 um of the rest on the rig).
They are periodic in the rotor angle, so above ``min_spin_hz`` the detector compares the filtered
residual with its value one revolution earlier (a comb over the revolution, fractional delays by
linear interpolation); a fault changes the residual at once, and the comparison sees the change in
full during the first revolution after it. At standstill the filtered residual is used directly.

Watchdogs (``Watchdogs``): touchdown, non-finite sensors or commands, and current saturation
lasting longer than a set time, judged per sample in simulated time; stale sensor samples and stale
commands are judged in wall time by the node, with the same ``Verdict`` records.

Levels are OK, WARN, FAULT; a FAULT latches until ``reset()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from amb_control.analysis import closed_loop_spectral_radius, feedback_matrices_from_2dof
from amb_control.errors import DesignError
from amb_ident.model_file import SystemMatrices

OK, WARN, FAULT = 0, 1, 2
LEVEL_NAMES = {OK: "OK", WARN: "WARN", FAULT: "FAULT"}


def low_gain_observer_gain(plant: SystemMatrices) -> np.ndarray:
    """Predictor gain L of ``x_{k+1} = A x_k + B u_k + L (y_k - C x_k)`` with only the model
    weighted: the Kalman predictor with no process noise, the smallest gain that stabilizes A.

    It acts on the unstable subspace only: an ordered real Schur form puts the unstable poles first,
    ``A = U [[T11, T12], [0, T22]] U^T``, and the filter Riccati equation with zero process noise
    (measurement weight I, which it does not depend on) is solved for ``(T11, C U_1)`` alone, where
    it has a closed form: with ``X = A (X^-1 + C^T C)^-1 A^T`` (the matrix inversion lemma on the
    Riccati equation), ``Y = X^-1`` solves the Stein equation ``Y = F^T Y F + F^T C^T C F`` with the
    stable ``F = T11^-1``. ``L = U_1 L_1`` mirrors each unstable pole p to 1/conj(p) and leaves
    T22's poles (the stable, lightly damped modes) where they are. (Riccati solvers fail here: with
    zero process noise the equation has the non-stabilizing solution 0 too.)
    """
    A, C = np.asarray(plant.A, float), np.asarray(plant.C, float)
    n, p = A.shape[0], C.shape[0]
    T, U, n_unstable = scipy.linalg.schur(A, output="real", sort=lambda re, im: re * re + im * im > 1.0)
    if n_unstable == 0:
        return np.zeros((n, p))
    T11, U1 = T[:n_unstable, :n_unstable], U[:, :n_unstable]
    C1 = C @ U1
    F = np.linalg.inv(T11)
    Y = scipy.linalg.solve_discrete_lyapunov(F.T, F.T @ C1.T @ C1 @ F)
    Y = 0.5 * (Y + Y.T)
    if np.min(np.linalg.eigvalsh(Y)) <= 1e-12 * np.max(np.abs(Y)):
        raise DesignError("low-gain observer: the unstable modes are not observable from the sensors")
    X = np.linalg.inv(Y)
    L = U1 @ (T11 @ X @ C1.T @ np.linalg.inv(C1 @ X @ C1.T + np.eye(p)))
    rho = float(np.max(np.abs(np.linalg.eigvals(A - L @ C))))
    if not rho < 1.0:
        raise DesignError(f"low-gain observer: A - L C has spectral radius {rho:.6f}, must be below 1")
    return L


def nominal_sensitivity(plant: SystemMatrices, controller_2dof: SystemMatrices) -> SystemMatrices:
    """The output sensitivity ``S = (I + P K_lq)^-1`` (eq. 2.35) as a discrete state-space filter.

    Plain matrices, so the fault monitor starts without python-control (its import is most of a
    node's start-up). The loop ``e = w - P u``, ``u = K_lq e`` from w to e, state ``[x_P; x_K]``:
    ``(I + D_P D_K) e = w - C_P x_P - D_P C_K x_K`` (python-control's ``feedback(I, P K)`` realizes
    the same transfer matrix; ``test_sensitivity_filter_is_eq_2_35`` checks it against eq. 2.35)."""
    K = feedback_matrices_from_2dof(controller_2dof)
    rho = closed_loop_spectral_radius(plant, K)
    if not rho < 1.0:
        raise DesignError(f"the controller does not stabilize the model (spectral radius {rho:.6f})")
    P = SystemMatrices.of(plant)
    p, n_p, n_k = P.noutputs, P.nstates, K.nstates
    E = np.linalg.inv(np.eye(p) + P.D @ K.D)
    Ce = E @ np.hstack([-P.C, -P.D @ K.C])                       # e in terms of [x_P; x_K] ...
    De = E                                                       # ... and of w
    Cu = np.hstack([np.zeros((K.noutputs, n_p)), K.C]) + K.D @ Ce   # u = K_lq e
    A = np.block([[P.A, np.zeros((n_p, n_k))], [np.zeros((n_k, n_p)), K.A]]) + np.vstack([P.B @ Cu, K.B @ Ce])
    B = np.vstack([P.B @ K.D @ De, K.B @ De])
    return SystemMatrices(A, B, Ce, De, P.dt)


@dataclass(frozen=True)
class ResidualDesign:
    """What the residual generator runs: the plant model, the observer gain and the S filter, and
    the model's tip-force input B_w (eq. 2.18) when it has one, through which the observer takes the
    load cell's measured force: a cut or a hammer hit at the tip is then an input the model
    explains, not a fault."""

    plant: SystemMatrices
    L: np.ndarray
    S: SystemMatrices
    tip_input: np.ndarray | None = None

    @classmethod
    def from_controller_file(cls, cf) -> "ResidualDesign":
        """From an LQGi design file's nominal model and controller (``ControllerFile``)."""
        ctrl = SystemMatrices(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts)
        plant = cf.plant_matrices
        return cls(plant, low_gain_observer_gain(plant), nominal_sensitivity(plant, ctrl), cf.tip_input)


@dataclass(frozen=True)
class ResidualSettings:
    """Threshold (m) on the largest axis of the detection signal, and when the detector arms."""

    threshold_m: float = 1.0e-6
    warn_fraction: float = 0.5   # WARN above this fraction of the threshold
    arm_samples: int = 2000      # observer and S filter settle before judging (0.2 s at 10 kHz)
    min_spin_hz: float = 5.0     # below it, no comparison over the revolution


# An observer started from rest on a loop already running corrects only its unstable modes; the
# stable ones keep their initial error for a few of the model's slowest time constants (about 1 s on
# the rig), so a residual restarted mid-run (a late join, lost samples, a new model) is judged only
# after this long.
OBSERVER_SETTLE_S = 1.0


class ResidualDetector:
    """Steps the low-gain observer and the S filter per sample; returns the detection signal."""

    def __init__(self, design: ResidualDesign, settings: ResidualSettings, Ts: float) -> None:
        self.settings, self.Ts = settings, Ts
        self._ring_len = int(math.ceil(1.0 / (settings.min_spin_hz * Ts))) + 2
        self._use(design)
        self.reset()

    def _use(self, design: ResidualDesign) -> None:
        self.design = design
        P, S = design.plant, design.S
        self._A, self._B, self._C = (np.asarray(m, float) for m in (P.A, P.B, P.C))
        self._L = np.asarray(design.L, float)
        self._Bw = None if design.tip_input is None else np.asarray(design.tip_input, float)
        # [x_S'; rf] = MS [x_S; eps]
        self._MS = np.block([[np.asarray(S.A, float), np.asarray(S.B, float)],
                             [np.asarray(S.C, float), np.asarray(S.D, float)]])
        self._nS = S.nstates
        self._p = self._C.shape[0]

    def reset(self) -> None:
        """Start from rest, as at the loop's sample 0 (judged after ``settings.arm_samples``)."""
        self._x = np.zeros(self._A.shape[0])
        self._restart_filter(self.settings.arm_samples)
        self.samples = 0
        self.value = 0.0
        self.eps = np.zeros(self._p)

    def _restart_filter(self, arm_samples: int) -> None:
        self._xs = np.zeros(self._nS + self._p)
        self._ring = np.zeros((self._ring_len, self._p))
        self._stored = 0                 # revolution ring entries from the present S
        self._arm_left = arm_samples     # samples still to settle before judging
        self.filtered = np.zeros(self._p)

    def restart(self) -> None:
        """Start from rest on a loop already running (a late join, samples lost): judged after
        ``OBSERVER_SETTLE_S`` (or ``settings.arm_samples`` if longer)."""
        self.reset()
        self._arm_left = max(self.settings.arm_samples, int(round(OBSERVER_SETTLE_S / self.Ts)))

    def change_design(self, design: ResidualDesign) -> bool:
        """Judge from the next sample on against ``design``: the stabilizer swapped controllers, so
        S (eq. 2.35) changed and perhaps the nominal model. S's state and the revolution ring
        restart and the detector re-arms after ``settings.arm_samples``; the observer keeps its
        state if the model is the same (returns True), else it restarts from rest and the detector
        re-arms as after a late join (``restart``)."""
        P, old = design.plant, (self._A, self._B, self._C, self._L)
        same = all(np.array_equal(np.asarray(m, float), o)
                   for m, o in zip((P.A, P.B, P.C, design.L), old)) and (
            (design.tip_input is None) == (self._Bw is None)
            and (self._Bw is None or np.array_equal(np.asarray(design.tip_input, float), self._Bw)))
        self._use(design)
        if same:
            self._restart_filter(self.settings.arm_samples)
        else:
            self.restart()
        return same

    @property
    def armed(self) -> bool:
        """Judged only once the observer and S have settled and a slowest revolution is stored."""
        return self._arm_left < 0 and self._stored > self._ring_len

    def step(self, y: np.ndarray, u: np.ndarray, spin_hz: float, tip_force=None) -> float:
        """Take y_k (m), the current command u_k answering it (A), the spin rate and the load
        cell's tip force over [t_k, t_k+1] (N, V and W; used when the model has B_w); return the
        detection signal of sample k (m, largest axis)."""
        x = self._x
        eps = y - self._C @ x
        self._x = self._A @ x + self._B @ u + self._L @ eps
        if self._Bw is not None and tip_force is not None:
            self._x += self._Bw @ np.asarray(tip_force, dtype=float)
        xs = self._xs
        xs[self._nS:] = eps
        out = self._MS @ xs
        xs[:self._nS] = out[:self._nS]
        rf = out[self._nS:]
        i = self.samples % self._ring_len
        self._ring[i] = rf
        if spin_hz >= self.settings.min_spin_hz and self._stored >= self._ring_len:
            lag = 1.0 / (spin_hz * self.Ts)       # samples per revolution
            j = int(lag)
            frac = lag - j
            a = self._ring[(i - j) % self._ring_len]
            b = self._ring[(i - j - 1) % self._ring_len]
            signal = rf - ((1.0 - frac) * a + frac * b)
        else:
            signal = rf
        self.eps, self.filtered = eps, rf
        self.samples += 1
        self._stored = min(self._stored + 1, self._ring_len + 1)
        self._arm_left -= 1
        self.value = float(np.max(np.abs(signal)))
        return self.value


@dataclass(frozen=True)
class Verdict:
    """One check's judgement of one sample."""

    code: str
    level: int
    value: float
    threshold: float
    detail: str
    frequency_hz: float = 0.0  # of an oscillation the check found (chatter); 0 when none


@dataclass(frozen=True)
class WatchdogSettings:
    """Per-sample watchdogs (simulated time)."""

    current_limit_a: float = 9.0      # |control current| treated as saturated
    saturation_time_s: float = 0.005  # saturation longer than this is a FAULT


@dataclass
class Watchdogs:
    """Touchdown, non-finite values and lasting current saturation, per sample."""

    settings: WatchdogSettings
    Ts: float
    _saturated_since: int | None = field(default=None, init=False)

    def reset(self) -> None:
        self._saturated_since = None

    def step(self, k: int, y: np.ndarray, u: np.ndarray | None, touchdown: bool) -> list[Verdict]:
        out = []
        if touchdown:
            out.append(Verdict("touchdown", FAULT, 1.0, 0.0, f"sample {k}: the rotor touches a backup bearing"))
        if not np.all(np.isfinite(y)):
            out.append(Verdict("non_finite_sensor", FAULT, 1.0, 0.0, f"sample {k}: non-finite sensor values {list(y)}"))
        if u is None:
            return out
        if not np.all(np.isfinite(u)):
            out.append(Verdict("non_finite_command", FAULT, 1.0, 0.0, f"sample {k}: non-finite command {list(u)}"))
            return out
        peak = float(np.max(np.abs(u)))
        s = self.settings
        if peak >= s.current_limit_a:
            if self._saturated_since is None:
                self._saturated_since = k
            lasted = (k - self._saturated_since + 1) * self.Ts
            level = FAULT if lasted > s.saturation_time_s else WARN
            out.append(Verdict("current_saturation", level, lasted, s.saturation_time_s,
                               f"sample {k}: control current {peak:.3g} A at the limit {s.current_limit_a:g} A "
                               f"for {lasted * 1e3:.1f} ms (limit {s.saturation_time_s * 1e3:g} ms)"))
        else:
            self._saturated_since = None
        return out


class FaultLatch:
    """The monitor's overall level: the worst verdict since the last reset; FAULT latches."""

    def __init__(self) -> None:
        self.level = OK
        self.first_fault: Verdict | None = None
        self.fault_sample: int | None = None

    def update(self, k: int, verdicts: list[Verdict]) -> Verdict | None:
        """Fold in sample k's verdicts; returns the verdict that latched a FAULT, once."""
        latched = None
        worst = max((v.level for v in verdicts), default=OK)
        if self.level != FAULT:
            if worst == FAULT:
                latched = next(v for v in verdicts if v.level == FAULT)
                self.first_fault, self.fault_sample = latched, k
            self.level = worst
        return latched

    def reset(self) -> None:
        self.level = OK
        self.first_fault = None
        self.fault_sample = None


def residual_verdict(k: int, value: float, settings: ResidualSettings) -> Verdict | None:
    """The residual check of sample k (None while the detector is not armed or all is well)."""
    if value > settings.threshold_m:
        return Verdict("residual", FAULT, value, settings.threshold_m,
                       f"sample {k}: filtered residual {value * 1e6:.3g} um above the threshold "
                       f"{settings.threshold_m * 1e6:.3g} um: the plant no longer behaves like its model")
    if value > settings.warn_fraction * settings.threshold_m:
        return Verdict("residual", WARN, value, settings.threshold_m,
                       f"sample {k}: filtered residual {value * 1e6:.3g} um, "
                       f"{value / settings.threshold_m:.0%} of the threshold")
    return None


def detection_signal(design: ResidualDesign, settings: ResidualSettings, Ts: float, positions: np.ndarray,
                     currents: np.ndarray, spin_hz: np.ndarray, tip_force: np.ndarray | None = None) -> np.ndarray:
    """The detection signal of a recorded run (m per sample; zero before the detector arms), as the
    monitor node computes it sample by sample (with the load cell's ``tip_force`` when given)."""
    det = ResidualDetector(design, settings, Ts)
    out = np.zeros(len(positions))
    for k in range(len(positions)):
        value = det.step(positions[k], currents[k], float(spin_hz[k]), None if tip_force is None else tip_force[k])
        out[k] = value if det.armed else 0.0
    return out


def calibrated_threshold(peaks_m: dict[str, float], margin: float) -> float:
    """The residual threshold: ``margin`` times the largest clean peak of the calibration runs."""
    if not peaks_m:
        raise DesignError("threshold calibration needs at least one clean run")
    if not margin > 1.0:
        raise DesignError(f"margin {margin!r}: must be above 1 (the threshold sits above every clean peak)")
    return margin * max(peaks_m.values())
