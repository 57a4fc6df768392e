"""The boost rectifier as a plant: the switched circuit of eq. 8.3 and the averaged model of eq. 8.4.

Both plants have the same interface, one carrier period per ``step(duty)``:

- ``measure()`` -> :class:`RectifierSample` at the present sample (the carrier peak, sec. 8.2.1),
- ``step(duty)`` applies duty D in [-1, 1] (clipped; non-finite refused) over one carrier period,
- ``step_gates_off()`` holds all four IGBTs off for one period (the safe state of a real
  inverter): the bridge is a diode rectifier that conducts only while |v_s| exceeds V_C,
- ``reset()``, ``sample`` (k), ``time`` (s), ``Ts``, ``set_source(amplitude, frequency, ...)``.

``measure()`` is the sensors' reading: the inductor current carries the current sensor's noise
(``CircuitSpec.current_noise_a``, one draw per sample from ``noise_seed``, restarted by ``reset``),
``state`` is the circuit's true [i_L, v_C].

The source is ``v_s = offset + amplitude cos(theta)``; ``source_angle`` is theta mod 2 pi. The duty
handed to ``step`` at sample k acts over [t_k, t_k+1] (the update happens at the carrier peak where
the sample is taken; no extra computation delay is modelled).

**Switched model (eq. 8.3).** Bipolar sinusoidal PWM (fig. 8.2): the duty is compared with a
triangular carrier in [-1, 1] that starts each period at its peak; while D > carrier, S1A and S2B
conduct and the bridge applies +V_C, otherwise S1B and S2A and the bridge applies -V_C (so
``s_1A - s_2A`` of eq. 8.3 is +1 or -1, and the period average is D V_C, eq. 8.4). Every transition
is followed by ``dead_time_s`` with all four IGBTs off: the inductor current then freewheels through
the diodes, so the bridge applies sign(i_L) V_C, and if the current reaches zero the diodes block
and it stays zero (for the 2 us of a dead time; with all gates off for whole periods,
``step_gates_off``, a blocked bridge starts conducting again once |v_s| exceeds V_C). In every state two devices conduct and drop ``2 forward_drop_v tanh(i/knee)``
against the current: the diode-like non-linearity at the zero crossing of sec. 8.5.2.1.

Within each piece of constant switch state the circuit is linear (state [i_L, v_C]); each piece is
integrated exactly (closed-form 2x2 matrix exponential), with the source and the forward drop held
at their values at the piece's midpoint / start. The pieces are the ``substeps`` uniform sub-steps
of the period, split at the switching instants, so the ripple is resolved (``record_ripple``).
Because the triangle is symmetric about the period's centre, the value at the carrier peak equals
the ripple average over the period (sec. 8.2.1); that is what ``measure()`` returns.

**Averaged model (eq. 8.4).** With D held over the period, eq. 8.4 is linear; it is integrated
exactly over the period for a sinusoidal source (homogeneous solution plus the sinusoid's particular
solution), so it is exact for the ZOH duty at any source frequency.
"""

from __future__ import annotations

import cmath
import math
import random
from dataclasses import dataclass

from rectifier_control.circuit import CircuitSpec

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class RectifierSample:
    """What the controller reads at sample k (the carrier peak).

    source_voltage (V), input_current i_L (A), dc_voltage v_C (V), source_angle theta in [0, 2 pi)
    with v_s = amplitude cos(theta), time (s).
    """

    k: int
    time: float
    source_voltage: float
    input_current: float
    dc_voltage: float
    source_angle: float


def _checked_duty(duty: float) -> float:
    try:
        d = float(duty)
    except (TypeError, ValueError):
        raise ValueError(f"duty must be a finite number in [-1, 1], got {duty!r}") from None
    if not math.isfinite(d):
        raise ValueError(f"duty must be a finite number in [-1, 1], got {duty!r}; refusing to step")
    return -1.0 if d < -1.0 else (1.0 if d > 1.0 else d)


def _expm2(a11: float, a12: float, a21: float, a22: float, h: float) -> tuple[float, float, float, float]:
    """exp(M h) for a real 2x2 M by the Cayley-Hamilton closed form (under-, critically or over-damped)."""
    half_tr = 0.5 * (a11 + a22)
    disc = half_tr * half_tr - (a11 * a22 - a12 * a21)
    e = math.exp(half_tr * h)
    if disc < -1e-12:
        nu = math.sqrt(-disc)
        c, s = math.cos(nu * h), math.sin(nu * h) / nu
    elif disc > 1e-12:
        nu = math.sqrt(disc)
        c, s = math.cosh(nu * h), math.sinh(nu * h) / nu
    else:
        c, s = 1.0, h
    n11 = a11 - half_tr
    return e * (c + s * n11), e * s * a12, e * s * a21, e * (c - s * n11)


class _RectifierPlant:
    """State, source and bookkeeping shared by the two fidelities."""

    def __init__(self, circuit: CircuitSpec | None = None) -> None:
        self.circuit = circuit if circuit is not None else CircuitSpec()
        c = self.circuit
        self.Ts = c.Ts
        self._L, self._C, self._R, self._r = c.inductance_h, c.capacitance_f, c.load_ohm, c.r_esr_ohm
        self._a11 = -self._r / self._L
        self._a22 = -1.0 / (self._R * self._C)
        self._b = 1.0 / self._L
        self._c = 1.0 / self._C
        self._noise_sd = c.current_noise_a
        self.set_source(c.source_peak_v, c.source_frequency_hz)
        self.reset()

    # -- source ---------------------------------------------------------------------------------
    def set_source(self, amplitude: float, frequency: float, *, offset: float = 0.0,
                   phase: float | None = None) -> None:
        """Source ``offset + amplitude cos(theta)`` at ``frequency`` Hz from now on (theta continues).

        ``phase`` (rad) sets theta now; by default the angle runs on continuously. A frequency of 0 with
        an offset gives a DC source.
        """
        for name, value, lo, hi in (("amplitude", amplitude, 0.0, 1e4), ("frequency", frequency, 0.0, 0.5 / self.Ts),
                                    ("offset", offset, -1e4, 1e4)):
            v = float(value)
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name} {value!r} is outside [{lo:g}, {hi:g}]")
        self._amp = float(amplitude)
        self._freq = float(frequency)
        self._w = TWO_PI * self._freq
        self._off = float(offset)
        if phase is not None:
            if not math.isfinite(float(phase)):
                raise ValueError(f"phase must be finite, got {phase!r}")
            self._theta = float(phase) % TWO_PI
        self._source_changed()

    def _source_changed(self) -> None:
        pass

    @property
    def source(self) -> tuple[float, float, float]:
        """(amplitude V, frequency Hz, offset V) of the present source."""
        return self._amp, self._freq, self._off

    # -- state ----------------------------------------------------------------------------------
    def reset(self, *, dc_voltage: float = 0.0, current: float = 0.0, phase: float = 0.0) -> None:
        """Back to sample 0 with the given capacitor voltage and inductor current and source angle."""
        for name, v in (("dc_voltage", dc_voltage), ("current", current), ("phase", phase)):
            if not math.isfinite(float(v)):
                raise ValueError(f"{name} must be finite, got {v!r}")
        self.sample = 0
        self._i = float(current)
        self._v = float(dc_voltage)
        self._theta = float(phase) % TWO_PI
        self._end_plus = False
        self._rng = random.Random(self.circuit.noise_seed)
        self._draw_noise()

    def _draw_noise(self) -> None:
        """The current sensor's noise at the present sample."""
        self._noise = self._rng.gauss(0.0, self._noise_sd) if self._noise_sd else 0.0

    def set_state(self, current: float, dc_voltage: float) -> None:
        """Overwrite [i_L, v_C] (e.g. to start at an operating point) without touching time."""
        if not (math.isfinite(float(current)) and math.isfinite(float(dc_voltage))):
            raise ValueError("current and dc_voltage must be finite")
        self._i, self._v = float(current), float(dc_voltage)

    @property
    def time(self) -> float:
        return self.sample * self.Ts

    @property
    def state(self) -> tuple[float, float]:
        """(i_L A, v_C V) now."""
        return self._i, self._v

    def measure(self) -> RectifierSample:
        th = self._theta
        return RectifierSample(self.sample, self.time, self._off + self._amp * math.cos(th), self._i + self._noise,
                               self._v, th)

    def _advance_angle(self) -> None:
        self._theta = (self._theta + self._w * self.Ts) % TWO_PI
        self.sample += 1
        self._draw_noise()


class SwitchedRectifier(_RectifierPlant):
    """The switched circuit of eq. 8.3 with PWM, dead time and forward drops (see the module docstring).

    ``record_ripple = True`` keeps ``last_period``: (t, i_L, v_C) at every piece boundary of the last
    period, to look at the ripple.
    """

    def __init__(self, circuit: CircuitSpec | None = None) -> None:
        super().__init__(circuit)
        c = self.circuit
        self.substeps = c.substeps
        self._h = self.Ts / self.substeps
        self._td = c.dead_time_s
        self._grid = [j * self._h for j in range(self.substeps + 1)]
        self._drop = c.bridge_drop_v
        self._inv_knee = 1.0 / c.knee_current_a
        self._tau_rc = self._R * self._C
        self._det = self._a11 * self._a22 + self._b * self._c
        self._full = {s: self._piece(s, self._h) for s in (1, -1)}
        self.record_ripple = False
        self.last_period: list[tuple[float, float, float]] = []

    def _piece(self, s: int, h: float) -> tuple[float, ...]:
        """(Phi, Gamma) of bridge state s over h: x+ = Phi x + Gamma u, u the voltage at the inductor's input."""
        a11, a22, b, c = self._a11, self._a22, self._b, self._c
        p11, p12, p21, p22 = _expm2(a11, -s * b, s * c, a22, h)
        # Gamma = M^-1 (Phi - I) [b, 0]^T, M^-1 = [[a22, s b], [-s c, a11]] / det
        det = self._det
        g1 = (a22 * (p11 - 1.0) * b + s * b * p21 * b) / det
        g2 = (-s * c * (p11 - 1.0) * b + a11 * p21 * b) / det
        return p11, p12, p21, p22, g1, g2

    def step(self, duty: float) -> None:
        self._step(_checked_duty(duty))

    def step_gates_off(self) -> None:
        self._step(None)

    def _step(self, d: float | None) -> None:
        """One carrier period with duty d, or with all gates off (d = None)."""
        T, td = self.Ts, self._td
        if d is None:
            self._step_pieces([(0.0, T)], False, 0.0, 0.0, self._grid, restart=True)
            self._end_plus = False
            return
        if d >= 1.0:
            a, b = 0.0, T
        elif d <= -1.0:
            a = b = 0.5 * T
        else:
            a = 0.25 * (1.0 - d) * T
            b = T - a
        plus = b > a
        dead: list[tuple[float, float]] = []
        start_plus = plus and a == 0.0
        if start_plus != self._end_plus:  # a transition at the period boundary (only when |D| hits 1)
            dead.append((0.0, min(td, a) if (plus and a > 0.0) else min(td, T)))
        if plus and a > 0.0:
            dead.append((a, min(a + td, b)))
        if plus and b < T:
            dead.append((b, min(b + td, T)))
        self._end_plus = plus and b >= T

        points = set(self._grid)
        for t0, t1 in dead:
            points.add(t0)
            points.add(t1)
        if plus:
            points.add(a)
            points.add(b)
        self._step_pieces(dead, plus, a, b, sorted(points), restart=False)

    def _step_pieces(self, dead, plus: bool, a: float, b: float, bps, restart: bool) -> None:
        """Integrate the period piece by piece; ``restart``: a blocked bridge conducts again once
        |v_s| > V_C (whole periods with the gates off)."""
        i, v = self._i, self._v
        amp, off, w, th0 = self._amp, self._off, self._w, self._theta
        drop, inv_knee, h = self._drop, self._inv_knee, self._h
        full_p, full_m = self._full[1], self._full[-1]
        tiny = 1e-9 * h
        record = self.record_ripple
        trace = [(0.0, i, v)] if record else None
        cos, tanh = math.cos, math.tanh
        t0 = bps[0]
        for t1 in bps[1:]:
            dt = t1 - t0
            if dt <= tiny:
                t0 = t1
                continue
            mid = t0 + 0.5 * dt
            is_dead = False
            for d0, d1 in dead:
                if d0 <= mid < d1:
                    is_dead = True
                    break
            if is_dead:
                src = off + amp * cos(th0 + w * mid)
                if i == 0.0 and not (restart and abs(src) > v):
                    # diodes blocking: no current, the capacitor feeds the load
                    v *= math.exp(-dt / self._tau_rc)
                    t0 = t1
                    if record:
                        trace.append((t1, i, v))
                    continue
                s = (1 if i > 0.0 else -1) if i != 0.0 else (1 if src > 0.0 else -1)
            else:
                s = 1 if (plus and a <= mid < b) else -1
            u = off + amp * cos(th0 + w * mid) - drop * tanh(i * inv_knee)
            if abs(dt - h) <= tiny:
                p11, p12, p21, p22, g1, g2 = full_p if s == 1 else full_m
            else:
                p11, p12, p21, p22, g1, g2 = self._piece(s, dt)
            i_new = p11 * i + p12 * v + g1 * u
            v = p21 * i + p22 * v + g2 * u
            if is_dead and i_new * s < 0.0:
                i_new = 0.0  # the freewheeling current reached zero: the diodes block
            i = i_new
            t0 = t1
            if record:
                trace.append((t1, i, v))
        self._i, self._v = i, v
        if record:
            self.last_period = trace
        self._advance_angle()


class AveragedRectifier(_RectifierPlant):
    """The averaged model of eq. 8.4, integrated exactly over each period for the sinusoidal source."""

    def _source_changed(self) -> None:
        self._cache: dict[float, tuple] = {}

    def _period_map(self, d: float) -> tuple:
        """Phi, Gamma_dc and the sinusoid's particular-solution vector P for duty d (cached)."""
        hit = self._cache.get(d)
        if hit is not None:
            return hit
        a11, a22, b, c, T = self._a11, self._a22, self._b, self._c, self.Ts
        m12, m21 = -d * b, d * c
        p = _expm2(a11, m12, m21, a22, T)
        det = a11 * a22 - m12 * m21
        # Gamma_dc = M^-1 (Phi - I) [b, 0]^T
        g1 = (a22 * (p[0] - 1.0) * b - m12 * p[2] * b) / det
        g2 = (-m21 * (p[0] - 1.0) * b + a11 * p[2] * b) / det
        # particular solution of x' = M x + B amp e^{j w t}: x_p = (j w I - M)^-1 B amp e^{j w t}
        jw = 1j * self._w
        det_c = (jw - a11) * (jw - a22) - m12 * m21
        P1 = b * (jw - a22) / det_c
        P2 = b * m21 / det_c
        out = (p, g1, g2, P1, P2)
        if len(self._cache) > 4096:
            self._cache.clear()
        self._cache[d] = out
        return out

    def step(self, duty: float) -> None:
        self._step(_checked_duty(duty))

    def step_gates_off(self) -> None:
        """The diode bridge averaged over the period: it applies sign(i) V_C while conducting (D =
        sign(i)); a zero current stays zero unless |v_s| exceeds V_C at the sample, and a current
        that would reverse within the period ends at zero (the diodes block)."""
        i, v = self._i, self._v
        if i == 0.0:
            src = self._off + self._amp * math.cos(self._theta)
            if abs(src) <= v:
                self._v = v * math.exp(-self.Ts / (self._R * self._C))
                self._advance_angle()
                return
            d = 1.0 if src > 0.0 else -1.0
        else:
            d = 1.0 if i > 0.0 else -1.0
        self._step(d)
        if self._i * d < 0.0:
            self._i = 0.0

    def _step(self, d: float) -> None:
        (p11, p12, p21, p22), g1, g2, P1, P2 = self._period_map(d)
        i, v = self._i, self._v
        if self._amp != 0.0:
            e0 = self._amp * cmath.exp(1j * self._theta)
            e1 = e0 * cmath.exp(1j * self._w * self.Ts)
            x0i, x0v = (P1 * e0).real, (P2 * e0).real
            x1i, x1v = (P1 * e1).real, (P2 * e1).real
        else:
            x0i = x0v = x1i = x1v = 0.0
        di, dv = i - x0i, v - x0v
        self._i = p11 * di + p12 * dv + x1i + g1 * self._off
        self._v = p21 * di + p22 * dv + x1v + g2 * self._off
        self._advance_angle()


def make_plant(circuit: CircuitSpec, fidelity: str = "switched") -> _RectifierPlant:
    """The plant of the given fidelity: ``switched`` (eq. 8.3) or ``averaged`` (eq. 8.4)."""
    if fidelity == "switched":
        return SwitchedRectifier(circuit)
    if fidelity == "averaged":
        return AveragedRectifier(circuit)
    raise ValueError(f"unknown fidelity {fidelity!r}; accepted: switched, averaged")
