"""The stabilizer at run time: the LQGi controller of eq. 2.33 stepped one sample per ``step()``
call (``LQGiController``, with current limits and integrator anti-windup, its state saved and
restored for bumpless switching), the swap between two of them (``BumplessTransfer``), and the
checked loading of a controller design file before it goes live (eq. 2.33 rebuilt from the stored
gains, nominal stability, the sealed robust peak of eq. 2.36). Plain matrices throughout: a node
that hosts it never imports python-control. The design (eq. 2.25-2.32) is ``amb_control.lqgi``.
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from amb_control.analysis import closed_loop_spectral_radius, feedback_matrices_from_2dof
from amb_control.controller_file import ControllerFile, load_controller
from amb_control.errors import ControllerFileError, ControllerStateError
from amb_control.state_views import StateViews
from amb_driver.framework.sample_inputs import SampleAlignedInput
from amb_ident.model_file import SystemMatrices

if TYPE_CHECKING:
    import control

    from amb_control.lqgi import LQGiDesign


def lqgi_controller_matrices(plant: control.StateSpace, weighting: control.StateSpace,
                             K: np.ndarray, L: np.ndarray):
    """``A_c``, ``B_c``, ``C_c`` of eq. 2.33 (state ``[x_hat; z; w]``, inputs ``[y; r - y]``)."""
    Ap, Bp, Cp = (np.asarray(m, float) for m in (plant.A, plant.B, plant.C))
    Aw, Bw = np.asarray(weighting.A, float), np.asarray(weighting.B, float)
    n_p, p, n_w = Ap.shape[0], Cp.shape[0], Aw.shape[0]
    Kx, Ki, Kw = K[:, :n_p], K[:, n_p : n_p + p], K[:, n_p + p :]
    Ac = np.block([
        [Ap - Bp @ Kx - L @ Cp, -Bp @ Ki, -Bp @ Kw],
        [np.zeros((p, n_p)), np.eye(p), np.zeros((p, n_w))],
        [-Bw @ Kx, -Bw @ Ki, Aw - Bw @ Kw],
    ])
    Bc = np.block([
        [L, np.zeros((n_p, p))],
        [np.zeros((p, p)), np.eye(p)],
        [np.zeros((n_w, p)), np.zeros((n_w, p))],
    ])
    return Ac, Bc, -K


def load_controller_checked(path: str | os.PathLike, expected_Ts: float | None = None) -> ControllerFile:
    """Load a design file and check it can be switched in.

    Beyond the format, dimension and sample-time checks of ``model_file.load_controller``: the
    stored ``Ac, Bc`` must be eq. 2.33 rebuilt from the stored ``K, L``, plant and weighting, and
    the controller must stabilize the stored nominal model (spectral radius below 1).
    """
    cf = load_controller(path, expected_Ts)
    Ac, Bc, _ = lqgi_controller_matrices(cf.plant_matrices, cf.weighting_matrices, cf.K, cf.L)
    if not (_close(cf.Ac, Ac) and _close(cf.Bc, Bc)):
        raise ControllerFileError(f"{path}: 'Ac'/'Bc' are not eq. 2.33 built from the stored K, L, "
                                  "plant and weighting (file corrupted or edited)")
    K_lq = feedback_matrices_from_2dof(SystemMatrices(cf.Ac, cf.Bc, cf.Cc, cf.Dc, cf.Ts))
    rho = closed_loop_spectral_radius(cf.plant_matrices, K_lq)
    if not rho < 1.0:
        raise ControllerFileError(
            f"{path}: the controller does not stabilize its nominal model "
            f"(closed-loop spectral radius {rho:.6f}, must be < 1)"
        )
    return cf


def load_controller_robust(path: str | os.PathLike, expected_Ts: float | None = None) -> ControllerFile:
    """Load a design file and check it may go live on the rotor: what the stabilizer runs.

    ``load_controller_checked`` (format, eq. 2.33, stability with the nominal model), then robust
    stability against the file's W_r (eq. 2.14): the robust peak ``max sigma_max(T)`` of eq. 2.36
    recorded by the writer must be finite and below 1. The figure is trusted only under the file's
    seal (a checksum of the arrays and that figure), so the check takes milliseconds; a file with
    no W_r cannot be checked and is refused, like one without a seal or with a broken one.
    """
    cf = load_controller_checked(path, expected_Ts)
    if cf.error_bound_matrices is None:
        raise ControllerFileError(
            f"{path}: holds no W_r (eq. 2.14), so robustness against the model error (eq. 2.36) cannot "
            "be checked; design it with `design lqgi` from a model file with W_r")
    if cf.seal_error is not None:
        raise ControllerFileError(cf.seal_error)
    peak, hz = cf.recorded_robust_peak()
    if peak is None:
        raise ControllerFileError(f"{path}: records no finite robust peak against W_r (eq. 2.36); "
                                  "write it again with `design lqgi`")
    if not peak < 1.0:
        at = f" at {hz:.4g} Hz" if hz is not None else ""
        raise ControllerFileError(f"{path}: the controller is not robust against W_r (eq. 2.36): robust "
                                  f"peak {peak:.3g}{at}, must be below 1")
    return cf


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal up to rounding relative to the largest entry (the file stores float64 verbatim)."""
    return bool(np.allclose(a, b, rtol=0, atol=1e-9 * max(1.0, float(np.max(np.abs(b))))))


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file, for provenance records."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass(frozen=True)
class LQGiState:
    """A snapshot of the controller state ``[x_hat; z; w]`` for ``restore_state``."""

    x: np.ndarray
    sizes: tuple[int, int, int]
    saturated: bool = False


class LQGiController(StateViews):
    """Runs the LQGi of eq. 2.33, one ``step()`` per sample.

    Timing (eq. 2.33 exactly): ``step(y_k, r_k)`` first forms ``u_k = -K [x_hat_k; z_k; w_k]``
    from the state alone (the controller is strictly proper, so ``u_k`` does not depend on
    ``y_k``), then updates the state with ``y_k`` and ``r_k - y_k`` to ``[x_hat_{k+1}; z_{k+1};
    w_{k+1}]``. Both come out of one product ``[x_{k+1}; u_k] = M [x_k; y_k; r_k - y_k]`` with
    ``M = [[A_c, B_c], [C_c, 0]]``. The rig adds one sample of computation delay (the driver
    applies the command answering sample k from sample k+1 on), so y_k first acts on the
    currents applied from sample k+2; the analysis (the rig's linearization, which contains that
    delay, in feedback with the strictly proper ``K_lq``) describes exactly this loop.

    Current limits and anti-windup: ``u_k`` is clipped to ``+-current_limit_a``. While a channel
    is clipped, (1) the observer and the weighting filter are driven by the applied (clipped)
    current instead of ``-K x`` (the observer-based anti-windup: eq. 2.32 with the true plant
    input), and (2) the integrators of eq. 2.26 hold their value (conditional integration). Without
    clipping the update is eq. 2.33 unchanged.
    """

    def __init__(self, cf: ControllerFile):
        n_p, n_i, n_w = cf.n_plant, cf.n_integrator, cf.n_weight
        n = n_p + n_i + n_w
        m, p2 = cf.Cc.shape[0], cf.Bc.shape[1]
        p = p2 // 2
        self._sizes = (n_p, n_i, n_w)
        self._n, self._m, self._p = n, m, p
        self.Ts = cf.Ts
        self.metadata = cf.metadata
        M = np.zeros((n + m, n + p2))
        M[:n, :n] = cf.Ac
        M[:n, n:] = cf.Bc
        M[n:, :n] = cf.Cc
        self._M = np.ascontiguousarray(M)
        # Plant-input direction of the observer and the weighting filter (for the clipped current).
        Bp = np.asarray(cf.plant_matrices.B, float)
        Bw = np.asarray(cf.weighting_matrices.B, float)
        self._Bu = np.vstack([Bp, np.zeros((n_i, m)), Bw])
        self._Ki = cf.K[:, n_p : n_p + n_i]
        self._K = cf.K
        self._limit = np.asarray(cf.current_limit_a, float).copy()
        self._v = np.zeros(n + p2)  # [x_k; y_k; r_k - y_k]; x_k lives in the first n entries
        self._out = np.zeros(n + m)  # [x_{k+1}; u_k]
        self._make_views()
        self._lo = -self._limit
        self.saturated = False
        self.saturated_samples = 0

    _VIEWS = ("_x", "_y", "_e", "_x_next", "_u", "_z_next", "_hi")

    def _make_views(self) -> None:
        n, p = self._n, self._p
        n_p, n_i, _ = self._sizes
        self._x, self._y, self._e = self._v[:n], self._v[n : n + p], self._v[n + p :]
        self._x_next, self._u, self._z_next = self._out[:n], self._out[n:], self._out[n_p : n_p + n_i]
        self._hi = self._limit

    # ---- construction
    @classmethod
    def from_design(cls, design: LQGiDesign) -> "LQGiController":
        return cls(design.to_controller_file())

    @classmethod
    def from_file(cls, path: str | os.PathLike, expected_Ts: float | None = None) -> "LQGiController":
        """Load a design file, validated by ``load_controller_checked``."""
        return cls(load_controller_checked(path, expected_Ts))

    # ---- properties
    @property
    def n_states(self) -> int:
        return self._n

    @property
    def current_limit_a(self) -> np.ndarray:
        return self._limit.copy()

    @property
    def state(self) -> np.ndarray:
        """A copy of ``[x_hat; z; w]``."""
        return self._x.copy()

    # ---- the loop
    def reset(self) -> None:
        """Zero the state (observer, integrators, weighting filter)."""
        self._v[:] = 0.0
        self.saturated = False
        self.saturated_samples = 0

    def step(self, y, r=None, out: np.ndarray | None = None) -> np.ndarray:
        """One sample of eq. 2.33: return ``u_k`` (A) and advance the state with ``y_k``, ``r_k``.

        ``y`` and ``r`` are the four sensor positions and references (m); ``r=None`` means zero.
        If ``out`` is given, ``u_k`` is written into it and returned; otherwise a new array is.
        """
        self._y[:] = y
        if r is None:
            np.negative(self._y, out=self._e)
        else:
            np.subtract(r, self._y, out=self._e)
        np.dot(self._M, self._v, out=self._out)
        u = self._u
        if (u > self._hi).any() or (u < self._lo).any():
            self._apply_limits()
        else:
            self.saturated = False
        self._x[:] = self._x_next
        if out is None:
            return u.copy()
        out[:] = u
        return out

    def step_tracking(self, y, r, u_applied) -> None:
        """One sample of eq. 2.33 while another controller drives the plant (shadowing).

        Before a switch the incoming controller runs beside the live one: its observer (eq.
        2.32) and weighting filter are driven by the current actually applied, ``u_applied``,
        instead of its own ``-K x``, so its estimate converges to the real plant state; the
        integrators run on ``r - y`` as usual. ``match_output`` then aligns its output.
        """
        self._y[:] = y
        np.subtract(r, self._y, out=self._e)
        np.dot(self._M, self._v, out=self._out)
        self._x_next += self._Bu @ (np.asarray(u_applied, float) - self._u)
        self._x[:] = self._x_next
        self.saturated = False

    def _apply_limits(self) -> None:
        u = self._u
        clipped = np.clip(u, self._lo, self._hi)
        self._x_next += self._Bu @ (clipped - u)
        self._z_next -= self._e  # conditional integration: z_{k+1} = z_k
        u[:] = clipped
        self.saturated = True
        self.saturated_samples += 1

    # ---- switching
    def save_state(self) -> LQGiState:
        """Snapshot of the state, for ``restore_state`` (e.g. around a controller switch)."""
        return LQGiState(self._x.copy(), self._sizes, self.saturated)

    def restore_state(self, state: LQGiState) -> None:
        """Put back a snapshot taken from a controller with the same state partition."""
        if not isinstance(state, LQGiState):
            raise ControllerStateError(f"expected an LQGiState, got {type(state).__name__}")
        if tuple(state.sizes) != self._sizes or state.x.shape != (self._n,):
            raise ControllerStateError(
                f"state partition {tuple(state.sizes)} does not fit this controller's {self._sizes}"
            )
        if not np.all(np.isfinite(state.x)):
            raise ControllerStateError("the saved state contains NaN or infinite values")
        self._x[:] = state.x
        self.saturated = state.saturated

    def match_output(self, u) -> None:
        """Set the integrator states so that the next ``u_k`` equals ``u`` (bumpless transfer).

        Solves ``K_i z = -u - K_x x_hat - K_w w`` for z in the least-squares sense, keeping the
        observer and filter states; use after the new controller has tracked the plant for a few
        samples (its observer has converged) and before it takes over.
        """
        n_p, n_i, _ = self._sizes
        u = np.asarray(u, float).reshape(self._m)
        x = self._x
        rest = self._K @ x - self._Ki @ x[n_p : n_p + n_i]
        z, *_ = np.linalg.lstsq(self._Ki, -u - rest, rcond=None)
        x[n_p : n_p + n_i] = z

    def output(self) -> np.ndarray:
        """``u_k`` the next ``step()`` will return before limits (``-K`` times the state)."""
        return self._M[self._n :, : self._n] @ self._x


class BumplessTransfer:
    """The live LQGi and, during a swap, the incoming one in its shadow (the stabilizer's switch).

    ``request(new, shadow_samples)``: from the next ``step()`` on, ``new`` runs beside the live
    controller for ``shadow_samples`` samples, its observer driven by the currents actually applied
    (``step_tracking``); on the last of them its integrators are set so that its first output
    equals the live controller's next one (``match_output``), and it answers from the following
    sample on. ``switched`` says that the sample just stepped was the live one's last. The same
    object runs in the stabilizer node and in an offline loop (``simulate_closed_loop``), so a swap
    on the graph can be reproduced sample for sample.
    """

    def __init__(self, live: LQGiController) -> None:
        self.live = live
        self.pending: LQGiController | None = None
        self.shadow_left = 0
        self.switched = False
        self._zeros = np.zeros(live._p)

    def request(self, controller: LQGiController, shadow_samples: int) -> None:
        """Start shadowing ``controller`` (replacing a pending one) for ``shadow_samples`` >= 1 samples."""
        if int(shadow_samples) < 1:
            raise ValueError(f"shadow_samples: got {shadow_samples!r}; accepted: an integer >= 1")
        self.pending, self.shadow_left = controller, int(shadow_samples)

    def step(self, y, r=None, out: np.ndarray | None = None) -> np.ndarray:
        """``u_k`` from the live controller (``LQGiController.step``); the pending one shadows it."""
        u = self.live.step(y, r, out=out)
        self.switched = False
        pending = self.pending
        if pending is not None:
            pending.step_tracking(y, self._zeros if r is None else r, u)
            self.shadow_left -= 1
            if self.shadow_left <= 0:
                pending.match_output(self.live.output())
                self.live, self.pending, self.switched = pending, None, True
        return u


class StabilizerCore:
    """The stabilizer's work for one sample wherever it runs (the lockstep node, the real-time loop's
    process): u_k from y_k and r_k + c_k + x_k (eq. 2.33 through ``BumplessTransfer``), the
    reference and the excitation matched to k by index. A non-finite measurement or correction is
    never fed to the observer: the last command is held (``refused`` says which, for the caller to
    report) or the correction taken as zero."""

    def __init__(self, controller: LQGiController) -> None:
        p = controller._p
        self.transfer = BumplessTransfer(controller)
        self.reference = SampleAlignedInput(p)
        self.excitation = SampleAlignedInput(p)
        self.u = np.zeros(p)
        self.refused = ""            # what the sample just answered refused: "", "sensor" or "correction"
        self.refused_count = 0
        self._y = np.zeros(p)
        self._r = np.zeros(p)
        self._zero = np.zeros(p)

    def answer(self, k: int, positions, correction: np.ndarray) -> np.ndarray:
        """u_k (the array ``self.u``, reused each sample); ``transfer.switched`` after it says that
        the next sample is the new controller's first."""
        self.refused = ""
        self.transfer.switched = False
        y = self._y
        y[:] = positions
        # A NaN or an infinity makes the sum of squares non-finite (so would |y| > 1e154 m): one
        # dot product, a third of np.isfinite(y).all() on the loop's critical path.
        if not math.isfinite(y.dot(y)):
            self.refused, self.refused_count = "sensor", self.refused_count + 1
            return self.u  # the last command, held
        if not math.isfinite(correction.dot(correction)):
            self.refused, self.refused_count = "correction", self.refused_count + 1
            correction = self._zero
        r = self._r
        np.add(self.reference.at(k), correction, out=r)
        r += self.excitation.at(k)
        return self.transfer.step(y, r, out=self.u)
