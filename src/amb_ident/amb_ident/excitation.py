"""Excitation signals for closed-loop identification (sec. 2.3): PRBS, multisine (eq. 2.9) and
band-limited white noise, added to the stabilizer's reference.

Each signal is a runtime object with ``value(j) -> (4,)`` for the j-th sample of the experiment,
deterministic from its settings (and seed), so the recorder node publishes x_j for sample
``first + j`` and an offline run with the same settings applies exactly the same sequence.
``value`` must be called with j = 0, 1, 2, ... in order (the flat noise is generated in blocks; the
other signals read a periodic table and may be read in any order).

Shaped spectra (``shape``): the stabilizer (eq. 2.33) takes the reference only through its
integrators, so the loop from reference to control current falls by about 40 dB per decade above
its ~50 Hz bandwidth (about 2000 A/m at 10 Hz, 30 A/m at 1 kHz, 1 A/m at 2 kHz on the simulated
spindle). A flat reference leaves the plant input without excitation above a few hundred hertz,
and the high-order ARX and the frequency response then have nothing to work with there. A
multisine or a noise signal may therefore carry an amplitude-density ``shape`` (breakpoints
``[[f_hz, a], ...]``, log-log interpolated, see ``spectral_shape``); a shaped noise is built in the
frequency domain over one long period and is exactly band-limited. Because the loop passes a
shaped reference's high-frequency part to the rotor only as ~1/f^2, a shaped signal may have an
RMS of millimetres while the rotor moves by micrometres; its amplitude limit is therefore wider
(0.1 m) than that of a flat signal (50 um, which the rotor follows at low frequency).

``ExcitationSettings`` (the recorder node's parameters) says what one record's excitation is, and
``excitation_signal`` builds its generator. The experiment plan of a whole identification run is
``amb_ident.experiment_plan``; the impulse hammer's hits are ``amb_ident.hammer``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.signal

from amb_driver.framework import records
from amb_ident.errors import ExcitationError, ExcitationFieldError
from amb_ident.frd import Multisine, multisine, schroeder_phases

N_CHANNELS = 4
SIGNALS = ("prbs", "multisine", "noise", "hammer")
PRBS_DEGREE = 15                    # m-sequence length 2^15 - 1 = 32767 clock periods
_PRBS_TAPS = (15, 14)               # x^15 + x^14 + 1, primitive
_NOISE_BLOCK = 8192                 # samples generated at a time
FLAT_AMPLITUDE_MAX_M = 50e-6        # a flat reference is followed by the rotor at low frequency
SHAPED_AMPLITUDE_MAX_M = 0.1        # a shaped one mostly above the loop's bandwidth (see above)
MAX_SHAPED_PERIOD = 1 << 22         # samples of a shaped noise's period (7 min at 10 kHz)
TIP_AXES = ("V", "W")
AXES = ("V13", "W13", "V24", "W24")
#: Signals whose records feed the high-order ARX of eq. 2.7.
ARX_SIGNALS = ("prbs", "noise")


@dataclass(frozen=True)
class ExcitationSettings:
    """One experiment's excitation.

    signal: prbs | multisine | noise | hammer (no reference excitation; the driver's tip force).
    amplitude_m: PRBS level (±), multisine and noise RMS per excited channel, m.
    band_hz: (low, high). PRBS: its clock is the largest divider of the sample rate whose
        spectrum stays within 3 dB up to ``high``; multisine: log-spaced lines in the band; noise:
        4th-order Butterworth band-pass.
    channel: -1 all four reference channels together (independent sequences), 0-3 one alone.
    duration_s, seed, Ts: length, random seed, sample time.
    lines, period_samples: multisine lines and samples per period.
    shape: multisine and noise: amplitude-density breakpoints ``((f_hz, a), ...)`` (see
        ``spectral_shape``); empty is flat. A shaped noise is exactly band-limited (built in the
        frequency domain over one period of ``duration_s``), and a shaped signal may reach
        ``SHAPED_AMPLITUDE_MAX_M`` (the module docstring says why).
    avoid_hz: multisine: frequencies (e.g. mains hum and its harmonics) whose nearest lines (within
        1.5 bins) are left out, so a disturbance line does not bias the response there.
    ramp_s: fade-in over the first and fade-out over the last ``ramp_s`` of ``duration_s``
        (raised cosine), so a large excitation does not kick the stabilizer's integrators when it
        starts and stops; 0 switches it on and off at once.
    """

    record_error = ExcitationFieldError

    signal: str = records.choice(*SIGNALS, default="prbs")
    amplitude_m: float = records.number(0.0, SHAPED_AMPLITUDE_MAX_M, lo_open=True, unit="m", default=2e-6)
    band_hz: tuple[float, float] = records.numbers(0.0, None, lo_open=True, unit="Hz", default=(10.0, 2500.0))
    channel: int = records.number(-1, N_CHANNELS - 1, default=-1)
    duration_s: float = records.number(0.0, 3600.0, lo_open=True, unit="s", default=1.0)
    seed: int = records.number(0, 2**31 - 1, default=0)
    lines: int = records.number(1, 1_000_000, default=60)
    period_samples: int = records.number(16, 1_000_000, default=10_000)
    Ts: float = records.number(0.0, 1.0, lo_open=True, unit="s", default=1e-4)
    shape: tuple[tuple[float, float], ...] = ()
    ramp_s: float = records.number(0.0, 3600.0, unit="s", default=0.0)
    avoid_hz: tuple[float, ...] = records.numbers(0.0, None, lo_open=True, unit="Hz", default=())

    def __post_init__(self) -> None:
        """The fields' own ranges (``records.check_fields``), then the ones that depend on the
        sample time, the signal and the shape."""
        records.check_fields(self)
        nyquist = 0.5 / self.Ts
        shape = _check_shape(self.shape)
        object.__setattr__(self, "shape", shape)
        if shape and self.signal not in ("multisine", "noise"):
            raise ExcitationFieldError("shape", f"only a multisine or a noise signal has a spectral shape, "
                                  f"not {self.signal}")
        top = SHAPED_AMPLITUDE_MAX_M if shape else FLAT_AMPLITUDE_MAX_M
        if self.amplitude_m > top:
            raise ExcitationFieldError("amplitude_m", f"{self.amplitude_m!r} m; accepted range (0, {top:g}] m"
                                  + ("" if shape else " for a flat spectrum (a shaped one allows "
                                     f"{SHAPED_AMPLITUDE_MAX_M:g} m)"))
        lo, hi = self.band_hz
        if not (0 < lo < hi <= nyquist):
            raise ExcitationFieldError("band_hz", f"({lo:g}, {hi:g}) Hz; need 0 < low < high <= "
                                  f"{nyquist:g} Hz (Nyquist)")
        if self.duration_s < self.Ts:
            raise ExcitationFieldError("duration_s", f"{self.duration_s!r} s; accepted range [{self.Ts:g}, 3600] s")
        if self.ramp_s > 0.5 * self.duration_s:
            raise ExcitationFieldError("ramp_s", f"{self.ramp_s!r} s; accepted range [0, duration_s / 2 = "
                                  f"{0.5 * self.duration_s:g}] s")
        if self.signal == "noise" and shape and self.n_samples > MAX_SHAPED_PERIOD:
            raise ExcitationFieldError("duration_s", f"{self.duration_s!r} s; a shaped noise is one period of "
                                  f"at most {MAX_SHAPED_PERIOD} samples")
        if self.signal == "multisine":
            if self.channel == -1:
                raise ExcitationFieldError("channel", "a multisine excites one reference channel at a time (0-3); "
                                      "the frequency response needs one experiment per channel "
                                      "(eq. 2.10-2.11)")
            df = 1.0 / (self.period_samples * self.Ts)
            if lo < df:
                raise ExcitationFieldError("band_hz", f"low {lo:g} Hz is below the multisine's resolution "
                                      f"1/(period_samples Ts) = {df:g} Hz; lengthen period_samples")
            if not 1 <= self.lines <= (hi - lo) / df + 1:
                raise ExcitationFieldError("lines", f"{self.lines}; the band holds at most "
                                      f"{int((hi - lo) / df) + 1} lines of {df:g} Hz")

    @property
    def n_samples(self) -> int:
        return max(1, int(round(self.duration_s / self.Ts)))

    @property
    def channels(self) -> list[int]:
        return list(range(N_CHANNELS)) if self.channel == -1 else [self.channel]


def m_sequence(degree: int = PRBS_DEGREE) -> np.ndarray:
    """One period (2^degree - 1) of a maximal-length binary sequence as ±1 (Fibonacci LFSR)."""
    if degree != PRBS_DEGREE:
        raise ExcitationFieldError("degree", f"only {PRBS_DEGREE} is tabulated")
    n = (1 << degree) - 1
    state = 1
    out = np.empty(n)
    a, b = _PRBS_TAPS
    for i in range(n):
        bit = ((state >> (a - 1)) ^ (state >> (b - 1))) & 1
        state = ((state << 1) | bit) & n
        out[i] = 1.0 if bit else -1.0
    return out


def prbs_clock_divider(band_high_hz: float, Ts: float) -> int:
    """Samples per PRBS bit so that the spectrum, sinc^2(f p Ts), is within 3 dB up to the band edge.

    sinc^2 falls by 3 dB at f = 0.443 / (p Ts).
    """
    return max(1, int(math.floor(0.443 / (band_high_hz * Ts))))


class Prbs:
    """A PRBS per channel: the same m-sequence shifted by a quarter period per channel, so the
    channels are mutually uncorrelated (an m-sequence's autocorrelation is -1/N off its peak)."""

    def __init__(self, settings: ExcitationSettings) -> None:
        self.seq = m_sequence()
        self.divider = prbs_clock_divider(settings.band_hz[1], settings.Ts)
        rng = np.random.default_rng(settings.seed)
        n = self.seq.size
        start = int(rng.integers(0, n))
        self.offsets = [(start + c * (n // N_CHANNELS)) % n for c in range(N_CHANNELS)]
        self.amplitude = settings.amplitude_m
        self.channels = settings.channels
        self._out = np.zeros(N_CHANNELS)

    def value(self, j: int) -> np.ndarray:
        bit = j // self.divider
        out = self._out
        for c in self.channels:
            out[c] = self.amplitude * self.seq[(bit + self.offsets[c]) % self.seq.size]
        return out.copy()


class MultisineExcitation:
    """The multisine of eq. 2.9 on one channel, repeated period after period.

    The amplitudes follow the settings' ``shape`` (flat without one), scaled so that the signal's
    RMS over a period is ``amplitude_m``; the phases are Schroeder's for equal amplitudes
    (``amb_ident.frd.schroeder_phases``).
    """

    def __init__(self, settings: ExcitationSettings) -> None:
        lo, hi = settings.band_hz
        freqs = multisine_frequencies(lo, hi, settings.lines, settings.period_samples, settings.Ts,
                                      avoid_hz=settings.avoid_hz)
        weights = spectral_shape(freqs, settings.shape)
        # Schroeder's phases for equal amplitudes: a shape is chosen so that the plant input is
        # about flat, and it is the plant input's crest factor that must stay low (the
        # stabilizer reshapes the reference; Schroeder phases of the shaped amplitudes gave a
        # current crest factor of 20 on the spindle, these 2.7). Without a shape: the same.
        phases = schroeder_phases(np.ones(freqs.size))
        unit = multisine(freqs, weights, settings.period_samples, settings.Ts, phases=phases)
        rms = float(np.sqrt(np.mean(unit.signal ** 2)))
        self.design: Multisine = multisine(freqs, weights * (settings.amplitude_m / rms),
                                           settings.period_samples, settings.Ts, phases=phases)
        self.channel = settings.channel
        self.period = settings.period_samples

    def value(self, j: int) -> np.ndarray:
        out = np.zeros(N_CHANNELS)
        out[self.channel] = self.design.signal[j % self.period]
        return out


def multisine_frequencies(low_hz: float, high_hz: float, lines: int, period_samples: int,
                          Ts: float, avoid_hz=()) -> np.ndarray:
    """``lines`` distinct DFT bins of the period, log-spaced from ``low_hz`` to ``high_hz``.

    Bins within 1.5 bins of a frequency in ``avoid_hz`` are never used (fewer lines result).
    """
    df = 1.0 / (period_samples * Ts)
    lo_bin, hi_bin = max(1, int(math.ceil(low_hz / df))), int(math.floor(high_hz / df))
    if 2 * hi_bin >= period_samples:
        hi_bin = (period_samples - 1) // 2
    banned = np.array([b for f in avoid_hz for b in range(int(math.floor(f / df - 1.5)),
                                                           int(math.ceil(f / df + 1.5)) + 1)
                       if abs(b - f / df) <= 1.5], dtype=int)
    bins = np.unique(np.rint(np.geomspace(lo_bin, hi_bin, lines)).astype(int))
    bins = np.setdiff1d(bins, banned)
    # Log spacing crowds the low end onto the same bins; fill up with the nearest free bins.
    free = np.setdiff1d(np.setdiff1d(np.arange(lo_bin, hi_bin + 1), bins), banned)
    while bins.size < lines and free.size:
        gaps = np.diff(np.log(bins))
        i = int(np.argmax(gaps))
        mid = math.sqrt(bins[i] * bins[i + 1])
        pick = free[np.argmin(np.abs(free - mid))]
        bins = np.unique(np.append(bins, pick))
        free = free[free != pick]
    return bins * df


class BandLimitedNoise:
    """Gaussian white noise through a 4th-order Butterworth band-pass, scaled to the set RMS
    (the RMS of the filter's white-noise response, computed from its impulse response)."""

    def __init__(self, settings: ExcitationSettings) -> None:
        lo, hi = settings.band_hz
        nyquist = 0.5 / settings.Ts
        if hi >= nyquist * 0.999:
            self.sos = scipy.signal.butter(4, lo / nyquist, btype="highpass", output="sos")
        else:
            self.sos = scipy.signal.butter(4, [lo / nyquist, hi / nyquist], btype="bandpass", output="sos")
        impulse = np.zeros(200_000)
        impulse[0] = 1.0
        gain = float(np.sqrt(np.sum(scipy.signal.sosfilt(self.sos, impulse) ** 2)))
        self.scale = settings.amplitude_m / gain
        self.rng = np.random.default_rng(settings.seed)
        self.channels = settings.channels
        self.zi = np.zeros((self.sos.shape[0], 2, len(self.channels)))
        self._block = np.zeros((0, N_CHANNELS))
        self._block_start = 0

    def value(self, j: int) -> np.ndarray:
        i = j - self._block_start
        while i >= self._block.shape[0]:
            self._block_start += self._block.shape[0]
            white = self.rng.standard_normal((_NOISE_BLOCK, len(self.channels)))
            filtered, self.zi = scipy.signal.sosfilt(self.sos, white, axis=0, zi=self.zi)
            block = np.zeros((_NOISE_BLOCK, N_CHANNELS))
            block[:, self.channels] = self.scale * filtered
            self._block = block
            i = j - self._block_start
        if i < 0:
            raise ExcitationError(f"noise value({j}) asked after value({self._block_start}); "
                                  "samples must be taken in order")
        return self._block[i].copy()


def excitation_signal(settings: ExcitationSettings):
    """The runtime signal for ``settings`` (``value(j)``); a hammer test has none (None)."""
    if settings.signal == "prbs":
        signal = Prbs(settings)
    elif settings.signal == "multisine":
        signal = MultisineExcitation(settings)
    elif settings.signal == "noise":
        signal = ShapedNoise(settings) if settings.shape else BandLimitedNoise(settings)
    else:
        return None
    n_ramp = int(round(settings.ramp_s / settings.Ts))
    return Ramped(signal, n_ramp, settings.n_samples) if n_ramp > 0 else signal


class Ramped:
    """``inner.value(j)`` faded in over samples 0 .. n_ramp-1 and out over the last n_ramp samples
    of ``n_samples`` (raised cosine), zero from ``n_samples`` on."""

    def __init__(self, inner, n_ramp: int, n_samples: int) -> None:
        self.inner, self.n_ramp, self.n_samples = inner, int(n_ramp), int(n_samples)
        self._up = 0.5 - 0.5 * np.cos(np.pi * (np.arange(self.n_ramp) + 0.5) / self.n_ramp)

    def gain(self, j: int) -> float:
        if j < 0 or j >= self.n_samples:
            return 0.0
        if j < self.n_ramp:
            return float(self._up[j])
        if j >= self.n_samples - self.n_ramp:
            return float(self._up[self.n_samples - 1 - j])
        return 1.0

    def value(self, j: int) -> np.ndarray:
        return self.gain(j) * self.inner.value(j)

    def __getattr__(self, name: str):  # design, bins, freqs_hz ... of the inner signal
        return getattr(self.inner, name)


# --------------------------------------------------------------------------------------------
# spectral shapes and the shaped noise


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


def _check_shape(shape: Any) -> tuple[tuple[float, float], ...]:
    """Breakpoints ``((f_hz, a), ...)`` with f > 0 strictly increasing and a > 0, as floats."""
    try:
        pts = tuple((float(f), float(a)) for f, a in shape)
    except (TypeError, ValueError):
        raise ExcitationFieldError("shape", f"{shape!r}; expected a list of [frequency Hz, relative "
                              "amplitude] pairs") from None
    for f, a in pts:
        if not (math.isfinite(f) and f > 0 and math.isfinite(a) and a > 0):
            raise ExcitationFieldError("shape", f"breakpoint {[f, a]}; each needs a frequency > 0 Hz and a "
                                  "relative amplitude > 0")
    if any(b[0] <= a[0] for a, b in zip(pts, pts[1:])):
        raise ExcitationFieldError("shape", "the breakpoint frequencies must increase strictly")
    return pts


def spectral_shape(freqs_hz, shape) -> np.ndarray:
    """Relative amplitude density at ``freqs_hz`` from breakpoints ``[(f, a), ...]``.

    Linear in log frequency and log amplitude between breakpoints (a straight segment is a power
    law: ``[(60, 1), (2500, 1736)]`` rises as f^2), constant beyond the first and the last one.
    An empty shape is flat (1 everywhere).
    """
    f = np.asarray(freqs_hz, dtype=float)
    pts = _check_shape(shape)
    if not pts:
        return np.ones_like(f)
    lf = np.log([p[0] for p in pts])
    la = np.log([p[1] for p in pts])
    return np.exp(np.interp(np.log(np.maximum(f, 1e-300)), lf, la))


class ShapedNoise:
    """Gaussian noise with a shaped amplitude spectrum, exactly band-limited, on the set channels.

    One period of ``n_samples`` (the experiment's length) is built in the frequency domain: at every
    DFT bin inside ``band_hz`` an independent complex Gaussian coefficient times
    ``spectral_shape(f, shape)``, zero at every other bin (DC and the Nyquist bin included), then
    an inverse FFT; each channel is scaled to an RMS of exactly ``amplitude_m`` over the period. So
    over the experiment the signal has no power at all outside its band. ``value(j)`` may be called
    in any order (it reads the table at ``j mod period``).
    """

    def __init__(self, settings: ExcitationSettings) -> None:
        n = settings.n_samples
        if n < 16:
            raise ExcitationFieldError("duration_s", f"{settings.duration_s!r} s; a shaped noise needs at least "
                                  "16 samples")
        f = np.fft.rfftfreq(n, settings.Ts)
        lo, hi = settings.band_hz
        inband = (f >= lo) & (f <= hi) & (f > 0)
        if n % 2 == 0:
            inband[-1] = False  # the Nyquist bin of an even period carries no phase
        if not np.any(inband):
            raise ExcitationFieldError("band_hz", f"({lo:g}, {hi:g}) Hz holds no DFT bin of a {n}-sample "
                                  f"period (spacing {1.0 / (n * settings.Ts):g} Hz)")
        self.bins = np.flatnonzero(inband)
        self.freqs_hz = f[self.bins]
        self.channels = settings.channels
        rng = np.random.default_rng(settings.seed)
        weights = spectral_shape(self.freqs_hz, settings.shape)
        table = np.zeros((n, N_CHANNELS))
        for c in self.channels:
            X = np.zeros(f.size, dtype=complex)
            X[self.bins] = weights * (rng.standard_normal(self.bins.size)
                                      + 1j * rng.standard_normal(self.bins.size))
            x = np.fft.irfft(X, n)
            table[:, c] = x * (settings.amplitude_m / np.sqrt(np.mean(x**2)))
        self._table = table
        self.period = n

    def value(self, j: int) -> np.ndarray:
        return self._table[j % self.period].copy()


def reference_block(signal, n: int) -> np.ndarray:
    """``signal.value(j)`` for j = 0 .. n-1 as an (n, 4) array (zeros for ``None``), in order."""
    out = np.zeros((n, N_CHANNELS))
    if signal is None:
        return out
    if isinstance(signal, Ramped):
        g = np.array([signal.gain(j) for j in range(n)])
        return g[:, None] * reference_block(signal.inner, n)
    table = getattr(signal, "_table", None)
    if table is not None:  # periodic tables: read them at once (same values as value(j))
        return table[np.arange(n) % table.shape[0]].copy()
    for j in range(n):
        out[j] = signal.value(j)
    return out
