"""The regenerative boring cut of sec. 4.2 (amb_driver.cutting), checked against eq. 4.6-4.9 and 4.12
by hand: the force of a rigid tool, the chip the previous revolution leaves, the tool leaving the
material, the engage and retract ramps, and refused settings. The process is arithmetic on the
values given, so the comparisons are exact up to float rounding (rel 1e-12), except where a sample
falls between two surface cells (the cell's centre is 1/(2 bins) of a revolution away)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from amb_driver.cutting import CuttingProcess, CuttingSettings
from amb_driver.errors import CuttingError

FS = 10_000.0      # samples per second
SPIN = 100.0       # Hz: exactly 100 samples per revolution
PER_REV = int(FS / SPIN)


def revolution(process, tip, start_k=0, spin=SPIN):
    """One revolution of samples; ``tip(k, angle)`` gives the tip (V, W) in m. Returns the forces."""
    out = []
    for k in range(start_k, start_k + int(FS / spin)):
        angle = 2 * math.pi * spin * k / FS
        out.append(process.step(angle, tip(k, angle), spin))
    return np.array(out)


def test_linear_cutting_stiffness_is_eq_4_12():
    s = CuttingSettings(stiffness_n_per_mm2=5700.0, feed_mm_per_s=3.5)
    # K_c f / Omega: 5.7e9 N/m^2 * 3.5e-3 m/s / 100 rev/s = 1.995e5 N/m, about 0.2 N/um (sec. 4.3)
    assert s.linear_stiffness(100.0) == pytest.approx(5.7e9 * 3.5e-3 / 100.0, rel=1e-12)
    assert s.linear_stiffness(150.0) == pytest.approx(s.linear_stiffness(100.0) * 100.0 / 150.0, rel=1e-12)


def test_a_rigid_tool_takes_the_nominal_chip_and_is_pushed_back_along_the_cutter_angle():
    s = CuttingSettings(engage_revolutions=0.0)
    p = CuttingProcess(s)
    w = revolution(p, lambda k, a: (0.0, 0.0))
    angles = 2 * math.pi * SPIN * np.arange(PER_REV) / FS
    force = s.linear_stiffness(SPIN) * s.depth_um * 1e-6                      # eq. 4.7 with delta = r_c(0)
    np.testing.assert_allclose(w[:, 0], -force * np.cos(angles), rtol=1e-12, atol=1e-12 * force)  # eq. 4.9
    np.testing.assert_allclose(w[:, 1], -force * np.sin(angles), rtol=1e-12, atol=1e-12 * force)


def test_the_next_revolution_cuts_what_this_one_left():
    """A tool deep by a at some angles in revolution 1 leaves the surface there; in revolution 2 the
    rigid tool's chip there is r_c(0) - a (eq. 4.6 with r_c(t) = 0, r_c(t - tau) = a)."""
    s = CuttingSettings(engage_revolutions=0.0, bins=PER_REV)   # one cell per sample: no interpolation
    p = CuttingProcess(s)
    depth, a = s.depth_um * 1e-6, 5e-6
    def wavy(k, angle):
        return a * math.cos(angle) * math.cos(3 * angle), a * math.sin(angle) * math.cos(3 * angle)

    revolution(p, wavy)
    revolution(p, lambda k, angle: (0.0, 0.0), start_k=PER_REV)
    chips = []
    for k in range(2 * PER_REV, 3 * PER_REV):
        angle = 2 * math.pi * SPIN * k / FS
        p.step(angle, (0.0, 0.0), SPIN)
        chips.append(p.last_depth)
    # revolution 2 cut the wave off (its chip depth - a cos 3 theta) and left a round bore: the
    # third revolution takes the nominal chip everywhere
    np.testing.assert_allclose(chips, depth, rtol=1e-9)
    p = CuttingProcess(s)
    revolution(p, wavy)
    second = []
    for k in range(PER_REV, 2 * PER_REV):
        angle = 2 * math.pi * SPIN * k / FS
        p.step(angle, (0.0, 0.0), SPIN)
        second.append(p.last_depth)
    angles = 2 * math.pi * SPIN * np.arange(PER_REV, 2 * PER_REV) / FS
    np.testing.assert_allclose(second, depth - a * np.cos(3 * angles), rtol=1e-9, atol=1e-15)


def test_a_tool_out_of_the_material_cuts_nothing_and_the_stock_waits_for_the_next_revolution():
    """A rigid tool cuts one revolution, is pulled back out of the material over the first half of
    the next (no force there), and on the third meets two depths of stock where it did not cut."""
    s = CuttingSettings(engage_revolutions=0.0, bins=PER_REV)
    p = CuttingProcess(s)
    depth = s.depth_um * 1e-6
    revolution(p, lambda k, angle: (0.0, 0.0))
    pulled = 2.5 * depth
    second = revolution(p, lambda k, angle: ((-pulled * math.cos(angle), -pulled * math.sin(angle))
                                             if k < PER_REV + PER_REV // 2 else (0.0, 0.0)), start_k=PER_REV)
    assert np.all(second[: PER_REV // 2] == 0.0)
    assert np.all(second[PER_REV // 2:, 0] ** 2 + second[PER_REV // 2:, 1] ** 2 > 0)
    chips = []
    for k in range(2 * PER_REV, 3 * PER_REV):
        p.step(2 * math.pi * SPIN * k / FS, (0.0, 0.0), SPIN)
        chips.append(p.last_depth)
    # where nothing was cut, two depths of stock; elsewhere the nominal one
    np.testing.assert_allclose(chips[: PER_REV // 2], 2 * depth, rtol=1e-12)
    np.testing.assert_allclose(chips[PER_REV // 2:], depth, rtol=1e-12)


def test_the_stock_starts_at_the_cutter_so_the_chip_grows_along_the_engage_whatever_the_orbit():
    """A tip running a 30 um offset oval in the cutter's direction as the cut starts: the first
    revolution's chip is the engage ramp's depth alone (the stock meets the cutter where it first
    sweeps), not the ramp plus the orbit's 20-40 um."""
    s = CuttingSettings(engage_revolutions=2.0, bins=PER_REV)
    p = CuttingProcess(s)
    def oval(k, angle):
        r = 30e-6 - 10e-6 * math.cos(2 * angle)
        return r * math.cos(angle), r * math.sin(angle)

    chips = []
    for k in range(PER_REV):
        angle = 2 * math.pi * SPIN * k / FS
        p.step(angle, oval(k, angle), SPIN)
        chips.append(p.last_depth)
    ramp = s.depth_um * 1e-6 * np.minimum(1.0, np.arange(PER_REV) / PER_REV / s.engage_revolutions)
    np.testing.assert_allclose(chips[1:], ramp[1:], rtol=1e-9, atol=1e-15)


def test_the_depth_ramps_in_and_out_and_the_tool_ends_retracted():
    s = CuttingSettings(engage_revolutions=2.0, retract_revolutions=1.0)
    p = CuttingProcess(s)
    revolution(p, lambda k, a: (0.0, 0.0))
    assert p.depth_m() == pytest.approx(0.5 * s.depth_um * 1e-6, rel=0.02)   # half way in after 1 of 2
    revolution(p, lambda k, a: (0.0, 0.0), start_k=PER_REV)
    # two revolutions are turned at the first sample of the third (the ramp counts from sample 0)
    p.step(2 * math.pi * 2.0, (0.0, 0.0), SPIN)
    assert p.depth_m() == pytest.approx(s.depth_um * 1e-6, rel=1e-12) and not p.retracted
    p.retract()
    w = revolution(p, lambda k, a: (0.0, 0.0), start_k=2 * PER_REV + 1)
    w = np.vstack([w, revolution(p, lambda k, a: (0.0, 0.0), start_k=3 * PER_REV + 1)])
    assert p.retracted and np.all(w[-PER_REV // 2:] == 0.0)


@pytest.mark.parametrize("field, value, says", [
    ("stiffness_n_per_mm2", 0.0, "outside the accepted range (0, 100000] N/mm^2"),
    ("feed_mm_per_s", -1.0, "outside the accepted range (0, 100] mm/s"),
    ("depth_um", math.nan, "must be finite, in (0, 500] um"),
    ("bins", 4, "outside the accepted range [8, 65536] per revolution"),
])
def test_bad_settings_are_refused_naming_the_field_and_the_range(field, value, says):
    with pytest.raises(CuttingError, match=f"^{field}: ") as err:
        CuttingSettings(**{field: value})
    assert says in str(err.value)
    with pytest.raises(CuttingError, match="^spin_hz: the cut needs the spindle turning"):
        CuttingSettings().linear_stiffness(0.0)


@pytest.mark.parametrize("spin", [130.0, 3.7])
def test_at_any_spin_every_cell_is_renewed_each_revolution(spin):
    """130 Hz: 76.9 samples per revolution against 1024 cells, so samples fall anywhere between cell
    centres and sweep 13 or 14 cells each; 3.7 Hz: 2.6 samples in each cell. A rigid tool must still
    meet the nominal chip at every sample of every revolution: a cell left stale would hold a
    surface from revolutions ago, and a cell read back in the revolution that renewed it the one
    just cut."""
    s = CuttingSettings(engage_revolutions=0.0, bins=1024)
    p = CuttingProcess(s)
    chips = []
    for k in range(int(20 * FS / spin)):
        p.step(2 * math.pi * spin * k / FS, (0.0, 0.0), spin)
        chips.append(p.last_depth)
    np.testing.assert_allclose(chips, s.depth_um * 1e-6, rtol=1e-12)
    # and a tool that wanders by a few um regenerates: the chip differs from the nominal one by what
    # this revolution's path and the last one's differ, to within one cell's interpolation
    p = CuttingProcess(s)
    def wander(t):
        return 3e-6 * math.sin(2 * math.pi * 37.0 * t)

    got, want = [], []
    for k in range(int(5 * FS / spin)):
        t = k / FS
        angle = 2 * math.pi * spin * t
        r = wander(t)
        p.step(angle, (r * math.cos(angle), r * math.sin(angle)), spin)
        if t > 1.5 / spin:
            got.append(p.last_depth)
            want.append(s.depth_um * 1e-6 + r - wander(t - 1.0 / spin))   # eq. 4.6
    # the surface is read at the nearest cell centre, up to half a cell (1/2048 revolution) from the
    # sample's angle, where r differs by at most its slope times that time: 3 um * 2 pi 37 Hz /
    # (spin * 2048), 2.6 nm at 130 Hz; the bound allows twice that
    np.testing.assert_allclose(got, want, rtol=0, atol=2 * 3e-6 * 2 * math.pi * 37.0 / (spin * 2048))
    assert np.max(np.abs(np.array(got) - want)) > 1e-10  # the comparison is not trivially exact
