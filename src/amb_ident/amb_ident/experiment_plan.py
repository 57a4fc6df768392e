"""The identification run as data: ``ExperimentSpec`` describes one experiment (signal, amplitude,
band, shape, channels together or one at a time, duration or periods, hammer pulse),
``ExperimentPlan`` a whole run, both configuration records (``amb_driver.framework.records``).
``ExperimentPlan.expanded()`` gives the records to take in order, each with its
``ExcitationSettings`` (the recorder node's parameters) or its ``HammerImpulses`` (the tip-force
pulses the driver's impulse disturbance produces); ``offline_experiments`` follows a plan offline,
the identification graph on the bench or in simulation. ``default_plan()`` is the plan the
identification targets were met with."""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from amb_driver.framework import records
from amb_ident.errors import ExcitationFieldError
from amb_ident.excitation import (ARX_SIGNALS, AXES, N_CHANNELS, SHAPED_AMPLITUDE_MAX_M, SIGNALS, TIP_AXES,
                                  ExcitationSettings, excitation_signal)
from amb_ident.hammer import HammerImpulses

_SEED = {"lo": 0, "hi": 2**31 - 1}


@dataclass(frozen=True)
class ExperimentSpec:
    """One identification experiment (one record, or one per channel with ``one_at_a_time``).

    Attributes:
        name: label of the record(s); per-channel records get ``_V13`` ... or ``_V``/``_W``.
        signal: ``prbs`` or ``noise`` (broadband data for the high-order ARX, eq. 2.7),
            ``multisine`` (frequency-response data, eq. 2.9-2.12) or ``hammer`` (tip impulses,
            sec. 2.4.3).
        amplitude_m: reference excitation: PRBS level (+-), noise and multisine RMS per channel, m.
        band_hz, shape, lines, seed: as in ``ExcitationSettings``.
        channels: reference channels 0-3 (V13, W13, V24, W24); for ``hammer`` the tip axes 0-1
            (V, W). Together a record excites all four reference channels.
        one_at_a_time: one record per listed channel (eq. 2.10-2.11 take one multisine experiment
            per reference channel; one hammer record per tip axis); otherwise one record with all
            four channels together (prbs, noise).
        duration_s: prbs and noise: the record's length, s.
        period_s: multisine: the period of eq. 2.9 (its frequency grid is 1 / period_s); hammer:
            the time between hits. Rounded to whole samples.
        periods: multisine and hammer: whole periods used after the discarded ones.
        discard_periods: multisine and hammer: leading periods dropped (the loop's transient).
        hammer_peak_force_n, hammer_duration_s: the half-sine hit (the driver's impulse disturbance).
        ramp_s: prbs, noise and multisine: fade-in and fade-out of the excitation
            (``ExcitationSettings.ramp_s``). A multisine record is ``ramp_s`` longer than its
            whole periods: the fade-in falls in the discarded periods, the fade-out after the
            last whole period.
    """

    record_error = ExcitationFieldError

    name: str = records.text(pattern=r"\w+", describe="a word of letters, digits and underscores")
    signal: str = records.choice(*SIGNALS)
    amplitude_m: float = records.number(0.0, SHAPED_AMPLITUDE_MAX_M, lo_open=True, unit="m", default=2e-6)
    band_hz: tuple[float, float] = records.numbers(0.0, None, lo_open=True, unit="Hz", default=(10.0, 2500.0))
    shape: tuple[tuple[float, float], ...] = ()
    channels: tuple[int, ...] = records.numbers(0, N_CHANNELS - 1, min_len=1, default=(0, 1, 2, 3))
    one_at_a_time: bool = False
    duration_s: float = records.number(0.0, 3600.0, lo_open=True, unit="s", default=1.0)
    lines: int = records.number(1, 1_000_000, default=60)
    period_s: float = records.number(0.0, 600.0, lo_open=True, unit="s", default=1.0)
    periods: int = records.number(1, 100_000, default=3)
    discard_periods: int = records.number(0, 100_000, default=1)
    hammer_peak_force_n: float = records.number(0.0, 5000.0, lo_open=True, unit="N", default=200.0)
    hammer_duration_s: float = records.number(0.0, 0.1, lo_open=True, unit="s", default=3e-4)
    ramp_s: float = records.number(0.0, 3600.0, unit="s", default=0.0)
    avoid_hz: tuple[float, ...] = records.numbers(0.0, None, lo_open=True, unit="Hz", default=())
    seed: int = records.number(0, 2**31 - 1, default=0)

    def period_samples(self, Ts: float) -> int:
        return int(round(self.period_s / Ts))

    def n_samples(self, Ts: float) -> int:
        """Samples in one record of this experiment."""
        if self.signal in ARX_SIGNALS:
            return max(1, int(round(self.duration_s / Ts)))
        tail = int(round(self.ramp_s / Ts)) if self.signal == "multisine" else 0
        return self.period_samples(Ts) * (self.periods + self.discard_periods) + tail

    def n_records(self) -> int:
        return len(self.channels) if self.one_at_a_time else 1

    def validate(self, Ts: float) -> None:
        """Raise ``ExcitationFieldError`` naming the field and its accepted range: the fields' own
        ranges (``records.check_fields``), then what depends on the signal and the sample time."""
        records.check_fields(self, normalize=False)
        n_axes = len(TIP_AXES) if self.signal == "hammer" else N_CHANNELS
        chans = tuple(self.channels)
        if len(set(chans)) != len(chans) or any(not 0 <= c < n_axes for c in chans):
            raise ExcitationFieldError("channels", f"{self.channels!r}; accepted distinct integers in "
                                       f"[0, {n_axes - 1}]")
        if not self.one_at_a_time and self.signal in ("multisine", "hammer"):
            raise ExcitationFieldError("one_at_a_time", f"a {self.signal} record excites one channel; set it true")
        if not self.one_at_a_time and sorted(chans) != list(range(N_CHANNELS)):
            raise ExcitationFieldError("channels", f"{self.channels!r}; together means all four reference "
                                  "channels (use one_at_a_time for a subset)")
        if self.signal == "multisine" and self.ramp_s > 0 and (
                self.discard_periods < 1 or self.ramp_s > self.period_s * self.discard_periods):
            raise ExcitationFieldError("ramp_s", f"{self.ramp_s!r} s; a multisine's fade-in must fit in its "
                                  f"discarded periods ({self.discard_periods} x {self.period_s:g} s)")
        if self.signal == "hammer":
            HammerImpulses(self.hammer_peak_force_n, self.hammer_duration_s, 0,
                           max(self.period_samples(Ts), 1), Ts)
        else:
            self.settings_for(chans[0] if self.one_at_a_time else -1, Ts)  # its own checks

    def settings_for(self, channel: int, Ts: float, seed: int | None = None):
        """The ``ExcitationSettings`` of this experiment's record on ``channel`` (-1 all), in a list
        (empty for a hammer record, which has no reference excitation)."""
        if self.signal == "hammer":
            return []
        return [ExcitationSettings(
            signal=self.signal, amplitude_m=self.amplitude_m, band_hz=tuple(self.band_hz),
            channel=channel, duration_s=self.n_samples(Ts) * Ts, seed=self.seed if seed is None else seed,
            lines=self.lines, period_samples=self.period_samples(Ts) if self.signal == "multisine" else 10_000,
            Ts=Ts, shape=tuple(tuple(p) for p in self.shape), ramp_s=self.ramp_s,
            avoid_hz=tuple(self.avoid_hz) if self.signal == "multisine" else ())]

    def to_mapping(self) -> dict[str, Any]:
        return records.to_mapping(self)

    @classmethod
    def from_mapping(cls, data: Any) -> "ExperimentSpec":
        """Build from a mapping (``records.from_mapping``): ``name`` and ``signal`` required, unknown
        keys and values outside their ranges refused naming the field."""
        return records.from_mapping(cls, data)


@dataclass(frozen=True)
class PlannedExperiment:
    """One record to take: its name, signal, channel(s), length and generators."""

    name: str
    signal: str
    channels: tuple[int, ...]        # reference channels; the tip axis for a hammer record
    n_samples: int
    period: int | None               # samples per period (multisine, hammer)
    discard_periods: int
    settings: ExcitationSettings | None  # the reference excitation (None for hammer)
    spec: ExperimentSpec
    Ts: float

    def excitation(self):
        """The runtime reference excitation (``value(j)``), or None for a hammer record."""
        return None if self.settings is None else excitation_signal(self.settings)

    def hammer(self) -> HammerImpulses | None:
        """The tip-force hits of a hammer record (None for the others)."""
        if self.signal != "hammer":
            return None
        s = self.spec
        return HammerImpulses(s.hammer_peak_force_n, s.hammer_duration_s, self.channels[0], self.period,
                              self.Ts, hits=s.periods + s.discard_periods)

    @property
    def frequencies_hz(self) -> np.ndarray | None:
        """The excited frequencies of a multisine record (on its period's grid), else None."""
        if self.signal != "multisine":
            return None
        return self.excitation().design.freqs_hz.copy()


def _default_experiments() -> tuple[ExperimentSpec, ...]:
    return DEFAULT_EXPERIMENTS


@dataclass(frozen=True)
class ExperimentPlan:
    """The experiments of one identification run, in order, as data.

    Attributes:
        experiments: the experiment specifications.
        settle_s: levitation time before the first record (the loop settles after lift-off).
        gap_s: unexcited time between records.
        Ts: the sample time the plan is for, s.
    """

    record_error = ExcitationFieldError

    experiments: tuple[ExperimentSpec, ...] = field(default_factory=_default_experiments)
    settle_s: float = records.number(0.0, 3600.0, unit="s", default=0.2)
    gap_s: float = records.number(0.0, 3600.0, unit="s", default=0.05)
    Ts: float = records.number(0.0, 1.0, lo_open=True, unit="s", default=1e-4)

    def validate(self) -> None:
        """Raise ``ExcitationFieldError`` naming the first field outside its accepted range; an
        experiment's fields as ``experiments[i].<field>``, with the experiment's name."""
        records.check_fields(self, normalize=False)
        if not self.experiments:
            raise ExcitationFieldError("experiments", "the plan needs at least one experiment")
        names: set[str] = set()
        for i, spec in enumerate(self.experiments):
            try:
                spec.validate(self.Ts)
            except ExcitationFieldError as exc:
                raise ExcitationFieldError(f"experiments[{i}].{exc.field}",
                                           f"{exc.reason} (experiment {spec.name!r})") from None
            if spec.name in names:
                raise ExcitationFieldError(f"experiments[{i}].name", f"the name {spec.name!r} is used twice")
            names.add(spec.name)

    def expanded(self, seed: int = 0) -> list[PlannedExperiment]:
        """The records to take in order (per-channel experiments expanded), validated.

        Record seeds are derived from ``seed`` and each experiment's own ``seed``, so one run seed
        fixes every excitation of the run.
        """
        self.validate()
        seed = records.check_number(seed, "seed", _SEED, integer=True, error=ExcitationFieldError)
        out: list[PlannedExperiment] = []
        for spec in self.experiments:
            labels = TIP_AXES if spec.signal == "hammer" else AXES
            groups = [(c,) for c in spec.channels] if spec.one_at_a_time else [tuple(range(N_CHANNELS))]
            for i, chans in enumerate(groups):
                rec_seed = (seed * 7919 + spec.seed * 101 + i) % (2**31 - 1)
                channel = chans[0] if spec.one_at_a_time else -1
                settings = spec.settings_for(channel, self.Ts, rec_seed)
                periodic = spec.signal in ("multisine", "hammer")
                out.append(PlannedExperiment(
                    name=spec.name + (f"_{labels[chans[0]]}" if spec.one_at_a_time else ""),
                    signal=spec.signal, channels=chans, n_samples=spec.n_samples(self.Ts),
                    period=spec.period_samples(self.Ts) if periodic else None,
                    discard_periods=spec.discard_periods if periodic else 0,
                    settings=settings[0] if settings else None, spec=spec, Ts=self.Ts))
        return out

    def total_samples(self) -> int:
        """Samples of the whole run, settling and gaps included."""
        recs = self.expanded()
        gap = int(round(self.gap_s / self.Ts))
        return int(round(self.settle_s / self.Ts)) + sum(r.n_samples for r in recs) + gap * (len(recs) - 1)

    def total_duration_s(self) -> float:
        return self.total_samples() * self.Ts

    def with_durations(self, factor: float) -> "ExperimentPlan":
        """This plan with every broadband record's duration scaled by ``factor`` (studies)."""
        f = records.check_number(factor, "factor", {"lo": 0.0, "hi": 1000.0, "lo_open": True},
                                 error=ExcitationFieldError)
        return replace(self, experiments=tuple(
            replace(e, duration_s=e.duration_s * f) if e.signal in ARX_SIGNALS else e
            for e in self.experiments))

    def to_mapping(self) -> dict[str, Any]:
        return records.to_mapping(self)

    @classmethod
    def from_mapping(cls, data: Any) -> "ExperimentPlan":
        """Build and validate from a mapping (parsed YAML); missing keys take the defaults."""
        plan = records.from_mapping(cls, data)
        plan.validate()
        return plan

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> "ExperimentPlan":
        """Load from a YAML file holding ``to_mapping``'s layout (``plan:`` may wrap it); errors name
        ``file:line``."""
        return records.load_record(cls, path, section="plan", build=lambda data, **_: cls.from_mapping(data))


# The default plan (docs/architecture.md, "Identification: the default plan", has what it gave):
# noise, all four channels together, the high-order ARX's data. Its amplitude density is flat from
#   5 to 60 Hz (the unstable poles and the housing mode; the loop passes the reference to the rotor
#   there, so this band sets the position), rises as f^2 to 2.5 kHz (the integrating stabilizer
#   passes about 1/f^2 of it to the currents, so they are about white up to the bending modes) and
#   is flat again to 4.8 kHz (without it the ARX polynomial is undetermined there and grows
#   spurious unstable roots).
# multisine, one reference channel each (eq. 2.10-2.11): log-spaced lines from 10 Hz to 2.5 kHz off
#   the mains harmonics, the same f^2 rise; one period discarded (the fade-in falls in it), three
#   averaged.
# hammer, one tip axis each: half-sine hits every 0.2083 s (an odd number of half cycles of 60 Hz
#   per period, so the hum's odd harmonics cancel over an even number of periods), one period
#   discarded, six averaged.
DEFAULT_EXPERIMENTS: tuple[ExperimentSpec, ...] = (
    ExperimentSpec(name="noise", signal="noise", amplitude_m=0.0474, band_hz=(5.0, 4800.0),
                   shape=((5.0, 1.0), (60.0, 1.0), (60.5, 0.0777), (2500.0, 132.6), (4800.0, 132.6)),
                   duration_s=4.0, ramp_s=0.05, seed=1),
    ExperimentSpec(name="multisine", signal="multisine", amplitude_m=0.04, one_at_a_time=True,
                   band_hz=(10.0, 2500.0), shape=((10.0, 1.0), (60.0, 1.0), (2500.0, 1736.0)),
                   lines=200, period_s=0.5, periods=3, discard_periods=1, ramp_s=0.05,
                   avoid_hz=tuple(60.0 * k for k in range(1, 11)), seed=2),
    ExperimentSpec(name="hammer", signal="hammer", channels=(0, 1), one_at_a_time=True,
                   period_s=0.2083, periods=6, discard_periods=1, hammer_peak_force_n=600.0,
                   hammer_duration_s=3e-4, seed=3),
)


def default_plan() -> ExperimentPlan:
    """The identification run the pipeline's accuracy targets were met with."""
    return ExperimentPlan()
