"""The tuning of the identification pipeline (``pipeline.identify``) as one configuration record,
every field with its accepted range (``amb_driver.framework.records``)."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

from amb_driver.framework import records
from amb_ident.errors import IdentificationFieldError


#: Reduced order that met the multiplicative-error target (<= 0.2 from 10 Hz to 1 kHz) with margin
#: on the default plan; docs/architecture.md ("Identification: what the recipe needed") has the figures.
DEFAULT_REDUCED_ORDER = 32

_BANDS = ("frequency_band_hz", "error_band_hz", "tip_band_hz", "weight_rise_hz")


@dataclass(frozen=True)
class IdentificationSettings:
    """Tuning of ``identify`` (defaults: the values the identification targets were met with).

    Attributes:
        hoarx_order: lags N of the high-order ARX of eq. 2.7 (sec. 2.3.3: 120).
        reduced_order: states of the reduced model (unstable ones included); 32, not the
            dissertation's 20 (20 states err by ~1 near 1 kHz, even from the true model;
            docs/architecture.md).
        input_delay: impose ``B_0 = 0`` (the rig's one-sample computation delay; keeps the
            closed-loop estimate consistent [LM96]).
        prefilter: use the slow-mode prefilter (``amb_ident.prefilter``).
        prefilter_decimation, prefilter_order, prefilter_reduced_order: the decimated ARX that
            finds the slow modes: decimation factor, its lags, and its balanced truncation.
        prefilter_decay_factor: a stable mode is slow when its decay time exceeds this many times
            the ARX memory ``hoarx_order Ts``.
        prefilter_max_hz: only modes below this frequency are looked for.
        prefilter_fast_samples: decay time (samples) of the prefilter's fast numerator pole.
        reduction: ``weighted`` (frequency-weighted balanced truncation) or ``plain``
            (``amb_ident.reduction.balanced_truncation``).
        weight_lowpass_hz, weight_lowpass_order: the weight's Butterworth low-pass.
        weight_rise_hz: [zero, pole] of the weight's first-order rise (the relative accuracy the
            multiplicative error asks for where the plant rolls off).
        unstable_limit_hz, unstable_min_rate: an unstable pole of the high-order model faster than
            this natural frequency, or growing slower than this rate (1/s), is an artefact and is
            reflected into the unit circle (``reflect_spurious_unstable``).
        frequency_band_hz: the band of the frequency response, the error and W_r (10 Hz-2.5 kHz).
        error_band_hz: the band of the reported largest error (10 Hz-1 kHz).
        wr_n_real, wr_n_resonant, wr_underbound_penalty: the W_r fit (``fit_error_bound``).
        tip_band_hz: frequencies of the hammer response used for B_w, C_w (50 Hz-2.2 kHz, the
            usable tip sensor band of sec. 2.4.3.1).
    """

    record_error = IdentificationFieldError

    hoarx_order: int = records.number(1, 1000, default=120)
    reduced_order: int = records.number(1, 1000, default=DEFAULT_REDUCED_ORDER)
    input_delay: bool = True
    prefilter: bool = True
    prefilter_decimation: int = records.number(2, 100, default=10)
    prefilter_order: int = records.number(1, 1000, default=120)
    prefilter_reduced_order: int = records.number(1, 400, default=16)
    prefilter_decay_factor: float = records.number(0.0, 1000.0, lo_open=True, default=3.0)
    prefilter_max_hz: float = records.number(0.0, 1e6, lo_open=True, unit="Hz", default=200.0)
    prefilter_fast_samples: float = records.number(0.0, 1e4, lo_open=True, unit="samples", default=48.0)
    reduction: str = records.choice("weighted", "plain", default="weighted")
    weight_lowpass_hz: float = records.number(0.0, None, lo_open=True, unit="Hz", default=3000.0)
    weight_lowpass_order: int = records.number(1, 12, default=4)
    weight_rise_hz: tuple[float, float] = records.numbers(0.0, None, lo_open=True, unit="Hz", default=(100.0, 1500.0))
    unstable_limit_hz: float = records.number(0.0, 1e6, lo_open=True, unit="Hz", default=500.0)
    unstable_min_rate: float = records.number(0.0, 1e6, lo_open=True, unit="1/s", default=5.0)
    frequency_band_hz: tuple[float, float] = records.numbers(0.0, None, lo_open=True, unit="Hz",
                                                             default=(10.0, 2500.0))
    error_band_hz: tuple[float, float] = records.numbers(0.0, None, lo_open=True, unit="Hz", default=(10.0, 1000.0))
    wr_n_real: int = records.number(0, 10, default=3)
    wr_n_resonant: int = records.number(0, 10, default=4)
    wr_underbound_penalty: float = records.number(0.0, 1e6, lo_open=True, default=30.0)
    tip_band_hz: tuple[float, float] = records.numbers(0.0, None, lo_open=True, unit="Hz", default=(50.0, 2200.0))

    def validate(self, Ts: float | None = None) -> None:
        """Raise ``IdentificationFieldError`` naming the first field outside its accepted range.

        Frequencies must lie below the Nyquist frequency ``0.5 / Ts`` when ``Ts`` is given.
        """
        records.check_fields(self, normalize=False)
        nyq = 0.5 / Ts if Ts is not None else math.inf
        err = IdentificationFieldError
        for name in _BANDS:
            lo, hi = getattr(self, name)
            if not lo < hi < nyq:
                raise err(name, f"{[lo, hi]} Hz: must satisfy 0 < low < high < {nyq:g} Hz (Nyquist)")
        if self.weight_lowpass_hz >= nyq:
            raise err("weight_lowpass_hz", f"{self.weight_lowpass_hz:g} Hz must be below the Nyquist frequency "
                                           f"{nyq:g} Hz")
        if self.wr_n_real + self.wr_n_resonant == 0:
            raise err("wr_n_real + wr_n_resonant", "W_r needs at least one section")
        lo, hi = self.frequency_band_hz
        if not (lo <= self.error_band_hz[0] and self.error_band_hz[1] <= hi):
            raise err("error_band_hz", f"{list(self.error_band_hz)} must lie within frequency_band_hz = "
                                       f"{list(self.frequency_band_hz)}")

    @classmethod
    def from_mapping(cls, data: dict | None) -> "IdentificationSettings":
        """Build from a mapping (e.g. parsed YAML; ``records.from_mapping``) and validate; missing keys
        take the defaults."""
        settings = records.from_mapping(cls, data)
        settings.validate()
        return settings

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> "IdentificationSettings":
        """Load from a YAML file (a mapping of the fields above; ``identification:`` may wrap it);
        errors name ``file:line``."""
        return records.load_record(cls, path, section="identification", build=lambda data, **_: cls.from_mapping(data))

    def to_mapping(self) -> dict[str, Any]:
        return records.to_mapping(self)
