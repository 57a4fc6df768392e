"""The nominal DQ controller: LQR state feedback with two diagonal PI current loops (sec. 8.4.1) and the
outer PI voltage loop that sets the I_d reference (sec. 8.4.4, fig. 8.8).

Design, from the linearization of eq. 8.10 discretized at the sampling rate (ZOH on the duty):

1. **LQR** ``dD = -K_x dx`` on dx = [dI_d, dI_q, dV_c] (``control.dlqr``), weights by Bryson's rule
   from the scales in :class:`DQLoopDesign`: it speeds up the current dynamics ("to speed up the
   system", sec. 8.4.1).
2. **Two diagonal PI loops** around the LQR-stabilized plant, one on the I_d error and one on the
   I_q error, ``v = K_p e + K_i z``, ``z(k+1) = z(k) + e(k)`` (the integrator of eq. 2.26). Each is
   tuned on its own diagonal channel of the inner closed loop: the PI zero sits a factor
   ``pi_zero_ratio`` below the crossover and |PI G_ii| = 1 at ``pi_crossover_hz``; the sign follows
   the channel's DC gain (more duty means less current, eq. 8.10). The coupled 2x2 loop is then
   checked for stability.
3. **Outer voltage PI** on the capacitor voltage, giving the I_d reference (I_q reference is 0). Its
   crossover is far below the current loop's (sec. 8.4.4), and it reads the capacitor voltage through
   a moving average over half a source period, which notches the 100 Hz ripple and its harmonics
   so that the ripple is not fed into the current reference (where it would make a 3rd harmonic).
   Tuned like the PI loops, on the current loop's response from I_d reference to V_c including the
   moving average.

The controller acts in the single-phase DQ frame of eq. 8.5 (delayed-beta, :class:`DQTransform`) and
returns the single-phase duty D = D_d cos(theta') - D_q sin(theta') with theta' the source angle
half a sample ahead, the centre of the period over which the duty is held.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from amb_driver.framework.records import number
from rectifier_control.circuit import CircuitSpec, RectifierRecord
from rectifier_control.dq import DQTransform, Equilibrium, check_setpoint, linearize, quarter_period_samples
from rectifier_control.errors import CircuitConfigError, DesignError

if TYPE_CHECKING:  # the design functions import it; DQPIController and a loaded design need none
    import control

    from amb_ident.model_file import SystemMatrices


@dataclass(frozen=True, kw_only=True)
class DQLoopDesign(RectifierRecord):
    """Design parameters of the LQR + PI current loops and the outer voltage loop (see module docstring)."""

    current_scale_a: float = number(1e-4, 100.0, unit="A", default=0.05)
    voltage_scale_v: float = number(1e-3, 1e4, unit="V", default=1.0)
    duty_scale: float = number(1e-4, 10.0, default=0.1)
    pi_crossover_hz: float = number(1.0, 2500.0, unit="Hz", default=300.0)
    pi_zero_ratio: float = number(1.0, 100.0, default=5.0)
    voltage_crossover_hz: float = number(0.05, 50.0, unit="Hz", default=3.0)
    voltage_zero_ratio: float = number(1.0, 100.0, default=3.0)
    ripple_filter: int = number(0, 1, default=1)
    current_limit_a: float = number(0.0, 1000.0, lo_open=True, unit="A", default=3.0)

    def _check(self) -> None:
        if self.voltage_crossover_hz * 10.0 > self.pi_crossover_hz:
            raise CircuitConfigError("voltage_crossover_hz",
                                     f"{self.voltage_crossover_hz:g} Hz must be at least 10x below the current "
                                     f"loops' crossover {self.pi_crossover_hz:g} Hz (sec. 8.4.4)")


@dataclass(frozen=True)
class DQControllerDesign:
    """Gains and models of the nominal controller.

    Kx (2x3), kp/ki (2,) per DQ channel (per-sample integrator), kp_v/ki_v of the voltage loop,
    ma_len (moving-average length, 1 = none). ``plant`` is the discretized eq. 8.10,
    ``current_loop`` the closed current loop H(z) from the current reference [I_d, I_q] to the DQ
    current (voltage loop open; the H of eq. 8.11), ``closed_loop`` the whole loop (voltage loop and
    its filter closed) from the add-on correction to [I_d, I_q, V_c]. The three are
    ``control.StateSpace`` as designed and plain ``SystemMatrices`` as loaded from a design file
    (``design_file``), so the controller node never imports python-control.
    """

    circuit: CircuitSpec
    params: DQLoopDesign
    equilibrium: Equilibrium
    Kx: np.ndarray
    kp: np.ndarray
    ki: np.ndarray
    kp_v: float
    ki_v: float
    ma_len: int
    plant: control.StateSpace | SystemMatrices
    current_loop: control.StateSpace | SystemMatrices
    closed_loop: control.StateSpace | SystemMatrices

    @property
    def Ts(self) -> float:
        return self.circuit.Ts

    def poles(self) -> np.ndarray:
        """Poles of the whole nominal closed loop (discrete)."""
        return np.linalg.eigvals(self.closed_loop.A)

    def current_loop_on(self, circuit: CircuitSpec) -> control.StateSpace:
        """The closed current loop H(z) these gains give on another circuit, linearized at this
        design's DC setpoint: what the add-ons really see when a bench's parts are off their
        nominal values (an inductor's tolerance, its drop with current)."""
        plant = linearize(circuit, self.equilibrium.v_c, dt=circuit.Ts)
        A5, B5, C5 = _loop_matrices(np.asarray(plant.A), np.asarray(plant.B), self.Kx, np.diag(self.kp),
                                    np.diag(self.ki))
        return _current_loop(A5, B5, C5, circuit.Ts)


def _pi_gains(g_wc: complex, g_dc: float, wc: float, ratio: float, Ts: float) -> tuple[float, float]:
    """kp, ki of PI(z) = kp + ki / (z - 1) with its zero at wc / ratio and |PI G| = 1 at wc."""
    wz = wc / ratio
    z = complex(math.cos(wc * Ts), math.sin(wc * Ts))
    shape = 1.0 + wz * Ts / (z - 1.0)
    k = 1.0 / abs(shape * g_wc)
    if g_dc == 0.0 or not math.isfinite(k):
        raise DesignError("the loop to be closed by a PI has no DC gain")
    sign = 1.0 if g_dc > 0.0 else -1.0
    return sign * k, sign * k * wz * Ts


def _moving_average(n: int, Ts: float) -> control.StateSpace:
    """The length-n moving average as a state-space FIR (states: the last n-1 inputs)."""
    import control

    if n <= 1:
        return control.ss([], [], [], [[1.0]], Ts)
    m = n - 1
    A = np.eye(m, k=-1)
    B = np.zeros((m, 1))
    B[0, 0] = 1.0
    C = np.full((1, m), 1.0 / n)
    D = np.array([[1.0 / n]])
    return control.ss(A, B, C, D, Ts)


def _loop_matrices(Ad, Bd, Kx, Kp, Ki):
    """The current loop: states [dx(3), z(2)], input r (2), outputs [I_d, I_q, V_c]."""
    Ci = np.eye(3)[:2]
    A = np.block([[Ad - Bd @ Kx - Bd @ Kp @ Ci, Bd @ Ki], [-Ci, np.eye(2)]])
    B = np.vstack([Bd @ Kp, np.eye(2)])
    C = np.hstack([np.eye(3), np.zeros((3, 2))])
    return A, B, C


def _current_loop(A5, B5, C5, Ts) -> control.StateSpace:
    """H(z) from the current reference [I_d, I_q] to the DQ current (``_loop_matrices``), voltage loop open."""
    import control

    return control.ss(A5, B5, C5[:2], np.zeros((2, 2)), Ts, inputs=["r_d", "r_q"], outputs=["I_d", "I_q"])


def design_dq_controller(circuit: CircuitSpec, params: DQLoopDesign | None = None,
                         v_dc: float | None = None) -> DQControllerDesign:
    """Design the LQR + diagonal PI current loops and the outer voltage PI at the setpoint ``v_dc``."""
    import control

    params = params or DQLoopDesign()
    v_dc = circuit.v_dc_setpoint_v if v_dc is None else v_dc
    eq = check_setpoint(circuit, v_dc)
    Ts = circuit.Ts
    plant = linearize(circuit, v_dc, dt=Ts)
    Ad, Bd = np.asarray(plant.A), np.asarray(plant.B)

    # 1. LQR on the discretized eq. 8.10 (Bryson's rule)
    si, sv, sd = params.current_scale_a, params.voltage_scale_v, params.duty_scale
    Q = np.diag([1.0 / si ** 2, 1.0 / si ** 2, 1.0 / sv ** 2])
    R = np.eye(2) / sd ** 2
    Kx, _, _ = control.dlqr(Ad, Bd, Q, R)
    Kx = np.asarray(Kx)

    # 2. two diagonal PI loops, each on its channel of the LQR-stabilized plant
    inner = control.ss(Ad - Bd @ Kx, Bd, np.eye(3)[:2], np.zeros((2, 2)), Ts)
    wc = 2.0 * math.pi * params.pi_crossover_hz
    g_wc = np.asarray(inner(np.exp(1j * wc * Ts)))
    g_dc = np.asarray(inner(1.0)).real
    kp, ki = np.zeros(2), np.zeros(2)
    for ch in range(2):
        kp[ch], ki[ch] = _pi_gains(g_wc[ch, ch], g_dc[ch, ch], wc, params.pi_zero_ratio, Ts)
    A5, B5, C5 = _loop_matrices(Ad, Bd, Kx, np.diag(kp), np.diag(ki))
    current = _current_loop(A5, B5, C5, Ts)
    if np.max(np.abs(np.linalg.eigvals(A5))) >= 1.0:
        raise DesignError("the LQR + PI current loop is unstable; lower pi_crossover_hz or raise pi_zero_ratio")

    # 3. outer voltage PI on the current loop's I_d-reference -> V_c response, through the moving average
    ma_len = circuit.samples_per_period // 2 if params.ripple_filter else 1
    ma = _moving_average(ma_len, Ts)
    g_vc = control.ss(A5, B5[:, :1], C5[2:3], np.zeros((1, 1)), Ts)
    loop_v = control.series(g_vc, ma)
    wcv = 2.0 * math.pi * params.voltage_crossover_hz
    gv_wc = complex(np.asarray(loop_v(np.exp(1j * wcv * Ts))).ravel()[0])
    gv_dc = float(np.asarray(g_vc(1.0)).real.ravel()[0])
    kp_v, ki_v = _pi_gains(gv_wc, gv_dc, wcv, params.voltage_zero_ratio, Ts)

    closed = _whole_loop(A5, B5, C5, ma, kp_v, ki_v, Ts)
    if np.max(np.abs(np.linalg.eigvals(closed.A))) >= 1.0:
        raise DesignError("the voltage loop destabilizes the current loop; lower voltage_crossover_hz")
    return DQControllerDesign(circuit=circuit, params=params, equilibrium=eq, Kx=Kx, kp=kp, ki=ki,
                              kp_v=float(kp_v), ki_v=float(ki_v), ma_len=int(ma_len), plant=plant,
                              current_loop=current, closed_loop=closed)


def _whole_loop(A5, B5, C5, ma: control.StateSpace, kp_v: float, ki_v: float, Ts: float) -> control.StateSpace:
    """States [x, z, z_v, w]; input the add-on correction c (2); outputs [I_d, I_q, V_c].

    r_d = kp_v e_v + ki_v z_v, e_v = -V_f (deviation), z_v(k+1) = z_v + e_v, V_f = MA(V_c).
    """
    import control

    Aw, Bw, Cw, Dw = (np.asarray(M, dtype=float) for M in (ma.A, ma.B, ma.C, ma.D))
    nw = Aw.shape[0]
    n5 = A5.shape[0]
    cv = C5[2:3]  # V_c row
    # V_f = Cw w + Dw V_c ;  e_v = -V_f ;  r_d = kp_v e_v + ki_v z_v
    b_rd = B5[:, :1]
    A = np.zeros((n5 + 1 + nw, n5 + 1 + nw))
    A[:n5, :n5] = A5 - kp_v * b_rd @ (Dw @ cv)
    A[:n5, n5:n5 + 1] = ki_v * b_rd
    A[:n5, n5 + 1:] = -kp_v * b_rd @ Cw
    A[n5:n5 + 1, :n5] = -(Dw @ cv)
    A[n5, n5] = 1.0
    A[n5:n5 + 1, n5 + 1:] = -Cw
    A[n5 + 1:, :n5] = Bw @ cv
    A[n5 + 1:, n5 + 1:] = Aw
    B = np.vstack([B5, np.zeros((1 + nw, 2))])
    C = np.hstack([C5, np.zeros((3, 1 + nw))])
    return control.ss(A, B, C, np.zeros((3, 2)), Ts, inputs=["c_d", "c_q"], outputs=["I_d", "I_q", "V_c"])


class DQPIController:
    """The nominal controller at run time: ``step(measurement, correction) -> duty``.

    ``measurement`` needs ``source_angle``, ``input_current`` and ``dc_voltage`` (a
    :class:`~rectifier_control.simulator.RectifierSample`). ``correction`` (c_d, c_q) is an add-on's
    correction of the current reference for this sample. After a step, ``error`` is the current
    error (reference without the correction minus the DQ current), what an add-on learns from.
    """

    def __init__(self, design: DQControllerDesign) -> None:
        self.design = design
        c = design.circuit
        self._eq = design.equilibrium
        self._Kx = [[float(v) for v in row] for row in design.Kx]
        self._kp = [float(v) for v in design.kp]
        self._ki = [float(v) for v in design.ki]
        self._advance = 0.5 * c.omega * c.Ts
        self._limit = design.params.current_limit_a
        self._quarter = quarter_period_samples(c)
        self._v_ref = design.equilibrium.v_c
        self.reset()

    # -- setpoint -------------------------------------------------------------------------------
    @property
    def v_dc_setpoint(self) -> float:
        return self._v_ref

    @v_dc_setpoint.setter
    def v_dc_setpoint(self, value: float) -> None:
        """Validated by the boost condition (eq. 8.8-8.9); takes effect at the next sample."""
        eq = check_setpoint(self.design.circuit, value)
        self._v_ref = eq.v_c

    # -- run time -------------------------------------------------------------------------------
    def reset(self) -> None:
        """Integrators so that the references start at the design equilibrium; empty DQ/filter buffers."""
        self._tf = DQTransform(self._quarter)
        n = self.design.ma_len
        self._ma = [0.0] * n
        self._ma_idx = 0
        self._ma_sum = 0.0
        self._ma_count = 0
        self._z = [0.0, 0.0]
        self._zv = self._eq.i_d / self.design.ki_v if self.design.ki_v != 0.0 else 0.0
        self.error = (0.0, 0.0)
        self.i_dq = (0.0, 0.0)
        self.i_ref = (self._eq.i_d, 0.0)
        self.v_filtered = 0.0
        self.duty_dq = (self._eq.d_d, self._eq.d_q)
        self.saturated = False

    def _filters(self, m) -> tuple[float, float, float]:
        """Push the sample through the DQ transform and the ripple filter: (I_d, I_q, V_f)."""
        i_d, i_q = self._tf.update(m.input_current, m.source_angle)
        v_c = m.dc_voltage
        # ripple filter: moving average over half a source period (before it fills: the mean so far)
        n = len(self._ma)
        self._ma_sum += v_c - self._ma[self._ma_idx]
        self._ma[self._ma_idx] = v_c
        self._ma_idx = (self._ma_idx + 1) % n
        if self._ma_idx == 0:  # once per window: the exact sum, so rounding cannot drift over long runs
            self._ma_sum = math.fsum(self._ma)
        self._ma_count = min(self._ma_count + 1, n)
        v_f = self._ma_sum / self._ma_count
        self.i_dq = (i_d, i_q)
        self.v_filtered = v_f
        return i_d, i_q, v_f

    def observe(self, m) -> None:
        """Track a sample without controlling (fills the DQ and ripple-filter buffers, e.g. in open loop)."""
        self._filters(m)

    def step(self, m, correction: tuple[float, float] = (0.0, 0.0)) -> float:
        th = m.source_angle
        i_d, i_q, v_f = self._filters(m)
        v_c = m.dc_voltage
        # outer voltage loop -> I_d reference, clamped, integrator held while clamped (anti-windup)
        ev = self._v_ref - v_f
        kp_v, ki_v, lim = self.design.kp_v, self.design.ki_v, self._limit
        zv = self._zv + ev
        i_d_ref = kp_v * ev + ki_v * zv
        if -lim <= i_d_ref <= lim:
            self._zv = zv
        else:
            i_d_ref = max(-lim, min(lim, kp_v * ev + ki_v * self._zv))
        # current loops
        e_d, e_q = i_d_ref - i_d, -i_q
        c_d, c_q = correction
        p_d, p_q = e_d + c_d, e_q + c_q
        z_d, z_q = self._z[0] + p_d, self._z[1] + p_q
        eq = self._eq
        dx0, dx1, dx2 = i_d - eq.i_d, i_q, v_c - self._v_ref
        K = self._Kx
        D_d = eq.d_d - (K[0][0] * dx0 + K[0][1] * dx1 + K[0][2] * dx2) + self._kp[0] * p_d + self._ki[0] * z_d
        D_q = eq.d_q - (K[1][0] * dx0 + K[1][1] * dx1 + K[1][2] * dx2) + self._kp[1] * p_q + self._ki[1] * z_q
        ta = th + self._advance
        duty = math.cos(ta) * D_d - math.sin(ta) * D_q
        self.saturated = not -1.0 <= duty <= 1.0
        if not self.saturated:  # conditional integration: hold the integrators while the duty saturates
            self._z[0], self._z[1] = z_d, z_q
            out = duty
        else:
            out = 1.0 if duty > 1.0 else -1.0
        self.error = (e_d, e_q)
        self.i_ref = (i_d_ref, 0.0)
        self.duty_dq = (D_d, D_q)
        return out
