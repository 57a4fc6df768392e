"""The simulated spindle: nonlinear magnetic bearings on a modal flexible rotor, sampled at 10 kHz.

Timing is that of a real-time target (sec. 2.1): the sensors are sampled at t_k, the controller's
answer to that sample is applied by the amplifiers from t_{k+1} to t_{k+2} (one sample of
computation delay, zero-order hold), and the tip force given at sample k acts over [t_k, t_{k+1}].

Everything linear (``amb_driver.plant``: the modal rotor with gyroscopics, eq. 2.15, the housing on
its springs, the amplifiers' current loops, the bearings' linearized forces, eq. 2.2-2.3, the sensor
and accelerometer front ends) is discretized exactly (zero-order hold, matrix exponential). What is
left of eq. 2.1 after its linearization, the backup-bearing contact, the unbalance and the tip force
enter as inputs held over the sample, so the nonlinear plant differs from ``linearize`` only by the
higher-order terms of eq. 2.1 (third order about the centre: with opposing coils the law is odd).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from amb_driver.bearing import MIN_GAP_FRACTION
from amb_driver.disturbances import DisturbanceSet
from amb_driver.errors import CommandError, SettingError
from amb_driver.fault_injection import FaultSet, InjectedFault
from amb_driver.framework.records import check_number
from amb_driver.plant import TWO_PI, ModeInfo, Plant, mechanical_modes, zoh
from amb_driver.rig import AXES, TIP_AXES, Rig
from amb_driver.sensors import Digitizer, encoder_angle

if TYPE_CHECKING:
    import control
    from amb_driver.cutting import CuttingProcess

# The gyroscopic matrix changes with speed. Rather than a first-order correction (which would cost a
# second matrix product every sample and drift at high speed), the exact discretization is cached
# on a speed grid, computed lazily the first time a grid cell is visited (docs/architecture.md has
# what that costs). A 1 Hz cell changes the gyroscopic term by at most
# 0.5 Hz worth of spin: at 700 Hz that moves the mode split by under 0.1 %, far below a mode's
# half-power bandwidth. Spin-dependent forcing (unbalance, runout) uses the exact speed and angle.
SPEED_GRID_HZ = 1.0
STEP_CACHE_SIZE = 512
# Sub-steps of a sample while a backup bearing is in contact: its spring (5e7 N/m in the default
# rig) and the bearing's force held over a whole sample are an explicit integration that diverges
# when the rotor is pressed into the backup bearing at full current; at Ts/16 it is well damped.
CONTACT_SUBSTEPS = 16
MAX_TIP_FORCE_N = 10_000.0


@dataclass(frozen=True, slots=True)
class SensorSample:
    """What the rig's data acquisition reads at sample k (SI units; axis order V13, W13, V24, W24)."""

    k: int
    positions: np.ndarray  # (4,) m, feedback probes relative to the housing
    tip: np.ndarray  # (2,) m, tip probes V, W
    encoder_angle: float  # rad in [0, 2 pi)
    spin_hz: float
    housing_accel: np.ndarray  # (2,) m/s^2, V and W
    touchdown: bool  # latched from the first backup-bearing contact until reset
    tip_force: tuple[float, float] = (0.0, 0.0)  # N, V and W: the load cell over [t_k, t_{k+1}] (hammer, cut)
    injection_hz: float = math.nan  # the output injection's frequency at k (its generator's reference), Hz












class Simulator:
    """The nonlinear rig stepped at the sampling rate with one sample of computation delay.

    Call ``measure()`` for sample k, then ``step(currents)`` with the command answering it; that
    command drives the amplifiers over [t_{k+1}, t_{k+2}].
    """

    def __init__(self, rig: Rig, seed: int = 0) -> None:
        self.rig = rig
        self.Ts = rig.Ts
        self._seed = seed
        self.plant = Plant(rig)
        self._build_fast_paths()
        self._step_cache: dict[int, np.ndarray] = {}
        self.reset(seed)

    # -- construction ---------------------------------------------------------------------------
    def _build_fast_paths(self) -> None:
        rig, plant = self.rig, self.plant
        lay = plant.sim_layout
        self._lay = lay
        self._ns, self._nw = lay.n_states, lay.n_inputs
        act = [(f"{plant.axis_side_plane(a)[0]}_actuator", plant.axis_side_plane(a)[1]) for a in range(4)]
        backup = [("front_backup", 0), ("front_backup", 1), ("rear_backup", 0), ("rear_backup", 1)]
        coil_rows = np.zeros((8, lay.n_states))
        coil_rows[np.arange(8), lay.cur.start + np.arange(8)] = 1.0
        self._c_backup_vel = plant.station_rows(lay, backup, velocity=True)
        self._c_tip = plant.station_rows(lay, [("tip", 0), ("tip", 1)])
        # (18, n): actuator gaps, backup-bearing positions, coil currents, tip displacement (V, W)
        self._c_probe = np.vstack([plant.station_rows(lay, act + backup), coil_rows, self._c_tip])
        axes = []
        for a in range(4):
            side, _ = plant.axis_side_plane(a)
            spec = getattr(rig.bearings, side)
            g = plant.gains[side]
            axes.append((spec.force_constant_n_m2_per_a2, spec.nominal_gap_m, MIN_GAP_FRACTION * spec.nominal_gap_m,
                         g.negative_stiffness_n_m, 0.5 * g.current_gain_n_a, spec.bias_current_a,
                         spec.max_coil_current_a))
        self._axes = tuple(axes)
        # per axis: k, g_0, the gap floor, k_s, k_i / 2, and the saturation limit of i / g (bearing.py)
        self._axis_consts = tuple(ax[:5] + (ax[6] / ax[1],) for ax in axes)
        self._clearance = (rig.backup_bearings.front.clearance_m, rig.backup_bearings.rear.clearance_m)
        self._clear2 = tuple(c * c for c in self._clearance)
        self._bias = tuple(ax[5] for ax in axes)
        self._imax = tuple(ax[6] for ax in axes for _ in range(2))  # per coil
        self._imax_min = min(self._imax)
        self._kc = rig.backup_bearings.contact_stiffness_n_m
        self._cc = rig.backup_bearings.contact_damping_n_s_m
        sensors = [rig.sensors.front] * 2 + [rig.sensors.rear] * 2 + [rig.sensors.tip] * 2
        self._digitizer = Digitizer.for_channels(sensors, rig.accelerometer)
        self._noise_rms = self._digitizer.noise_rms
        self._w_cur, self._w_res, self._w_tip = lay.w_cur, lay.w_res, lay.w_tip
        self._w_disk, self._w_contact = lay.w_disk, lay.w_contact
        self._cur = lay.cur
        self._sens = lay.sens
        self._acc = lay.acc
        assert lay.acc.start == lay.sens.stop
        self._meas = slice(lay.sens.start, lay.acc.stop)  # 4 feedback + 2 tip probes, then 2 accelerometer

    def _step_matrix(self, spin_hz: float, substeps: int = 1) -> np.ndarray:
        """[Phi | Gamma] of the simulator's form over Ts / ``substeps`` at the grid speed nearest
        to spin_hz (cached)."""
        cell = int(round(spin_hz / SPEED_GRID_HZ))
        key = cell if substeps == 1 else (cell, substeps)
        m = self._step_cache.get(key)
        if m is None:
            a, b = self.plant.sim_matrices(cell * SPEED_GRID_HZ)
            phi, gam = zoh(a, b, self.Ts / substeps)
            step = np.hstack([phi, gam])
            # Extra rows give the next step's probe (gaps, backup positions, coil currents) for free.
            m = np.ascontiguousarray(np.vstack([step, self._c_probe @ step]))
            if len(self._step_cache) >= STEP_CACHE_SIZE:
                self._step_cache.pop(next(iter(self._step_cache)))
            self._step_cache[key] = m
        return m

    # -- state ------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Back to sample 0: rotor centred at rest, spin 0, disturbances as in the rig file, fresh noise."""
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise SettingError("seed", f"must be a non-negative integer, got {seed!r}")
            self._seed = int(seed)
        ss = np.random.SeedSequence(self._seed)
        (s_dist,) = ss.spawn(1)
        self._dist = DisturbanceSet(self.rig.disturbances, self.rig.sampling.rate_hz, self.plant.disk_names, s_dist,
                                    self._noise_rms)
        self.k = 0
        self._z = np.zeros(self._ns + self._nw)
        self._x = self._z[:self._ns]
        self._w = self._z[self._ns:]
        self._out = np.zeros(self._ns + self._c_probe.shape[0])
        bias = [ax[5] for ax in self._axes]
        coils = np.repeat(bias, 2)
        self._x[self._cur] = coils
        self._probe = (self._c_probe @ self._x).tolist()
        self._coil_ref = coils.tolist()  # references driving the interval being integrated next
        self._held = [0.0] * 12  # residual bearing forces (4), tip force (2), unused (2), contact forces (4)
        self._no_disk_force = [0.0] * (self._w_disk.stop - self._w_disk.start)
        self._tip_force = (0.0, 0.0)
        self.cut: CuttingProcess | None = None
        self._measured_k = -1                 # the last sample measured, and its tip force
        self._measured_force = (0.0, 0.0)
        self._load_cell = (0.0, 0.0)          # what the load cell read at the last sample measured
        self._spin = 0.0
        self._spin_set = 0.0
        self._ramp = self.rig.spin.default_ramp_hz_per_s
        # Settings given after the present sample was measured, applied once step() has left it.
        self._deferred: list[Callable[[], None]] = []
        self._deferred_disturbances: dict[str, dict] = {}
        self._angle = 0.0
        self._touchdown = False
        self._touchdown_k: int | None = None
        self._touchdown_axes = np.zeros(4, dtype=bool)
        self._in_contact = False
        self._sample: SensorSample | None = None
        self._advanced: tuple[float, float] | None = None  # (spin, angle step) once advance() integrated
        self.faults = FaultSet(self.Ts)
        self._m_step = self._step_matrix(0.0)
        self._m_cell = 0

    @property
    def seed(self) -> int:
        return self._seed

    @property
    def spin_hz(self) -> float:
        return self._spin

    @property
    def spin_setpoint_hz(self) -> float:
        """The setpoint in force (one commanded after a measurement is in force from the next sample)."""
        return self._spin_set

    @property
    def angle_rad(self) -> float:
        """True rotor angle (unwrapped), rad."""
        return self._angle

    @property
    def touchdown(self) -> bool:
        """True once the rotor has touched a backup bearing (latched until reset)."""
        return self._touchdown

    @property
    def touchdown_sample(self) -> int | None:
        """Sample index of the first backup-bearing contact, or None."""
        return self._touchdown_k

    @property
    def touchdown_axes(self) -> np.ndarray:
        """Per axis (V13, W13, V24, W24): latched when that axis took part in a contact."""
        return self._touchdown_axes.copy()

    @property
    def in_contact(self) -> bool:
        """Whether the rotor is on a backup bearing at the current sample."""
        return self._in_contact

    @property
    def state(self) -> np.ndarray:
        """Copy of the continuous state of the simulator form (see ``plant.sim_layout``)."""
        return self._x.copy()

    @property
    def coil_currents(self) -> np.ndarray:
        """The 8 coil currents (A): V13+, V13-, W13+, W13-, V24+, V24-, W24+, W24-."""
        return self._x[self._cur].copy()

    def displacement(self, station: str) -> np.ndarray:
        """True rotor displacement (V, W) relative to the housing at a named station, m."""
        rows = self.plant.station_rows(self._lay, [(station, 0), (station, 1)])
        return rows @ self._x

    def disturbance(self, name: str):
        """Current settings of one disturbance source (a frozen record from the rig module)."""
        return self._dist.get(name)

    # -- settings ---------------------------------------------------------------------------------
    def set_spin(self, setpoint_hz: float, ramp_hz_per_s: float | None = None) -> None:
        """Spin-drive setpoint, reached at the ramp rate in Hz/s (the rig's default when None).

        ``math.inf`` sets the speed at once, from the current sample on (a convenience for tests and
        steady-state experiments; the drive itself ramps). Like ``set_disturbance``, a command given
        after sample k was measured (and published) takes effect from sample k + 1: the speed read
        at k is the one step(k) starts from, and the ramp does not begin a sample early.
        """
        sp = check_number(setpoint_hz, "spin.setpoint_hz", {"lo": 0.0, "hi": self.rig.spin.max_speed_hz, "unit": "Hz"},
                          error=SettingError)
        if ramp_hz_per_s is None:
            ramp = self.rig.spin.default_ramp_hz_per_s
        elif isinstance(ramp_hz_per_s, (int, float)) and ramp_hz_per_s == math.inf:
            ramp = math.inf
        else:
            ramp = check_number(ramp_hz_per_s, "spin.ramp_hz_per_s",
                                {"lo": 0.0, "lo_open": True, "hi": 1e6, "unit": "Hz/s (or inf for a step)"},
                                error=SettingError)
        self._from_next_unmeasured_sample(lambda: self._apply_spin(sp, ramp))

    def _apply_spin(self, sp: float, ramp: float) -> None:
        self._spin_set = sp
        self._ramp = ramp
        if ramp == math.inf:  # a step: the rotor is at the new speed from this sample on
            self._spin = sp
            self._sample = None

    def set_disturbance(self, name: str, enabled: bool | None = None, **levels) -> None:
        """Switch a disturbance on or off and/or change its levels; values are checked like the rig file.

        A change made after sample k was measured (and published) takes effect from sample k + 1, so
        what was read at k (the hammer's load cell among it) is what acted over [t_k, t_k+1]: the
        unbalance, a current injection and the sine's phase too. The change is checked at once (a
        SettingError names the field); several changes within one sample act as one."""
        if self._measured_k != self.k:
            self._dist.set(name, self.k, enabled, **levels)
            self._sample = None
            return
        merged = {**self._deferred_disturbances.get(name, {}), **levels}
        if enabled is not None:
            merged["enabled"] = enabled
        self._dist.check(name, self.k + 1, **merged)
        if name not in self._deferred_disturbances:
            self._deferred.append(lambda: self._dist.set(name, self.k, **self._deferred_disturbances[name]))
        self._deferred_disturbances[name] = merged

    def inject_fault(self, fault: InjectedFault) -> None:
        """Inject a fault (``amb_driver.fault_injection``) from its ``at_sample`` on.

        A fault starting at a sample already measured (and published) starts at the next one, so
        what was read at k stays what acted at k."""
        first = self.k + (1 if self._measured_k == self.k else 0)
        if fault.at_sample < first:
            raise SettingError("fault.at_sample", f"sample {fault.at_sample} has passed; the first sample "
                                                  f"a fault can start at is {first}")
        self.faults.add(fault)

    def clear_faults(self) -> None:
        """Remove every fault injected so far from the next unmeasured sample on."""
        present = tuple(self.faults.faults)
        self._from_next_unmeasured_sample(lambda: self.faults.remove(present))

    def _from_next_unmeasured_sample(self, change: Callable[[], None]) -> None:
        """Make ``change`` now, or, once sample k was measured (and published), when step() has left
        it: what was read at k is what acted over [t_k, t_k+1], whenever a command arrives."""
        if self._measured_k == self.k:
            self._deferred.append(change)
        else:
            change()

    def set_tip_force(self, f2) -> None:
        """External tip force (V, W) in N, held from the next unmeasured sample on (for cutting forces)."""
        f = np.asarray(f2, dtype=float) if not isinstance(f2, np.ndarray) else f2.astype(float)
        if f.shape != (2,):
            raise SettingError("tip_force", f"expected 2 values (V, W) in N, got shape {f.shape}")
        if not np.all(np.isfinite(f)) or np.any(np.abs(f) > MAX_TIP_FORCE_N):
            raise SettingError("tip_force", f"each value must be finite, in [-{MAX_TIP_FORCE_N:g}, "
                                            f"{MAX_TIP_FORCE_N:g}] N, got {f.tolist()}")
        self._tip_force = (float(f[0]), float(f[1]))

    def set_cut(self, process: CuttingProcess | None) -> None:
        """Bore with ``process`` (``amb_driver.cutting``) from the next unmeasured sample on: its force,
        from the true tip displacement and the cutter angle at t_k, is added to the tip force held over
        [t_k, t_{k+1}] (and read by the load cell); None ends the cut at once."""
        self.cut = process

    # -- the loop -------------------------------------------------------------------------------------
    def measure(self) -> SensorSample:
        """The sensor readings of the current sample k (the same object when called again)."""
        if self._sample is not None:
            return self._sample
        k = self.k
        dist = self._dist
        analog = self._x[self._meas] + dist.measurement_row(k)
        if dist.runout_on:
            analog += dist.runout(self._angle)
        if dist.output_injection_on:
            analog[:4] += dist.output_injection(k)
        if self.faults:
            self.faults.measurement(k, analog)
        codes = self._digitizer.convert(analog)
        if self._measured_k != k:  # the force read at k is the one step(k) applies, whatever changes after
            self._measured_k, self._measured_force = k, self._applied_tip_force(k)
        self._sample = SensorSample(k, codes[:4], codes[4:6], encoder_angle(self._angle, self.rig.encoder),
                                    self._spin, codes[6:], self._touchdown, self._load_cell,
                                    dist.output_injection_hz(k))
        return self._sample

    def _applied_tip_force(self, k: int) -> tuple[float, float]:
        """The tip force over [t_k, t_{k+1}]: the held external force, the cut and the hammer, which
        the load cell reads (``_load_cell``), and a plant-change fault's spring to the ground, which
        it does not (the spring is not between the tool and the workpiece). Called once per sample:
        the cut remembers the surface it leaves."""
        fv, fw = self._tip_force
        if self.cut is not None:
            # the cutter sits on the rotor at the encoder's zero (eq. 4.1): its angle is the rotor's
            cv, cw = self.cut.step(self._angle, self._probe[16:18], self._spin)
            fv += cv
            fw += cw
        if self._dist.impulse_on:
            iv, iw = self._dist.impulse_force(k)
            fv += iv
            fw += iw
        self._load_cell = (fv, fw)
        if self.faults:
            k_tip = self.faults.tip_stiffness(k)
            if k_tip:  # a plant change: a spring from the tip to the ground, at the state of t_k
                tv, tw = self._probe[16:18]
                fv -= k_tip * tv
                fw -= k_tip * tw
        return fv, fw

    def step(self, currents) -> None:
        """Apply the command answering the sample just measured and advance to sample k + 1.

        Raises CommandError (a ValueError) for anything but 4 finite currents in A.
        """
        is_array = isinstance(currents, np.ndarray)
        try:
            u = currents.tolist() if is_array else list(currents)
        except TypeError:
            raise CommandError(f"currents: expected a sequence of 4 numbers in A, got {currents!r}") from None
        if len(u) != 4 or (is_array and currents.ndim != 1):
            raise CommandError(f"currents: expected 4 control currents (V13, W13, V24, W24) in A, "
                               f"got shape {np.shape(currents)}")
        u0, u1, u2, u3 = u
        if not (type(u0) is float and type(u1) is float and type(u2) is float and type(u3) is float):
            try:
                u0, u1, u2, u3 = (float(v) for v in u)
            except (TypeError, ValueError):
                raise CommandError(f"currents: expected 4 numbers in A, got {currents!r}") from None
        if not (math.isfinite(u0) and math.isfinite(u1) and math.isfinite(u2) and math.isfinite(u3)):
            raise CommandError(f"currents: every value must be finite, got {[u0, u1, u2, u3]}")
        if self._advanced is None:
            self._integrate()
        spin1, dtheta = self._advanced
        self._advanced = None
        k = self.k
        dist = self._dist
        # The command given now drives the amplifiers over the next interval (one-sample delay).
        if dist.current_injection_on:
            u0, u1, u2, u3 = dist.current_offsets(k, (u0, u1, u2, u3))
        if self.faults:
            u0, u1, u2, u3 = self.faults.currents(k, [u0, u1, u2, u3])
        self._coil_ref = self._coil_references(u0, u1, u2, u3, dist.coil_noise(k + 1))
        self._spin = spin1
        self._angle += dtheta
        if dist.sine_on or dist.impulse_on:
            dist.advance(k)
        self.k = k + 1
        self._sample = None
        if self._deferred:  # what was set after sample k was measured acts from k + 1 on
            for change in self._deferred:
                change()
            self._deferred.clear()
            self._deferred_disturbances.clear()

    def advance(self) -> None:
        """Integrate over [t_k, t_{k+1}] before the command answering sample k is known, which
        ``step`` then completes: that command drives the amplifiers only from t_{k+1} on (the
        one-sample delay), so a real-time target (``reference_target``) computes the interval
        while its host computes the command. Sample k is measured first; until ``step`` the
        state is t_{k+1}'s. ``step`` alone does both, bit for bit the same."""
        if self._advanced is None:
            self.measure()
            self._integrate()

    def _integrate(self) -> None:
        """The physics of [t_k, t_{k+1}] (eq. 2.1's residuals and the backup bearings held over
        the interval or its sub-steps), with the coil references in force."""
        k = self.k
        dist = self._dist
        # What eq. 2.1 adds to its linearization at the state of t_k, held over [t_k, t_{k+1}].
        # probe = [actuator gaps (4), backup positions (4), coil currents (8), tip (2)] at t_k.
        probe = self._probe
        held = self._held
        self._bearing_residuals(probe, held)
        # The tip force and the hammer: what the load cell read at k, if sample k was measured.
        held[4], held[5] = self._measured_force if self._measured_k == k else self._applied_tip_force(k)
        spin0 = self._spin
        spin1 = self._next_spin(spin0) if spin0 != self._spin_set else spin0
        dtheta = math.pi * (spin0 + spin1) * self.Ts
        cell = int(0.5 * (spin0 + spin1) / SPEED_GRID_HZ + 0.5)
        if cell != self._m_cell:
            self._m_step = self._step_matrix(cell * SPEED_GRID_HZ)
            self._m_cell = cell
        if dist.unbalance_on:
            omega = dtheta / self.Ts
            alpha = TWO_PI * (spin1 - spin0) / self.Ts
            # The force turns by dtheta during the sample: hold its average over the sample.
            avg = 1.0 if dtheta < 1e-6 else math.sin(0.5 * dtheta) / (0.5 * dtheta)
            disk = dist.unbalance_forces(omega, alpha, self._angle + 0.5 * dtheta, avg)
        else:
            disk = self._no_disk_force
        out = self._out
        if self._in_contact:
            # The backup bearings (a stiff, damped contact beyond the clearance, never a clip) and
            # the bearings' forces, re-evaluated every sub-step (CONTACT_SUBSTEPS).
            m = self._step_matrix(cell * SPEED_GRID_HZ, CONTACT_SUBSTEPS)
            for j in range(CONTACT_SUBSTEPS):
                if j:
                    self._bearing_residuals(probe, held)
                held[8:12] = self._contact_forces(probe, self._x)
                self._w[:] = self._coil_ref + held[0:6] + disk + held[8:12]
                np.dot(m, self._z, out=out)
                self._x[:] = out[:self._ns]
                probe = out[self._ns:].tolist()
        else:
            held[8:12] = (0.0, 0.0, 0.0, 0.0)
            # Held inputs in layout order: coil references, residuals, tip force, disk forces, contacts.
            self._w[:] = self._coil_ref + held[0:6] + disk + held[8:12]
            np.dot(self._m_step, self._z, out=out)
            self._x[:] = out[:self._ns]
            probe = out[self._ns:].tolist()
        self._probe = probe
        self._in_contact = (probe[4] * probe[4] + probe[5] * probe[5] > self._clear2[0]
                            or probe[6] * probe[6] + probe[7] * probe[7] > self._clear2[1])
        if self._in_contact:
            self._latch_touchdown(probe, k + 1)
        self._advanced = (spin1, dtheta)

    def _bearing_residuals(self, probe: list[float], held: list[float]) -> None:
        """What eq. 2.1 adds to its linearization at the gaps and coil currents of ``probe``, per
        axis into ``held[0:4]``: ``bearing.bearing_force`` with saturation, on plain floats (this
        runs every sample)."""
        for a, (kf, gap, floor, ks, ki2, limit) in enumerate(self._axis_consts):
            xa = probe[a]
            ip = probe[8 + 2 * a]
            im = probe[9 + 2 * a]
            gp = gap - xa
            gm = gap + xa
            rp = ip / (gp if gp > floor else floor)
            rm = im / (gm if gm > floor else floor)
            if rp > limit:
                rp = limit
            if rm > limit:
                rm = limit
            held[a] = kf * (rp * rp - rm * rm) - ks * xa - ki2 * (ip - im)

    def _coil_references(self, u0: float, u1: float, u2: float, u3: float, noise: list[float] | None
                         ) -> list[float]:
        """Coil references I_b +/- i of each axis limited to [0, I_max] (bearing.coil_references), plus noise."""
        b0, b1, b2, b3 = self._bias
        ref = [b0 + u0, b0 - u0, b1 + u1, b1 - u1, b2 + u2, b2 - u2, b3 + u3, b3 - u3]
        if min(ref) < 0.0 or max(ref) > self._imax_min:
            ref = [0.0 if r < 0.0 else (imax if r > imax else r) for r, imax in zip(ref, self._imax)]
        if noise is not None:
            return [r + n for r, n in zip(ref, noise)]
        return ref

    def _next_spin(self, spin: float) -> float:
        target = self._spin_set
        d = self._ramp * self.Ts
        if spin < target:
            return target if spin + d >= target else spin + d
        return target if spin - d <= target else spin - d

    def _contact_forces(self, probe: list[float], x: np.ndarray) -> list[float]:
        """Forces of the backup bearings (front V, W, rear V, W) on a rotor beyond their clearance.

        A radial spring and damper act while the rotor is beyond the circular clearance; the
        contact pushes but never pulls. Friction is not modelled.
        """
        out = [0.0, 0.0, 0.0, 0.0]
        for s in range(2):
            dv = probe[4 + 2 * s]
            dw = probe[5 + 2 * s]
            clear = self._clearance[s]
            r2 = dv * dv + dw * dw
            if r2 <= clear * clear:
                continue
            r = math.sqrt(r2)
            nv, nw = dv / r, dw / r
            vv, vw = (self._c_backup_vel[2 * s:2 * s + 2] @ x).tolist()
            f = self._kc * (r - clear) + self._cc * (vv * nv + vw * nw)
            if f < 0.0:
                f = 0.0
            out[2 * s] = -f * nv
            out[2 * s + 1] = -f * nw
        return out

    def _latch_touchdown(self, probe: list[float], k: int) -> None:
        """Record a contact at sample k: the first sample, and the axes that took part in it."""
        if not self._touchdown:
            self._touchdown = True
            self._touchdown_k = k
        for s in range(2):
            clear = self._clearance[s]
            dv = probe[4 + 2 * s]
            dw = probe[5 + 2 * s]
            if dv * dv + dw * dw <= clear * clear:
                continue
            # An axis took part when its component is at least that of a contact at 45 degrees.
            lim = clear * math.sqrt(0.5)
            if abs(dv) >= lim:
                self._touchdown_axes[2 * s] = True
            if abs(dw) >= lim:
                self._touchdown_axes[2 * s + 1] = True

    # -- linear truth -------------------------------------------------------------------------------------
    def linearize(self, spin_hz: float) -> control.StateSpace:
        """Discrete linear model at a spin speed, about the centre with the bias current (eq. 2.2-2.3, 2.18).

        Inputs [i_V13, i_W13, i_V24, i_W24, f_tipV, f_tipW], outputs [y_V13, y_W13, y_V24, y_W24,
        z_tipV, z_tipW]. It includes the amplifiers, the sensor bandwidths and the one-sample
        computation delay on the four current inputs (four extra states holding the last command);
        the tip force acts without delay.
        """
        import control  # here, not at module level: the driver node never linearizes, and importing
        # python-control (with the scipy and matplotlib parts it pulls in) is most of its start-up

        spin = self._check_speed(spin_hz)
        a, b, c = self.plant.linear_matrices(spin)
        phi, gam = zoh(a, b, self.Ts)
        n = phi.shape[0]
        ad = np.zeros((n + 4, n + 4))
        ad[:n, :n] = phi
        ad[:n, n:] = gam[:, :4]
        bd = np.zeros((n + 4, 6))
        bd[:n, 4:] = gam[:, 4:]
        bd[n:, :4] = np.eye(4)
        cd = np.hstack([c, np.zeros((6, 4))])
        dd = np.zeros((6, 6))
        return control.ss(ad, bd, cd, dd, self.Ts,
                          inputs=[f"i_{ax}" for ax in AXES] + [f"f_tip{ax}" for ax in TIP_AXES],
                          outputs=[f"y_{ax}" for ax in AXES] + [f"z_tip{ax}" for ax in TIP_AXES])

    def continuous_open_loop_poles(self, spin_hz: float) -> np.ndarray:
        """Poles (rad/s) of the continuous linear plant at a spin speed: rotor, housing, amplifiers, sensors."""
        a, _, _ = self.plant.linear_matrices(self._check_speed(spin_hz))
        return np.linalg.eigvals(a)

    def modes(self, spin_hz: float) -> list[ModeInfo]:
        """Open-loop modes of the rotor on the bearings with the housing, with whirl direction and shapes."""
        return mechanical_modes(self.plant, self._check_speed(spin_hz))

    def flexible_modes(self, spin_hz: float) -> list[ModeInfo]:
        """The bending modes at a spin speed sorted by frequency (forward/backward pairs when spinning)."""
        return sorted((m for m in self.modes(spin_hz) if m.kind == "flexible"), key=lambda m: m.freq_hz)

    def _check_speed(self, spin_hz: float) -> float:
        return check_number(spin_hz, "spin_hz", {"lo": 0.0, "hi": self.rig.spin.max_speed_hz, "unit": "Hz"},
                            error=SettingError)
