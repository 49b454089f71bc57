"""Fuzzing config files: every bad file is one line ``error: <file>: <key>: <what>``, exit 2.

Files are valid configs with one to three keys replaced by hostile YAML scalars (numbers too
large for a float, YAML 1.1 octal / sexagesimal / hex / binary / underscored numbers, infinities,
NaN, booleans, nulls, dates, lists, mappings, deep nesting, tags, aliases), or whole hostile
documents (duplicate and non-scalar keys, deep nesting, random text, random bytes, non-UTF-8).
A file check-config accepts must also start: the same file runs the daemon for a few cycles.
"""

from __future__ import annotations

import json
import os

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hal.params import iter_params
from regenctl.runtime.config import Config

from .conftest import FUZZ, run_cli

_DEFAULTS = {key: value for key, value, _ in iter_params(Config())}
_LEAVES = list(_DEFAULTS)
_SECTIONS = sorted({k.rsplit(".", 1)[0] for k in _LEAVES if "." in k})
_KEYS = _LEAVES + _SECTIONS + ["loop.nonsense", "control.gains.x", "zzz"]

_AMBIGUOUS = ["0100", "-007", "1:40", "190:20:30", "0x1F", "0b11", "0o17", "1_000", "1_0.5"]
_SPECIAL = [
    ".inf",
    "-.inf",
    ".nan",
    "1e400",
    "-1e400",
    "1e-400",
    "yes",
    "no",
    "on",
    "off",
    "null",
    "~",
    "''",
    '""',
    "2001-12-14",
    "[]",
    "{}",
    "[1, 2]",
    "[1, 2, 3]",
    "[.inf, 0]",
    "{a: 1}",
    "!!binary aGVsbG8=",
    "!!str 5",
    "!!float 1",
    "!!int 7",
    "!!python/object:os.system x",
    "*undefined",
    "&a 5",
    "'0100'",
    "-",
    "+",
    ".",
    "1e",
    "--1",
    "0.0.1",
    "∞",
    "NaN",
]


def _number_text(draw) -> str:
    kind = draw(st.sampled_from(["int", "bigint", "float", "exp"]))
    if kind == "int":
        return str(draw(st.integers(-(10**6), 10**6)))
    if kind == "bigint":
        return str(draw(st.integers(-(10**500), 10**500)))
    if kind == "float":
        return repr(draw(st.floats(allow_nan=False, allow_infinity=False)))
    return f"{draw(st.integers(-9, 9))}e{draw(st.integers(-500, 500))}"


@st.composite
def scalars(draw) -> str:
    """Raw YAML text for one value."""
    kind = draw(st.sampled_from(["number", "ambiguous", "special", "text", "list", "deep"]))
    if kind == "number":
        return _number_text(draw)
    if kind == "ambiguous":
        return draw(st.sampled_from(_AMBIGUOUS))
    if kind == "special":
        return draw(st.sampled_from(_SPECIAL))
    if kind == "text":
        return json.dumps(draw(st.text(max_size=30)))  # a double-quoted YAML string
    if kind == "list":
        items = draw(st.lists(st.deferred(lambda: scalars()), max_size=4))
        return "[" + ", ".join(items) + "]"
    depth = draw(st.integers(10, 3000))
    return "[" * depth + "]" * depth


@st.composite
def plausible(draw, key: str) -> str:
    """A value near the key's default (most pass; some fall outside the bounds)."""
    default = _DEFAULTS.get(key)
    factor = draw(st.sampled_from([0.0, 0.5, 0.9, 1.0, 1.1, 2.0, -1.0, 10.0]))
    if isinstance(default, bool):
        return draw(st.sampled_from(["true", "false"]))
    if isinstance(default, (int, float)):
        v = default * factor
        return str(int(v)) if isinstance(default, int) else repr(float(v))
    if isinstance(default, (list, tuple)):
        return "[" + ", ".join(repr(float(x) * factor) for x in default) + "]"
    return json.dumps(str(default))


def value_for(key: str):
    return st.one_of(scalars(), plausible(key), plausible(key))


def _render(tree: dict, indent: int = 0) -> str:
    lines = []
    for key, value in tree.items():
        pad = "  " * indent
        if isinstance(value, dict):
            lines.append(f"{pad}{key}:")
            lines.append(_render(value, indent + 1))
        else:
            lines.append(f"{pad}{key}: {value}")
    return "\n".join(x for x in lines if x)


@st.composite
def mutated_configs(draw) -> str:
    tree: dict = {}
    for _ in range(draw(st.integers(1, 3))):
        key = draw(st.sampled_from(_KEYS))
        node = tree
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                break
            node = nxt
        else:
            node[parts[-1]] = draw(value_for(key))
    return _render(tree) + "\n"


@st.composite
def hostile_documents(draw) -> bytes:
    kind = draw(
        st.sampled_from(["dup", "nonscalar_key", "deep_map", "text", "bytes", "latin1", "anchors"])
    )
    if kind == "dup":
        return b"loop:\n  rate_hz: 100\n  rate_hz: 50\n"
    if kind == "nonscalar_key":
        key = draw(st.sampled_from(["[a, b]", "{a: 1}", "[loop]", "null", "1", "on", "2001-01-01"]))
        return f"? {key}\n: 1\n".encode()
    if kind == "deep_map":
        depth = draw(st.integers(20, 2000))
        return ("".join(f"{'  ' * i}k{i}:\n" for i in range(depth)) + "  " * depth + "x\n").encode()
    if kind == "text":
        alphabet = st.sampled_from(list("abc:-[]{}#&*!|>'\"%@`,? \n\t0123456789.e+_"))
        return draw(st.text(alphabet=alphabet, max_size=200)).encode()
    if kind == "bytes":
        return draw(st.binary(max_size=200))
    if kind == "anchors":  # a "billion laughs" shape: references, not copies, in PyYAML
        lines = ["a0: &a0 [1, 2]"]
        for i in range(1, draw(st.integers(2, 30))):
            lines.append(f"a{i}: &a{i} [*a{i - 1}, *a{i - 1}, *a{i - 1}]")
        return ("\n".join(lines) + "\n").encode()
    return "logging:\n  path: caf\xe9\n".encode("latin-1")


def _check_config(fuzz_dir: str, content: bytes) -> tuple[str, object]:
    path = os.path.join(fuzz_dir, "c.yaml")
    with open(path, "wb") as f:
        f.write(content)
    res = run_cli("config", ["check-config", path])
    if os.environ.get("REGENCTL_FUZZ_SHOW"):
        print(res.code, res.err.strip()[:200])
    if res.code != 0:
        assert res.code == 78, res.err  # a config file's error: EX_CONFIG
        assert res.err.startswith(f"error: {path}: "), res.err
        assert "Traceback" not in res.err
    return path, res


@pytest.fixture(autouse=True)
def _in_fuzz_dir(fuzz_dir, monkeypatch):
    monkeypatch.chdir(fuzz_dir)  # relative telemetry / log paths land here, not in the repo


@FUZZ
@given(text=mutated_configs())
def test_mutated_config_gives_valid_or_one_clean_error_line(fuzz_dir, text):
    _check_config(fuzz_dir, text.encode())


@FUZZ
@given(content=hostile_documents())
def test_hostile_document_gives_valid_or_one_clean_error_line(fuzz_dir, content):
    _check_config(fuzz_dir, content)


_START_SAFE = [
    k
    for k in _LEAVES
    if not k.startswith(("hal.sensors", "hal.rheostat", "hal.can", "hal.serial", "daemon."))
    and k not in ("loop.realtime_priority", "loop.cpu", "loop.lock_memory", "loop.rate_hz")
]


@st.composite
def start_configs(draw) -> str:
    key = draw(st.sampled_from(_START_SAFE))
    # mlockall (loop.lock_memory) would stay in force for the rest of the test process
    tree: dict = {"loop": {"lock_memory": "false"}}
    node = tree
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = draw(value_for(key))
    return _render(tree) + "\n"


@FUZZ.__class__(parent=FUZZ, max_examples=max(5, FUZZ.max_examples // 10))
@given(text=start_configs())
def test_a_config_check_config_accepts_also_starts(fuzz_dir, text):
    path, res = _check_config(fuzz_dir, text.encode())
    if res.code != 0:
        return
    run = run_cli("config_start", ["run", "--config", path, "--duration", "0.05"])
    assert run.code in (0, 1), run.err  # 1: telemetry lost rows (reported), never a failed start
