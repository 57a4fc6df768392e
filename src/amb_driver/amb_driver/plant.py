"""The spindle's linear plant in continuous time, assembled once from the rig file: the modal rotor
with gyroscopics (eq. 2.15), the housing on its springs, the amplifiers' current loops, the
bearings' linearized forces (eq. 2.2-2.3), the sensor and accelerometer front ends; its exact
zero-order-hold discretization, and the mechanical modes with their whirl and shape.

Two forms share every matrix: the simulator's (eight coil currents and the held nonlinear inputs)
and the linear design model's (four differential currents), so ``Simulator.linearize`` and the
nonlinear simulator differ only by the higher-order terms of eq. 2.1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from amb_driver.bearing import amplifier_pole_rad_s, linearized_gains
from amb_driver.rig import Rig
from amb_driver.rotor import ModalRotor, assemble_rotor, modal_truncation
from amb_driver.sensors import accelerometer_pole_rad_s, sensor_pole_rad_s

TWO_PI = 2.0 * math.pi

MODE_STATIONS = ("front_sensor", "front_actuator", "rear_sensor", "rear_actuator", "tip")


@dataclass(frozen=True)
class ModeInfo:
    """One mode of the open-loop rotor-bearing-housing structure at a spin speed."""

    freq_hz: float
    damping_ratio: float
    whirl: str  # "forward", "backward" or "none" (planar, at standstill)
    kind: str  # "rigid", "flexible" or "housing"
    multiplicity: int
    shape: dict[str, float]  # V-plane displacement at MODE_STATIONS, largest along the rotor = 1


class Layout:
    """Indices of the continuous-time state and of the held inputs of the plant."""

    def __init__(self, n_modes: int, n_disks: int, differential: bool) -> None:
        nm = n_modes
        self.n_modes = nm
        self.q = slice(0, 2 * nm)  # modal displacements, V modes then W modes
        self.qd = slice(2 * nm, 4 * nm)
        o = 4 * nm
        self.h = slice(o, o + 2)  # housing V, W
        self.hd = slice(o + 2, o + 4)
        o += 4
        n_cur = 4 if differential else 8
        self.cur = slice(o, o + n_cur)  # coil currents (V13+, V13-, W13+, ...) or differential currents
        o += n_cur
        self.sens = slice(o, o + 6)  # sensor front ends: V13, W13, V24, W24, tip V, tip W
        o += 6
        self.acc = slice(o, o + (0 if differential else 2))
        o += 0 if differential else 2
        self.n_states = o
        # held inputs
        self.w_cur = slice(0, n_cur)  # coil references (A) or control currents (A)
        i = n_cur
        self.w_res = slice(i, i + (0 if differential else 4))  # bearing force beyond its linearization
        i += 0 if differential else 4
        self.w_tip = slice(i, i + 2)
        i += 2
        n_d = 0 if differential else 2 * n_disks
        self.w_disk = slice(i, i + n_d)
        i += n_d
        self.w_contact = slice(i, i + (0 if differential else 4))
        i += 0 if differential else 4
        self.n_inputs = i


class Plant:
    """Continuous-time linear part of the rig built once from the rig file.

    Two forms share every matrix: the simulator's (eight coil currents, residual bearing forces,
    disk forces and contact forces as inputs, plus the accelerometer) and the linear design model's
    (four differential currents, inputs [i_V13, i_W13, i_V24, i_W24, f_tipV, f_tipW]).
    """

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        stations = rig.stations()
        rotor = rig.rotor
        self.model = assemble_rotor(rotor, stations)
        self.modal: ModalRotor = modal_truncation(self.model, rotor.mode_cutoff_hz, rotor.modal_damping_ratio)
        self.disk_names = tuple(d.name for d in rotor.disks)
        self.shape = {name: self.modal.station_shape(name) for name in stations}
        self.gains = {side: linearized_gains(getattr(rig.bearings, side)) for side in ("front", "rear")}
        self.sim_layout = Layout(self.modal.n_modes, len(self.disk_names), differential=False)
        self.lin_layout = Layout(self.modal.n_modes, len(self.disk_names), differential=True)
        self._sim_a0, self._sim_a1, self._sim_b = self._build(self.sim_layout)
        self._lin_a0, self._lin_a1, self._lin_b = self._build(self.lin_layout)

    # axis a -> (bearing side, plane 0 = V / 1 = W)
    @staticmethod
    def axis_side_plane(a: int) -> tuple[str, int]:
        return ("front" if a < 2 else "rear"), a % 2

    def _build(self, lay: Layout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rig, nm = self.rig, self.modal.n_modes
        n, m = lay.n_states, lay.n_inputs
        a0 = np.zeros((n, n))
        a1 = np.zeros((n, n))
        b = np.zeros((n, m))
        q0, qd0, h0, hd0 = lay.q.start, lay.qd.start, lay.h.start, lay.hd.start
        om, zeta = self.modal.omega, self.modal.damping_ratio
        mh = rig.housing.mass_kg
        wh = TWO_PI * rig.housing.natural_frequency_hz
        kh, ch = mh * wh * wh, 2.0 * rig.housing.damping_ratio * mh * wh
        for p in range(2):
            qs = slice(q0 + p * nm, q0 + (p + 1) * nm)
            qds = slice(qd0 + p * nm, qd0 + (p + 1) * nm)
            a0[qs, qds] = np.eye(nm)
            a0[qds, qs] = -np.diag(om ** 2)
            a0[qds, qds] = -np.diag(2.0 * zeta * om)
            a0[h0 + p, hd0 + p] = 1.0
            a0[hd0 + p, h0 + p] = -kh / mh
            a0[hd0 + p, hd0 + p] = -ch / mh
        # Gyroscopics (eq. 2.15): V equations get -Omega P qd_W, W equations +Omega P qd_V.
        pm = self.modal.polar
        a1[qd0:qd0 + nm, qd0 + nm:qd0 + 2 * nm] = -pm
        a1[qd0 + nm:qd0 + 2 * nm, qd0:qd0 + nm] = pm

        def add_force(row_scale: np.ndarray, station: str, plane: int, target: np.ndarray, col: int,
                      reaction: bool) -> None:
            """A force at a station (plane V or W) acting on the rotor and, if reaction, back on the housing."""
            phi = self.shape[station]
            target[qd0 + plane * nm:qd0 + (plane + 1) * nm, col] += phi * row_scale
            if reaction:
                target[hd0 + plane, col] -= row_scale / mh

        def relative_row(station: str, plane: int) -> np.ndarray:
            """State row of the rotor displacement at a station relative to the housing."""
            r = np.zeros(n)
            r[q0 + plane * nm:q0 + (plane + 1) * nm] = self.shape[station]
            r[h0 + plane] = -1.0
            return r

        wa = amplifier_pole_rad_s(rig.amplifier)
        for a in range(4):
            side, plane = self.axis_side_plane(a)
            g = self.gains[side]
            station = f"{side}_actuator"
            rel = relative_row(station, plane)
            phi = self.shape[station]
            # linearized bearing force k_s x_rel + k_i i (eq. 2.2-2.3), with its reaction on the housing
            ks_force = g.negative_stiffness_n_m * rel
            a0[qd0 + plane * nm:qd0 + (plane + 1) * nm, :] += np.outer(phi, ks_force)
            a0[hd0 + plane, :] -= ks_force / mh
            if lay.cur.stop - lay.cur.start == 8:
                cols = [lay.cur.start + 2 * a, lay.cur.start + 2 * a + 1]
                gains = [0.5 * g.current_gain_n_a, -0.5 * g.current_gain_n_a]
                for c, kc in zip(cols, gains):
                    a0[qd0 + plane * nm:qd0 + (plane + 1) * nm, c] += phi * kc
                    a0[hd0 + plane, c] -= kc / mh
                for j, c in enumerate(cols):
                    a0[c, c] = -wa
                    b[c, lay.w_cur.start + 2 * a + j] = wa
                add_force(np.array(1.0), station, plane, b, lay.w_res.start + a, reaction=True)
            else:
                c = lay.cur.start + a
                a0[qd0 + plane * nm:qd0 + (plane + 1) * nm, c] += phi * g.current_gain_n_a
                a0[hd0 + plane, c] -= g.current_gain_n_a / mh
                a0[c, c] = -wa
                b[c, lay.w_cur.start + a] = wa
        for plane in range(2):
            add_force(np.array(1.0), "tip", plane, b, lay.w_tip.start + plane, reaction=False)
        if lay.w_disk.stop > lay.w_disk.start:
            for i, name in enumerate(self.disk_names):
                for plane in range(2):
                    add_force(np.array(1.0), f"disk:{name}", plane, b, lay.w_disk.start + 2 * i + plane,
                              reaction=False)
        if lay.w_contact.stop > lay.w_contact.start:
            for s, side in enumerate(("front", "rear")):
                for plane in range(2):
                    add_force(np.array(1.0), f"{side}_backup", plane, b, lay.w_contact.start + 2 * s + plane,
                              reaction=True)
        # Sensor front ends: first-order lags of the displacement relative to the housing.
        sens = [("front_sensor", 0), ("front_sensor", 1), ("rear_sensor", 0), ("rear_sensor", 1),
                ("tip", 0), ("tip", 1)]
        specs = [rig.sensors.front, rig.sensors.front, rig.sensors.rear, rig.sensors.rear,
                 rig.sensors.tip, rig.sensors.tip]
        for j, ((station, plane), spec) in enumerate(zip(sens, specs)):
            ws = sensor_pole_rad_s(spec.bandwidth_hz)
            row = lay.sens.start + j
            a0[row, :] += ws * relative_row(station, plane)
            a0[row, row] -= ws
        if lay.acc.stop > lay.acc.start:
            wacc = accelerometer_pole_rad_s(rig.accelerometer)
            for plane in range(2):
                row = lay.acc.start + plane
                a0[row, :] += wacc * a0[hd0 + plane, :]
                a1[row, :] += wacc * a1[hd0 + plane, :]
                b[row, :] += wacc * b[hd0 + plane, :]
                a0[row, row] -= wacc
        return a0, a1, b

    def sim_matrices(self, spin_hz: float) -> tuple[np.ndarray, np.ndarray]:
        """Continuous A, B of the simulator's form at a spin speed."""
        return self._sim_a0 + TWO_PI * spin_hz * self._sim_a1, self._sim_b

    def linear_matrices(self, spin_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Continuous A, B, C of the linear model (inputs 4 currents + 2 tip forces; outputs 4 + 2 probes)."""
        lay = self.lin_layout
        a = self._lin_a0 + TWO_PI * spin_hz * self._lin_a1
        c = np.zeros((6, lay.n_states))
        c[np.arange(6), lay.sens.start + np.arange(6)] = 1.0
        return a, self._lin_b, c

    def station_rows(self, layout: Layout, stations: list[tuple[str, int]], velocity: bool = False
                     ) -> np.ndarray:
        """Rows picking rotor displacement (or velocity) relative to the housing at (station, plane)."""
        nm = self.modal.n_modes
        base_q = layout.qd.start if velocity else layout.q.start
        base_h = layout.hd.start if velocity else layout.h.start
        rows = np.zeros((len(stations), layout.n_states))
        for r, (station, plane) in enumerate(stations):
            rows[r, base_q + plane * nm:base_q + (plane + 1) * nm] = self.shape[station]
            rows[r, base_h + plane] = -1.0
        return rows


def zoh(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization of dx/dt = A x + B w."""
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a
    big[:n, n:] = b
    e = scipy.linalg.expm(big * ts)
    return e[:n, :n], e[:n, n:]


def mechanical_modes(plant: Plant, spin_hz: float) -> list[ModeInfo]:
    """Modes of the rotor on the bearings' negative stiffness with the housing (currents held at bias)."""
    lay = plant.lin_layout
    a, _, _ = plant.linear_matrices(spin_hz)
    mech = np.r_[np.arange(lay.q.start, lay.q.stop), np.arange(lay.qd.start, lay.qd.stop),
                 np.arange(lay.h.start, lay.h.stop), np.arange(lay.hd.start, lay.hd.stop)]
    am = a[np.ix_(mech, mech)]
    nm = plant.modal.n_modes
    nq = 2 * nm
    mh = plant.rig.housing.mass_kg
    nodes_v = plant.modal.shapes[0::2, :]  # displacement of every FE node per mode
    station_rows = {s: plant.shape[s] for s in MODE_STATIONS}
    planar = spin_hz == 0.0
    if planar:  # both planes are identical and uncoupled: analyse the V plane, report each mode once
        sel = np.r_[np.arange(nm), np.arange(nq, nq + nm), [2 * nq], [2 * nq + 2]]
        am = am[np.ix_(sel, sel)]
    lam, vec = np.linalg.eig(am)
    modes: list[ModeInfo] = []
    rigid = np.arange(nm) < plant.modal.n_rigid
    for j in np.argsort(np.abs(lam)):
        lj, x = lam[j], vec[:, j]
        if lj.imag < -1e-9 * max(1.0, abs(lj)):
            continue
        if planar:
            qv, qw, hv = x[:nm], np.zeros(nm), x[2 * nm]
            hw = 0.0
        else:
            qv, qw, hv, hw = x[:nm], x[nm:nq], x[2 * nq], x[2 * nq + 1]
        e_flex = np.sum(np.abs(qv[~rigid]) ** 2 + np.abs(qw[~rigid]) ** 2)
        e_rigid = np.sum(np.abs(qv[rigid]) ** 2 + np.abs(qw[rigid]) ** 2)
        e_house = mh * (abs(hv) ** 2 + abs(hw) ** 2)
        kind = ("flexible", "rigid", "housing")[int(np.argmax([e_flex, e_rigid, e_house]))]
        v_nodes, w_nodes = nodes_v @ qv, nodes_v @ qw
        if planar or abs(lj.imag) < 1e-9 * max(1.0, abs(lj)):
            whirl = "none"
        else:
            fwd = np.sum(np.abs(v_nodes + 1j * w_nodes) ** 2)
            bwd = np.sum(np.abs(v_nodes - 1j * w_nodes) ** 2)
            whirl = "forward" if fwd > bwd else "backward"
        # A real shape for reporting: rotate the V-plane (or W if V is still) pattern to real.
        ref = v_nodes if np.max(np.abs(v_nodes)) >= np.max(np.abs(w_nodes)) else w_nodes
        qref = qv if ref is v_nodes else qw
        k = int(np.argmax(np.abs(ref)))
        rot = np.conj(ref[k]) / abs(ref[k]) if abs(ref[k]) > 0 else 1.0
        scale = np.max(np.abs(ref))
        shape = {s: float(np.real(row @ qref * rot) / scale) for s, row in station_rows.items()}
        if shape["tip"] < 0:
            shape = {s: -v for s, v in shape.items()}
        wn = abs(lj)
        modes.append(ModeInfo(freq_hz=float(abs(lj.imag) / TWO_PI),
                              damping_ratio=float(-lj.real / wn) if wn > 0 else 0.0,
                              whirl=whirl, kind=kind, multiplicity=2 if planar else 1, shape=shape))
    return modes
