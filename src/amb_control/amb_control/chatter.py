"""Chatter detection beside the loop (sec. 4.3): the tip's non-synchronous vibration over whole
revolutions against a threshold, with its frequency.

A cut that is stable leaves at the tip what the spin forces there: the static cutting force turning
with the cutter, unbalance and runout, all synchronous (whole multiples of the spin), plus what
the loop's other disturbances excite. Regenerative chatter is self-excited at a frequency of its
own (``stability_lobes``: the lobe's chatter frequency, as the stationary probes see it), grows
out of the noise and is bounded only by the tool leaving the cut. So once per revolution the
detector takes the tip probes' complex displacement z = V + j W (positive frequencies forward
whirl, negative backward) over the whole revolutions that span the last ``window_s``, Hann-windowed,
removes the bins of the spin's harmonics (with a window of whole revolutions they fall on every
revolutions-th bin; the window's main lobe spreads each over two more on each side, so a line within
two bins, 2 / window_s Hz, of a harmonic is not seen: 10 Hz at 0.2 s, whatever the spin), and
compares the RMS of what is left (Parseval: the non-synchronous vibration's radius, m) with
``threshold_m``. The frequency is the largest remaining bin's, refined by parabolic interpolation
of its log magnitude and its neighbours' (for a Hann window within a few percent of a bin), when
that bin is a line (a local maximum), and unresolved (NaN) when it is a harmonic's skirt.

Pure numpy: the fault monitor node steps it with the samples of /amb/sensors, and the offline
checks step it with the simulator's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from amb_control.errors import ChatterSettingsError
from amb_driver.framework import records

HARMONIC_BINS = 2  # bins on each side of a harmonic's that its Hann main lobe covers
NEVER_CUT = 2 ** 62  # samples since the tool last cut, before it ever has


@dataclass(frozen=True, kw_only=True)
class ChatterSettings(records.CheckedRecord):
    """The threshold on the non-synchronous tip vibration (RMS radius over the window, m), the
    window's shortest span (it takes the whole revolutions that cover it), the slowest spin judged
    and the lowest frequency counted (below it the rotor's slow drift and the LQGi's integral action
    are not chatter)."""

    record_error = ChatterSettingsError

    # Between what a stable cut near its lobe leaves (up to 5.6 um at 150 Hz and 0.8 of the lobe, the
    # mains hum resonating with the cut) and what a chatter past it settles at (20 um at 100 Hz, 1.25).
    threshold_m: float = records.number(1e-8, 1e-3, unit="m", default=10e-6)
    # The window sets the resolution in Hz, and a line within two bins (2 / window_s) of a harmonic
    # is not seen. 0.2 s: at 150 Hz and 1.25 of the LQGi's lobe the chatter grows at 123.5 Hz, 26 Hz
    # from the spin, while the engage still moves the synchronous deflection; 16 revolutions
    # (0.107 s) put the estimate on the removed band's edge, 131.2 Hz; 30 (0.2 s) found 125.9 Hz.
    window_s: float = records.number(0.02, 1.0, unit="s", default=0.2)
    min_spin_hz: float = records.number(1.0, 1000.0, unit="Hz", default=20.0)
    min_frequency_hz: float = records.number(0.0, 1000.0, unit="Hz", default=20.0)
    # A fault alarm raised while the tip already whirls this much off the spin's harmonics is put
    # down to chatter (``judge_now``): the forces of a growing chatter are more than the monitor's
    # model explains, so its residual can fire first (at 100 Hz and 1.25 of the lobe with the tip
    # at 7-8 um); a steady cut leaves under 1.5 um at 100 Hz.
    onset_m: float = records.number(1e-8, 1e-3, unit="m", default=3e-6)


@dataclass(frozen=True)
class ChatterReading:
    """One revolution's judgement: the non-synchronous RMS (m), whether it exceeds the threshold,
    and the dominant non-synchronous frequency (Hz, positive; ``whirl`` forward or backward)."""

    sample: int
    rms_m: float
    chatter: bool
    frequency_hz: float
    whirl: str
    spin_hz: float


class ChatterDetector:
    """Steps sample by sample; gives a ``ChatterReading`` once per revolution (module docstring)."""

    def __init__(self, settings: ChatterSettings, Ts: float) -> None:
        self.settings = settings
        self.Ts = Ts
        # the longest window: whole revolutions over window_s at the slowest spin judged
        self._n = int(math.ceil(self.revolutions(settings.min_spin_hz) / (settings.min_spin_hz * Ts))) + 1
        self._z = np.zeros(self._n, dtype=complex)
        self._count = 0        # samples stored since the last restart
        self._phase = 0.0      # revolutions since the last judgement
        self._idle = NEVER_CUT  # samples since the tool last cut
        self.last: ChatterReading | None = None

    def revolutions(self, spin_hz: float) -> int:
        """The whole revolutions of the window at ``spin_hz``: the fewest that span ``window_s``."""
        return max(1, math.ceil(self.settings.window_s * spin_hz - 1e-9))

    def _length(self, spin_hz: float) -> int:
        """The window's samples at ``spin_hz``: its whole revolutions."""
        return int(round(self.revolutions(spin_hz) / (spin_hz * self.Ts)))

    def restart(self) -> None:
        """Forget the history (after a gap in the samples, or out of the cut)."""
        self._count = 0
        self._phase = 0.0
        self._idle = NEVER_CUT

    def step(self, k: int, tip_m, spin_hz: float, cutting: bool = True) -> ChatterReading | None:
        """Take the tip displacement (V, W, m) of sample k at the spin, and whether the tool is in the
        cut (the load cell reads a force); a reading when a revolution has passed and the window is
        full, else None. The window takes the samples before the cut too (the tip at rest in it),
        so a chatter that grows from the first revolution is judged without waiting for a window's
        worth of cut; but out of the cut (``in_cut``) nothing is judged: what a fault or a
        retract leaves ringing is the fault monitor's residual's business."""
        self._z[self._count % self._n] = complex(float(tip_m[0]), float(tip_m[1]))
        self._count += 1
        self._idle = 0 if cutting else self._idle + 1
        s = self.settings
        if not spin_hz >= s.min_spin_hz or not self.in_cut(spin_hz):
            self._phase = 0.0
            return None
        self._phase += spin_hz * self.Ts
        if self._phase < 1.0:
            return None
        self._phase -= 1.0
        length = self._length(spin_hz)
        if self._count < length:
            return None
        self.last = self._judge(k, self._window(length), spin_hz)
        return self.last

    def in_cut(self, spin_hz: float) -> bool:
        """The tool cut within the last revolution (a chattering tool leaves the material for part
        of each wave)."""
        return spin_hz > 0.0 and self._idle * spin_hz * self.Ts <= 1.0

    def _window(self, length: int) -> np.ndarray:
        return self._z[np.arange(self._count - length, self._count) % self._n]

    def judge_now(self, k: int, spin_hz: float) -> ChatterReading | None:
        """The reading of the window that ends at the latest sample, between revolutions (the
        fault monitor asks when another check raised an alarm during a cut), judged against
        ``onset_m``; None when the window is not full, the spin too slow or the tool out of the cut
        for a revolution."""
        s = self.settings
        if not spin_hz >= s.min_spin_hz or not self.in_cut(spin_hz):
            return None
        length = self._length(spin_hz)
        if self._count < length:
            return None
        r = self._judge(k, self._window(length), spin_hz)
        return ChatterReading(r.sample, r.rms_m, r.rms_m > s.onset_m, r.frequency_hz, r.whirl, spin_hz)

    def _judge(self, k: int, z: np.ndarray, spin_hz: float) -> ChatterReading:
        s = self.settings
        n = z.size
        window = np.hanning(n)
        X = np.fft.fft((z - z.mean()) * window)
        freqs = np.fft.fftfreq(n, self.Ts)
        bins = np.fft.fftfreq(n, 1.0 / n)                  # signed bin numbers
        per_revolution = n * spin_hz * self.Ts              # bins between harmonics (~ revolutions)
        off = np.abs(bins / per_revolution - np.round(bins / per_revolution)) * per_revolution
        keep = (off > HARMONIC_BINS) & (np.abs(freqs) >= s.min_frequency_hz)
        # Parseval with the window's power: the RMS radius of the non-synchronous part
        rms = math.sqrt(float(np.sum(np.abs(X[keep]) ** 2)) / (n * float(np.sum(window ** 2))))
        if not keep.any():
            return ChatterReading(k, 0.0, False, math.nan, "", spin_hz)
        mag = np.where(keep, np.abs(X), 0.0)
        i = int(np.argmax(mag))
        a, b, c = (math.log(max(abs(X[(i + d) % n]), 1e-300)) for d in (-1, 0, 1))
        # A line is a local maximum. The largest remaining bin on a removed band's edge, with the
        # harmonic's skirt rising beyond it, is no line: the frequency is unresolved (NaN). That is
        # what a window holds while the engage still moves the synchronous deflection (at 150 Hz and
        # 1.25 of the LQGi's lobe, the first 85 ms of the cut; a fault check can fire in them).
        if not (a <= b >= c and (a - 2.0 * b + c) < 0.0):
            return ChatterReading(k, rms, rms > s.threshold_m, math.nan, "", spin_hz)
        f = (bins[i] + 0.5 * (a - c) / (a - 2.0 * b + c)) / (n * self.Ts)
        return ChatterReading(k, rms, rms > s.threshold_m, abs(f), "forward" if f > 0 else "backward", spin_hz)
