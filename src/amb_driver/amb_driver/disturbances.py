"""Disturbances of the rig, each switchable and scaled from the rig file and changeable at runtime.

- mass unbalance: a force U Omega^2 rotating with the encoder angle at each unbalanced disk;
- sensor-target runout: out-of-roundness harmonics 1x..6x of the spin seen by the feedback probes;
- mains hum at 60 and 180 Hz on the feedback probes (sec. 3.3);
- broadband output disturbance: white noise through a 4th-order Butterworth low-pass (sec. 7.3.4);
- amplifier current noise: white noise on every coil current (a physical force disturbance);
- sine and chirp injection on the control currents or on the sensor outputs;
- an impulse (hammer hit) on the tip force input (sec. 2.4.3).

All randomness comes from numpy Generators spawned from one seed, one stream per source, so that
switching one source never changes the samples of another. Noise is drawn in blocks and read one
row per sample: the same seed gives the same run however the simulator is called.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import scipy.linalg
import scipy.signal

from amb_driver.errors import RigConfigError, SettingError
from amb_driver.rig import (
    BroadbandSpec,
    ChirpSpec,
    DisturbancesSpec,
    ImpulseSpec,
    RunoutProfile,
    SineSpec,
    replace_checked,
)

TWO_PI = 2.0 * math.pi
HUM_FREQUENCIES_HZ = (60.0, 180.0)
BLOCK = 2048
RUNOUT_TABLE_SIZE = 16384
NAMES = tuple(f.name for f in dataclasses.fields(DisturbancesSpec))


def butterworth_lowpass(cutoff_hz: float, rate_hz: float, order: int = 4) -> np.ndarray:
    """Second-order sections of the digital Butterworth low-pass used for broadband noise (sec. 7.3.4)."""
    return scipy.signal.butter(order, cutoff_hz, btype="low", fs=rate_hz, output="sos")


def sos_noise_gain(sos: np.ndarray) -> float:
    """Output RMS of the filter for unit-variance white input (its H2 norm), from a discrete Lyapunov solve."""
    a, b, c, d = scipy.signal.zpk2ss(*scipy.signal.sos2zpk(sos))
    p = scipy.linalg.solve_discrete_lyapunov(a, b @ b.T)
    return math.sqrt(float((c @ p @ c.T).item() + (d @ d.T).item()))


def unbalance_force(kg_m: float, phase_rad: float, omega: float, alpha: float, angle: float
                    ) -> tuple[float, float]:
    """V and W force of an unbalance U = m e at angle phase from the encoder zero (rotating with the rotor).

    F = U (Omega^2 + j alpha) e^{j(theta + phase)} as V + jW: the centripetal part grows with the
    square of the speed and the tangential part with the angular acceleration alpha.
    """
    c = math.cos(angle + phase_rad)
    s = math.sin(angle + phase_rad)
    return kg_m * (omega * omega * c - alpha * s), kg_m * (omega * omega * s + alpha * c)


def runout_harmonics(profile: RunoutProfile, angle: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """V and W probe readings of a target profile R(a) = sum_n A_n cos(n a + phi_n) in the rotor frame.

    A probe at the fixed angle psi reads R(psi - theta); V sits at psi = 0 and W at psi = pi/2, so the
    1x term is a forward circle (a geometric eccentricity) and the higher ones are shape harmonics.
    """
    angle = np.asarray(angle, dtype=float)
    v = np.zeros_like(angle)
    w = np.zeros_like(angle)
    for n, (amp, ph) in enumerate(zip(profile.amplitude_m, profile.phase_deg), start=1):
        phi = math.radians(ph)
        v += amp * np.cos(-n * angle + phi)
        w += amp * np.cos(n * (0.5 * math.pi - angle) + phi)
    return v, w


def half_sine_pulse_samples(peak: float, duration: float, ts: float) -> np.ndarray:
    """Per-sample averages of a half-sine force pulse, so the held force carries the exact impulse 2 F tau / pi."""
    n = max(1, math.ceil(duration / ts - 1e-9))
    edges = np.minimum(np.arange(n + 1) * ts, duration)
    integral = duration / math.pi * (1.0 - np.cos(math.pi * edges / duration))
    return peak * np.diff(integral) / ts


def chirp_phase(t: float, start_hz: float, stop_hz: float, duration: float) -> float:
    """Phase of a linear chirp repeated every ``duration`` seconds."""
    tau = math.fmod(t, duration)
    return TWO_PI * (start_hz * tau + 0.5 * (stop_hz - start_hz) / duration * tau * tau)


class DisturbanceSet:
    """The disturbance sources of one simulator run with their current settings and random streams.

    Per sample the simulator reads one row of additive measurement signals (sensor noise, hum and
    broadband on the feedback probes, noise on the tip probes and the accelerometer), composed a
    block at a time, plus the signals that depend on the rotor angle or on events (runout,
    unbalance, injections, the hammer).
    """

    def __init__(self, spec: DisturbancesSpec, rate_hz: float, disk_names: Sequence[str],
                 seed: np.random.SeedSequence, measurement_noise_rms: Sequence[float] = (0.0,) * 8) -> None:
        self._rate = rate_hz
        self._ts = 1.0 / rate_hz
        self._disk_index = {name: i for i, name in enumerate(disk_names)}
        self._n_disks = len(disk_names)
        streams = seed.spawn(3)
        self._rng_broadband = np.random.default_rng(streams[0])
        self._rng_current = np.random.default_rng(streams[1])
        self._rng_measurement = np.random.default_rng(streams[2])
        self._noise_rms = np.asarray(measurement_noise_rms, dtype=float)
        if self._noise_rms.shape != (8,):
            raise ValueError("measurement_noise_rms needs 8 values: 4 feedback probes, 2 tip probes, 2 accelerometer axes")
        self._spec = spec
        self._sine_phase = 0.0
        self._chirp_start_k = 0
        self._impulse_start_k = -1
        self._impulse_fired = False
        self._rebuild()
        self._configure_broadband(spec.broadband)
        self._fill_block(0)

    # -- settings ---------------------------------------------------------------------------
    @property
    def spec(self) -> DisturbancesSpec:
        return self._spec

    def get(self, name: str):
        if name not in NAMES:
            raise SettingError("disturbance", f"unknown disturbance {name!r}; accepted: {', '.join(NAMES)}")
        return getattr(self._spec, name)

    def check(self, name: str, k: int, enabled: bool | None = None, **levels):
        """The settings ``set`` would give the source from sample k on; a SettingError names a field
        out of range, and nothing changes either way."""
        old = self.get(name)
        changes = dict(levels)
        if enabled is not None:
            changes["enabled"] = enabled
        try:
            new = replace_checked(old, f"disturbances.{name}", **changes)
            if name == "unbalance":
                for i, m in enumerate(new.masses):
                    if m.disk not in self._disk_index:
                        raise RigConfigError(f"disturbances.unbalance.masses[{i}].disk",
                                             f"{m.disk!r} is not a disk of the rotor; accepted: "
                                             f"{', '.join(self._disk_index)}")
            nyquist = 0.5 * self._rate
            for key in ("cutoff_hz", "frequency_hz", "start_hz", "stop_hz"):
                if hasattr(new, key) and getattr(new, key) >= nyquist:
                    raise RigConfigError(f"disturbances.{name}.{key}",
                                         f"accepted range [0, {nyquist:g}) Hz (below the Nyquist frequency)")
        except RigConfigError as exc:
            raise SettingError(exc.field, exc.reason) from None
        if name == "impulse" and 0 <= new.start_sample < k:
            raise SettingError("disturbances.impulse.start_sample",
                               f"sample {new.start_sample} has passed (the rig is at sample {k}); "
                               f"accepted: -1 (the next sample) or a sample >= {k}")
        return new

    def set(self, name: str, k: int, enabled: bool | None = None, **levels) -> None:
        """Switch a source and/or change its levels from sample k on; every value is range-checked.

        The caller makes the change before sample k is evaluated (``Simulator.set_disturbance``)."""
        old = self.get(name)
        new = self.check(name, k, enabled, **levels)
        self._spec = dataclasses.replace(self._spec, **{name: new})
        if name == "sine" and new.enabled and not old.enabled:
            self._sine_phase = 0.0
        if name == "chirp" and new.enabled and not old.enabled:
            self._chirp_start_k = k
        if name == "impulse" and new.enabled and (enabled is True or not old.enabled):
            self._impulse_start_k = k if new.start_sample < 0 else new.start_sample
            self._impulse_fired = False
            new = dataclasses.replace(new, start_sample=-1)  # one hit's: a later enabling fires at once
            self._spec = dataclasses.replace(self._spec, impulse=new)
        self._rebuild()
        if name == "broadband" and new.cutoff_hz != old.cutoff_hz:
            self._configure_broadband(new)
            self._fill_block(k)
        elif name in ("hum", "broadband", "current_noise"):
            self._compose()

    def _rebuild(self) -> None:
        """Precompute what per-sample evaluation needs from the current settings."""
        s = self._spec
        u = s.unbalance
        self.unbalance_on = u.enabled and u.scale > 0.0 and len(u.masses) > 0
        self._unbalance = [(2 * self._disk_index[m.disk], u.scale * m.kg_m, math.radians(m.phase_deg))
                           for m in u.masses]
        r = s.runout
        self.runout_on = r.enabled and r.scale > 0.0
        angles = np.arange(RUNOUT_TABLE_SIZE + 1) * (TWO_PI / RUNOUT_TABLE_SIZE)
        table = np.zeros((RUNOUT_TABLE_SIZE + 1, 8))
        if self.runout_on:
            table[:, 0], table[:, 1] = runout_harmonics(r.front, angles)
            table[:, 2], table[:, 3] = runout_harmonics(r.rear, angles)
            table *= r.scale
        self._runout_table = table
        h = s.hum
        self.hum_on = h.enabled and h.scale > 0.0
        self._hum_amp = (h.scale * h.amplitude_60hz_m, h.scale * h.amplitude_180hz_m)
        self._hum_phase = np.radians(np.array(h.phase_deg))
        self.broadband_on = s.broadband.enabled and s.broadband.rms_m > 0.0
        self.current_noise_on = s.current_noise.enabled and s.current_noise.rms_a > 0.0
        self.sine_on = s.sine.enabled and s.sine.amplitude > 0.0
        self.chirp_on = s.chirp.enabled and s.chirp.amplitude > 0.0
        self._sine_axes = np.array(s.sine.axes)
        self._chirp_axes = np.array(s.chirp.axes)
        self.current_injection_on = ((self.sine_on and s.sine.target == "current")
                                     or (self.chirp_on and s.chirp.target == "current"))
        self.output_injection_on = ((self.sine_on and s.sine.target == "output")
                                    or (self.chirp_on and s.chirp.target == "output"))
        imp = s.impulse
        self.impulse_on = imp.enabled and imp.peak_force_n > 0.0
        self._impulse_pulse = half_sine_pulse_samples(imp.peak_force_n, imp.duration_s, self._ts)
        self._impulse_dir = (math.cos(math.radians(imp.direction_deg)), math.sin(math.radians(imp.direction_deg)))

    def _configure_broadband(self, spec: BroadbandSpec) -> None:
        self._sos = butterworth_lowpass(spec.cutoff_hz, self._rate, 4)
        self._broadband_gain = sos_noise_gain(self._sos)
        # Start the filter in its stationary regime: run a burn-in of many time constants.
        burn = int(min(200_000, max(2_000, 40.0 * self._rate / spec.cutoff_hz)))
        zi = np.zeros((self._sos.shape[0], 2, 4))
        _, zi = scipy.signal.sosfilt(self._sos, self._rng_broadband.standard_normal((burn, 4)), axis=0, zi=zi)
        self._sos_zi = zi

    def _fill_block(self, k: int) -> None:
        """Draw the unit-level noise of samples k .. k + BLOCK - 1 and compose the block."""
        self._block_start = k
        white = self._rng_broadband.standard_normal((BLOCK, 4))
        self._broadband_raw, self._sos_zi = scipy.signal.sosfilt(self._sos, white, axis=0, zi=self._sos_zi)
        self._current_raw = self._rng_current.standard_normal((BLOCK, 8))
        self._measurement_raw = self._rng_measurement.standard_normal((BLOCK, 8))
        self._compose()

    def _compose(self) -> None:
        """Scale the block's raw noise by the current levels and add the hum (after any level change)."""
        block = self._measurement_raw * self._noise_rms
        if self.hum_on:
            t = (self._block_start + np.arange(BLOCK))[:, None] * self._ts
            a60, a180 = self._hum_amp
            block[:, :4] += (a60 * np.sin(TWO_PI * HUM_FREQUENCIES_HZ[0] * t + self._hum_phase)
                             + a180 * np.sin(TWO_PI * HUM_FREQUENCIES_HZ[1] * t + 3.0 * self._hum_phase))
        if self.broadband_on:
            block[:, :4] += (self._spec.broadband.rms_m / self._broadband_gain) * self._broadband_raw
        self._measurement_block = block
        self._current_block = self._spec.current_noise.rms_a * self._current_raw

    def _row(self, k: int) -> int:
        j = k - self._block_start
        if j >= BLOCK or j < 0:
            self._fill_block(k)
            j = 0
        return j

    # -- per-sample evaluation --------------------------------------------------------------
    def measurement_row(self, k: int) -> np.ndarray:
        """Additive signals of sample k: feedback probes (noise, hum, broadband), tip probes, accelerometer."""
        j = self._row(k)  # may draw a new block: index only afterwards
        return self._measurement_block[j]

    def runout(self, angle: float) -> np.ndarray:
        """Runout at a rotor angle (m) as 8 measurement channels (the 4 feedback probes, then zeros).

        Read from a one-turn table at the nearest of RUNOUT_TABLE_SIZE angles: the phase error is
        below 6 x pi / RUNOUT_TABLE_SIZE at the 6x harmonic, i.e. under 0.1 % of its amplitude.
        """
        i = int((angle % TWO_PI) * (RUNOUT_TABLE_SIZE / TWO_PI) + 0.5)
        return self._runout_table[i]

    def unbalance_forces(self, omega: float, alpha: float, angle: float, gain: float = 1.0) -> list[float]:
        """V, W force of every disk ([V_0, W_0, V_1, ...], N) for spin omega (rad/s) at a rotor angle.

        ``gain`` scales the result (the simulator passes the average of the rotating force over a sample).
        """
        out = [0.0] * (2 * self._n_disks)
        o2 = omega * omega
        for i, u, ph in self._unbalance:
            c = math.cos(angle + ph)
            s = math.sin(angle + ph)
            out[i] += gain * u * (o2 * c - alpha * s)
            out[i + 1] += gain * u * (o2 * s + alpha * c)
        return out

    def output_injection(self, k: int) -> np.ndarray:
        """Sine and chirp injected at the 4 feedback outputs at sample k (m)."""
        return self._injection(k, "output")

    def current_offsets(self, k: int, u: tuple[float, float, float, float]) -> tuple[float, ...]:
        """The 4 control currents of sample k with the sine and chirp injections added (A)."""
        if not self.current_injection_on:
            return u
        inj = self._injection(k, "current").tolist()
        return tuple(a + b for a, b in zip(u, inj))

    def output_injection_hz(self, k: int) -> float:
        """The frequency of the injection on the sensor outputs at sample k, Hz (the sine's, else
        the chirp's instantaneous one); NaN without one."""
        if self.sine_on and self._spec.sine.target == "output":
            return float(self._spec.sine.frequency_hz)
        if self.chirp_on and self._spec.chirp.target == "output":
            c: ChirpSpec = self._spec.chirp
            tau = math.fmod((k - self._chirp_start_k) * self._ts, c.duration_s)
            return c.start_hz + (c.stop_hz - c.start_hz) * tau / c.duration_s
        return math.nan

    def _injection(self, k: int, target: str) -> np.ndarray:
        out = np.zeros(4)
        if self.sine_on and self._spec.sine.target == target:
            out += self._sine_axes * (self._spec.sine.amplitude * math.sin(self._sine_phase))
        if self.chirp_on and self._spec.chirp.target == target:
            out += self._chirp_axes * self._chirp_value(k)
        return out

    def coil_noise(self, k: int) -> list[float] | None:
        """White noise of the 8 coil currents (A) at sample k (order V13+, V13-, W13+, ...), or None."""
        if not self.current_noise_on:
            return None
        j = self._row(k)
        return self._current_block[j].tolist()

    def _chirp_value(self, k: int) -> float:
        c: ChirpSpec = self._spec.chirp
        t = (k - self._chirp_start_k) * self._ts
        return c.amplitude * math.sin(chirp_phase(t, c.start_hz, c.stop_hz, c.duration_s))

    def impulse_force(self, k: int) -> tuple[float, float]:
        """Tip force of the hammer at sample k (held over the sample), zero when no hit is under way."""
        if not self.impulse_on or self._impulse_start_k < 0 or k < self._impulse_start_k:
            return 0.0, 0.0  # no hit armed, or one asked for ahead that has not begun
        imp: ImpulseSpec = self._spec.impulse
        j = k - self._impulse_start_k
        if imp.period_s > 0.0:
            j %= max(1, round(imp.period_s * self._rate))
        if 0 <= j < self._impulse_pulse.size:
            f = float(self._impulse_pulse[j])
            if j == self._impulse_pulse.size - 1 and imp.period_s <= 0.0:
                self._impulse_fired = True
            return f * self._impulse_dir[0], f * self._impulse_dir[1]
        return 0.0, 0.0

    def advance(self, k: int) -> None:
        """Bookkeeping after sample k: the sine's phase, and a single hammer hit disarms once done."""
        if self.sine_on:
            sine: SineSpec = self._spec.sine
            self._sine_phase = math.fmod(self._sine_phase + TWO_PI * sine.frequency_hz * self._ts, TWO_PI)
        if self._impulse_fired:
            self._impulse_fired = False
            self._impulse_start_k = -1
            self._spec = dataclasses.replace(self._spec,
                                             impulse=dataclasses.replace(self._spec.impulse, enabled=False))
            self._rebuild()
