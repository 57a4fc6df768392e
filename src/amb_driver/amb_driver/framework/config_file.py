"""Configuration records from mappings and YAML files: the checks every record's loader makes (a
mapping, no unknown keys; a readable file of valid YAML, optionally wrapped in one section key) in
one place, with the record's own error type and noun in the messages."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


def fields_mapping(data: Any, cls: type, noun: str, error: type[Exception], optional: bool = True) -> dict:
    """``data`` as a dict holding only fields of the dataclass ``cls`` (None: empty, if ``optional``).

    Raises ``error("<noun>s: expected a mapping, got ...")`` or ``error("unknown <noun>(s) [...];
    accepted keys are [...]")``.
    """
    if data is None and optional:
        data = {}
    if not isinstance(data, dict):
        raise error(f"{noun}s: expected a mapping, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise error(f"unknown {noun}(s) {unknown}; accepted keys are {sorted(known)}")
    return data


def load_yaml_section(path: str | os.PathLike, section: str, build: Callable[[Any], T],
                      error: type[Exception]) -> T:
    """``build`` applied to the YAML document at ``path`` (unwrapped if its only key is ``section``);
    a read, parse or build error is raised as ``error`` prefixed with the path."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc})") from exc
    except yaml.YAMLError as exc:
        raise error(f"{path}: not valid YAML ({exc})") from exc
    if isinstance(data, dict) and set(data) == {section}:
        data = data[section]
    try:
        return build(data)
    except (error, TypeError) as exc:  # TypeError: e.g. a list where a mapping belongs
        raise error(f"{path}: {exc}") from exc
