"""The one config writer: set dotted keys in a YAML config file, keeping its comments, layout and
every other key, atomically, with the file's mode (and owner, where allowed).

``regenctl design --write`` (``control.gains``) and ``regenctl tune --write`` (``control.law``
and the law's keys) both come here. How:

* **Round trip.** ruamel.yaml reads the file as a round-trip document: comments, key order,
  flow/block styles and untouched scalars come back as they were. A value replaced keeps its
  line's comment; a sequence of the same length is replaced item by item (so per-item comments
  stay); a missing key or section is inserted where the schema puts it (after the nearest key
  before it in :class:`~regenctl.runtime.config.Config`'s field order, so ``control.gains``
  goes after ``control.law``), indented like the file.
* **Checked before it counts.** The new text is written to a fresh file beside the old one and
  loaded with the daemon's own loader (:func:`regenctl.runtime.config.load_config`); a result
  that would not load leaves the file as it was (the error names the key).
* **Atomic, no surprises on disk.** Everything goes through :mod:`hal.files`: the directory is
  checked on the way (owner, mode, links) and held by a descriptor; the file itself must be a
  regular file of one link, never a symbolic link (a link at the name is refused, not followed:
  give the file it points to); the new file is created with ``O_EXCL`` under a name of its own,
  gets the old file's mode (and owner and group when this process may set them), is flushed to
  disk, then renamed over the old one; on any error it is removed, so no temporary file is ever
  left behind.

ruamel.yaml comes with the ``design`` extra (``pip install 'regenctl[design]'``): a desk tool's
dependency; the daemon never imports this module.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import secrets
import stat
import typing
from collections.abc import Mapping
from typing import Any


class ConfigWriteError(ValueError):
    """The file cannot take the keys: unreadable, not a config, refused on disk, or invalid
    afterwards. ``str()`` is ``<file>: <what>``."""


# --- the text ---------------------------------------------------------------------------------
def _indents(text: str) -> tuple[int, int]:
    """(mapping indent, dash offset of block sequences) as the file writes them (2, 0 if it
    has none), so that ruamel.yaml writes them back the same way."""
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    mapping, offset = 2, 0
    steps = [len(ln) - len(ln.lstrip()) for ln in lines if not ln.lstrip().startswith("- ")]
    positive = [n for n in steps if n > 0]
    if positive:
        mapping = min(positive)
    for j, ln in enumerate(lines):
        if ln.lstrip().startswith("- ") and j > 0:
            parent = lines[j - 1]
            if parent.rstrip().endswith(":"):
                offset = max(0, (len(ln) - len(ln.lstrip())) - (len(parent) - len(parent.lstrip())))
                break
    return mapping, offset


def _yaml() -> Any:
    try:
        from ruamel.yaml import YAML
    except ImportError:
        raise ConfigWriteError(
            "writing a config (design --write, tune --write) needs ruamel.yaml (round-trip "
            "YAML): pip install 'regenctl[design]'"
        ) from None
    y = YAML(typ="rt")
    y.preserve_quotes = True
    y.width = 4096  # never re-wrap a long line
    return y


def _schema_fields(schema: Any) -> list[str]:
    """The keys of a config section in schema order ([] when unknown: a backend section)."""
    if schema is None or not dataclasses.is_dataclass(schema):
        return []
    return [f.name for f in dataclasses.fields(schema) if not f.metadata.get("sections")]


def _sub_schema(schema: Any, key: str) -> Any:
    """The section class of ``key`` in ``schema`` (None when unknown)."""
    if schema is None or not dataclasses.is_dataclass(schema):
        return None
    names = {f.name for f in dataclasses.fields(schema)}
    if key not in names:
        return None
    tp = typing.get_type_hints(schema).get(key)
    return tp if dataclasses.is_dataclass(tp) else None


def _insert(node: Any, key: str, value: Any, schema: Any) -> None:
    """Put the new ``key`` after the nearest existing key before it in schema order."""
    order = _schema_fields(schema)
    keys = list(node.keys())
    pos = len(keys)
    if key in order:
        before = order[: order.index(key)]
        present = [i for i, k in enumerate(keys) if k in before]
        pos = present[-1] + 1 if present else 0
    node.insert(pos, key, value)


def _set(node: Any, key: str, value: Any, schema: Any) -> None:
    from ruamel.yaml.comments import CommentedSeq

    if isinstance(value, (list, tuple)):
        old = node.get(key)
        if isinstance(old, CommentedSeq) and len(old) == len(value):
            for i, v in enumerate(value):
                old[i] = v
            return
        value = CommentedSeq(list(value))
        value.fa.set_flow_style()
    if key in node:
        node[key] = value
    else:
        _insert(node, key, value, schema)


def edited(text: str, keys: Mapping[str, Any], source: str = "config") -> str:
    """``text`` (a YAML config) with each dotted key of ``keys`` set to its value (module
    docstring); nothing else changes. ConfigWriteError when the text is not a mapping of
    sections, or a key's parent is not a mapping."""
    from ruamel.yaml.comments import CommentedMap
    from ruamel.yaml.error import YAMLError

    from regenctl.runtime.config import Config

    y = _yaml()
    mapping, offset = _indents(text)
    y.indent(mapping=mapping, sequence=offset + 2, offset=offset)
    try:
        doc = y.load(text)
    except YAMLError as exc:
        raise ConfigWriteError(f"{source}: invalid YAML: {exc}".splitlines()[0]) from None
    if doc is None:  # empty, or comments only
        doc = CommentedMap()
    if not isinstance(doc, CommentedMap):
        raise ConfigWriteError(f"{source}: the top level is not a mapping of sections")
    for dotted, value in keys.items():
        parts = dotted.split(".")
        node, schema = doc, Config
        for depth, part in enumerate(parts[:-1]):
            sub = _sub_schema(schema, part)
            child = node.get(part)
            if child is None:
                child = CommentedMap()
                _set(node, part, child, schema)
            if not isinstance(child, CommentedMap):
                where = ".".join(parts[: depth + 1])
                raise ConfigWriteError(f"{source}: {where} is not a mapping of options")
            node, schema = child, sub
        _set(node, parts[-1], value, schema)
    out = io.StringIO()
    y.dump(doc, out)
    return out.getvalue()


# --- the file ---------------------------------------------------------------------------------
def _read(d: Any, name: str, source: str) -> tuple[str, os.stat_result]:
    """The text and status of ``name`` in the checked directory ``d`` (links not followed)."""
    from hal.params import MAX_FILE_BYTES

    opened = d.open(name, os.O_RDONLY)
    if opened is None:
        raise ConfigWriteError(f"{source}: no such file")
    fd, st = opened
    try:
        raw = b""
        while len(raw) <= MAX_FILE_BYTES:
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                break
            raw += chunk
    finally:
        os.close(fd)
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigWriteError(f"{source}: too large for a config file")
    try:
        return raw.decode("utf-8"), st
    except UnicodeDecodeError:
        raise ConfigWriteError(f"{source}: not UTF-8 text") from None


def _write_new(d: Any, name: str, text: str, st: os.stat_result) -> str:
    """A fresh file beside ``name`` holding ``text``, with ``st``'s mode (and owner where this
    process may), on disk; its name."""
    for _ in range(8):
        tmp = f".{name}.{secrets.token_hex(4)}.tmp"
        try:
            fd = d.create(tmp, os.O_WRONLY, mode=0o600)
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - eight random names taken
        raise ConfigWriteError(f"{d.name(name)}: no free name for the new file beside it")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            fd = -1
            f.write(text)
            f.flush()
            with contextlib.suppress(PermissionError):  # not ours to give away: keep ours
                os.fchown(f.fileno(), st.st_uid, st.st_gid)
            os.fchmod(f.fileno(), stat.S_IMODE(st.st_mode))
            os.fsync(f.fileno())
    except BaseException:
        if fd >= 0:
            os.close(fd)
        d.unlink(tmp)
        raise
    return tmp


def write_keys(path: str | os.PathLike[str], keys: Mapping[str, Any]) -> str:
    """Set the dotted ``keys`` (``{"control.lq.rho": 0.1}``) in the config file ``path`` and
    return its new text (module docstring: comments kept, checked, atomic, mode kept).

    Raises:
        ConfigWriteError: ``<file>: <what>``: the file is missing, a directory, a link, not a
            regular file, in a directory others could change, not UTF-8 or not a mapping of
            sections, or would not load after the edit (``would not load after the edit:
            <key>: <what>``); the file is then left as it was, and nothing is left beside it.
    """
    from hal import files
    from regenctl.runtime.config import ConfigError, load_config

    source = os.fspath(path)
    try:
        head, name = files.split(source)
        with files.open_directory(head) as d:
            text, st = _read(d, name, source)
            new = edited(text, keys, source)
            tmp = _write_new(d, name, new, st)
            try:
                try:
                    load_config(d.name(tmp))
                except ConfigError as exc:
                    raise ConfigWriteError(
                        f"{source}: would not load after the edit: {exc.key}: {exc.message}"
                    ) from None
                if not d.rename(tmp, name):  # pragma: no cover - our new file vanished
                    raise ConfigWriteError(f"{source}: the new file vanished before its rename")
                tmp = ""
                with contextlib.suppress(OSError):  # the rename on disk too (where it can)
                    dfd = os.open(".", os.O_RDONLY | os.O_DIRECTORY, dir_fd=d.fd)
                    try:
                        os.fsync(dfd)
                    finally:
                        os.close(dfd)
            finally:
                if tmp:
                    d.unlink(tmp)
    except files.FileRefused as exc:  # refused on disk: a link, a FIFO, an unsafe directory
        raise ConfigWriteError(str(exc)) from None
    except OSError as exc:  # what the OS refused: permissions, a full disk, ...
        raise ConfigWriteError(f"{source}: {exc.strerror or exc}") from None
    return new
