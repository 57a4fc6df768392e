"""Excitation signals for closed-loop identification (sec. 2.3): PRBS, multisine (eq. 2.9) and
band-limited white noise, added to the stabilizer's reference.

Each signal is a runtime object with ``value(j) -> (4,)`` for the j-th sample of the experiment,
deterministic from its settings (and seed), so the recorder node publishes x_j for sample
``first + j`` and an offline run with the same settings applies exactly the same sequence.
``value`` must be called with j = 0, 1, 2, ... in order (the noise is generated in blocks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal

from amb_ident.errors import AmbIdentError
from amb_ident.frd import Multisine, multisine

N_CHANNELS = 4
SIGNALS = ("prbs", "multisine", "noise", "hammer")
PRBS_DEGREE = 15                    # m-sequence length 2^15 - 1 = 32767 clock periods
_PRBS_TAPS = (15, 14)               # x^15 + x^14 + 1, primitive
_NOISE_BLOCK = 8192                 # samples generated at a time


class ExcitationError(AmbIdentError, ValueError):
    """Excitation settings out of range; the message names the field and the accepted range."""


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
    """

    signal: str = "prbs"
    amplitude_m: float = 2e-6
    band_hz: tuple[float, float] = (10.0, 2500.0)
    channel: int = -1
    duration_s: float = 1.0
    seed: int = 0
    lines: int = 60
    period_samples: int = 10_000
    Ts: float = 1e-4

    def __post_init__(self) -> None:
        nyquist = 0.5 / self.Ts if self.Ts > 0 else math.inf
        if self.signal not in SIGNALS:
            raise ExcitationError(f"signal: {self.signal!r} is not one of {', '.join(SIGNALS)}")
        if not (math.isfinite(self.Ts) and 0 < self.Ts <= 1.0):
            raise ExcitationError(f"Ts: {self.Ts!r} s; accepted range (0, 1] s")
        if not (math.isfinite(self.amplitude_m) and 0 < self.amplitude_m <= 50e-6):
            raise ExcitationError(f"amplitude_m: {self.amplitude_m!r} m; accepted range (0, 5e-05] m")
        lo, hi = (float(b) for b in self.band_hz)
        if not (0 < lo < hi <= nyquist):
            raise ExcitationError(f"band_hz: ({lo:g}, {hi:g}) Hz; need 0 < low < high <= "
                                  f"{nyquist:g} Hz (Nyquist)")
        if self.channel not in (-1, 0, 1, 2, 3):
            raise ExcitationError(f"channel: {self.channel!r}; accepted -1 (all) or 0-3 (V13, W13, V24, W24)")
        if not (math.isfinite(self.duration_s) and self.Ts <= self.duration_s <= 3600.0):
            raise ExcitationError(f"duration_s: {self.duration_s!r} s; accepted range [{self.Ts:g}, 3600] s")
        if self.signal == "multisine":
            if self.channel == -1:
                raise ExcitationError("channel: a multisine excites one reference channel at a time (0-3); "
                                      "the frequency response needs one experiment per channel "
                                      "(eq. 2.10-2.11)")
            df = 1.0 / (self.period_samples * self.Ts)
            if lo < df:
                raise ExcitationError(f"band_hz: low {lo:g} Hz is below the multisine's resolution "
                                      f"1/(period_samples Ts) = {df:g} Hz; lengthen period_samples")
            if not 1 <= self.lines <= (hi - lo) / df + 1:
                raise ExcitationError(f"lines: {self.lines}; the band holds at most "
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
        raise ExcitationError(f"degree: only {PRBS_DEGREE} is tabulated")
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
    """The multisine of eq. 2.9 on one channel, repeated period after period."""

    def __init__(self, settings: ExcitationSettings) -> None:
        lo, hi = settings.band_hz
        freqs = multisine_frequencies(lo, hi, settings.lines, settings.period_samples, settings.Ts)
        unit = multisine(freqs, 1.0, settings.period_samples, settings.Ts)
        rms = float(np.sqrt(np.mean(unit.signal ** 2)))
        self.design: Multisine = multisine(freqs, settings.amplitude_m / rms, settings.period_samples,
                                           settings.Ts)
        self.channel = settings.channel
        self.period = settings.period_samples

    def value(self, j: int) -> np.ndarray:
        out = np.zeros(N_CHANNELS)
        out[self.channel] = self.design.signal[j % self.period]
        return out


def multisine_frequencies(low_hz: float, high_hz: float, lines: int, period_samples: int,
                          Ts: float) -> np.ndarray:
    """``lines`` distinct DFT bins of the period, log-spaced from ``low_hz`` to ``high_hz``."""
    df = 1.0 / (period_samples * Ts)
    lo_bin, hi_bin = max(1, int(math.ceil(low_hz / df))), int(math.floor(high_hz / df))
    if 2 * hi_bin >= period_samples:
        hi_bin = (period_samples - 1) // 2
    bins = np.unique(np.rint(np.geomspace(lo_bin, hi_bin, lines)).astype(int))
    # Log spacing crowds the low end onto the same bins; fill up with the nearest free bins.
    free = np.setdiff1d(np.arange(lo_bin, hi_bin + 1), bins)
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
        return Prbs(settings)
    if settings.signal == "multisine":
        return MultisineExcitation(settings)
    if settings.signal == "noise":
        return BandLimitedNoise(settings)
    return None
