"""Validation of the averaged model (eq. 8.4) against the switched circuit (eq. 8.3) by a sweep of the
source frequency at constant duty (figs. 8.3-8.4).

With the duty held constant, eq. 8.4 is linear in the source voltage (sec. 8.2.2), so the comparison
is a frequency response. **The response is the admittance from the source voltage to the inductor
(input) current, I_L / V_s**, the quantity the current loop shapes; the response to the capacitor
voltage V_C / V_s is reported too. It is measured as a small-signal response around a DC operating
point: the source is ``V_bias + a cos(2 pi f t)`` with ``V_bias`` = the circuit's source amplitude
(12 V) and a small ``a`` (0.5 V), so that the current never crosses zero. Across a zero crossing the
switched circuit is not linear (dead time and forward drops flip with the current's sign, sec.
8.5.2.1) and has no frequency response to compare with; away from it the drops and the dead time
shift the operating point but not the small-signal dynamics, which is what eq. 8.4 claims to model.

For each frequency the plants start on the averaged model's periodic steady state, are left to
settle, and the response is taken by a single-bin DFT (lock-in) over whole periods of the
excitation, sampled at the carrier peak as the controller sees it (sec. 8.2.1). The default
frequencies divide the 10 kHz sampling rate (whole periods are whole numbers of samples) from
10 Hz to 1 kHz. The model's response is eq. 8.4's transfer function at the same duty.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import control
import numpy as np

from rectifier_control.circuit import CircuitSpec
from rectifier_control.simulator import AveragedRectifier, SwitchedRectifier

DEFAULT_DUTIES = (0.3, 0.5)


def default_frequencies(circuit: CircuitSpec, f_max: float = 1000.0) -> np.ndarray:
    """Frequencies from 10 Hz to f_max whose periods are whole numbers of samples (14 at 10 kHz)."""
    fs = circuit.carrier_hz
    n_samples = (1000, 500, 400, 250, 200, 125, 100, 80, 50, 40, 25, 20, 16, 10)
    f = np.array([fs / n for n in n_samples if fs / n <= f_max + 1e-9], dtype=float)
    return f


def averaged_model(circuit: CircuitSpec, duty: float) -> control.StateSpace:
    """Eq. 8.4 at a constant duty: states [I_L, V_C], input V_s, outputs [I_L, V_C]."""
    L, C, R, r = circuit.inductance_h, circuit.capacitance_f, circuit.load_ohm, circuit.r_esr_ohm
    A = np.array([[-r / L, -duty / L], [duty / C, -1.0 / (R * C)]])
    B = np.array([[1.0 / L], [0.0]])
    return control.ss(A, B, np.eye(2), np.zeros((2, 1)), inputs=["V_s"], outputs=["I_L", "V_C"])


@dataclass
class DutySweep:
    """One duty cycle's sweep: magnitudes in dB (admittance I_L/V_s in dB re 1 S; V_C/V_s in dB) and phases."""

    duty: float
    frequencies_hz: np.ndarray
    model_db: np.ndarray
    averaged_db: np.ndarray
    switched_db: np.ndarray
    model_phase_deg: np.ndarray
    switched_phase_deg: np.ndarray
    vc_model_db: np.ndarray
    vc_switched_db: np.ndarray

    @property
    def worst_gap_db(self) -> float:
        """Largest |switched - model| current-response magnitude difference over the sweep."""
        return float(np.max(np.abs(self.switched_db - self.model_db)))

    @property
    def averaged_gap_db(self) -> float:
        """Largest |averaged simulator - eq. 8.4 transfer function| (integration check)."""
        return float(np.max(np.abs(self.averaged_db - self.model_db)))


@dataclass
class ModelValidation:
    sweeps: dict = field(default_factory=dict)  # duty -> DutySweep
    bias_v: float = 0.0
    amplitude_v: float = 0.0

    @property
    def worst_gap_db(self) -> float:
        return max(s.worst_gap_db for s in self.sweeps.values())

    def as_dict(self) -> dict:
        return {"bias_v": self.bias_v, "amplitude_v": self.amplitude_v, "worst_gap_db": self.worst_gap_db,
                "sweeps": {str(d): {"frequencies_hz": s.frequencies_hz.tolist(), "model_db": s.model_db.tolist(),
                                    "averaged_db": s.averaged_db.tolist(), "switched_db": s.switched_db.tolist(),
                                    "worst_gap_db": s.worst_gap_db}
                           for d, s in self.sweeps.items()}}


def _lock_in(x: np.ndarray, f: float, Ts: float, t0: float) -> complex:
    t = t0 + Ts * np.arange(len(x))
    return complex(2.0 * np.mean((x - np.mean(x)) * np.exp(-2j * math.pi * f * t)))


def _measure(plant, duty: float, f: float, amplitude: float, settle_s: float,
             min_measure_s: float) -> tuple[complex, complex]:
    """Settle, then the complex responses of I_L and V_C to the source's ``amplitude cos(theta)``."""
    Ts = plant.Ts
    n_periods = max(2, math.ceil(min_measure_s * f))
    n_meas = int(round(n_periods / (f * Ts)))
    for _ in range(int(round(settle_s / Ts))):
        plant.step(duty)
    th0 = plant.measure().source_angle  # the excitation is amplitude cos(th0 + 2 pi f t) from here
    i = np.empty(n_meas)
    v = np.empty(n_meas)
    for k in range(n_meas):
        m = plant.measure()
        i[k], v[k] = m.input_current, m.dc_voltage
        plant.step(duty)
    ref = amplitude * complex(math.cos(th0), math.sin(th0))
    return _lock_in(i, f, Ts, 0.0) / ref, _lock_in(v, f, Ts, 0.0) / ref


def sweep(circuit: CircuitSpec, duty: float, frequencies_hz=None, *, bias_v: float | None = None,
          amplitude_v: float = 0.5, settle_s: float = 0.15, min_measure_s: float = 0.1) -> DutySweep:
    """Averaged and switched simulators against eq. 8.4 at one duty (see the module docstring)."""
    f_all = default_frequencies(circuit) if frequencies_hz is None else np.asarray(frequencies_hz, dtype=float)
    bias = circuit.source_peak_v if bias_v is None else float(bias_v)
    model = averaged_model(circuit, duty)
    resp = np.asarray(model(2j * math.pi * f_all))  # (2, 1, nf)
    H_i, H_v = resp[0, 0], resp[1, 0]
    A, B = np.asarray(model.A), np.asarray(model.B)
    x_dc = -np.linalg.solve(A, B[:, 0] * bias)

    plants = {"averaged": AveragedRectifier(circuit), "switched": SwitchedRectifier(circuit)}
    # settle each plant once at the DC operating point (the switched one's differs: drops, dead time)
    for p in plants.values():
        p.reset(current=x_dc[0], dc_voltage=x_dc[1])
        p.set_source(0.0, 0.0, offset=bias)
        for _ in range(int(round(0.6 / p.Ts))):
            p.step(duty)
    out = {}
    for name, base in plants.items():
        ri, rv = [], []
        for f, hi, hv in zip(f_all, H_i, H_v):
            p = copy.deepcopy(base)
            i0, v0 = p.state
            # start on the averaged model's periodic steady state around this plant's DC point
            p.set_state(i0 + (hi * amplitude_v).real, v0 + (hv * amplitude_v).real)
            p.set_source(amplitude_v, f, offset=bias, phase=0.0)
            a, b = _measure(p, duty, f, amplitude_v, settle_s, min_measure_s)
            ri.append(a)
            rv.append(b)
        out[name] = (np.array(ri), np.array(rv))

    def db(x):
        return 20.0 * np.log10(np.abs(x))

    return DutySweep(duty=float(duty), frequencies_hz=f_all, model_db=db(H_i), averaged_db=db(out["averaged"][0]),
                     switched_db=db(out["switched"][0]), model_phase_deg=np.degrees(np.angle(H_i)),
                     switched_phase_deg=np.degrees(np.angle(out["switched"][0])), vc_model_db=db(H_v),
                     vc_switched_db=db(out["switched"][1]))


def validate_averaged_model(circuit: CircuitSpec | None = None, duties=DEFAULT_DUTIES, frequencies_hz=None,
                            **kwargs) -> ModelValidation:
    """Figs. 8.3-8.4: the sweep at each duty (0.3 and 0.5 by default)."""
    circuit = circuit or CircuitSpec()
    result = ModelValidation(bias_v=circuit.source_peak_v if kwargs.get("bias_v") is None else kwargs["bias_v"],
                             amplitude_v=kwargs.get("amplitude_v", 0.5))
    for d in duties:
        result.sweeps[float(d)] = sweep(circuit, float(d), frequencies_hz, **kwargs)
    return result
