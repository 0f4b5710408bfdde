"""The one TOML -> frozen-dataclass converter: scenario files (socnav.scenario) and check suites (socnav.check) are
parsed with it, so every table rejects unknown keys, every value is type-checked against the dataclass's type hints,
floats must be finite unless a field allows inf, and every error names the file and the key path, e.g.
``scenarios/x.toml: pedestrians[2].radius: must be > 0``.

A schema is a tree of frozen dataclasses. Field metadata: `toml_key(name)` when the TOML key differs from the
attribute (None: not a TOML key), ALLOW_INF where +-inf is a meaningful value. Single-field checks go in
`__post_init__` through `require(condition, field, message)`; the converter maps the field back to its key.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import types
import typing
from collections.abc import Mapping
from enum import Enum
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A configuration file is invalid; the message names the file and the key path."""

    def __init__(self, source: str, key: str, message: str) -> None:
        self.source = source
        self.key = key
        self.message = message
        prefix = f"{source}: " if source else ""
        super().__init__(f"{prefix}{key}: {message}" if key else f"{prefix}{message}")


class FieldError(ValueError):
    """Raised by `__post_init__` checks; `field` is the offending key relative to the dataclass."""

    def __init__(self, field_name: str, message: str) -> None:
        self.field = field_name
        self.message = message
        super().__init__(f"{field_name}: {message}")


def require(condition: bool, field_name: str, message: str) -> None:
    """FieldError(field_name, message) unless `condition` (for `__post_init__` checks)."""
    if not condition:
        raise FieldError(field_name, message)


def toml_key(name: str) -> dict[str, str]:
    """Field metadata: the key of this field in the TOML file when it differs from the attribute name."""
    return {"toml": name}


ALLOW_INF = types.MappingProxyType({"allow_inf": True})
"""Field metadata: this float field (or the floats inside it) may be +-inf in a file. Every other float must be
finite, and nan is rejected everywhere."""


def read_toml(path: str | os.PathLike[str], error: type[ConfigError] = ConfigError) -> dict[str, Any]:
    """The table of a TOML file; `error(path, "", why)` for an unreadable, non-UTF-8 or invalid file."""
    source = str(path)
    try:
        with Path(path).open("rb") as fh:
            return tomllib.load(fh)
    except OSError as e:
        raise error(source, "", f"cannot read: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise error(source, "", f"not a UTF-8 text file (byte {e.start}): expected a TOML file") from None
    except tomllib.TOMLDecodeError as e:
        raise error(source, "", f"invalid TOML: {e}") from None


def build_dataclass(cls: type, table: Any, source: str, path: str = "", error: type[ConfigError] = ConfigError) -> Any:
    """Build the frozen dataclass `cls` from a TOML table (see the module docstring); `error(source, key, why)`
    naming the file and the key path on any mismatch."""
    return _build(cls, table, path, source, error)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is str:
        return "a string"
    if tp is bool:
        return "true or false"
    if dataclasses.is_dataclass(tp):
        return "a table"
    origin = typing.get_origin(tp)
    if origin is tuple:
        return "an array"
    if origin in (Mapping, dict):
        return "a table"
    return str(tp)


def _convert(value: Any, tp: Any, path: str, source: str, allow_inf: bool = False,
             error: type[ConfigError] = ConfigError) -> Any:
    """Convert one TOML value to type `tp`, raising ScenarioError(source, path, ...) on a mismatch. Floats must be
    finite (TOML can write inf and nan) unless `allow_inf` (field metadata ALLOW_INF); nan is never accepted."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return _convert(value, inner[0], path, source, allow_inf, error)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise error(source, path, f"expected a number, got {value!r}")
        if math.isnan(value) or (math.isinf(value) and not allow_inf):
            raise error(source, path, f"expected a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise error(source, path, f"expected an integer, got {value!r}")
        return int(value)
    if tp is str or tp is bool:
        if not isinstance(value, tp):
            raise error(source, path, f"expected {_type_name(tp)}, got {value!r}")
        return value
    if isinstance(tp, type) and issubclass(tp, Enum):
        choices = [m.value for m in tp]
        if value not in choices:
            raise error(source, path, f"expected one of {choices}, got {value!r}")
        return tp(value)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, path, source, error)
    if origin is tuple:
        if not isinstance(value, list):
            raise error(source, path, f"expected an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]", source, allow_inf, error) for i, v in enumerate(value))
        if len(value) != len(args):
            raise error(source, path, f"expected an array of {len(args)} values, got {value!r}")
        return tuple(_convert(v, a, f"{path}[{i}]", source, allow_inf, error)
                     for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin in (Mapping, dict):
        if not isinstance(value, dict):
            raise error(source, path, f"expected a table, got {value!r}")
        return types.MappingProxyType(
            {k: _convert(v, args[1], _join(path, k), source, allow_inf, error) for k, v in value.items()})
    raise TypeError(f"unsupported schema type {tp!r} at {path}")  # a bug in the schema, not in the file


def _build(cls: type, table: Any, path: str, source: str, error: type[ConfigError] = ConfigError) -> Any:
    """Build dataclass `cls` from a TOML table, rejecting unknown keys and reporting missing ones."""
    if not isinstance(table, dict):
        raise error(source, path, f"expected a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    by_key = {}
    for f in dataclasses.fields(cls):
        key = f.metadata.get("toml", f.name)
        if key is not None:
            by_key[key] = f
    for key in table:
        if key not in by_key:
            raise error(source, _join(path, key), f"unknown key (allowed: {', '.join(by_key)})")
    kwargs = {}
    for key, f in by_key.items():
        if key in table:
            kwargs[f.name] = _convert(table[key], hints[f.name], _join(path, key), source,
                                      bool(f.metadata.get("allow_inf", False)), error)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise error(source, _join(path, key), "missing field")
    try:
        return cls(**kwargs)
    except FieldError as e:
        # map an attribute name back to its TOML key
        key = e.field
        for k, f in by_key.items():
            if f.name == key.split(".")[0].split("[")[0]:
                key = k + key[len(f.name):]
        raise error(source, _join(path, key), e.message) from None
