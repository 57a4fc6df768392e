"""Frequency-weighted LQG with integral action (LQGi), sec. 2.5.

Design (offline): the plant of eq. 2.25 is augmented with one integrator per sensor (eq. 2.26)
and the input weighting filter of eq. 2.27 (eq. 2.28); the quadratic cost of eq. 2.29, rewritten
with the filter's output equation, is an LQR problem with cross terms (eq. 2.30) whose solution is
the state feedback of eq. 2.31; a steady-state Kalman predictor (eq. 2.32) estimates the plant
states; together they form the two-degree-of-freedom controller of eq. 2.33 with inputs ``y`` and
``r - y``. ``LQGiDesign.closed_loop`` is the reference-to-output loop ``G(z)`` of eq. 2.34 used by
the add-on designs.

Runtime: ``LQGiController`` runs eq. 2.33 one sample per ``step()`` call, with current limits and
integrator anti-windup, and saves and restores its state for bumpless switching.

Units: currents in A, positions in m inside the matrices. The design weights are given per
micrometre (see ``LQGiDesignParams``) so that their values are of order one.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg as sla

from amb_control.analysis import closed_loop_spectral_radius, controller_from_2dof, feedback_matrices_from_2dof
from amb_control.errors import ControllerFileError, ControllerStateError, DesignError, DesignParamsFieldError
from amb_driver.framework import records
from amb_control.controller_file import ControllerFile, load_controller, save_controller
from amb_ident.model_file import DesignModel, SystemMatrices
from amb_control.weighting import InputWeightingParams, input_weighting

if TYPE_CHECKING:  # imported by the design functions that build StateSpace objects: the runtime needs none
    import control

UM = 1e-6  # one micrometre in metres


# --------------------------------------------------------------------------------------------
# design parameters

#: Accepted ranges ``(lo, hi]`` of the scalar design parameters, with the text an error quotes.
@dataclass(frozen=True)
class LQGiDesignParams:
    """Tuning of the frequency-weighted LQGi.

    Attributes:
        position_weight: ``Q_p = q (C_p / 1 um)^T (C_p / 1 um)`` of eq. 2.29, i.e. the weight on the
            squared sensor output in um^2.
        integral_weight: ``Q_i = q_i I`` on the integrator states ``z`` of eq. 2.26 counted in
            um samples (``z_{k+1} = z_k + r_k - y_k`` with positions in um), per (um sample)^2.
        input_weight: ``R_w = r I`` of eq. 2.29, the weight on the filtered current ``u'`` in A^2.
        weighting: the input weighting filter of eq. 2.27 (``enabled = False`` gives ``W = I``).
        process_noise_a: standard deviation of the input-referred process noise of the Kalman
            predictor (A): ``Q_kf = sigma_u^2 B_p B_p^T`` (force disturbances enter at the
            input); larger means a faster observer.
        sensor_noise_um: standard deviation of the sensor noise of the Kalman predictor:
            ``R_kf = sigma_y^2 I`` with the outputs in um.
        current_limit_a: the control current limit per channel at run time (A); the runtime
            controller clips to it and stops integrating while clipped. The default is the
            rig's command range, maximum coil current 10 A minus bias 2 A; ``design lqgi`` takes
            the model file's ``current_limit_a`` (written by ``reduce-rig``) unless the
            parameter file sets it.

    The defaults were tuned on the simulated spindle (``design reduce-rig`` model, 20 states):
    about 50 Hz bandwidth, sensitivity peak about 2.5 (ISO 14839-3 zone A), stable with the
    full-order rig at 0-700 Hz, also with the plant gain scaled by 0.6-2 or two extra samples of
    delay; see ``tests/amb_control/test_design_cli.py`` for the figures that are checked.
    """

    record_error = DesignParamsFieldError

    position_weight: float = records.number(0.0, 1e12, lo_open=True, unit="per um^2", default=0.025)
    integral_weight: float = records.number(0.0, 1e12, lo_open=True, unit="per (um sample)^2", default=3e-7)
    input_weight: float = records.number(0.0, 1e12, lo_open=True, unit="per A^2", default=1.0)
    weighting: InputWeightingParams = field(default_factory=InputWeightingParams)
    process_noise_a: float = records.number(0.0, 1e6, lo_open=True, unit="A", default=1.0)
    sensor_noise_um: float = records.number(0.0, 1e6, lo_open=True, unit="um", default=0.05)
    current_limit_a: float = records.number(0.0, 1e3, lo_open=True, unit="A", default=8.0)

    def validate(self, Ts: float | None = None) -> None:
        """Raise ``DesignParamsFieldError`` naming the first field outside its accepted range.

        Without ``Ts`` the weighting frequencies are only checked to be positive; their upper
        limit, the Nyquist frequency, is checked when the sample time is known (at design).
        """
        if not isinstance(self.weighting, InputWeightingParams):
            raise DesignParamsFieldError("weighting", "must be an InputWeightingParams (a YAML mapping)")
        records.check_fields(self, normalize=False)
        self.weighting.validate(Ts)

    @classmethod
    def from_mapping(cls, data: dict | None) -> "LQGiDesignParams":
        """Build from a mapping (e.g. parsed YAML; ``records.from_mapping``); missing keys take the
        defaults, unknown keys and values outside their ranges are refused naming the field."""
        return records.from_mapping(cls, data)

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> "LQGiDesignParams":
        """Load from a YAML file (a mapping of the fields above; ``lqgi:`` may wrap it); errors name
        ``file:line``."""
        params = records.load_record(cls, path, section="lqgi")
        params.validate()
        return params

    def to_mapping(self) -> dict[str, Any]:
        return records.to_mapping(self)

    def without_weighting(self) -> "LQGiDesignParams":
        """The same design with ``W = I``: the unweighted LQGi of fig. 2.29."""
        return replace(self, weighting=replace(self.weighting, enabled=False))


# --------------------------------------------------------------------------------------------
# the design


@dataclass(frozen=True)
class LQGiDesign:
    """A frequency-weighted LQGi design (eq. 2.25-2.34).

    Attributes:
        plant: the design model ``(A_p, B_p, C_p, 0)`` of eq. 2.25.
        weighting: the input weighting ``(A_w, B_w, C_w, D_w)`` of eq. 2.27.
        K: ``[K_x K_i K_w]`` of eq. 2.31.
        L: the Kalman predictor gain of eq. 2.32.
        P_lqr: the stabilizing solution of the LQR Riccati equation of eq. 2.30, in design
            units (outputs and integrators in um; see ``augmented_system``).
        P_kf: the stabilizing solution of the Kalman filter Riccati equation (plant states).
        params: the tuning that produced it.
        error_bound: ``W_r`` of eq. 2.14 carried from the model file, or None.
        metadata: provenance (e.g. the model file and its checksum).
    """

    plant: control.StateSpace
    weighting: control.StateSpace
    K: np.ndarray
    L: np.ndarray
    P_lqr: np.ndarray
    P_kf: np.ndarray
    params: LQGiDesignParams
    error_bound: control.StateSpace | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def Ts(self) -> float:
        return float(self.plant.dt)

    @property
    def sizes(self) -> tuple[int, int, int]:
        """``(n_plant, n_integrator, n_weight)``: the partition of ``[x; z; w]``."""
        return self.plant.nstates, self.plant.noutputs, self.weighting.nstates

    @property
    def Kx(self) -> np.ndarray:
        return self.K[:, : self.sizes[0]]

    @property
    def Ki(self) -> np.ndarray:
        n_p, n_i, _ = self.sizes
        return self.K[:, n_p : n_p + n_i]

    @property
    def Kw(self) -> np.ndarray:
        n_p, n_i, _ = self.sizes
        return self.K[:, n_p + n_i :]

    @property
    def K_design_units(self) -> np.ndarray:
        """``K`` for the augmented state in design units (integrators in um samples)."""
        n_p, n_i, _ = self.sizes
        K = self.K.copy()
        K[:, n_p : n_p + n_i] *= UM
        return K

    def augmented_system(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` of the augmented plant, eq. 2.28, in design units (``P_lqr``'s coordinates)."""
        return augmented_system(to_design_units(self.plant), self.weighting)

    def lqr_weights(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Q, N, R)`` of eq. 2.30 for ``J = x'Qx + 2 x'Nu + u'Ru``, in design units."""
        return lqr_weights(to_design_units(self.plant), self.weighting, self.params)

    def controller(self) -> control.StateSpace:
        """The 2-DOF controller of eq. 2.33: inputs ``[y; r - y]``, output ``u``."""
        Ac, Bc, Cc = lqgi_controller_matrices(self.plant, self.weighting, self.K, self.L)
        p, m = self.plant.noutputs, self.plant.ninputs
        return SystemMatrices(Ac, Bc, Cc, np.zeros((m, 2 * p)), self.Ts).ss()

    def feedback_controller(self) -> control.StateSpace:
        """``K_lq(z)`` of fig. 2.25 with ``u = -K_lq y`` at ``r = 0`` (eq. 2.35-2.36)."""
        return controller_from_2dof(self.controller())

    def closed_loop(self) -> control.StateSpace:
        """The closed loop ``G(z)`` from r to y of eq. 2.34.

        The estimation error ``e = x - x_hat`` obeys ``e_{k+1} = (A_p - L C_p) e_k`` whatever r is
        (r enters only through the integrator, which the plant and the observer see alike), so
        it is uncontrollable from r: the observer drops out of the transfer function and G has the
        order of the augmented plant (the "minimal" loop used for the add-on designs). The
        printed eq. 2.34 has ``+B_w K_x`` in the third block row; consistent with eq. 2.33 it
        is ``-B_w K_x``.
        """
        return reference_closed_loop(self.plant, self.weighting, self.K)

    def to_controller_file(self, extra_metadata: dict[str, Any] | None = None) -> ControllerFile:
        """The content of the design file (see ``model_file``)."""
        Ac, Bc, Cc = lqgi_controller_matrices(self.plant, self.weighting, self.K, self.L)
        n_p, n_i, n_w = self.sizes
        m, p = self.plant.ninputs, self.plant.noutputs
        metadata = {
            "kind": "lqgi",
            "design_params": self.params.to_mapping(),
            "provenance": dict(self.metadata.get("provenance", {})),
        }
        metadata.update(extra_metadata or {})
        return ControllerFile(
            Ac=Ac, Bc=Bc, Cc=Cc, Dc=np.zeros((m, 2 * p)), K=self.K, L=self.L,
            weighting_matrices=SystemMatrices.of(self.weighting), plant_matrices=SystemMatrices.of(self.plant),
            error_bound_matrices=None if self.error_bound is None else SystemMatrices.of(self.error_bound),
            current_limit_a=np.full(m, float(self.params.current_limit_a)),
            n_plant=n_p, n_integrator=n_i, n_weight=n_w, metadata=metadata,
        )


def reference_closed_loop(plant: control.StateSpace, weighting: control.StateSpace,
                          K: np.ndarray) -> control.StateSpace:
    """``G(z)`` of eq. 2.34, reference to sensor output, for a plant, weighting and gain ``[K_x K_i K_w]``."""
    Ap, Bp, Cp = (np.asarray(m, float) for m in (plant.A, plant.B, plant.C))
    Aw, Bw = np.asarray(weighting.A, float), np.asarray(weighting.B, float)
    n_p, p, n_w = Ap.shape[0], Cp.shape[0], Aw.shape[0]
    Kx, Ki, Kw = K[:, :n_p], K[:, n_p : n_p + p], K[:, n_p + p :]
    A = np.block([
        [Ap - Bp @ Kx, -Bp @ Ki, -Bp @ Kw],
        [-Cp, np.eye(p), np.zeros((p, n_w))],
        [-Bw @ Kx, -Bw @ Ki, Aw - Bw @ Kw],
    ])
    B = np.vstack([np.zeros((n_p, p)), np.eye(p), np.zeros((n_w, p))])
    C = np.hstack([Cp, np.zeros((p, p + n_w))])
    return SystemMatrices(A, B, C, np.zeros((p, p)), plant.dt).ss()


def to_design_units(plant: control.StateSpace) -> control.StateSpace:
    """The plant with its outputs in um (``C / 1 um``), the units the Riccati equations use."""
    import control

    return control.ss(plant.A, plant.B, np.asarray(plant.C, float) / UM,
                      np.asarray(plant.D, float) / UM, plant.dt)


def augmented_system(plant: control.StateSpace, weighting: control.StateSpace):
    """``A``, ``B`` of eq. 2.28: the plant, the integrators of eq. 2.26 (``z+ = z - C_p x``, the
    reference enters later through eq. 2.33) and the input weighting filter of eq. 2.27."""
    Ap, Bp, Cp = (np.asarray(m, float) for m in (plant.A, plant.B, plant.C))
    Aw, Bw = np.asarray(weighting.A, float), np.asarray(weighting.B, float)
    n_p, p, n_w = Ap.shape[0], Cp.shape[0], Aw.shape[0]
    A = np.block([
        [Ap, np.zeros((n_p, p)), np.zeros((n_p, n_w))],
        [-Cp, np.eye(p), np.zeros((p, n_w))],
        [np.zeros((n_w, n_p)), np.zeros((n_w, p)), Aw],
    ])
    B = np.vstack([Bp, np.zeros((p, Bp.shape[1])), Bw])
    return A, B


def lqr_weights(plant: control.StateSpace, weighting: control.StateSpace, params: LQGiDesignParams):
    """``Q``, ``N``, ``R`` of eq. 2.30 (the cost of eq. 2.29 with ``u' = C_w w + D_w u``).

    ``plant`` is in design units (outputs in um, see ``to_design_units``), so ``Q_p = q C_p^T C_p``
    and ``Q_i = q_i I`` carry the weights of ``LQGiDesignParams`` directly.

    Expanding ``u'^T R_w u'`` gives ``w^T C_w^T R_w C_w w + 2 w^T C_w^T R_w D_w u +
    u^T D_w^T R_w D_w u``; eq. 2.30 prints the cross term once, the factor 2 is in the standard
    form ``J = x'Qx + 2 x'Nu + u'Ru`` used here (and by ``scipy.linalg.solve_discrete_are``).
    """
    Cp = np.asarray(plant.C, float)
    Cw, Dw = np.asarray(weighting.C, float), np.asarray(weighting.D, float)
    n_p, p, m = Cp.shape[1], Cp.shape[0], Dw.shape[1]
    Rw = params.input_weight * np.eye(m)
    Qp = params.position_weight * Cp.T @ Cp
    Qi = params.integral_weight * np.eye(p)
    Q = sla.block_diag(Qp, Qi, Cw.T @ Rw @ Cw)
    N = np.vstack([np.zeros((n_p + p, m)), Cw.T @ Rw @ Dw])
    R = Dw.T @ Rw @ Dw
    return (Q + Q.T) / 2, N, (R + R.T) / 2  # exactly symmetric despite rounding in the products


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, N: np.ndarray, R: np.ndarray):
    """Discrete LQR with cross term: ``K = (R + B'PB)^{-1}(B'PA + N')`` (eq. 2.30-2.31)."""
    try:
        P = sla.solve_discrete_are(A, B, Q, R, s=N)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(
            f"the LQR Riccati equation of eq. 2.30 has no stabilizing solution ({exc})") from exc
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + N.T)
    return K, P


def kalman_predictor_gain(A: np.ndarray, C: np.ndarray, Qn: np.ndarray, Rn: np.ndarray):
    """Steady-state Kalman predictor gain ``L = A P C' (C P C' + R)^{-1}`` of eq. 2.32.

    Eq. 2.32 updates ``x_hat_{k+1}`` from ``y_k - C x_hat_k``, i.e. the one-step predictor form,
    hence the factor A (a filter gain would be ``P C' (C P C' + R)^{-1}``).
    """
    try:
        P = sla.solve_discrete_are(A.T, C.T, Qn, Rn)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(
            f"the Kalman filter Riccati equation has no stabilizing solution ({exc})") from exc
    L = A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + Rn)
    return L, P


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


def design_lqgi(
    model: DesignModel | control.StateSpace,
    params: LQGiDesignParams | None = None,
    *,
    error_bound: control.StateSpace | None = None,
) -> LQGiDesign:
    """Design the frequency-weighted LQGi of sec. 2.5 for a discrete-time design model.

    ``model`` is a ``DesignModel`` (its ``W_r`` is carried into the design) or a square
    ``control.StateSpace`` with ``D = 0`` (eq. 2.25). Raises ``DesignError`` if a Riccati equation
    has no stabilizing solution or the result does not stabilize the nominal model.
    """
    params = LQGiDesignParams() if params is None else params
    metadata: dict[str, Any] = {}
    if isinstance(model, DesignModel):
        plant = model.plant
        error_bound = model.error_bound if error_bound is None else error_bound
        metadata["provenance"] = {"model": dict(model.metadata)}
    else:
        plant = model
    import control

    if not isinstance(plant, control.StateSpace):
        raise DesignError(
            f"model must be a DesignModel or control.StateSpace, got {type(plant).__name__}")
    if plant.dt in (None, True, 0):
        raise DesignError(f"model.dt = {plant.dt!r}: the design model must be discrete-time")
    Ts = float(plant.dt)
    params.validate(Ts)
    p, m = plant.noutputs, plant.ninputs
    if p != m:
        raise DesignError(f"the design model is {p}x{m}; the LQGi here needs a square plant")
    if np.any(np.asarray(plant.D) != 0):
        raise DesignError("model D must be zero (eq. 2.25: the plant has no direct feedthrough)")

    weighting = input_weighting(params.weighting, Ts, m)
    Dw = np.asarray(weighting.D, float)
    if abs(np.linalg.det(Dw)) < 1e-12:
        raise DesignError("the input weighting has a singular D_w; eq. 2.30 needs it invertible")
    if weighting.nstates:
        zeros = np.linalg.eigvals(np.asarray(weighting.A) - np.asarray(weighting.B)
                                  @ np.linalg.solve(Dw, np.asarray(weighting.C)))
        if np.max(np.abs(zeros)) >= 1.0:
            raise DesignError("the input weighting must be minimum phase (zeros inside |z| = 1), "
                              "otherwise the LQR of eq. 2.30 has no stabilizing solution")

    # Solve in design units (positions and integrators in um): the Riccati solutions are then
    # of moderate size instead of spanning 1e12 between the integrator and the current blocks.
    plant_um = to_design_units(plant)
    A, B = augmented_system(plant_um, weighting)
    Q, N, R = lqr_weights(plant_um, weighting, params)
    K_um, P_lqr = lqr_gain(A, B, Q, N, R)

    Ap, Bp, Cp_um = (np.asarray(x, float) for x in (plant_um.A, plant_um.B, plant_um.C))
    Qn = params.process_noise_a**2 * Bp @ Bp.T
    Rn = params.sensor_noise_um**2 * np.eye(p)
    L_um, P_kf = kalman_predictor_gain(Ap, Cp_um, Qn, Rn)

    # Back to SI: z_um = z / 1 um and y_um = y / 1 um, so K_i and L scale by 1 / 1 um.
    n_p = plant.nstates
    K = K_um.copy()
    K[:, n_p : n_p + p] /= UM
    L = L_um / UM
    design = LQGiDesign(plant, weighting, K, L, P_lqr, P_kf, params, error_bound, metadata)
    rho = closed_loop_spectral_radius(plant, design.feedback_controller())
    if rho >= 1.0:
        raise DesignError(f"the design does not stabilize its own model (spectral radius {rho:.6f})")
    return design


# --------------------------------------------------------------------------------------------
# design files


def save_design(path: str | os.PathLike, design: LQGiDesign,
                extra_metadata: dict[str, Any] | None = None) -> Path:
    """Write the design file that ``LQGiController.from_file`` and the stabilizer node read."""
    return save_controller(path, design.to_controller_file(extra_metadata))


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


# --------------------------------------------------------------------------------------------
# the runtime controller


@dataclass(frozen=True)
class LQGiState:
    """A snapshot of the controller state ``[x_hat; z; w]`` for ``restore_state``."""

    x: np.ndarray
    sizes: tuple[int, int, int]
    saturated: bool = False


class LQGiController:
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
        self._x = self._v[:n]
        self._y = self._v[n : n + p]
        self._e = self._v[n + p :]
        self._x_next = self._out[:n]
        self._u = self._out[n:]
        self._z_next = self._out[n_p : n_p + n_i]
        self._hi = self._limit
        self._lo = -self._limit
        self.saturated = False
        self.saturated_samples = 0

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
