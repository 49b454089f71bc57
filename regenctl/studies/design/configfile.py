"""Putting designed gains into a config file, keeping its comments and layout.

ruamel.yaml (the optional extra ``regenctl[design]``) reads the file as a round-trip document:
comments, key order, flow/block styles and untouched scalars come back as they were. Only
``control.gains`` changes (its two items are replaced in place, so a trailing comment on that
line stays); a file without the key gets it, a file without a ``control`` section gets one. The
new text is validated with the daemon's own loader before it replaces the file (atomically, with
the file's permissions), so a written file always loads.
"""

from __future__ import annotations

import io
import os
import stat
import tempfile
from collections.abc import Sequence


class ConfigWriteError(ValueError):
    """The file cannot take the gains (not a mapping, unreadable, or invalid afterwards)."""


def _round(x: float) -> float:
    """Six significant digits: plenty for a gain, and the file stays readable."""
    return float(f"{x:.6g}")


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


def _yaml():
    try:
        from ruamel.yaml import YAML
    except ImportError:
        raise ConfigWriteError(
            "--write needs ruamel.yaml (round-trip YAML): pip install 'regenctl[design]'"
        ) from None
    y = YAML(typ="rt")
    y.preserve_quotes = True
    y.width = 4096  # never re-wrap a long line
    return y


def gains_text(path: str | os.PathLike[str], gains: Sequence[float]) -> str:
    """The text of ``path`` with ``control.gains`` set to ``gains`` (nothing else changed)."""
    from ruamel.yaml.comments import CommentedMap, CommentedSeq
    from ruamel.yaml.error import YAMLError

    source = os.fspath(path)
    try:
        with open(source, encoding="utf-8") as f:
            text = f.read()
    except IsADirectoryError:
        raise ConfigWriteError(f"{source}: is a directory, not a config file") from None
    except FileNotFoundError:
        raise ConfigWriteError(f"{source}: no such file") from None
    except UnicodeDecodeError:
        raise ConfigWriteError(f"{source}: not UTF-8 text") from None
    y = _yaml()
    mapping, offset = _indents(text)
    y.indent(mapping=mapping, sequence=offset + 2, offset=offset)
    try:
        doc = y.load(text)
    except YAMLError as exc:
        raise ConfigWriteError(f"{source}: invalid YAML: {exc}".splitlines()[0]) from None
    k = [_round(g) for g in gains]
    if doc is None:  # empty, or comments only
        doc = CommentedMap()
    if not isinstance(doc, CommentedMap):
        raise ConfigWriteError(f"{source}: the top level is not a mapping of sections")
    control = doc.get("control")
    if control is None:
        control = CommentedMap()
        keys = list(doc.keys())
        pos = keys.index("loop") + 1 if "loop" in keys else 0
        doc.insert(pos, "control", control)
    if not isinstance(control, CommentedMap):
        raise ConfigWriteError(f"{source}: control is not a mapping of options")
    old = control.get("gains")
    if isinstance(old, CommentedSeq) and len(old) == 2:
        old[0], old[1] = k
    else:
        seq = CommentedSeq(k)
        seq.fa.set_flow_style()
        if "gains" in control:
            control["gains"] = seq
        else:
            keys = list(control.keys())
            pos = keys.index("law") + 1 if "law" in keys else 0
            control.insert(pos, "gains", seq)
    out = io.StringIO()
    y.dump(doc, out)
    return out.getvalue()


def write_gains(path: str | os.PathLike[str], gains: Sequence[float]) -> str:
    """Write ``gains`` into ``path``'s ``control.gains``; return the new text.

    Raises ConfigWriteError when the file cannot take them, or the result would not load
    (the loader's message names the key); the file is then left as it was.
    """
    from regenctl.runtime.config import ConfigError, load_config

    source = os.fspath(path)
    text = gains_text(source, gains)
    directory = os.path.dirname(os.path.abspath(source))
    fd, tmp = tempfile.mkstemp(prefix=".regenctl-gains-", suffix=".yaml", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        try:
            load_config(tmp)
        except ConfigError as exc:
            raise ConfigWriteError(
                f"{source}: would not load after the edit: {exc.key}: {exc.message}"
            ) from None
        os.chmod(tmp, stat.S_IMODE(os.stat(source).st_mode))
        os.replace(tmp, source)
        tmp = ""
    finally:
        if tmp:
            os.unlink(tmp)
    return text
