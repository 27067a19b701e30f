"""Configs are frozen dataclasses; YAML files and ``--set`` overrides are read into them here.

Every loader checks its keys the same way: a key no field has is an error naming it (dotted for a nested
section) and the known keys, raised as the caller's error type (``RungError``, ``ConfigError``, ...). A YAML
list becomes a tuple (configs are immutable); a mapping under a field whose default is a dataclass becomes
that dataclass, recursively.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


def read_yaml(path: str | Path, section: str | None = None, error: type[Exception] = ValueError,
              what: str = "config") -> dict:
    """The mapping in the YAML file ``path`` (its ``section:`` mapping when the file has one; an empty file
    is ``{}``). A missing file is FileNotFoundError naming ``what``; bad YAML or a non-mapping is ``error``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {str(path)!r} not found")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise error(f"{path}: not valid YAML: {exc}") from None
    if section is not None and isinstance(data, dict) and section in data:
        data = data[section] or {}
    if not isinstance(data, dict):
        raise error(f"{path}: the top level must be a mapping, got {type(data).__name__}")
    return dict(data)


def check_keys(data: Mapping, cls, where: str, error: type[Exception] = ValueError, prefix: str = "") -> None:
    """``error`` naming every key of ``data`` that no field of the dataclass ``cls`` has."""
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in data if k not in known]
    if unknown:
        names = ", ".join(repr(prefix + str(k)) for k in unknown)
        raise error(f"{where}: unknown key{'s' if len(unknown) > 1 else ''} {names} "
                    f"(known: {', '.join(prefix + k for k in known)})")


def _section_type(field: dataclasses.Field):
    """The dataclass type of a nested section (a field whose default is a dataclass), else None."""
    if field.default is not dataclasses.MISSING:
        default = field.default
    elif field.default_factory is not dataclasses.MISSING:
        default = field.default_factory()
    else:
        return None
    return type(default) if dataclasses.is_dataclass(default) else None


def from_dict(cls: type[T], data: Mapping | None, where: str, error: type[Exception] = ValueError,
              prefix: str = "") -> T:
    """``cls(**data)`` after :func:`check_keys`, with YAML lists as tuples and nested sections built the same
    way (their errors name the dotted key)."""
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise error(f"{where}: {prefix.rstrip('.') or 'the config'} must be a mapping, got {type(data).__name__}")
    check_keys(data, cls, where, error, prefix)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    for key, value in data.items():
        section = _section_type(fields[key])
        if section is not None:
            value = from_dict(section, value, where, error, f"{prefix}{key}.")
        elif isinstance(value, list):
            value = tuple(value)
        values[key] = value
    return cls(**values)


def apply_overrides(data: Mapping, items: Iterable[str], error: type[Exception] = ValueError) -> dict:
    """``data`` (a nested mapping, copied) with ``--set KEY=VALUE`` overrides applied: KEY is dotted for a
    nested section (``longitudinal.ramp_s0``), VALUE is read as YAML (numbers, strings, [lists]). A new key
    is allowed here; the config it builds (:func:`from_dict`) refuses one no field has."""
    out = copy.deepcopy(dict(data))
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise error(f"--set {item!r}: expected KEY=VALUE")
        *parents, leaf = key.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise error(f"--set {item!r}: {part!r} is not a config section")
        node[leaf] = yaml.safe_load(raw)
    return out
