"""The configuration-record builder (amb_driver.framework.records): fields with ranges and choices in
their metadata, built from mappings and files with every error naming the field, the accepted range
and, from a file, the line; written back to an equal mapping. Exact comparisons throughout: the
builder only checks and converts, it computes nothing."""

from __future__ import annotations

import dataclasses
import math

import pytest

from amb_driver.framework import records
from amb_driver.framework.records import RecordError


class PartError(RecordError):
    """A package's own error type, as each package declares one."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Coil:
    name: str
    turns: int = records.number(1, 10_000)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Winding:
    record_error = PartError
    gap_m: float = records.number(0.0, 1e-3, lo_open=True, unit="m", default=5e-4)
    kind: str = records.choice("round", "flat", default="round")
    label: str = records.text(pattern=r"[a-z]+", describe="a lower-case word", default="w")
    band_hz: tuple[float, float] = records.numbers(0.0, 5000.0, unit="Hz", default=(10.0, 100.0))
    gains: tuple[float, ...] = records.numbers(0.0, 2.0, min_len=1, max_len=3, default=(1.0,))
    coils: tuple[Coil, ...] = records.keyed(default=())
    shielded: bool = False

    def __post_init__(self) -> None:
        records.check_fields(self)
        if self.band_hz[0] >= self.band_hz[1]:
            raise PartError("band_hz", f"low {self.band_hz[0]:g} Hz must be below high {self.band_hz[1]:g} Hz")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Machine:
    record_error = PartError
    winding: Winding = dataclasses.field(default_factory=Winding)
    speed_hz: float = records.number(0.0, 1000.0, unit="Hz")


def test_defaults_and_conversions():
    m = records.from_mapping(Machine, {"speed_hz": 50, "winding": {"band_hz": [1, 2], "coils": {"a": {"turns": 3}}}})
    assert m.speed_hz == 50.0 and isinstance(m.speed_hz, float)  # an int for a float field is that float
    assert m.winding.band_hz == (1.0, 2.0) and m.winding.coils == (Coil(name="a", turns=3),)
    assert m.winding.gap_m == 5e-4 and m.winding.kind == "round"


def test_round_trip():
    m = records.from_mapping(Machine, {"speed_hz": 12.5, "winding": {"coils": {"a": {"turns": 3}}, "gains": [0.5, 2]}})
    data = records.to_mapping(m)
    assert data["winding"]["coils"] == {"a": {"turns": 3}} and data["winding"]["band_hz"] == [10.0, 100.0]
    assert records.from_mapping(Machine, data) == m


@pytest.mark.parametrize("data, field, fragment", [
    ({"speed_hz": 2000}, "speed_hz", "2000 is outside the accepted range [0, 1000] Hz"),
    ({"speed_hz": "fast"}, "speed_hz", "expected a number in [0, 1000] Hz"),
    ({"speed_hz": math.inf}, "speed_hz", "must be finite"),
    ({"speed_hz": True}, "speed_hz", "expected a number"),
    ({"speed_hz": 1, "winding": {"gap_m": 0.0}}, "winding.gap_m", "(0, 0.001] m"),
    ({"speed_hz": 1, "winding": {"kind": "square"}}, "winding.kind", "'square' is not one of round, flat"),
    ({"speed_hz": 1, "winding": {"label": "W1"}}, "winding.label", "'W1' is not a lower-case word"),
    ({"speed_hz": 1, "winding": {"band_hz": [1.0]}}, "winding.band_hz", "exactly 2 numbers in [0, 5000] Hz"),
    ({"speed_hz": 1, "winding": {"gains": [1, 1, 1, 1]}}, "winding.gains", "1 to 3 numbers"),
    ({"speed_hz": 1, "winding": {"gains": [1, 3]}}, "winding.gains[1]", "3 is outside the accepted range [0, 2]"),
    ({"speed_hz": 1, "winding": {"coils": {"a": {"turns": 0.5}}}}, "winding.coils.a.turns", "expected an integer"),
    ({"speed_hz": 1, "winding": {"shielded": "yes"}}, "winding.shielded", "expected true or false"),
    ({"speed_hz": 1, "winding": {"band_hz": [5, 1]}}, "winding.band_hz", "must be below high"),  # cross-field
    ({"speed_hz": 1, "winding": {"gap": 1}}, "winding.gap", "unknown key; accepted keys here: band_hz, coils, gains"),
    ({}, "speed_hz", "missing required field"),
])
def test_errors_name_the_field_and_what_is_accepted(data, field, fragment):
    with pytest.raises(PartError) as err:
        records.from_mapping(Machine, data)
    assert err.value.field == field and fragment in err.value.reason and err.value.where == ""
    assert str(err.value) == f"{field}: {err.value.reason}"


def test_a_direct_construction_is_checked_too():
    with pytest.raises(PartError, match=r"gap_m: 0\.5 is outside the accepted range \(0, 0\.001\] m"):
        Winding(gap_m=0.5)
    assert Winding(gains=[1, 2]).gains == (1.0, 2.0)  # normalized in place: equal records compare equal


def test_replace_checked():
    w = Winding()
    assert records.replace_checked(w, "winding", gap_m=1e-4).gap_m == 1e-4
    with pytest.raises(PartError, match=r"^winding\.gap_m: 1 is outside"):
        records.replace_checked(w, "winding", gap_m=1)
    with pytest.raises(PartError, match=r"^winding\.gp: unknown field; accepted fields: gap_m, kind"):
        records.replace_checked(w, "winding", gp=1)


def test_errors_from_a_file_carry_its_line(tmp_path):
    path = tmp_path / "machine.yaml"
    path.write_text("machine:\n  speed_hz: 10\n  winding:\n    gap_m: 1.0e-4\n    band_hz: [50, 20]\n"
                    "    gains: [1, 7]\n")
    with pytest.raises(PartError) as err:
        records.load_record(Machine, path, section="machine")
    # the cross-field check of band_hz runs after the fields: gains[1] (line 6) is refused first
    assert err.value.where == f"{path}:6" and err.value.field == "winding.gains[1]"
    assert str(err.value).startswith(f"{path}:6: winding.gains[1]: 7 is outside")
    path.write_text("speed_hz: 10\nwinding:\n  band_hz: [50, 20]\n")
    with pytest.raises(PartError, match=rf"^{path}:3: winding\.band_hz: low 50 Hz must be below"):
        records.load_record(Machine, path, section="machine")
    path.write_text("speed_hz: 10\nwinding: {kind: round}\nspeed: 1\n")
    with pytest.raises(PartError, match=rf"^{path}:3: speed: unknown key"):
        records.load_record(Machine, path)
    assert records.load_record(Machine, _write(tmp_path, "speed_hz: 3\n")).speed_hz == 3.0


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(PartError, match=r"^<file>: cannot read"):
        records.load_record(Machine, tmp_path / "missing.yaml")
    with pytest.raises(PartError, match=r"^<file>: .* is not valid YAML"):
        records.load_record(Machine, _write(tmp_path, "speed_hz: [1\n"))
    with pytest.raises(PartError, match=r":1: <document>: expected a mapping of fields, got list"):
        records.load_record(Machine, _write(tmp_path, "- 1\n- 2\n"))


def _write(tmp_path, text: str):
    path = tmp_path / "m.yaml"
    path.write_text(text)
    return path


@dataclasses.dataclass(frozen=True, kw_only=True)
class Calibration:
    record_error = PartError
    margin: float | None = records.number(1.0, 10.0, lo_open=True, default=None)
    peaks_m: dict[str, float] = dataclasses.field(default_factory=dict, metadata={"lo": 0.0, "hi": 1.0, "unit": "m"})


def test_optional_and_named_value_fields():
    c = records.from_mapping(Calibration, {"margin": 2, "peaks_m": {"spin": 1e-6, "rest": 0}})
    assert c == Calibration(margin=2.0, peaks_m={"spin": 1e-6, "rest": 0.0})
    assert isinstance(c.margin, float) and isinstance(c.peaks_m["rest"], float)
    assert records.from_mapping(Calibration, {"margin": None}).margin is None
    assert records.from_mapping(Calibration, records.to_mapping(c)) == c
    for data, message in (({"margin": 1.0}, r"^margin: 1.0 is outside the accepted range \(1, 10\]$"),
                          ({"peaks_m": {"spin": -1.0}}, r"^peaks_m.spin: -1.0 is outside the accepted range \[0, 1\] m$"),
                          ({"peaks_m": [1.0]}, r"^peaks_m: expected a mapping of names to values, got \[1.0\]$")):
        with pytest.raises(PartError, match=message):
            records.from_mapping(Calibration, data)
