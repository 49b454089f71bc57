"""The one schema mechanism: declare parameters once, build, check, render and list live keys.

Every tunable number of the HAL and of the controller is a field of a frozen dataclass declared
with :func:`param` (default, unit, bounds, choices, description, live flag). The same metadata
drives everything else, so a parameter's unit, bounds and meaning are written in exactly one
place, next to the code that uses it:

* :func:`build` turns a parsed YAML mapping into a tree of frozen dataclasses, or raises
  :class:`ConfigError` naming the key and what is wrong with it (``<file>: <key>: <what>``);
* :func:`check` re-validates an instance built in code (``dataclasses.replace`` skips it);
* :func:`render` prints the effective configuration as commented YAML;
* :func:`iter_params` / :func:`live_keys` walk the tree (hot reload needs the live keys);
* :func:`load_yaml` reads a file strictly (duplicate keys rejected, YAML 1.2 numbers).

It lives in ``hal`` so a backend, or the bench's plant process, can load its own section without
importing the controller; ``regenctl.runtime.config`` assembles the daemon's whole file from it.

A class may take over its own building by defining ``__schema_build__(data, prefix)`` (a
classmethod); a field whose metadata has ``sections=True`` holds a mapping of name -> section
dataclass that is rendered, walked and flattened as if each entry were a section of its own
(``hal.config.HalConfig`` uses both: its sections are the backends the config names).
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import types
import typing
from collections.abc import Iterator, Mapping
from typing import Any

import yaml


def param(
    default: Any,
    *,
    unit: str = "",
    doc: str = "",
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple[str, ...] | None = None,
    live: bool = False,
) -> Any:
    """A dataclass field carrying schema metadata.

    Args:
        default: the default value (a factory is used for lists, tuples are kept as they are).
        unit: SI unit of the value ("m", "N s/m", "Ohm", "deg/s", ...), empty when dimensionless.
        doc: one line saying what the parameter is (with the paper's equation number if any).
        lo, hi: inclusive numeric bounds, checked for numbers and for each element of a sequence.
        choices: allowed values for a string parameter.
        live: True when the value may be changed on a running daemon at a cycle boundary
            (hot reload); False when a restart is needed.

    A float parameter accepts an infinite value (``.inf``) only when its default is infinite
    (``duration_s: .inf`` meaning forever); anywhere else infinity is an error, since the code
    behind a finite default computes with it (``int(rotate_mb * 1e6)``).
    """
    infinite = isinstance(default, float) and math.isinf(default)
    meta = {
        "unit": unit,
        "doc": doc,
        "lo": lo,
        "hi": hi,
        "choices": choices,
        "live": live,
        "infinite": infinite,
    }
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=meta)
    if dataclasses.is_dataclass(default) and not isinstance(default, type):
        return dataclasses.field(
            default_factory=lambda: dataclasses.replace(default), metadata=meta
        )
    return dataclasses.field(default=default, metadata=meta)


def require(ok: bool, message: str) -> None:
    """Raise ValueError(message) unless ``ok`` (a comparison with NaN is not ok).

    For the cross-field checks of a parameter dataclass's ``__post_init__``: the messages name
    the fields, and :func:`build` prefixes the file and the section.
    """
    if not ok:
        raise ValueError(message)


def section(factory: Any, *, doc: str = "") -> Any:
    """A nested parameter group (another dataclass), built by ``factory`` by default."""
    return dataclasses.field(default_factory=factory, metadata={"doc": doc, "section": True})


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


#: Largest magnitude of a whole-number parameter (a 64-bit signed integer).
MAX_INT = 2**63 - 1


def _number(key: str, value: Any, kind: type, meta: Mapping[str, Any]) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, f"expected a number, got {_describe(value)}")
    if isinstance(value, int) and abs(value) > MAX_INT:
        digits = len(str(abs(value)))
        raise ConfigError(key, f"number too large ({digits} digits)")
    if isinstance(value, float) and math.isnan(value):
        raise ConfigError(key, "expected a number, got NaN")
    if (
        isinstance(value, float)
        and math.isinf(value)
        and not (kind is float and meta.get("infinite"))
    ):
        raise ConfigError(
            key, "expected a finite number, got infinity (or a number too large for a float)"
        )
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise ConfigError(key, f"expected a whole number, got {value!r}")
        value = int(value)
    else:
        value = float(value)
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
    custom = getattr(cls, "__schema_build__", None)
    if custom is not None:
        return custom(data, prefix)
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


def check(obj: Any, prefix: str = "") -> Any:
    """Validate a dataclass instance built in code (``dataclasses.replace`` checks nothing).

    Returns the instance rebuilt through :func:`build`; raises ConfigError as a file would.
    """
    return build(type(obj), to_plain(obj), prefix)


def check_numbers(obj: Any) -> None:
    """Check each number field of dataclass ``obj`` against its :func:`param` declaration as a
    file's value would be checked: a number, finite (unless declared infinite), whole for an
    ``int`` field, inside ``lo`` / ``hi``. ValueError ``<field>: <what>`` for the first that is
    not.

    For a parameter dataclass's ``__post_init__``: an instance built in code (a command-line
    form, ``dataclasses.replace``, ``regenctl tune``) then meets the bounds its fields declare,
    and the bounds are written once, in the declaration. Cross-field checks stay in
    ``__post_init__`` (:func:`require`).
    """
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        kind = hints.get(f.name)
        if kind not in (int, float) or "unit" not in f.metadata:  # not a param() number
            continue
        value = getattr(obj, f.name)
        if kind is int and not (isinstance(value, int) and not isinstance(value, bool)):
            raise ValueError(f"{f.name}: expected a whole number, got {_describe(value)}")
        try:
            _number(f.name, value, kind, f.metadata)
        except ConfigError as exc:
            raise ValueError(str(exc)) from None


def _fields(obj: Any) -> Iterator[tuple[str, Any, Mapping[str, Any]]]:
    """(name, value, metadata) of a dataclass's fields, a ``sections`` mapping flattened."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.metadata.get("sections"):
            for name, sub in value.items():
                yield name, sub, {"doc": getattr(type(sub), "__doc__", "") or ""}
        else:
            yield f.name, value, f.metadata


def to_plain(obj: Any) -> Any:
    """A dataclass tree as plain dicts / lists / scalars (for YAML or JSON output)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {name: to_plain(value) for name, value, _ in _fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    return obj


def iter_params(obj: Any, prefix: str = "") -> Iterator[tuple[str, Any, Mapping[str, Any]]]:
    """Yield (dotted key, value, metadata) for every leaf parameter of a dataclass tree."""
    for name, value, meta in _fields(obj):
        key = f"{prefix}.{name}" if prefix else name
        if dataclasses.is_dataclass(value):
            yield from iter_params(value, key)
        else:
            yield key, value, meta


def live_keys(obj: Any) -> list[str]:
    """Dotted keys of the parameters declared ``live`` (changeable on a running daemon)."""
    return [key for key, _, meta in iter_params(obj) if meta.get("live")]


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
    for name, value, meta in _fields(obj):
        if dataclasses.is_dataclass(value):
            doc = meta.get("doc", "").strip().splitlines()[0] if meta.get("doc") else ""
            lines.append(f"{pad}{name}:" + (f"  # {doc}" if doc else ""))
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
        lines.append(f"{pad}{name}: {_fmt(value)}{comment}")
    return "\n".join(lines)


# --- YAML files -----------------------------------------------------------------------------
#: Largest config file read (bytes): a config is a few kB; a bigger file is a mistake.
MAX_FILE_BYTES = 1_000_000
#: Deepest nesting of mappings and lists accepted (the schema needs 5).
MAX_DEPTH = 32


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader for config files, reading numbers as a person means them.

    * A key given twice in one mapping is an error (YAML keeps the last silently).
    * Mapping keys must be plain text (``? [a, b]: 1`` or ``on: 1``, which YAML 1.1 reads as the
      boolean True, are errors).
    * Numbers are YAML 1.2 decimals: ``1e-3`` and ``5E+2`` are numbers (PyYAML's YAML 1.1 reads
      them as strings), ``.inf`` and ``.nan`` are floats. Plain scalars that YAML 1.1 reads in
      a base or form a person would not mean are refused rather than guessed: ``0100`` (octal
      64), ``1:40`` (sexagesimal 100), ``0x1F``, ``0b11``, ``0o17``, ``1_000``; quote them for a
      string, write them as decimals for a number.
    * Nesting deeper than :data:`MAX_DEPTH` is refused before it can exhaust the recursion.
    """

    def compose_node(self, parent: Any, index: Any) -> Any:  # depth guard
        depth = getattr(self, "_depth", 0)
        if depth > MAX_DEPTH:
            raise yaml.composer.ComposerError(
                None,
                None,
                f"nesting deeper than {MAX_DEPTH} levels",
                self.peek_event().start_mark,
            )
        self._depth = depth + 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth = depth


class _KeyedError(yaml.constructor.ConstructorError):
    """A constructor error that knows the dotted key of the value it is about."""

    def __init__(self, loader: yaml.SafeLoader, node: yaml.Node, problem: str) -> None:
        super().__init__(None, None, problem, node.start_mark)
        self.key = _key_of(loader, node)


def _key_of(loader: yaml.SafeLoader, node: yaml.Node) -> str:
    return getattr(loader, "_keys", {}).get(id(node), "")


def _note_key(loader: yaml.SafeLoader, node: yaml.Node, key: str) -> None:
    keys = loader.__dict__.setdefault("_keys", {})
    keys[id(node)] = key


_AMBIGUOUS_TAG = "tag:regenctl,2026:ambiguous-number"
_INT_RE = re.compile(r"^[-+]?(?:0|[1-9][0-9]*)$")
_FLOAT_RE = re.compile(
    r"^(?:[-+]?(?:[0-9]+\.[0-9]*|\.[0-9]+|[0-9]+)(?:[eE][-+]?[0-9]+)?"
    r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"
)
#: What YAML 1.1 reads as a number in a surprising base or form (checked before the above).
_AMBIGUOUS_RE = re.compile(
    r"^[-+]?(?:"
    r"0[0-9_]+"  # leading zero: octal in YAML 1.1 (0100 = 64)
    r"|0[xX][0-9a-fA-F_]*|0[bB][01_]*|0[oO][0-7_]*"  # other bases
    r"|[0-9][0-9_]*(?::[0-5]?[0-9])+(?:\.[0-9_]*)?"  # sexagesimal (1:40 = 100)
    r"|[0-9_.]*_[0-9_.]*(?:[eE][-+]?[0-9]+)?"  # digit separators (1_000)
    r")$"
)

_StrictLoader.yaml_implicit_resolvers = {
    ch: [
        (tag, rx)
        for tag, rx in lst
        if tag not in ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float")
    ]
    for ch, lst in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
for _ch in "-+0123456789.":
    _lst = _StrictLoader.yaml_implicit_resolvers.setdefault(_ch, [])
    _lst[:0] = [
        (_AMBIGUOUS_TAG, _AMBIGUOUS_RE),
        ("tag:yaml.org,2002:int", _INT_RE),
        ("tag:yaml.org,2002:float", _FLOAT_RE),
    ]


def _ambiguous(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> Any:
    text = str(loader.construct_scalar(node))
    body = text.lstrip("+-")
    if ":" in body:
        how = "YAML 1.1 reads it as base-60 minutes:seconds"
    elif "_" in body:
        how = "YAML 1.1 drops the underscores"
    elif body[:2].lower() in ("0x", "0b", "0o"):
        how = "it is not a decimal number"
    else:
        how = "YAML 1.1 reads a leading zero as octal"
    raise _KeyedError(
        loader,
        node,
        f"{text!r} is ambiguous ({how}): write a plain decimal number, or quote it for text",
    )


def _int(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> int:
    text = loader.construct_scalar(node)
    if len(text) > 40:
        raise _KeyedError(loader, node, f"number too large ({len(text)} digits)")
    return int(text)


def _float(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> float:
    text = str(loader.construct_scalar(node))
    low = text.lower()
    if low.endswith(".inf"):
        return -math.inf if low.startswith("-") else math.inf
    if low == ".nan":
        return math.nan
    if len(text) > 400:
        raise _KeyedError(loader, node, f"number too long ({len(text)} characters)")
    return float(text)  # 1e400 gives inf: refused by the schema where inf is not allowed


def _mapping_without_duplicates(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict:
    seen: dict[str, int] = {}
    here = _key_of(loader, node)
    for key_node, value_node in node.value:
        if not isinstance(key_node, yaml.ScalarNode):
            raise yaml.constructor.ConstructorError(
                None,
                None,
                "a mapping key must be plain text, not a list or mapping",
                key_node.start_mark,
            )
        key = loader.construct_object(key_node)
        if not isinstance(key, str):
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"a mapping key must be text, got {_describe(key)} (from "
                f"{key_node.value!r}; quote it)",
                key_node.start_mark,
            )
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"key {key!r} appears twice (first on line {seen[key]})",
                key_node.start_mark,
            )
        seen[key] = key_node.start_mark.line + 1
        _note_key(loader, value_node, f"{here}.{key}" if here else key)
    return loader.construct_mapping(node)


def _sequence(loader: yaml.SafeLoader, node: yaml.SequenceNode) -> list:
    here = _key_of(loader, node)
    for i, item in enumerate(node.value):
        _note_key(loader, item, f"{here}[{i}]")
    return loader.construct_sequence(node)


_StrictLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping_without_duplicates
)
_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG, _sequence)
_StrictLoader.add_constructor(_AMBIGUOUS_TAG, _ambiguous)
_StrictLoader.add_constructor("tag:yaml.org,2002:int", _int)
_StrictLoader.add_constructor("tag:yaml.org,2002:float", _float)


def _read_text(source: str) -> str:
    """The file's text (:func:`hal.files.read_regular`: a regular file of at most
    :data:`MAX_FILE_BYTES`, a FIFO or device refused without blocking), as UTF-8."""
    from hal.files import FileRefused, read_regular

    try:
        raw = read_regular(source, MAX_FILE_BYTES, "config file")
    except FileRefused as exc:
        raise ConfigError("", exc.strerror, source) from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError("", f"not UTF-8 text (byte {exc.start})", source) from None


def load_yaml(path: str | os.PathLike[str]) -> Any:
    """Read one YAML document strictly; ConfigError (``<file>: <what>``) on any problem.

    A key given twice is an error (YAML keeps the last silently); ``1e-3`` reads as a number;
    numbers YAML 1.1 would read in a surprising base (``0100``, ``1:40``) are refused; the file
    must be a regular file (a FIFO or device is refused without blocking) of at most
    :data:`MAX_FILE_BYTES`, nested at most :data:`MAX_DEPTH` deep. See :class:`_StrictLoader`.
    """
    source = os.fspath(path)
    text = _read_text(source)
    try:
        return yaml.load(text, Loader=_StrictLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
        if isinstance(exc, _KeyedError) and exc.key:
            raise ConfigError(exc.key, f"{problem} ({where.rstrip(': ')})", source) from None
        raise ConfigError("", f"invalid YAML: {where}{problem}", source) from None
    except RecursionError:
        raise ConfigError("", "invalid YAML: nested too deeply", source) from None
    except (ValueError, OverflowError) as exc:  # a scalar the constructors could not read
        raise ConfigError("", f"invalid YAML: {exc}", source) from None


def load_section(cls: type, path: str | os.PathLike[str], key: str = "") -> Any:
    """Build ``cls`` from the dotted ``key`` of a YAML file (the whole file when empty).

    What a backend or the bench's plant process uses to read its own section of the daemon's
    file without importing the controller. A missing section takes the defaults.
    """
    data = load_yaml(path)
    source = os.fspath(path)
    node: Any = data
    for part in [k for k in key.split(".") if k]:
        if node is None:
            break
        if not isinstance(node, Mapping):
            raise ConfigError(key, "expected a mapping", source)
        node = node.get(part)
    try:
        return build(cls, node, prefix=key)
    except ConfigError as exc:
        raise exc.with_source(source) from None
