"""Validate nested YAML mappings against parameter dataclasses, and print them back.

The schema is not written twice: it is read from the dataclasses whose fields are declared with
:func:`hal.params.param` (type from the annotation; unit, bounds, choices, description and the
live/restart flag from the field metadata). This module knows nothing about the seat; it turns a
mapping into a tree of frozen dataclasses, or raises :class:`ConfigError` naming the key and what
is wrong with it.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterator, Mapping
from typing import Any


class ConfigError(ValueError):
    """A configuration value is wrong. ``str()`` gives ``<file>: <key>: <what is wrong>``."""

    def __init__(self, key: str, message: str, source: str = "") -> None:
        self.key = key
        self.message = message
        self.source = source
        super().__init__(self._text())

    def _text(self) -> str:
        parts = [p for p in (self.source, self.key, self.message) if p]
        return ": ".join(parts)

    def with_source(self, source: str) -> ConfigError:
        """The same error, naming the file it came from."""
        return ConfigError(self.key, self.message, source)


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    """Resolved type annotations of a dataclass (cached)."""
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {value}"
    if isinstance(value, (int, float)):
        return f"number {value!r}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)}"
    if value is None:
        return "nothing (null)"
    return type(value).__name__


def _check_bounds(key: str, x: float, meta: Mapping[str, Any]) -> None:
    lo, hi, unit = meta.get("lo"), meta.get("hi"), meta.get("unit") or ""
    u = f" {unit}" if unit else ""
    if lo is not None and x < lo:
        raise ConfigError(key, f"{x!r} is below the minimum {lo}{u}")
    if hi is not None and x > hi:
        raise ConfigError(key, f"{x!r} is above the maximum {hi}{u}")


def _number(key: str, value: Any, kind: type, meta: Mapping[str, Any]) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, f"expected a number, got {_describe(value)}")
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise ConfigError(key, f"expected a whole number, got {value!r}")
        value = int(value)
    else:
        value = float(value)
        if math.isnan(value):
            raise ConfigError(key, "expected a number, got NaN")
    _check_bounds(key, value, meta)
    return value


def _convert(key: str, value: Any, tp: Any, meta: Mapping[str, Any]) -> Any:
    """Convert one YAML value to the annotated type, or raise ConfigError."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if value is None:  # a section whose keys are all commented out
            value = {}
        if not isinstance(value, Mapping):
            raise ConfigError(key, f"expected a mapping of options, got {_describe(value)}")
        return build(tp, value, prefix=key)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None and len(args) < len(typing.get_args(tp)):
            return None
        return _convert(key, value, args[0], meta)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true or false, got {_describe(value)}")
        return value
    if tp in (int, float):
        return _number(key, value, tp, meta)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {_describe(value)}")
        choices = meta.get("choices")
        if choices and value not in choices:
            raise ConfigError(key, f"expected one of {', '.join(choices)}; got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"expected a list, got {_describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(f"{key}[{i}]", v, args[0], meta) for i, v in enumerate(value))
        if len(value) != len(args):
            what = "numbers" if all(a in (int, float) for a in args) else "items"
            raise ConfigError(key, f"expected {len(args)} {what}, got {len(value)}")
        pairs = enumerate(zip(value, args, strict=True))
        return tuple(_convert(f"{key}[{i}]", v, a, meta) for i, (v, a) in pairs)
    raise TypeError(f"{key}: unsupported parameter type {tp!r}")


def build(cls: type, data: Mapping[str, Any] | None, prefix: str = "") -> Any:
    """Build dataclass ``cls`` from ``data``, validating every key.

    Unknown keys are rejected (with the valid ones listed); missing keys take their defaults.
    """
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(prefix or "(top level)", f"expected a mapping, got {_describe(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = _hints(cls)
    unknown = [k for k in data if k not in fields]
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else str(unknown[0])
        raise ConfigError(key, f"unknown option (valid here: {', '.join(fields)})")
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _convert(key, value, hints[name], fields[name].metadata)
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:  # cross-field checks in __post_init__
        raise ConfigError(prefix or "(top level)", str(exc)) from None


def to_plain(obj: Any) -> Any:
    """A dataclass tree as plain dicts / lists / scalars (for YAML or JSON output)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    return obj


def iter_params(obj: Any, prefix: str = "") -> Iterator[tuple[str, Any, Mapping[str, Any]]]:
    """Yield (dotted key, value, metadata) for every leaf parameter of a dataclass tree."""
    for f in dataclasses.fields(obj):
        key = f"{prefix}.{f.name}" if prefix else f.name
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            yield from iter_params(value, key)
        else:
            yield key, value, f.metadata


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isinf(value):
            return ".inf" if value > 0 else "-.inf"
        return repr(value)
    if isinstance(value, str):
        return repr(value) if value == "" or ":" in value or value.strip() != value else value
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


def render(obj: Any, indent: int = 0) -> str:
    """The effective configuration as commented YAML: value, then unit, live flag and meaning."""
    lines: list[str] = []
    pad = "  " * indent
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        meta = f.metadata
        if dataclasses.is_dataclass(value):
            doc = meta.get("doc", "")
            lines.append(f"{pad}{f.name}:" + (f"  # {doc}" if doc else ""))
            lines.append(render(value, indent + 1))
            continue
        notes = []
        if meta.get("unit"):
            notes.append(f"[{meta['unit']}]")
        if meta.get("live"):
            notes.append("(live)")
        if meta.get("doc"):
            notes.append(meta["doc"])
        comment = f"  # {' '.join(notes)}" if notes else ""
        lines.append(f"{pad}{f.name}: {_fmt(value)}{comment}")
    return "\n".join(lines)
