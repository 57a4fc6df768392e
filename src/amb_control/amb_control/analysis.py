"""Sensitivity, robustness and stability analysis of a feedback loop (sec. 2.5.2).

With ``r = 0`` the 2-DOF controller of eq. 2.33 is the feedback ``u = -K_lq(z) y`` of fig. 2.25.
For a plant ``P`` (4x4, currents to sensors):

- sensitivity ``S = (I + P K_lq)^{-1}`` (eq. 2.35); its largest singular value gives the
  bandwidth (where it first reaches -3 dB) and the peak that ISO 14839-3 grades into zones;
- robust-stability function ``T = lft([[0, I], [P W_r, P]], K_lq) = -K_lq (I + P K_lq)^{-1} P
  W_r`` (eq. 2.36), the input complementary sensitivity times ``W_r``; with the multiplicative
  input uncertainty of eq. 2.14 the loop is robustly stable if ``sigma_max(T) < 1`` at every
  frequency;
- closed-loop stability of ``K_lq`` against a (full-order) truth model: the spectral radius of
  the interconnection, which must be below 1.

Everything takes ``control.StateSpace`` objects; frequencies are in Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Iterable, Sequence

import numpy as np

from amb_control.errors import AnalysisError
from amb_ident.model_file import SystemMatrices

if TYPE_CHECKING:  # imported where a response or a StateSpace is computed: a node's start-up checks need neither
    import control

#: ISO 14839-3 zone limits on the sensitivity peak (linear): A <= 3 (9.5 dB), B <= 4, C <= 5.
ISO_14839_ZONES = (("A", 3.0), ("B", 4.0), ("C", 5.0))


def default_frequency_grid(Ts: float, f_min_hz: float = 1.0, n_log: int = 1500,
                           dense_from_hz: float = 300.0, dense_step_hz: float = 2.0) -> np.ndarray:
    """A grid from ``f_min_hz`` to just below Nyquist: log-spaced, plus a 2 Hz linear grid above
    ``dense_from_hz`` so lightly damped bending-mode peaks are not stepped over."""
    nyq = 0.5 / Ts
    top = nyq * (1 - 1e-4)
    grid = np.concatenate([
        np.logspace(math.log10(f_min_hz), math.log10(top), n_log),
        np.arange(dense_from_hz, top, dense_step_hz),
    ])
    return np.unique(grid)


def controller_from_2dof(controller: control.StateSpace) -> control.StateSpace:
    """``K_lq`` of fig. 2.25 from a controller with inputs ``[y; r - y]`` (eq. 2.33).

    With ``r = 0`` the controller sees ``[y; -y]``, so ``u = (C_1 - C_2) y`` where C_1, C_2 are its
    transfer functions from y and from ``r - y``. ``K_lq = C_2 - C_1`` gives ``u = -K_lq y``,
    the sign convention of eq. 2.35.
    """
    return feedback_matrices_from_2dof(controller).ss()


def feedback_matrices_from_2dof(controller) -> SystemMatrices:
    """``controller_from_2dof`` as plain matrices (any object with A, B, C, D and dt)."""
    B = np.asarray(controller.B, float)
    D = np.asarray(controller.D, float)
    p2 = B.shape[1]
    if p2 % 2:
        raise AnalysisError(f"a 2-DOF controller has an even number of inputs, got {p2}")
    p = p2 // 2
    return SystemMatrices(np.asarray(controller.A, float), B[:, p:] - B[:, :p], np.asarray(controller.C, float),
                          D[:, p:] - D[:, :p], float(controller.dt))


def _feedback_matrices(plant: control.StateSpace, K_lq: control.StateSpace):
    """State matrix of ``y = P u``, ``u = -K_lq y`` (plant state first)."""
    Ap, Bp, Cp, Dp = (np.asarray(m, float) for m in (plant.A, plant.B, plant.C, plant.D))
    Ak, Bk, Ck, Dk = (np.asarray(m, float) for m in (K_lq.A, K_lq.B, K_lq.C, K_lq.D))
    p = Cp.shape[0]
    # u = -Ck xk - Dk y, y = Cp x + Dp u  =>  (I + Dp Dk) y = Cp x - Dp Ck xk
    E = np.linalg.inv(np.eye(p) + Dp @ Dk)
    Cy = E @ np.hstack([Cp, -Dp @ Ck])  # y in terms of [x; xk]
    Cu = -np.hstack([np.zeros((Ck.shape[0], Ap.shape[0])), Ck]) - Dk @ Cy
    A = np.block([[Ap, np.zeros((Ap.shape[0], Ak.shape[0]))],
                  [np.zeros((Ak.shape[0], Ap.shape[0])), Ak]])
    A = A + np.vstack([Bp @ Cu, Bk @ Cy])
    return A


def closed_loop_spectral_radius(plant: control.StateSpace, K_lq: control.StateSpace) -> float:
    """Largest pole modulus of the loop ``u = -K_lq y``; the loop is stable iff it is below 1."""
    _check_pair(plant, K_lq)
    A = _feedback_matrices(plant, K_lq)
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def _check_pair(plant: control.StateSpace, K_lq: control.StateSpace) -> None:
    if plant.dt != K_lq.dt:
        raise AnalysisError(f"plant.dt = {plant.dt} differs from controller dt = {K_lq.dt}")
    if plant.ninputs != K_lq.noutputs or plant.noutputs != K_lq.ninputs:
        raise AnalysisError(
            f"plant is {plant.noutputs}x{plant.ninputs} but the controller is "
            f"{K_lq.noutputs}x{K_lq.ninputs}; take the 4x4 current-to-sensor block of the plant"
        )


def sensitivity_response(plant, K_lq, freqs_hz) -> np.ndarray:
    """``S(e^{jw}) = (I + P K_lq)^{-1}`` (eq. 2.35), shape ``(nf, p, p)``."""
    from amb_ident.error_bound import frequency_response

    _check_pair(plant, K_lq)
    P = frequency_response(plant, freqs_hz)
    K = frequency_response(K_lq, freqs_hz)
    eye = np.eye(P.shape[1])
    return np.linalg.inv(eye + P @ K)


def robust_response(plant, K_lq, error_bound, freqs_hz) -> np.ndarray:
    """``T(e^{jw})`` of eq. 2.36: ``-K_lq (I + P K_lq)^{-1} P W_r``, shape ``(nf, m, m)``.

    This is the lower LFT of ``[[0, I], [P W_r, P]]`` with ``u = -K_lq y``: the signal into the
    uncertainty is u, the one out of it enters through ``P W_r``. ``error_bound=None`` gives
    ``W_r = I`` (the unscaled input complementary sensitivity).
    """
    from amb_ident.error_bound import frequency_response

    _check_pair(plant, K_lq)
    P = frequency_response(plant, freqs_hz)
    K = frequency_response(K_lq, freqs_hz)
    eye = np.eye(P.shape[1])
    T = -K @ np.linalg.solve(eye + P @ K, P)
    if error_bound is not None:
        T = T @ frequency_response(error_bound, freqs_hz)
    return T


def sensitivity_singular_values(plant, K_lq, freqs_hz) -> np.ndarray:
    """All singular values of S (eq. 2.35) per frequency, largest first, shape ``(nf, p)``."""
    return np.linalg.svd(sensitivity_response(plant, K_lq, freqs_hz), compute_uv=False)


def robust_singular_values(plant, K_lq, error_bound, freqs_hz) -> np.ndarray:
    """All singular values of T (eq. 2.36) per frequency, largest first, shape ``(nf, m)``."""
    return np.linalg.svd(robust_response(plant, K_lq, error_bound, freqs_hz), compute_uv=False)


def largest_singular_value(M: np.ndarray) -> np.ndarray:
    """``sigma_max`` of each matrix of a ``(nf, a, b)`` stack."""
    return np.linalg.svd(M, compute_uv=False)[:, 0]


def bandwidth_hz(freqs_hz, s_max) -> float:
    """The frequency where ``sigma_max(S)`` first reaches 1/sqrt(2) (-3 dB), from below.

    Interpolated linearly in log frequency and dB between the two grid points around the
    crossing; ``nan`` if it never does on the grid (e.g. an unstable loop evaluated blindly).
    """
    f = np.asarray(freqs_hz, float)
    s = np.asarray(s_max, float)
    level = 1.0 / math.sqrt(2.0)
    above = np.nonzero(s >= level)[0]
    if above.size == 0:
        return float("nan")
    k = int(above[0])
    if k == 0:
        return float(f[0])
    x0, x1 = math.log(f[k - 1]), math.log(f[k])
    y0, y1 = 20 * math.log10(s[k - 1]), 20 * math.log10(s[k])
    y = 20 * math.log10(level)
    return float(math.exp(x0 + (y - y0) * (x1 - x0) / (y1 - y0)))


def iso_14839_zone(peak: float) -> str:
    """ISO 14839-3 zone of a sensitivity peak (linear): A <= 3, B <= 4, C <= 5, D above."""
    for zone, limit in ISO_14839_ZONES:
        if peak <= limit:
            return zone
    return "D"


@dataclass(frozen=True)
class LoopAnalysis:
    """Figures of one loop (fig. 2.28-2.29) on a frequency grid.

    ``robust_peak`` is ``max sigma_max(T)`` with T of eq. 2.36 including W_r (nan without W_r).
    """

    freqs_hz: np.ndarray
    sensitivity_sv: np.ndarray  # sigma_max(S) per frequency
    robust_sv: np.ndarray | None  # sigma_max(T) per frequency (with W_r), or None
    bandwidth_hz: float
    sensitivity_peak: float
    sensitivity_peak_hz: float
    iso_14839_zone: str
    robust_peak: float
    robust_peak_hz: float
    spectral_radius: float

    def summary(self) -> dict:
        """The scalar figures as a JSON-ready dict."""
        return {
            "bandwidth_hz": self.bandwidth_hz,
            "sensitivity_peak": self.sensitivity_peak,
            "sensitivity_peak_db": 20 * math.log10(self.sensitivity_peak),
            "sensitivity_peak_hz": self.sensitivity_peak_hz,
            "iso_14839_zone": self.iso_14839_zone,
            "robust_peak": self.robust_peak,
            "robust_peak_hz": self.robust_peak_hz,
            "nominal_spectral_radius": self.spectral_radius,
        }


def robust_peak(plant: control.StateSpace, K_lq: control.StateSpace, error_bound: control.StateSpace,
                freqs_hz: np.ndarray | None = None) -> tuple[float, float, np.ndarray]:
    """``max sigma_max(T)`` with T of eq. 2.36 including W_r, the frequency (Hz) where it occurs, and
    ``sigma_max(T)`` per frequency; the loop is robustly stable against W_r if the peak is below 1."""
    f = default_frequency_grid(float(plant.dt)) if freqs_hz is None else np.asarray(freqs_hz, float)
    t_sv = largest_singular_value(robust_response(plant, K_lq, error_bound, f))
    i_t = int(np.argmax(t_sv))
    return float(t_sv[i_t]), float(f[i_t]), t_sv


def analyze_loop(plant: control.StateSpace, K_lq: control.StateSpace,
                 error_bound: control.StateSpace | None = None,
                 freqs_hz: np.ndarray | None = None) -> LoopAnalysis:
    """Bandwidth, sensitivity peak and zone, robust peak (eq. 2.35-2.36) and stability."""
    f = default_frequency_grid(float(plant.dt)) if freqs_hz is None else np.asarray(freqs_hz, float)
    s_sv = largest_singular_value(sensitivity_response(plant, K_lq, f))
    i_s = int(np.argmax(s_sv))
    if error_bound is not None:
        r_peak, r_hz, t_sv = robust_peak(plant, K_lq, error_bound, f)
    else:
        t_sv, r_peak, r_hz = None, float("nan"), float("nan")
    return LoopAnalysis(
        freqs_hz=f, sensitivity_sv=s_sv, robust_sv=t_sv,
        bandwidth_hz=bandwidth_hz(f, s_sv), sensitivity_peak=float(s_sv[i_s]),
        sensitivity_peak_hz=float(f[i_s]), iso_14839_zone=iso_14839_zone(float(s_sv[i_s])),
        robust_peak=r_peak, robust_peak_hz=r_hz,
        spectral_radius=closed_loop_spectral_radius(plant, K_lq),
    )


@dataclass(frozen=True)
class SpeedStability:
    """Closed-loop stability of a controller against the truth at one spin speed."""

    speed_hz: float
    spectral_radius: float

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0


def current_to_sensor_block(sys: control.StateSpace, n: int = 4) -> control.StateSpace:
    """The first ``n`` inputs (control currents) to the first ``n`` outputs (sensors)."""
    import control

    return control.ss(sys.A, np.asarray(sys.B)[:, :n], np.asarray(sys.C)[:n],
                      np.asarray(sys.D)[:n, :n], sys.dt)


def stability_over_speeds(K_lq: control.StateSpace, truth_at: Callable[[float], control.StateSpace],
                          speeds_hz: Iterable[float]) -> list[SpeedStability]:
    """Spectral radius of ``K_lq`` in feedback with ``truth_at(speed)`` at each speed.

    ``truth_at`` returns the truth's linearization; if it has more channels than the controller
    (the rig's tip input and outputs), its current-to-sensor block is used.
    """
    out = []
    for s in speeds_hz:
        P = truth_at(float(s))
        if P.ninputs != K_lq.noutputs or P.noutputs != K_lq.ninputs:
            P = current_to_sensor_block(P, K_lq.noutputs)
        out.append(SpeedStability(float(s), closed_loop_spectral_radius(P, K_lq)))
    return out


def parse_speeds(text: str) -> list[float]:
    """``"0:700:50"`` (start:stop:step, stop included) or ``"0,200,700"`` to a list of Hz."""
    text = text.strip()
    usage = f"speeds {text!r}: expected start:stop:step (e.g. 0:700:50) or a comma list (Hz)"
    ranged = ":" in text
    try:
        parts = [float(x) for x in text.split(":" if ranged else ",") if x.strip()]
    except ValueError:
        raise ValueError(usage) from None
    if ranged:
        if len(parts) != 3 or not parts[2] > 0 or parts[1] < parts[0]:
            raise ValueError(usage)
        start, stop, step = parts
        speeds = [start + i * step for i in range(int(math.floor((stop - start) / step + 1e-9)) + 1)]
    else:
        speeds = parts
    if not speeds or any(not math.isfinite(s) or s < 0 for s in speeds):
        raise ValueError(f"speeds {text!r}: need at least one finite speed >= 0 Hz")
    return speeds


def all_stable(results: Sequence[SpeedStability]) -> bool:
    """True when the loop is stable at every speed."""
    return all(r.stable for r in results)


@dataclass(frozen=True)
class RigAccess:
    """What the tools need from the simulated rig."""

    linearize: Callable[[float], control.StateSpace]  # full-order truth at a spin speed (Hz), 6x6
    current_limit_a: float  # control-current command range: max coil current minus bias, A
    source: str


def open_rig(rig_file: str | None = None) -> RigAccess:
    """Load the rig (the built-in spindle by default) and its linearization."""
    from amb_driver.rig import load_rig
    from amb_driver.simulator import Simulator

    rig = load_rig(rig_file) if rig_file else load_rig()
    limit = min(b.max_coil_current_a - b.bias_current_a for b in (rig.bearings.front, rig.bearings.rear))
    return RigAccess(Simulator(rig).linearize, float(limit), rig.source or (rig_file or "default"))


def rig_truth(rig_file: str | None = None) -> Callable[[float], control.StateSpace]:
    """The rig's full-order linearization as a function of spin speed (Hz), 6x6 with tips."""
    return open_rig(rig_file).linearize
