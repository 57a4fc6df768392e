"""The boring cut at the tool tip (sec. 4.2): the regenerative cutting force of eq. 4.4-4.9.

The cutter sits on the tip at the cutter angle theta_c (the encoder angle, eq. 4.1) and bores the
workpiece. Its radial deviation r_c = [cos theta_c, sin theta_c] z (eq. 4.8, z the tip's V and W
displacements, m; positive into the material) cuts the chip of depth

    delta = r_c(0) + r_c(t) - r_c(t - tau)                                   (eq. 4.6)

where r_c(0) is the depth of cut and r_c(t - tau) is where the cutter was one revolution ago at the
same angle: the surface that revolution left. The force on the chip area (f / Omega) delta is

    F_c = K_c (f / Omega) delta = K_cl delta                                 (eq. 4.4-4.7, 4.12)

(f the feed in m/s, Omega the spin in rev/s, K_c the cutting stiffness in N/m^2), and it pushes the
tool back out of the material: w = -[cos theta_c, sin theta_c] F_c on the tip's V and W axes (eq. 4.9;
the dissertation's block diagram, fig. 4.3, takes the sign into its negative feedback).

The surface is remembered per angle, so the next revolution cuts what this one left, at whatever
spin: ``bins`` cells over one revolution, each rewritten as the cutter sweeps it, with r_c
interpolated over the sample's sweep. Where delta would be negative the cutter has left the material:
no force, and the surface there stays as it was, so the next revolution meets one more depth of
stock (the non-linearity that bounds chatter in amplitude). The depth ramps in over
``engage_revolutions`` from the start and out over ``retract_revolutions`` once ``retract`` is
called. The stock starts where the cutter first meets it: a cell the cutter has never swept holds
the cutter's own position there (a pre-bored hole the tool touches as it engages), so the chip grows
from nothing along the engage ramp whatever orbit the tip runs. A stock circle at r_c = 0 would put
the orbit's mean radial offset into the first chip at once (30 um on the 20/40 um oval), a step of
force the fault monitor's residual took for a fault.

Pure numpy, no rclpy: the simulator backend steps it, and the stability lobes are predicted from its
linear part, K_cl (``linear_stiffness``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from amb_driver.errors import CuttingError
from amb_driver.framework import records

TWO_PI = 2.0 * math.pi
#: Below this spin the cut stops (K_cl = K_c f / Omega grows without bound as the spindle stops):
#: a cut is not started slower, and a running one is left at once (the tool out, no force).
MIN_CUT_SPIN_HZ = 1.0


@dataclass(frozen=True, kw_only=True)
class CuttingSettings(records.CheckedRecord):
    """The cut: cutting stiffness K_c, feed f, depth of cut r_c(0), the engage and retract ramps, and
    the surface memory's resolution. The default K_c puts sec. 4.3's chatter point (3.5 mm/s at 100 Hz
    against the LQGi's critical 0.2 N/um, eq. 4.14) at K_cl = K_c f / Omega."""

    record_error = CuttingError

    stiffness_n_per_mm2: float = records.number(0.0, 1e5, lo_open=True, unit="N/mm^2", default=5700.0)
    feed_mm_per_s: float = records.number(0.0, 100.0, lo_open=True, unit="mm/s", default=1.7)
    depth_um: float = records.number(0.0, 500.0, lo_open=True, unit="um", default=20.0)
    # A gradual engage excites the modes near the lobe less (at 150 Hz and 0.8 of the lobe the
    # non-synchronous tip vibration peaked at 12.7 um after a 2-revolution engage, 5.6 um after 10),
    # and the synchronous deflection it ramps in spreads over less than 1 / T_engage Hz: over 20
    # revolutions a chatter line 26 Hz from the 150 Hz harmonic is resolved while the depth still
    # ramps, which it was not over 10 when a fault check fired early in the cut.
    engage_revolutions: float = records.number(0.0, 1000.0, unit="revolutions", default=20.0)
    # Half a revolution: out of the cut within 20 ms of a fault down to 25 Hz of spin.
    retract_revolutions: float = records.number(0.0, 1000.0, unit="revolutions", default=0.5)
    # 512 cells: a chatter wave of 1.1 kHz at 100 Hz spin spans 46 of them, and the sweep of a
    # sample at 100 Hz renews five (its cost is most of the cut's, benchmarks/sim_step.py --cut)
    bins: int = records.number(8, 65536, unit="per revolution", default=512)

    #: What each field means, for the driver's parameter descriptions.
    meaning = {
        "stiffness_n_per_mm2": "cutting stiffness K_c of the workpiece material, N/mm^2 (eq. 4.4)",
        "feed_mm_per_s": "feed f, mm/s; K_cl = K_c f / Omega (eq. 4.12)",
        "depth_um": "depth of cut r_c(0), um (eq. 4.6)",
        "engage_revolutions": "revolutions over which the depth ramps in",
        "retract_revolutions": "revolutions over which the depth ramps out on retract",
        "bins": "cells per revolution of the remembered surface (start of a cut only)",
    }

    def linear_stiffness(self, spin_hz: float) -> float:
        """K_cl = K_c f / Omega (eq. 4.12), N/m, at ``spin_hz``."""
        if not spin_hz > 0.0:
            raise CuttingError("spin_hz", f"the cut needs the spindle turning; got {spin_hz!r} Hz")
        return self.stiffness_n_per_mm2 * 1e6 * self.feed_mm_per_s * 1e-3 / spin_hz


class CuttingProcess:
    """The regenerative cut (module docstring): ``step`` takes the cutter angle, the tip displacement
    and the spin of one sample and returns the tip force (V, W) in N acting over that sample."""

    def __init__(self, settings: CuttingSettings) -> None:
        self.settings = settings
        n = settings.bins
        # r_c where the cutter last cut, per angle cell, m (NaN: never swept, the stock meets the
        # cutter there): a list, since a sample touches a few cells one by one (numpy's per-call
        # cost on ten elements is several times the work)
        self._surface = [math.nan] * n
        self._angle = None           # unwrapped cutter angle of the previous sample, rad
        self._r_prev = 0.0
        self._turned = 0.0           # revolutions since the cut started
        self._retract_at: float | None = None
        self._held = (None, 0.0)      # (unwrapped cell, what the last revolution left there) of the cell now cut
        self.cutting = False         # the cutter took a chip this sample
        self.last_force = 0.0        # F_c of the last sample, N
        self.last_depth = 0.0        # delta of the last sample, m

    @property
    def surface(self) -> np.ndarray:
        """r_c where the cutter last cut, per angle cell (cell i centred on i / bins of a turn), m;
        NaN where it has not swept yet."""
        return np.array(self._surface)

    def change_settings(self, settings: CuttingSettings) -> None:
        """Go on cutting with other settings (a feed override, say) from the next sample, on the
        surface cut so far; the surface's resolution cannot change in a running cut."""
        if settings.bins != self.settings.bins:
            raise CuttingError("bins", f"{settings.bins} differs from the running cut's {self.settings.bins}; "
                                       "accepted: the same (retract, then start a new cut)")
        self.settings = settings

    @property
    def state(self) -> str:
        """``engaging``, ``cutting``, ``retracting`` or ``retracted``, for the driver's diagnostics."""
        if self._retract_at is not None:
            return "retracted" if self.retracted else "retracting"
        s = self.settings
        return "engaging" if self._turned < s.engage_revolutions else "cutting"

    def retract(self) -> None:
        """Start taking the tool out of the cut: the depth ramps to zero over ``retract_revolutions``."""
        if self._retract_at is None:
            self._retract_at = self._turned

    @property
    def retracted(self) -> bool:
        """The tool is out of the cut (after ``retract`` and its ramp)."""
        return self._retract_at is not None and self.depth_m() == 0.0

    def depth_m(self) -> float:
        """The depth of cut r_c(0) now, m, along the engage and retract ramps."""
        s = self.settings
        engage = 1.0 if s.engage_revolutions == 0.0 else min(1.0, self._turned / s.engage_revolutions)
        retract = 1.0
        if self._retract_at is not None:
            done = self._turned - self._retract_at
            retract = 0.0 if s.retract_revolutions == 0.0 else max(0.0, 1.0 - done / s.retract_revolutions)
        return s.depth_um * 1e-6 * engage * retract

    def step(self, angle_rad: float, tip_m, spin_hz: float) -> tuple[float, float]:
        """Tip force (V, W) in N for the sample at the unwrapped cutter angle ``angle_rad`` with the tip
        displacement ``tip_m`` (V, W) in m (eq. 4.6-4.9)."""
        if not spin_hz >= MIN_CUT_SPIN_HZ:
            self.retract()
            self._turned = self._retract_at + self.settings.retract_revolutions  # out at once
            self._angle = None
            self.cutting, self.last_force, self.last_depth = False, 0.0, 0.0
            return 0.0, 0.0
        c, s = math.cos(angle_rad), math.sin(angle_rad)
        r = c * float(tip_m[0]) + s * float(tip_m[1])          # eq. 4.8
        first_sample = self._angle is None
        if first_sample:
            self._angle, self._r_prev = angle_rad, r
        swept = angle_rad - self._angle
        self._turned += max(0.0, swept) / TWO_PI
        depth = self.depth_m()
        left = self._sweep(self._angle, angle_rad, self._r_prev, r, depth, include_start=first_sample)
        cell = self._cell(angle_rad)
        if left is not None:
            self._held = (cell, left)
        # several samples in one cell (a slow spin): each cuts what the last revolution left there
        before = self._held[1] if self._held[0] == cell else self._surface[cell % self.settings.bins]
        if before != before:                                     # never swept: the stock is at the cutter
            before = r
        delta = depth + r - before                               # eq. 4.6
        self._angle, self._r_prev = angle_rad, r
        if delta <= 0.0 or depth == 0.0:
            self.cutting, self.last_force, self.last_depth = False, 0.0, 0.0
            return 0.0, 0.0
        force = self.settings.linear_stiffness(spin_hz) * delta  # eq. 4.7, 4.12
        self.cutting, self.last_force, self.last_depth = True, force, delta
        return -c * force, -s * force                            # eq. 4.9, on the tool

    def _cell(self, angle_rad: float) -> int:
        """The (unwrapped) cell whose centre is nearest the angle: cell i is centred on i / bins of a
        revolution, so samples at whole fractions of a revolution fall on centres, not on edges."""
        return math.floor(angle_rad / TWO_PI * self.settings.bins + 0.5)

    def _sweep(self, start: float, end: float, r_start: float, r_end: float, depth: float,
               include_start: bool = False) -> float | None:
        """Renew the surface of every cell whose centre the cutter swept over (start, end] (the cell
        at ``start`` too on the first sample), r_c interpolated linearly over the sweep; returns what
        the cell at ``end`` held before (None if no cell was swept)."""
        n = self.settings.bins
        first, last = self._cell(start) + (0 if include_start else 1), self._cell(end)
        if last < first:
            return None
        first = max(first, last - n + 1)                     # at most one revolution per sample
        span = end - start
        slope = (r_end - r_start) / span if span > 0.0 else 0.0
        step = TWO_PI / n
        surface = self._surface
        old = 0.0
        for cell in range(first, last + 1):
            at = cell * step - start
            r = r_end if span <= 0.0 else r_start + slope * (0.0 if at < 0.0 else span if at > span else at)
            i = cell % n
            old = surface[i]
            if old != old:      # never swept: the stock is where the cutter meets it
                old = r
            # cut: the surface is where the cutter went; not cut: the old surface stays, one more
            # depth of stock ahead of the next revolution
            surface[i] = r if (depth > 0.0 and depth + r - old > 0.0) else old - depth
        return old


#: What ``machined_bore`` measures over by default: the last whole revolutions of the cut, and the
#: angle cells its profile is averaged in (4 degrees: the 2 theta of an oval spans 45 of them).
BORE_REVOLUTIONS = 4
BORE_CELLS = 90


@dataclass(frozen=True)
class MachinedBore:
    """The bore the cut left over its last revolutions, against the profile commanded: per angle
    cell (centres ``angle_rad``) the radius deviation the cutter left (``radius_m``) and the
    commanded one (``commanded_m``), each relative to its least-squares circle (radius and centre
    removed, as roundness is measured: a bore off centre is not out of form), and the form error
    between them, um."""

    angle_rad: np.ndarray
    radius_m: np.ndarray
    commanded_m: np.ndarray
    revolutions: float

    @property
    def form_error_m(self) -> np.ndarray:
        return self.radius_m - self.commanded_m

    @property
    def form_error_rms_um(self) -> float:
        return float(np.sqrt(np.mean(self.form_error_m ** 2)) * 1e6)

    @property
    def form_error_pv_um(self) -> float:
        return float((self.form_error_m.max() - self.form_error_m.min()) * 1e6)


def machined_bore(angle_rad: np.ndarray, tip_m: np.ndarray, commanded_tip_m: np.ndarray, cutting: np.ndarray,
                  revolutions: int = BORE_REVOLUTIONS, cells: int = BORE_CELLS) -> MachinedBore | None:
    """The bore from per-sample cutter angles (rad, encoder), tip displacements (n, 2) m, commanded
    tip positions (n, 2) m and whether the tool cut (n,): the surface at each angle is where the
    cutter passed it, r_c = [cos theta, sin theta] z (eq. 4.8), over the last ``revolutions`` whole
    revolutions of the cut (the samples that cut in its last stretch); None when the cut is shorter."""
    on = np.flatnonzero(np.asarray(cutting, dtype=bool))
    if on.size == 0:
        return None
    # the last stretch of the cut: cutting samples with no whole revolution between them (a
    # chattering tool leaves the material on every wave, and where it does the surface stays)
    turned = np.unwrap(np.asarray(angle_rad, dtype=float))
    breaks = np.flatnonzero(np.diff(turned[on]) >= TWO_PI)
    stretch = on[breaks[-1] + 1:] if breaks.size else on
    theta = turned[stretch]
    before_end = (theta[-1] - theta) / TWO_PI              # revolutions before the stretch's last sample
    keep = before_end < revolutions
    if before_end[0] < revolutions:
        return None
    idx = stretch[keep]
    th = theta[keep]
    c, s = np.cos(th), np.sin(th)
    r = c * tip_m[idx, 0] + s * tip_m[idx, 1]
    rc = c * commanded_tip_m[idx, 0] + s * commanded_tip_m[idx, 1]
    cell = np.floor((th % TWO_PI) / TWO_PI * cells).astype(int)
    count = np.bincount(cell, minlength=cells)
    filled = count > 0
    radius = np.bincount(cell, weights=r, minlength=cells)[filled] / count[filled]
    commanded = np.bincount(cell, weights=rc, minlength=cells)[filled] / count[filled]
    centres = (np.arange(cells) + 0.5) / cells * TWO_PI
    at = centres[filled]
    return MachinedBore(at, _off_circle(at, radius), _off_circle(at, commanded), float(revolutions))


def _off_circle(angle: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """The radius profile less its least-squares circle: mean and first harmonic (the centre)."""
    basis = np.column_stack([np.ones_like(angle), np.cos(angle), np.sin(angle)])
    coef, *_ = np.linalg.lstsq(basis, radius, rcond=None)
    return radius - basis @ coef
