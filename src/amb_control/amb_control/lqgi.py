"""Frequency-weighted LQG with integral action (LQGi), sec. 2.5.

Design (offline): the plant of eq. 2.25 is augmented with one integrator per sensor (eq. 2.26)
and the input weighting filter of eq. 2.27 (eq. 2.28); the quadratic cost of eq. 2.29, rewritten
with the filter's output equation, is an LQR problem with cross terms (eq. 2.30) whose solution is
the state feedback of eq. 2.31; a steady-state Kalman predictor (eq. 2.32) estimates the plant
states; together they form the two-degree-of-freedom controller of eq. 2.33 with inputs ``y`` and
``r - y``. ``LQGiDesign.closed_loop`` is the reference-to-output loop ``G(z)`` of eq. 2.34 used by
the add-on designs.

The runtime controller that runs eq. 2.33 per sample, its swaps and the checked loading of its
design files are ``amb_control.stabilizer``: design apart from run time, as python-control keeps
``statefbk.lqr`` apart from the systems it returns.

Units: currents in A, positions in m inside the matrices. The design weights are given per
micrometre (see ``LQGiDesignParams``) so that their values are of order one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg as sla

from amb_control.analysis import closed_loop_spectral_radius, controller_from_2dof
from amb_control.errors import DesignError, DesignParamsFieldError
from amb_driver.framework import records
from amb_control.controller_file import ControllerFile, save_controller
from amb_control.stabilizer import lqgi_controller_matrices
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
        def build(data, **located) -> "LQGiDesignParams":
            params = records.from_mapping(cls, data, **located)
            params.validate()  # the narrow-peak condition, at the file's line too
            return params

        return records.load_record(cls, path, section="lqgi", build=build)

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
        tip_input: the model's tip-force input ``B_w`` of eq. 2.18 (n_plant x 2), carried to the
            controller file for the fault monitor's observer, or None.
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
    tip_input: np.ndarray | None = None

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
            n_plant=n_p, n_integrator=n_i, n_weight=n_w, metadata=metadata, tip_input=self.tip_input,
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
    tip_input = None
    if isinstance(model, DesignModel):
        plant = model.plant
        tip_input = model.tip_input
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
    design = LQGiDesign(plant, weighting, K, L, P_lqr, P_kf, params, error_bound, metadata, tip_input)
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
