"""Typed configuration: frozen dataclasses loaded from YAML with precise errors.

`from_dict(Cls, data, source)` builds a (possibly nested) `@dataclass(frozen=True, kw_only=True)`
from plain data: unknown keys, missing required keys, wrong types, `Literal` choices and
wrong vector lengths are `ConfigError`s naming the file and the dotted key. A dataclass may
define `validate(self, source)` for range checks; it runs after construction.

Like `hal.robot` and `hal.errors`, this module imports nothing else from the
project, so every package (hal, safety, policies...) may use it.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, TypeVar, get_args, get_origin, get_type_hints

import yaml

from hal.errors import ConfigError

T = TypeVar("T")


def load_yaml(path: str | Path) -> Any:
    """Parse a YAML file; a missing or malformed file is a `ConfigError` naming it."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read file: {exc.strerror}", source=str(path)) from exc
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"invalid YAML: {exc}", source=str(path)) from exc


def load_config(cls: type[T], path: str | Path) -> T:
    """Load a dataclass config from a YAML file (an empty file gives the defaults)."""
    data = load_yaml(path)
    return from_dict(cls, data or {}, source=str(path))


def from_dict(cls: type[T], data: Any, source: str = "<config>", prefix: str = "") -> T:
    """Build dataclass `cls` from `data`, validating every key (see module docstring)."""
    if not isinstance(data, dict):
        raise ConfigError(
            "expected a mapping", source=source, key=prefix.rstrip(".") or None, found=type(data).__name__
        )
    hints = get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(
            f"unknown key(s) {unknown}",
            source=source,
            key=f"{prefix}{unknown[0]}",
            expected=f"one of {sorted(known)}",
        )
    kwargs: dict[str, Any] = {}
    for name, f in known.items():
        key = f"{prefix}{name}"
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError("missing required key", source=source, key=key)
            continue
        kwargs[name] = _convert(hints[name], data[name], source, key)
    try:
        obj = cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc), source=source, key=prefix.rstrip(".") or None) from exc
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate(source)
        except ConfigError as exc:
            if not prefix or (exc.key or "").startswith(prefix):
                raise
            # Qualify the key with the nesting path so the user finds it in the file.
            raise ConfigError(
                exc.message,
                source=exc.source,
                key=f"{prefix}{exc.key}" if exc.key else prefix.rstrip("."),
                expected=exc.expected,
                found=exc.found,
            ) from exc
    return obj


def _convert(tp: Any, value: Any, source: str, key: str) -> Any:
    origin = get_origin(tp)
    args = get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        non_none = [a for a in args if a is not type(None)]
        errors = []
        for a in non_none:
            try:
                return _convert(a, value, source, key)
            except ConfigError as exc:
                errors.append(exc)
        raise errors[0]
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError("invalid choice", source=source, key=key, expected=f"one of {list(args)}", found=value)
        return value
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, source, prefix=f"{key}.")  # type: ignore[arg-type]
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError("expected a list", source=source, key=key, found=value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, source, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError("wrong length", source=source, key=key, expected=f"{len(args)} values", found=value)
        return tuple(_convert(a, v, source, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError("expected a mapping", source=source, key=key, found=value)
        return {k: _convert(args[1], v, source, f"{key}.{k}") for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError("expected a number", source=source, key=key, found=value)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError("expected an integer", source=source, key=key, found=value)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError("expected true or false", source=source, key=key, found=value)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError("expected a string", source=source, key=key, found=value)
        return value
    return value


def to_dict(obj: Any) -> Any:
    """Plain-data form of a config dataclass (for summaries and recordings)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def require(cond: bool, message: str, *, source: str, key: str, expected: object = None, found: object = None) -> None:
    """Raise a `ConfigError` unless `cond` (for `validate` methods)."""
    if not cond:
        raise ConfigError(message, source=source, key=key, expected=expected, found=found)
