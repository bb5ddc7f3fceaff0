"""Typed configuration: frozen dataclasses filled from TOML (or a dict), validated, never clamped.

``load(cls, mapping)`` walks the dataclass fields: unknown keys, wrong types and missing required
keys raise :class:`ConfigError` naming the full key path (``emulator.sensors.gps.rate_hz``). A
dataclass may define ``validate()`` to check ranges; it should raise ``ValueError`` with the field
name, which is re-raised with the path.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value that is missing, unknown, of the wrong type or out of range."""


def _convert(value: Any, tp: Any, path: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a table, got {type(value).__name__}")
        return load(tp, value, path)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        if math.isnan(value):
            raise ConfigError(f"{path}: NaN is not a valid value")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{path}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{path}: expected {len(args)} items, got {len(value)}")
        return tuple(_convert(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        if len(members) == 1:
            return _convert(value, members[0], path)
        for member in members:  # the first kind that takes the value (e.g. ``str | tuple[float, float, float]``)
            try:
                return _convert(value, member, path)
            except ConfigError:
                continue
        kinds = " or ".join(getattr(m, "__name__", str(m)) for m in members)
        raise ConfigError(f"{path}: expected {kinds}, got {value!r}")
    raise ConfigError(f"{path}: unsupported field type {tp!r}")


def _refuse_unknown(mapping: dict[str, Any], known: Any, path: str) -> None:
    unknown = sorted(set(mapping) - set(known))
    if unknown:
        where = f" in {path}" if path else ""
        raise ConfigError(f"unknown key{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}{where}; "
                          f"known keys: {', '.join(sorted(known))}")


def load(cls: type[T], mapping: dict[str, Any], path: str = "") -> T:
    """Build dataclass ``cls`` from ``mapping``; errors name the key path."""
    if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
        raise TypeError(cls)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    _refuse_unknown(mapping, fields, path)
    kwargs = {}
    for name, f in fields.items():
        key_path = f"{path}.{name}" if path else name
        if name in mapping:
            kwargs[name] = _convert(mapping[name], hints[name], key_path)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"missing required key {key_path!r}")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except ConfigError:
            raise
        except ValueError as exc:
            raise ConfigError(f"{path or cls.__name__}: {exc}") from None
    return obj


def overlay(base: T, mapping: dict[str, Any], path: str = "") -> T:
    """``base`` (a dataclass instance) with the keys of ``mapping`` replaced, nested tables overlaid in turn,
    converted and validated like :func:`load`; errors name the key path."""
    cls = type(base)
    if not dataclasses.is_dataclass(base) or isinstance(base, type):
        raise TypeError(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(base):
        if f.name not in mapping:
            continue
        current = getattr(base, f.name)
        key_path = f"{path}.{f.name}" if path else f.name
        if dataclasses.is_dataclass(current) and isinstance(mapping[f.name], dict):
            values[f.name] = overlay(current, mapping[f.name], key_path)
        else:
            values[f.name] = mapping[f.name]
    _refuse_unknown(mapping, {f.name for f in dataclasses.fields(base)}, path)
    hints = typing.get_type_hints(cls)
    converted = {k: (v if dataclasses.is_dataclass(v) else _convert(v, hints[k], f"{path}.{k}" if path else k))
                 for k, v in values.items()}
    obj = dataclasses.replace(base, **converted)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except ConfigError:
            raise
        except ValueError as exc:
            raise ConfigError(f"{path or cls.__name__}: {exc}") from None
    return obj


def read_table(path: str | Path, section: str, kind: str = "config") -> tuple[dict[str, Any], str]:
    """The ``[section]`` table of the TOML file ``path``, or its top-level keys when it has no such table,
    and the key path to name in errors (``section`` or ""). Raises :class:`ConfigError` naming the file:
    missing, unreadable, not TOML, other top-level tables beside ``[section]``, a section that is no table.
    ``kind`` words the errors ("vehicle file ...")."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{kind} file {p} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{kind} file {p} cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{kind} file {p} is not valid TOML: {exc}") from None
    if section not in doc:
        return doc, ""
    extra = sorted(set(doc) - {section})
    if extra:
        raise ConfigError(f"{kind} file {p}: unknown top-level table(s) {extra}; expected [{section}]")
    data = doc[section]
    if not isinstance(data, dict):
        raise ConfigError(f"{kind} file {p}: {section} must be a table")
    return data, section


def load_toml(cls: type[T], path: str | Path, section: str | None = None) -> T:
    """Load ``cls`` from a TOML file (optionally one table of it)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {p} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {p} is not valid TOML: {exc}") from None
    if section is not None:
        if section not in data:
            raise ConfigError(f"config file {p} has no [{section}] table")
        data = data[section]
    return load(cls, data, section or "")


def require(condition: bool, message: str) -> None:
    """Raise ``ValueError(message)`` unless ``condition`` (for ``validate`` methods)."""
    if not condition:
        raise ValueError(message)
