"""Finite-element model of the flexible rotor and its modal truncation (eq. 2.15).

The shaft is a chain of beam elements with two bending planes (V and W). Each node carries four
degrees of freedom: the V displacement and slope (v, dv/ds) and the W displacement and slope
(w, dw/ds). Both planes share one mass and one stiffness matrix per plane; the planes couple only
through the gyroscopic matrix, which is skew-symmetric and proportional to the spin speed:

    M q'' + (C_1 + Omega P_g) q' + K q = f,      P_g = [[0, P], [-P, 0]]                  (eq. 2.15)

with P the planar polar-inertia matrix (twice the shaft's rotary-inertia matrix plus the disks'
polar inertias at their slope degrees of freedom). With the spin in the sense V -> W, a forward whirl
(v + j w rotating like e^{+j w t}) stiffens with speed and a backward one weakens (sec. 2.3.6).
Matrices are kept per plane ("planar", 2 DOF per node); full 4-DOF matrices are in plane-block order
[q_V; q_W].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from amb_driver.rig import Disk, Material, RotorSpec, ShaftSegment

BEAM_THEORIES = ("timoshenko", "rayleigh", "euler_bernoulli")


@dataclass(frozen=True)
class RotorModel:
    """Assembled planar matrices of the rotor (2 DOF per node: displacement, slope)."""

    node_positions: np.ndarray  # (n_nodes,) m from the tip
    mass: np.ndarray  # (2 n, 2 n) planar mass matrix
    stiffness: np.ndarray  # (2 n, 2 n) planar stiffness matrix
    polar: np.ndarray  # (2 n, 2 n) planar gyroscopic matrix P (per rad/s of spin)
    stations: Mapping[str, int]  # station name -> node index

    @property
    def n_dof(self) -> int:
        return self.mass.shape[0]

    def displacement_row(self, station: str) -> np.ndarray:
        """Planar row vector that picks the displacement at a station."""
        row = np.zeros(self.n_dof)
        row[2 * self.stations[station]] = 1.0
        return row

    def full_matrices(self, spin_rad_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mass, gyroscopic (Omega P_g) and stiffness matrices of both planes, order [q_V; q_W] (eq. 2.15)."""
        z = np.zeros_like(self.mass)
        m = np.block([[self.mass, z], [z, self.mass]])
        k = np.block([[self.stiffness, z], [z, self.stiffness]])
        g = spin_rad_s * np.block([[z, self.polar], [-self.polar, z]])
        return m, g, k


@dataclass(frozen=True)
class ModalRotor:
    """The rotor reduced to its free-free modes below a cutoff, shared by both planes.

    The mode matrix is mass-normalized (Phi^T M Phi = I, Phi^T K Phi = diag(omega^2)); the first modes
    are the two rigid-body modes (translation and tilt, omega = 0).
    """

    shapes: np.ndarray  # (2 n, n_modes) planar mode matrix Phi
    omega: np.ndarray  # (n_modes,) free-free natural frequencies, rad/s
    damping_ratio: np.ndarray  # (n_modes,) modal damping ratios (0 for rigid-body modes)
    polar: np.ndarray  # (n_modes, n_modes) Phi^T P Phi
    n_rigid: int
    model: RotorModel

    @property
    def n_modes(self) -> int:
        return self.omega.size

    def station_shape(self, station: str) -> np.ndarray:
        """Modal displacement of every retained mode at a station, shape (n_modes,)."""
        return self.model.displacement_row(station) @ self.shapes


def shear_coefficient(outer_diameter: float, inner_diameter: float, poisson: float) -> float:
    """Timoshenko shear coefficient of a hollow circular section (Cowper 1966)."""
    mu = inner_diameter / outer_diameter
    a = (1.0 + mu * mu) ** 2
    return 6.0 * (1.0 + poisson) * a / ((7.0 + 6.0 * poisson) * a + (20.0 + 12.0 * poisson) * mu * mu)


def beam_element_matrices(length: float, outer_diameter: float, inner_diameter: float,
                          material: Material, theory: str = "timoshenko"
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planar mass, stiffness and gyroscopic (per rad/s) matrices of one beam element, DOF [v1, v1', v2, v2'].

    Timoshenko theory includes shear deformation and rotary inertia, Rayleigh rotary inertia only,
    Euler-Bernoulli neither (the textbook beam of the closed-form frequencies). The gyroscopic matrix
    always holds the shaft's polar inertia, 2 rho I times the rotary-inertia shape integral.
    """
    if theory not in BEAM_THEORIES:
        raise ValueError(f"beam theory must be one of {', '.join(BEAM_THEORIES)}, got {theory!r}")
    L = length
    E, rho = material.youngs_modulus_pa, material.density_kg_m3
    area = math.pi / 4.0 * (outer_diameter ** 2 - inner_diameter ** 2)
    inertia = math.pi / 64.0 * (outer_diameter ** 4 - inner_diameter ** 4)
    if theory == "timoshenko":
        kappa = shear_coefficient(outer_diameter, inner_diameter, material.poisson_ratio)
        phi = 12.0 * E * inertia / (kappa * material.shear_modulus_pa * area * L * L)
    else:
        phi = 0.0
    c = E * inertia / (L ** 3 * (1.0 + phi))
    k = c * np.array([
        [12.0, 6.0 * L, -12.0, 6.0 * L],
        [6.0 * L, (4.0 + phi) * L * L, -6.0 * L, (2.0 - phi) * L * L],
        [-12.0, -6.0 * L, 12.0, -6.0 * L],
        [6.0 * L, (2.0 - phi) * L * L, -6.0 * L, (4.0 + phi) * L * L],
    ])
    m1 = 312.0 + 588.0 * phi + 280.0 * phi ** 2
    m2 = 44.0 + 77.0 * phi + 35.0 * phi ** 2
    m3 = 108.0 + 252.0 * phi + 140.0 * phi ** 2
    m4 = 26.0 + 63.0 * phi + 35.0 * phi ** 2
    m5 = 8.0 + 14.0 * phi + 7.0 * phi ** 2
    m6 = 6.0 + 14.0 * phi + 7.0 * phi ** 2
    mt = rho * area * L / (840.0 * (1.0 + phi) ** 2) * np.array([
        [m1, m2 * L, m3, -m4 * L],
        [m2 * L, m5 * L * L, m4 * L, -m6 * L * L],
        [m3, m4 * L, m1, -m2 * L],
        [-m4 * L, -m6 * L * L, -m2 * L, m5 * L * L],
    ])
    m7, m8 = 36.0, 3.0 - 15.0 * phi
    m9, m10 = 4.0 + 5.0 * phi + 10.0 * phi ** 2, 1.0 + 5.0 * phi - 5.0 * phi ** 2
    mr_unit = 1.0 / (30.0 * L * (1.0 + phi) ** 2) * np.array([
        [m7, m8 * L, -m7, m8 * L],
        [m8 * L, m9 * L * L, -m8 * L, -m10 * L * L],
        [-m7, -m8 * L, m7, -m8 * L],
        [m8 * L, -m10 * L * L, -m8 * L, m9 * L * L],
    ])
    mr = rho * inertia * mr_unit
    m = mt + (mr if theory != "euler_bernoulli" else 0.0)
    p = 2.0 * rho * inertia * mr_unit
    return m, k, p


def _mesh(segments: tuple[ShaftSegment, ...], stations: Mapping[str, float], max_length: float
          ) -> tuple[np.ndarray, list[int]]:
    """Node positions (segment ends and stations are nodes) and the segment index of every element."""
    bounds = np.concatenate([[0.0], np.cumsum([s.length_m for s in segments])])
    total = bounds[-1]
    points = set(np.round(bounds, 12).tolist())
    for name, pos in stations.items():
        if not -1e-12 <= pos <= total + 1e-12:
            raise ValueError(f"station {name} at {pos} m is outside the rotor [0, {total}] m")
        points.add(round(min(max(pos, 0.0), total), 12))
    coarse = np.array(sorted(points))
    nodes = [coarse[0]]
    for a, b in zip(coarse[:-1], coarse[1:]):
        n = max(1, math.ceil((b - a) / max_length - 1e-9))
        nodes.extend(a + (b - a) * np.arange(1, n + 1) / n)
    nodes_arr = np.array(nodes)
    mids = 0.5 * (nodes_arr[:-1] + nodes_arr[1:])
    seg_of = np.clip(np.searchsorted(bounds, mids, side="right") - 1, 0, len(segments) - 1)
    return nodes_arr, seg_of.tolist()


def assemble_rotor(spec: RotorSpec, stations: Mapping[str, float] | None = None,
                   theory: str | None = None) -> RotorModel:
    """Assemble the planar finite-element matrices of shaft and disks; every station becomes a node.

    Disks add their mass to the displacement DOF, their diametral inertia to the slope DOF of the
    mass matrix and their polar inertia to the slope DOF of the gyroscopic matrix P (eq. 2.15).
    """
    stations = dict(stations or {})
    for disk in spec.disks:
        stations.setdefault(f"disk:{disk.name}", disk.position_m)
    nodes, seg_of = _mesh(spec.segments, stations, spec.max_element_length_m)
    n = nodes.size
    m = np.zeros((2 * n, 2 * n))
    k = np.zeros((2 * n, 2 * n))
    p = np.zeros((2 * n, 2 * n))
    kind = theory or spec.beam_theory
    for e in range(n - 1):
        seg = spec.segments[seg_of[e]]
        me, ke, pe = beam_element_matrices(nodes[e + 1] - nodes[e], seg.outer_diameter_m,
                                           seg.inner_diameter_m, spec.material, kind)
        sl = slice(2 * e, 2 * e + 4)
        m[sl, sl] += me
        k[sl, sl] += ke
        p[sl, sl] += pe
    station_nodes = {name: int(np.argmin(np.abs(nodes - pos))) for name, pos in stations.items()}
    for disk in spec.disks:
        add_disk(m, p, station_nodes[f"disk:{disk.name}"], disk)
    return RotorModel(node_positions=nodes, mass=m, stiffness=k, polar=p, stations=station_nodes)


def add_disk(mass: np.ndarray, polar: np.ndarray, node: int, disk: Disk) -> None:
    """Add a rigid disk's mass, diametral and polar inertia at a node (in place)."""
    mass[2 * node, 2 * node] += disk.mass_kg
    mass[2 * node + 1, 2 * node + 1] += disk.diametral_inertia_kg_m2
    polar[2 * node + 1, 2 * node + 1] += disk.polar_inertia_kg_m2


def free_free_modes(model: RotorModel) -> tuple[np.ndarray, np.ndarray]:
    """All planar free-free modes: natural frequencies (rad/s, ascending) and mass-normalized shapes.

    The two rigid-body modes (translation and tilt) are built exactly and replace the two near-zero
    eigenpairs of the generalized eigenproblem, whose bending modes are M-orthogonal to them.
    """
    m, k = model.mass, model.stiffness
    n = model.node_positions.size
    rigid = np.zeros((2 * n, 2))
    rigid[0::2, 0] = 1.0
    rigid[0::2, 1] = model.node_positions
    rigid[1::2, 1] = 1.0
    rigid = _m_orthonormalize(rigid, m)
    w2, vecs = scipy.linalg.eigh(k, m)
    flex = vecs[:, 2:]
    flex = flex / np.sqrt(np.einsum("ij,ij->j", flex, m @ flex))
    shapes = np.hstack([rigid, flex])
    omega = np.concatenate([[0.0, 0.0], np.sqrt(np.clip(w2[2:], 0.0, None))])
    return omega, shapes


def _m_orthonormalize(vectors: np.ndarray, m: np.ndarray) -> np.ndarray:
    out = []
    for j in range(vectors.shape[1]):
        v = vectors[:, j].copy()
        for u in out:
            v -= (u @ m @ v) * u
        out.append(v / math.sqrt(v @ m @ v))
    return np.column_stack(out)


def modal_truncation(model: RotorModel, cutoff_hz: float, damping_ratio: float) -> ModalRotor:
    """Keep the rigid-body modes and the bending modes below cutoff_hz, with light modal damping.

    Damping is modal (C_1 of eq. 2.15 diagonal in the free-free modal basis, 2 zeta omega per mode),
    so the rigid-body modes stay undamped and only the bending modes are damped.
    """
    omega, shapes = free_free_modes(model)
    keep = omega <= 2.0 * math.pi * cutoff_hz
    keep[:2] = True
    phi = shapes[:, keep]
    om = omega[keep]
    zeta = np.where(np.arange(om.size) < 2, 0.0, damping_ratio)
    polar = phi.T @ model.polar @ phi
    return ModalRotor(shapes=phi, omega=om, damping_ratio=zeta, polar=0.5 * (polar + polar.T),
                      n_rigid=2, model=model)


@dataclass(frozen=True)
class MassProperties:
    """Rigid-body properties of the rotor from its mass matrix."""

    mass_kg: float
    cg_position_m: float
    diametral_inertia_cg_kg_m2: float  # transverse inertia about the centre of gravity
    polar_inertia_kg_m2: float


def rigid_body_properties(model: RotorModel) -> MassProperties:
    """Total mass, centre of gravity, transverse inertia about it, and polar inertia of the rotor."""
    n = model.node_positions.size
    t = np.zeros(2 * n)
    t[0::2] = 1.0
    r = np.zeros(2 * n)
    r[0::2] = model.node_positions
    r[1::2] = 1.0
    mass = float(t @ model.mass @ t)
    cg = float(t @ model.mass @ r) / mass
    j_ref = float(r @ model.mass @ r)
    polar = float(r @ model.polar @ r)
    return MassProperties(mass_kg=mass, cg_position_m=cg,
                          diametral_inertia_cg_kg_m2=j_ref - mass * cg * cg, polar_inertia_kg_m2=polar)
