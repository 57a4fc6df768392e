"""Configuration records: frozen dataclasses whose fields carry their accepted range or choices in
the field metadata, and the one builder that makes them from mappings (parsed YAML) and back.

A field is declared with :func:`number`, :func:`numbers`, :func:`text`, :func:`choice` or
:func:`keyed` (or plainly, for a bool or a nested record); its type hint says what it holds. A hint
``X | None`` also takes None (a value not given); ``dict[str, X]`` is a mapping from names to
values each checked as X with the field's range (``number``'s metadata).
:func:`from_mapping` refuses unknown keys naming the known ones, a missing required field, a value of
the wrong type and a number outside its range, each time naming the field by its path
(``bearings.front.bias_current_a``) and saying what is accepted; when the mapping came from a file
(:func:`load_record`) the message starts with ``file:line``. :func:`check_fields` makes the same
checks on a record built directly (a ``__post_init__`` calls it), :func:`to_mapping` writes a record
back as plain YAML-ready data, and :func:`replace_checked` changes fields with the loader's checks.

Each package raises its own error type, a :class:`RecordError` subclass: the builder takes it as
``error`` or from the record class's ``record_error`` attribute.
"""

from __future__ import annotations

import dataclasses
import math
import numbers as _abc
import os
import re
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")

_MISSING: Any = dataclasses.MISSING


class RecordError(ValueError):
    """A configuration field is malformed: ``field`` is its path, ``reason`` what is accepted, and
    ``where`` the ``file:line`` it came from ("" when it came from no file)."""

    def __init__(self, field: str, reason: str, where: str = "") -> None:
        self.field = field
        self.reason = reason
        self.where = where
        super().__init__(f"{where}: {field}: {reason}" if where else f"{field}: {reason}")

    def located(self, where: str) -> RecordError:
        """The same error (same type) placed at ``where``."""
        located = type(self).__new__(type(self))
        RecordError.__init__(located, self.field, self.reason, where)
        return located


# ---------------------------------------------------------------------------------------------
# Field declarations


def _field(meta: dict[str, Any], default: Any, default_factory: Any) -> Any:
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False,
           unit: str = "", default: Any = _MISSING) -> Any:
    """A number (``float`` or ``int`` by the type hint) in the range from ``lo`` to ``hi``."""
    return _field({"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "unit": unit}, default, _MISSING)


def numbers(lo: float | None = None, hi: float | None = None, *, length: int | None = None, min_len: int = 0,
            max_len: int | None = None, lo_open: bool = False, hi_open: bool = False, unit: str = "",
            default: Any = _MISSING) -> Any:
    """A tuple of numbers, each in the range; ``length`` entries exactly, or ``min_len`` to ``max_len``."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "unit": unit,
            "length": length, "min_len": min_len, "max_len": max_len}
    return _field(meta, default, _MISSING)


def text(*, choices: tuple[str, ...] = (), pattern: str | None = None, describe: str = "",
         default: Any = _MISSING) -> Any:
    """A string: one of ``choices``, or matching ``pattern`` (``describe`` says what it means)."""
    return _field({"choices": tuple(choices), "pattern": pattern, "describe": describe}, default, _MISSING)


def choice(*choices: str, default: Any = _MISSING) -> Any:
    """A string that is one of ``choices``."""
    return text(choices=choices, default=default)


def keyed(default: Any = _MISSING) -> Any:
    """A tuple of named records, written as a mapping from name to record (its ``name`` field)."""
    return _field({"keyed": True}, default, _MISSING)


# ---------------------------------------------------------------------------------------------
# Values


def range_text(meta: Mapping[str, Any]) -> str:
    """The accepted range of a field as an interval, e.g. ``(0, 1] H``."""
    lo, hi = meta.get("lo"), meta.get("hi")
    left = "(" if meta.get("lo_open") or lo is None else "["
    right = ")" if meta.get("hi_open") or hi is None else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    unit = meta.get("unit") or ""
    return f"{left}{lo_s}, {hi_s}{right}" + (f" {unit}" if unit else "")


def check_number(value: Any, path: str, meta: Mapping[str, Any], integer: bool = False,
                 error: type[Exception] = RecordError) -> float | int:
    """``value`` as float (or int) if it is a finite number inside the field's range, else
    ``error(path, reason)``."""
    rng = range_text(meta)
    if isinstance(value, bool) or not isinstance(value, _abc.Real):
        kind = "an integer" if integer else "a number"
        raise error(path, f"expected {kind} in {rng}, got {value!r}")
    if integer and not float(value).is_integer():
        raise error(path, f"expected an integer in {rng}, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise error(path, f"must be finite, in {rng}; got {value!r}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (v < lo or (meta.get("lo_open") and v == lo)):
        raise error(path, f"{value!r} is outside the accepted range {rng}")
    if hi is not None and (v > hi or (meta.get("hi_open") and v == hi)):
        raise error(path, f"{value!r} is outside the accepted range {rng}")
    return int(v) if integer else v


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _sequence_length(meta: Mapping[str, Any], fixed: int | None) -> tuple[int, int | None]:
    length = meta.get("length") if meta.get("length") is not None else fixed
    if length is not None:
        return length, length
    return meta.get("min_len") or 0, meta.get("max_len")


def _value(hint: Any, meta: Mapping[str, Any], value: Any, path: str, error: type[RecordError],
           has_default: bool = True) -> Any:
    """``value`` checked and normalized for a field of type ``hint`` (ints of a float field become
    floats, lists of a tuple field tuples), else ``error``."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) != 1 or len(typing.get_args(hint)) != 2:
            raise TypeError(f"{path}: unsupported field type {hint!r}")  # only X | None
        return None if value is None else _value(args[0], meta, value, path, error, has_default)
    if origin is dict:
        key, item = typing.get_args(hint)
        if key is not str:
            raise TypeError(f"{path}: unsupported field type {hint!r}")  # names are strings
        if not isinstance(value, Mapping):
            raise error(path, f"expected a mapping of names to values, got {value!r}")
        return {str(k): _value(item, meta, v, _join(path, str(k)), error) for k, v in value.items()}
    if hint is bool:
        if not isinstance(value, bool):
            raise error(path, f"expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise error(path, f"expected a string, got {value!r}")
        choices, pattern = meta.get("choices"), meta.get("pattern")
        if choices and value not in choices:
            raise error(path, f"{value!r} is not one of {', '.join(choices)}")
        if pattern and not re.fullmatch(pattern, value):
            raise error(path, f"{value!r} is not {meta.get('describe') or 'of the form ' + pattern}")
        return value
    if hint is float:
        return check_number(value, path, meta, error=error)
    if hint is int:
        return check_number(value, path, meta, integer=True, error=error)
    if dataclasses.is_dataclass(hint):
        return value if isinstance(value, hint) else from_mapping(hint, value, path, error=error)
    if origin is tuple:
        args = typing.get_args(hint)
        variadic = len(args) == 2 and args[1] is Ellipsis
        if meta.get("keyed"):
            return _keyed_records(args[0], value, path, error)
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
            raise error(path, f"expected a list, got {value!r}")
        lo_n, hi_n = _sequence_length(meta, None if variadic else len(args))
        if len(value) < lo_n or (hi_n is not None and len(value) > hi_n):
            what = "numbers" if (args[0] in (float, int)) else "entries"
            count = f"exactly {lo_n}" if lo_n == hi_n else (f"{lo_n} to {hi_n}" if hi_n is not None
                                                             else f"at least {lo_n}")
            rng = f" in {range_text(meta)}" if "lo" in meta else ""
            raise error(path, f"expected a list of {count} {what}{rng}, got {len(value)}")
        if variadic and not value and not has_default and dataclasses.is_dataclass(args[0]):
            raise error(path, "expected at least one entry")
        items = [args[0] if variadic else args[i] for i in range(len(value))]
        return tuple(_value(item, meta if item in (float, int) else {}, v, f"{path}[{i}]", error)
                     for i, (item, v) in enumerate(zip(items, value)))
    raise TypeError(f"{path}: unsupported field type {hint!r}")  # a programming error, not a user's


def _keyed_records(item: type, value: Any, path: str, error: type[RecordError]) -> tuple:
    if isinstance(value, (tuple, list)) and all(isinstance(v, item) for v in value):
        return tuple(value)  # records already built (a direct construction)
    if not isinstance(value, Mapping):
        raise error(path, f"expected a mapping from name to {item.__name__}, got {value!r}")
    out = []
    for name, sub in value.items():
        if not isinstance(name, str) or not name:
            raise error(path, f"names must be non-empty strings, got {name!r}")
        if not isinstance(sub, Mapping):
            raise error(_join(path, name), f"expected a mapping, got {sub!r}")
        out.append(from_mapping(item, {"name": name, **sub}, _join(path, name), error=error, injected=("name",)))
    return tuple(out)


def _error_of(cls: type, error: type[RecordError] | None) -> type[RecordError]:
    return error or getattr(cls, "record_error", RecordError)


def _fields(cls: type) -> list[dataclasses.Field]:
    """The fields a mapping holds: the init fields not marked ``{"internal": True}``."""
    return [f for f in dataclasses.fields(cls) if f.init and not f.metadata.get("internal")]


# ---------------------------------------------------------------------------------------------
# Building and writing


def from_mapping(cls: type[T], data: Any, path: str = "", *, error: type[RecordError] | None = None,
                 injected: tuple[str, ...] = (), lines: Mapping[str, int] | None = None,
                 source: str = "", extra: Mapping[str, Any] | None = None) -> T:
    """The record ``cls`` from the mapping ``data`` (None: every field's default).

    Unknown keys, missing required fields, wrong types and numbers outside their range raise
    ``error`` (default: ``cls.record_error``, else RecordError) naming the field by its path below
    ``path``; ``lines`` (a field path's line in ``source``, from :func:`load_yaml`) put ``file:line``
    in front, also for the errors the record's own ``__post_init__`` raises. ``extra`` are
    constructor arguments that are no fields of the mapping (e.g. the file a record came from).
    """
    err = _error_of(cls, error)
    try:
        return _build(cls, data, path, err, injected, extra)
    except RecordError as exc:
        if lines is None or exc.where:
            raise
        raise exc.located(where_in(source, lines, exc.field)) from None


def _build(cls: type[T], data: Any, path: str, error: type[RecordError], injected: tuple[str, ...],
           extra: Mapping[str, Any] | None) -> T:
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise error(path or "<document>", f"expected a mapping of fields, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = _fields(cls)
    names = {f.name for f in fields}
    unknown = [k for k in data if k not in names]
    if unknown:
        accepted = ", ".join(sorted(n for n in names if n not in injected))
        raise error(_join(path, str(unknown[0])), f"unknown key; accepted keys here: {accepted}")
    kwargs: dict[str, Any] = dict(extra or {})
    for f in fields:
        sub = _join(path, f.name)
        has_default = f.default is not _MISSING or f.default_factory is not _MISSING
        if f.name not in data:
            if has_default:
                continue
            raise error(sub, "missing required field")
        kwargs[f.name] = _value(hints[f.name], f.metadata, data[f.name], sub, error, has_default)
    try:
        return cls(**kwargs)
    except RecordError as exc:  # a cross-field check of the record, named from the top
        if path and not exc.field.startswith(path + ".") and not exc.where:
            raise type(exc)(_join(path, exc.field), exc.reason) from None
        raise


def check_fields(record: Any, prefix: str = "", error: type[RecordError] | None = None, *,
                 normalize: bool = True) -> None:
    """Check every field of a record built directly, as :func:`from_mapping` would (a frozen record
    calls this in ``__post_init__``; a record checked only when it is used, in its ``validate``).
    With ``normalize`` the values are normalized in place: an int for a float field becomes a float
    and a list for a tuple field a tuple, so equal configurations compare equal."""
    err = _error_of(type(record), error)
    hints = typing.get_type_hints(type(record))
    for f in _fields(type(record)):
        value = getattr(record, f.name)
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint) and isinstance(value, hint):
            continue  # a nested record checked itself when it was built
        out = _value(hint, f.metadata, value, _join(prefix, f.name), err)
        if normalize and out is not value:
            object.__setattr__(record, f.name, out)


@dataclasses.dataclass(frozen=True, kw_only=True)
class CheckedRecord:
    """Base of a record that checks itself whenever it is built, from a mapping or directly: its
    fields (:func:`check_fields`), then the cross-field conditions of its ``_check``, which raise the
    record's error naming bare fields (``from_mapping`` puts the path in front)."""

    def __post_init__(self) -> None:
        check_fields(self)
        self._check()

    def _check(self) -> None:
        """Cross-field conditions of a subclass."""


def to_mapping(record: Any) -> dict[str, Any]:
    """The record as plain data (nested records as mappings, tuples as lists) that
    :func:`from_mapping` reads back into an equal record."""
    out: dict[str, Any] = {}
    for f in _fields(type(record)):
        value = getattr(record, f.name)
        if f.metadata.get("keyed"):
            out[f.name] = {r.name: {k: v for k, v in to_mapping(r).items() if k != "name"} for r in value}
        else:
            out[f.name] = _plain(value)
    return out


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_mapping(value)
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


def replace_checked(record: T, path: str = "", error: type[RecordError] | None = None, **changes: Any) -> T:
    """A copy of ``record`` with some fields changed, each checked like the loader checks it."""
    err = _error_of(type(record), error)
    hints = typing.get_type_hints(type(record))
    by_name = {f.name: f for f in _fields(type(record)) if f.name != "name"}
    values: dict[str, Any] = {}
    for name, value in changes.items():
        if name not in by_name:
            raise err(_join(path, name), f"unknown field; accepted fields: {', '.join(by_name)}")
        values[name] = _value(hints[name], by_name[name].metadata, value, _join(path, name), err)
    return dataclasses.replace(record, **values)


# ---------------------------------------------------------------------------------------------
# YAML files with the line of every field


def yaml_lines(node: Any, path: str = "", out: dict[str, int] | None = None) -> dict[str, int]:
    """The 1-based line of every key and value in a composed YAML node, by its field path
    (``a.b[0].c``, the paths the errors name)."""
    import yaml

    out = {} if out is None else out
    out.setdefault(path, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            sub = _join(path, str(key.value))
            out[sub] = key.start_mark.line + 1
            yaml_lines(value, sub, out)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            yaml_lines(item, f"{path}[{i}]", out)
    return out


def where_in(source: str, lines: Mapping[str, int], field: str) -> str:
    """``source:line`` of ``field``, or of the nearest enclosing field the file has."""
    path = field
    while path not in lines and path:
        path = re.sub(r"(\.[^.\[\]]*|\[\d+\])$", "", path) if re.search(r"[.\[]", path) else ""
    line = lines.get(path)
    return f"{source}:{line}" if line else source


def load_yaml(path: str | os.PathLike, error: type[RecordError] = RecordError, *, section: str | None = None,
              loader: Any = None) -> tuple[Any, dict[str, int]]:
    """The YAML document at ``path`` (unwrapped if its only key is ``section``) and the line of each
    of its field paths. ``loader``: the yaml loader class (default ``yaml.SafeLoader``). A file that
    cannot be read or parsed raises ``error("<file>", reason)``."""
    import yaml

    loader = loader or yaml.SafeLoader
    file = Path(path)
    try:
        content = file.read_text(encoding="utf-8")
    except OSError as exc:
        raise error("<file>", f"cannot read {file}: {exc.strerror or exc}") from exc
    try:
        data = yaml.load(content, Loader=loader)
        node = yaml.compose(content, Loader=loader)
    except yaml.YAMLError as exc:
        raise error("<file>", f"{file} is not valid YAML: {exc}") from exc
    lines = yaml_lines(node) if node is not None else {}
    if section is not None and isinstance(data, dict) and set(data) == {section}:
        data = data[section]
        prefix = section + "."
        lines = {k[len(prefix):]: v for k, v in lines.items() if k.startswith(prefix)} | {"": lines.get(section, 1)}
    return data, lines


def load_record(cls: type[T], path: str | os.PathLike, *, section: str | None = None,
                error: type[RecordError] | None = None, loader: Any = None,
                build: Callable[..., T] | None = None) -> T:
    """The record ``cls`` from the YAML file at ``path`` (``section:`` may wrap it), every error at
    its ``file:line``. ``build(data, lines=..., source=...)`` replaces :func:`from_mapping` for a
    record with its own loader (a top-level check after the fields)."""
    err = _error_of(cls, error)
    data, lines = load_yaml(path, err, section=section, loader=loader)
    make = build or (lambda d, **kw: from_mapping(cls, d, error=err, **kw))
    try:
        return make(data, lines=lines, source=str(path))
    except RecordError as exc:
        if exc.where:
            raise
        raise exc.located(where_in(str(path), lines, exc.field)) from None
