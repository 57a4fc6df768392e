"""The finite-element rotor against closed-form beams and rigid bodies, and the default spindle's modes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from amb_driver.bearing import linearized_gains
from amb_driver.rig import BearingSpec, Disk, Material, RotorSpec, ShaftSegment, load_rig
from amb_driver.rotor import (
    assemble_rotor,
    beam_element_matrices,
    free_free_modes,
    modal_truncation,
    rigid_body_properties,
)

STEEL = Material(youngs_modulus_pa=2.1e11, density_kg_m3=7850.0, poisson_ratio=0.3)
# beta_n L of a free-free uniform beam (roots of cos(bL) cosh(bL) = 1)
FREE_FREE_BL = np.array([4.730041, 7.853205, 10.995608, 14.137165])


def uniform_beam(length: float, diameter: float, theory: str, elements: int) -> RotorSpec:
    return RotorSpec(material=STEEL, segments=(ShaftSegment(length_m=length, outer_diameter_m=diameter),),
                     disks=(), beam_theory=theory, max_element_length_m=length / elements)


def closed_form_free_free(length: float, diameter: float) -> np.ndarray:
    area = math.pi * diameter ** 2 / 4
    inertia = math.pi * diameter ** 4 / 64
    return FREE_FREE_BL ** 2 / length ** 2 * math.sqrt(STEEL.youngs_modulus_pa * inertia /
                                                       (STEEL.density_kg_m3 * area))


def test_uniform_free_free_euler_bernoulli_frequencies():
    # 40 cubic elements converge the first four modes far inside the 1 % asked for (error ~ 1e-5).
    model = assemble_rotor(uniform_beam(1.0, 0.02, "euler_bernoulli", 40))
    omega, _ = free_free_modes(model)
    assert omega[0] == 0.0 and omega[1] == 0.0
    np.testing.assert_allclose(omega[2:6], closed_form_free_free(1.0, 0.02), rtol=0.01)


def test_slender_timoshenko_beam_approaches_euler_bernoulli_from_below():
    # L/D = 50: shear and rotary inertia lower the frequencies by well under 1 %, never raise them.
    exact = closed_form_free_free(1.0, 0.02)
    omega, _ = free_free_modes(assemble_rotor(uniform_beam(1.0, 0.02, "timoshenko", 40)))
    assert np.all(omega[2:6] < exact)
    np.testing.assert_allclose(omega[2:6], exact, rtol=0.01)


def test_element_matrices_are_symmetric_and_rigid_body_free():
    m, k, p = beam_element_matrices(0.05, 0.04, 0.01, STEEL, "timoshenko")
    for mat in (m, k, p):
        np.testing.assert_allclose(mat, mat.T, atol=1e-15 * np.abs(mat).max())
    translation = np.array([1.0, 0.0, 1.0, 0.0])
    rotation = np.array([0.0, 1.0, 0.05, 1.0])  # v = s, v' = 1
    np.testing.assert_allclose(k @ translation, 0.0, atol=1e-6 * np.abs(k).max())
    np.testing.assert_allclose(k @ rotation, 0.0, atol=1e-6 * np.abs(k).max())
    assert np.all(np.linalg.eigvalsh(m) > 0)


def test_mass_properties_of_shaft_and_disk():
    # A uniform Euler-Bernoulli shaft and one disk: mass, centre and inertia in closed form (1e-9).
    disk = Disk(name="d", position_m=0.1, mass_kg=2.0, polar_inertia_kg_m2=0.01, diametral_inertia_kg_m2=0.006)
    spec = RotorSpec(material=STEEL, segments=(ShaftSegment(length_m=0.4, outer_diameter_m=0.05),),
                     disks=(disk,), beam_theory="euler_bernoulli", max_element_length_m=0.02)
    props = rigid_body_properties(assemble_rotor(spec))
    m_shaft = STEEL.density_kg_m3 * math.pi * 0.05 ** 2 / 4 * 0.4
    mass = m_shaft + 2.0
    cg = (m_shaft * 0.2 + 2.0 * 0.1) / mass
    j_cg = m_shaft * 0.4 ** 2 / 12 + m_shaft * (0.2 - cg) ** 2 + 0.006 + 2.0 * (0.1 - cg) ** 2
    polar_shaft = STEEL.density_kg_m3 * math.pi * 0.05 ** 4 / 32 * 0.4
    assert props.mass_kg == pytest.approx(mass, rel=1e-9)
    assert props.cg_position_m == pytest.approx(cg, rel=1e-9)
    assert props.diametral_inertia_cg_kg_m2 == pytest.approx(j_cg, rel=1e-9)
    assert props.polar_inertia_kg_m2 == pytest.approx(polar_shaft + 0.01, rel=1e-9)


def test_rigid_rotor_on_negative_stiffness_closed_form_poles():
    # A short, thick shaft (first bending mode > 10 kHz) on two identical bearings placed
    # symmetrically about its centre: the translational and tilting modes decouple and the
    # open-loop poles are +/- sqrt(2 k_s / m) and +/- sqrt(2 k_s a^2 / J). Within 1 %.
    length, a = 0.3, 0.1
    spec = RotorSpec(material=STEEL, segments=(ShaftSegment(length_m=length, outer_diameter_m=0.1),),
                     disks=(), beam_theory="euler_bernoulli", max_element_length_m=0.01)
    model = assemble_rotor(spec, {"b1": length / 2 - a, "b2": length / 2 + a})
    modal = modal_truncation(model, 50_000.0, 0.0)
    bearing = BearingSpec(position_m=0.05, nominal_gap_m=4.5e-4, force_constant_n_m2_per_a2=2.835e-6,
                          bias_current_a=2.0, max_coil_current_a=10.0)
    ks = linearized_gains(bearing).negative_stiffness_n_m
    k_modal = np.diag(modal.omega ** 2)
    for st in ("b1", "b2"):
        e = modal.station_shape(st)
        k_modal -= ks * np.outer(e, e)
    lam2 = np.linalg.eigvalsh(k_modal)
    unstable = np.sort(np.sqrt(-lam2[lam2 < 0]))
    props = rigid_body_properties(model)
    expected = np.sort([math.sqrt(2 * ks / props.mass_kg),
                        math.sqrt(2 * ks * a ** 2 / props.diametral_inertia_cg_kg_m2)])
    assert unstable.size == 2
    np.testing.assert_allclose(unstable, expected, rtol=0.01)


def test_gyroscopic_matrix_splits_a_disk_mode_forward_up_backward_down():
    # A single disk on a massless-ish shaft: the forward whirl stiffens, the backward weakens (sec. 2.3.6).
    disk = Disk(name="d", position_m=0.3, mass_kg=5.0, polar_inertia_kg_m2=0.05, diametral_inertia_kg_m2=0.03)
    spec = RotorSpec(material=STEEL, segments=(ShaftSegment(length_m=0.3, outer_diameter_m=0.02),),
                     disks=(disk,), beam_theory="euler_bernoulli", max_element_length_m=0.02)
    model = assemble_rotor(spec, {"root": 0.0})
    n = model.n_dof
    # clamp the root (cantilever) to have a simple overhung disk
    keep = np.r_[2:n]
    m, g, k = model.full_matrices(2 * math.pi * 200.0)
    keep_full = np.r_[keep, n + keep]
    m, g, k = (x[np.ix_(keep_full, keep_full)] for x in (m, g, k))
    z = np.zeros_like(m)
    a = np.block([[z, np.eye(len(m))], [-np.linalg.solve(m, k), -np.linalg.solve(m, g)]])
    lam, vec = np.linalg.eig(a)
    m0, _, k0 = (x[np.ix_(keep_full, keep_full)] for x in model.full_matrices(0.0))
    f0 = np.sqrt(np.sort(scipy.linalg.eigh(k0, m0, eigvals_only=True)))[0:2] / (2 * math.pi)
    pos = lam.imag > 0
    freqs, vecs = lam.imag[pos] / (2 * math.pi), vec[:, pos]
    order = np.argsort(freqs)[:2]
    # node displacement of the disk in V and W, whirl from the sense of rotation of v + j w
    idx_v = 2 * model.stations["disk:d"] - 2
    nq = len(m)
    directions = []
    for j in order:
        v, w = vecs[idx_v, j], vecs[nq // 2 + idx_v, j]
        directions.append("forward" if abs(v + 1j * w) > abs(v - 1j * w) else "backward")
    lo, hi = freqs[order]
    assert lo < f0[0] < hi
    assert directions == ["backward", "forward"]


def test_default_spindle_modal_truncation_keeps_rigid_modes_and_modes_below_cutoff():
    rig = load_rig()
    model = assemble_rotor(rig.rotor, rig.stations())
    modal = modal_truncation(model, rig.rotor.mode_cutoff_hz, rig.rotor.modal_damping_ratio)
    assert modal.n_rigid == 2
    np.testing.assert_array_equal(modal.omega[:2], 0.0)
    assert np.all(modal.omega[2:] / (2 * math.pi) <= rig.rotor.mode_cutoff_hz)
    all_omega, _ = free_free_modes(model)
    assert all_omega[modal.n_modes] / (2 * math.pi) > rig.rotor.mode_cutoff_hz
    np.testing.assert_allclose(modal.shapes.T @ model.mass @ modal.shapes, np.eye(modal.n_modes), atol=1e-9)
    np.testing.assert_allclose(modal.damping_ratio[2:], rig.rotor.modal_damping_ratio)
    np.testing.assert_array_equal(modal.damping_ratio[:2], 0.0)
    props = rigid_body_properties(model)
    assert 5.0 <= props.mass_kg <= 15.0 and 0.4 <= rig.rotor.length_m <= 0.6
