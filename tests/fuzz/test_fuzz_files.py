"""Fuzzing the files regenctl reads: replay CSVs (floor motion) and telemetry CSVs (analyze).

Replay files: valid records with hostile mutations (text, NaN, huge values, time running
backwards, repeated headers, absurd spans, gaps, missing columns, NUL bytes, huge fields). The
reader either raises ReplayError (a clean one-line error in the CLI) or returns exactly the
file's numbers, strictly increasing in time, over a span it can hold.

Telemetry files: a real record's rows with hostile mutations (text and NaN cells, huge cycle
numbers, time running backwards, repeated headers, cut lines, fractions in integer columns,
CRLF endings, extra and missing columns). ``regenctl analyze --json`` either fails with one
clean line, or prints figures that are all finite numbers (no NaN printed as a result).

The file system under the telemetry writer: links, hard links, FIFOs and another user's files
at its names, its directory removed or replaced by a link mid-run, a full disk (see the section
below). No path outside the writer's own files is written or removed, and its files hold whole
rows only, as many as it counts.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import shutil
import stat
import subprocess
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.sim.excitation import MAX_REPLAY_S, ReplayError, ReplayExcitation
from hal.sim.params import ReplayParams
from regenctl.runtime.telemetry.schema import COLUMNS
from regenctl.runtime.telemetry.writer import TelemetryConfig, TelemetryWriter

from .conftest import EXAMPLES, FUZZ, count, run_cli, watchdog

_CELLS = st.sampled_from(
    [
        "x",
        "",
        " ",
        "nan",
        "NaN",
        "inf",
        "-inf",
        "1e400",
        "1e308",
        "-1e308",
        "0x10",
        "1_0",
        "1,5",
        '"1"',
        "t",
        "\x00",
        "١",
        "1e",
        "--1",
        "9" * 400,
    ]
)


# --- replay ---------------------------------------------------------------------------------
@st.composite
def replay_files(draw) -> tuple[str, bytes]:
    quantity = draw(st.sampled_from(["zv", "acc"]))
    n = draw(st.integers(0, 300))
    dt = draw(st.sampled_from([1e-3, 2e-3, 0.01, 0.1]))
    t0 = draw(st.sampled_from([0.0, 5.0, -3.0, 1e6]))
    t = t0 + np.arange(n) * dt
    x = 0.01 * np.sin(2 * np.pi * 1.5 * (t - t0))
    rows = [[repr(float(a)), repr(float(b))] for a, b in zip(t, x, strict=True)]
    header = ["t", quantity]
    for _ in range(draw(st.integers(0, 3))):
        kind = draw(
            st.sampled_from(
                ["cell", "backwards", "header", "span", "gap", "huge", "drop_col", "nul", "field"]
            )
        )
        if not rows:
            break
        i = draw(st.integers(0, len(rows) - 1))
        if len(rows[i]) < 2 or rows[i] == header:
            continue  # a row an earlier mutation made a header or cut short
        if kind == "cell":
            rows[i][draw(st.integers(0, 1))] = draw(_CELLS)
        elif kind == "backwards" and i > 0:
            rows[i], rows[i - 1] = rows[i - 1], rows[i]
        elif kind == "header":
            rows.insert(i, list(header))
        elif kind == "span":
            rows[-1][0] = draw(st.sampled_from(["1e12", "1e300", "86400", "3601"]))
        elif kind == "gap":
            shift = draw(st.sampled_from([0.5, 10.0, 1000.0]))
            for r in rows[i:]:
                with contextlib.suppress(ValueError, IndexError):  # a header, a text cell
                    r[0] = repr(float(r[0]) + shift)
        elif kind == "huge":
            rows[i][1] = draw(st.sampled_from(["1e6", "-1e9", "1e300", "5000"]))
        elif kind == "drop_col":
            rows[i] = rows[i][:1]
        elif kind == "nul":
            rows[i][1] = rows[i][1] + "\x00"
        elif kind == "field":
            rows[i][1] = "1" * 200_000
    text = ",".join(header) + "\n" + "".join(",".join(r) + "\n" for r in rows)
    return quantity, text.encode("utf-8", "replace")


def _cells_as_numbers(content: bytes, quantity: str) -> tuple[list[float], list[float]]:
    """The file's numbers as a CSV reader sees them (a quoted "1" is the number 1)."""
    import csv
    import io

    rows = list(csv.reader(io.StringIO(content.decode(), newline="")))[1:]
    return [float(r[0]) for r in rows], [float(r[1]) for r in rows]


@FUZZ
@given(case=replay_files())
def test_replay_reader_gives_the_file_exactly_or_a_clear_error(fuzz_dir, case):
    quantity, content = case
    path = os.path.join(fuzz_dir, "floor.csv")
    with open(path, "wb") as f:
        f.write(content)
    p = ReplayParams(path=path, quantity="displacement" if quantity == "zv" else "acceleration")
    try:
        with watchdog():
            t, x, _q = ReplayExcitation.read_csv(p)
    except ReplayError as exc:
        count("replay", "clean_errors")
        assert str(exc).startswith(f"replay: {path}: ") and "\n" not in str(exc)
        return
    count("replay", "accepted")
    ts, xs = _cells_as_numbers(content, quantity)
    assert t.tolist() == ts and x.tolist() == xs  # no silent substitution
    assert np.all(np.diff(t) > 0) and np.all(np.isfinite(x))
    assert t[-1] - t[0] <= MAX_REPLAY_S
    if len(t) <= 50:  # and the resampled record is what the span says (bounded memory)
        rec = ReplayExcitation(p, 1e-3)
        assert rec.duration_s <= MAX_REPLAY_S
        assert all(np.all(np.isfinite(a)) for a in rec._rec)


# --- telemetry ------------------------------------------------------------------------------
def _base_rows(n: int) -> list[list[str]]:
    rows = []
    for k in range(n):
        t = 0.0007 + k * 0.01
        vals = {c: 0.0 for c in COLUMNS}
        vals.update(
            t_s=t,
            cycle=k,
            seat_acc_mps2=0.5 * math.sin(2 * math.pi * 1.5 * t),
            base_acc_mps2=0.9 * math.sin(2 * math.pi * 1.5 * t + 0.3),
            re_cmd_ohm=10.0,
            angle_cmd_deg=20.0,
            angle_meas_deg=20.0,
            current_a=0.1,
            voltage_v=1.0,
            power_w=0.1,
        )
        rows.append(
            [
                str(int(vals[c]))
                if c in ("cycle", "branch", "health", "fault", "missed")
                else f"{vals[c]:.9g}"
                for c in COLUMNS
            ]
        )
    return rows


_BASE = _base_rows(1200)


@st.composite
def telemetry_files(draw) -> bytes:
    n = draw(st.sampled_from([0, 1, 10, 300, 1200, 1200, 1200, 1200]))
    rows = [list(r) for r in _BASE[:n]]
    header = list(COLUMNS)
    end = "\n"
    for _ in range(draw(st.sampled_from([0, 1, 1, 1, 2, 3]))):
        kind = draw(
            st.sampled_from(
                [
                    "cell",
                    "backwards",
                    "header",
                    "cycle_jump",
                    "fraction",
                    "cut",
                    "crlf",
                    "extra_col",
                    "missing_col",
                    "fault",
                    "nan_col",
                    "gap",
                    "dup_row",
                ]
            )
        )
        if kind == "crlf":
            end = "\r\n"
            continue
        if kind == "extra_col":
            header.append("extra")
            rows = [[*r, "1"] for r in rows]
            continue
        if kind == "missing_col":
            j = draw(st.integers(0, len(header) - 1))
            header.pop(j)
            rows = [r[:j] + r[j + 1 :] for r in rows]
            continue
        if not rows:
            break
        i = draw(st.integers(0, len(rows) - 1))
        j = draw(st.integers(0, len(header) - 1))
        if len(rows[i]) != len(header):
            continue
        if kind == "cell":
            rows[i][j] = draw(_CELLS)
        elif kind == "backwards" and i > 0:
            rows[i], rows[i - 1] = rows[i - 1], rows[i]
        elif kind == "dup_row":
            rows.insert(i, list(rows[i]))
        elif kind == "header":
            rows.insert(i, list(header))
        elif kind == "cycle_jump" and "cycle" in header:
            c = header.index("cycle")
            jump = draw(st.sampled_from([10, 1000, 10**7, 2**53, 10**30]))
            for r in rows[i:]:
                if r[c].isdigit():
                    r[c] = str(int(r[c]) + jump)
        elif kind == "fraction" and "fault" in header:
            rows[i][header.index("fault")] = "0.5"
        elif kind == "fault" and "fault" in header:
            for r in rows[i:]:
                r[header.index("fault")] = "1"
        elif kind == "nan_col":
            for r in rows:
                r[j] = "nan"
        elif kind == "gap":
            del rows[i : i + draw(st.integers(1, 400))]
    if rows and draw(st.integers(0, 4)) == 0:  # a row missing cells mid-record
        i = draw(st.integers(0, len(rows) - 1))
        rows[i] = rows[i][: draw(st.integers(0, len(rows[i]) - 1))]
    text = ",".join(header) + end + "".join(",".join(r) + end for r in rows)
    if draw(st.booleans()) and rows:
        text = text[: -draw(st.integers(1, 20))]  # the last line cut short by a crash
    return text.encode("utf-8", "replace")


def _numbers(obj, path=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(obj, float):
        yield path, obj


@FUZZ
@given(content=telemetry_files())
def test_analyze_gives_finite_figures_or_one_clean_error_line(fuzz_dir, content):
    path = os.path.join(fuzz_dir, "telemetry.csv")
    with open(path, "wb") as f:
        f.write(content)
    res = run_cli("telemetry", ["analyze", path, "--json"])
    if os.environ.get("REGENCTL_FUZZ_SHOW"):
        print(res.code, res.err.strip()[:200])
    if res.code != 0:
        return
    report = json.loads(res.out)
    bad = [(k, v) for k, v in _numbers(report["ride"], "ride") if not math.isfinite(v)]
    assert not bad, f"non-finite figures printed as results: {bad}"


# --- the file system under the telemetry writer ------------------------------------------------
# A telemetry directory D in a parent P, both sticky and world-writable like /tmp when run as
# root (so "another user", uid OTHER via lchown, can plant names in them), with names planted at
# the writer's own names (links to a victim directory elsewhere, hard links, FIFOs, directories,
# another user's file, our own runs), then a run with events: rows, the file, lock or whole
# directory removed, the directory re-planted by the other user as a link, a full disk (a real
# small tmpfs when root can mount one, else a failing write), space returned. Checked: no path
# outside the writer's own files is written or removed (every victim and bystander entry has the
# same inode, type, size, mtime and link target after), and the writer's own files hold whole
# rows only, as many as it counts.


AS_ROOT = os.geteuid() == 0
OTHER = 4242
FS_EXAMPLES = max(10, EXAMPLES // 5)
FS = settings(FUZZ, max_examples=FS_EXAMPLES)
NAMES = ("run.csv", "run.1.csv", "run.2.csv", "run.csv.lock")
PLANTS = ["ours_rows", "ours_rows", "ours_header", "link_file", "link_dir", "dangling",
          "hardlink", "fifo", "dir"] + (["theirs"] if AS_ROOT else [])  # fmt: skip
EVENTS = ["rows", "rows", "rows", "rm_file", "rm_lock", "rm_dir", "full", "space", "plant"] + (
    ["replant_dir"] if AS_ROOT else []
)


def _fs_row(k: int) -> tuple:
    return tuple(k if c == "cycle" else 0 if c in _INTS else 0.001 * k for c in COLUMNS)


_INTS = ("cycle", "branch", "health", "fault", "missed")


def _entries(root: str) -> dict:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        for n in dirnames + filenames:
            p = os.path.join(dirpath, n)
            s = os.lstat(p)
            link = os.readlink(p) if stat.S_ISLNK(s.st_mode) else None
            out[p] = (s.st_ino, stat.S_IFMT(s.st_mode), s.st_size, s.st_mtime_ns, link)
    return out


@pytest.fixture(scope="module")
def small_fs(tmp_path_factory):
    """A 2 MB tmpfs (root), else a plain directory: (path, real_full_disk)."""
    base = tmp_path_factory.mktemp("fsfuzz")
    if AS_ROOT:
        r = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=2m,mode=0755", "tmpfs", str(base)],
            capture_output=True,
        )
        if r.returncode == 0:
            yield str(base), True
            subprocess.run(["umount", "-l", str(base)], check=False)
            return
    yield str(base), False


@st.composite
def fs_runs(draw):
    plants = draw(st.dictionaries(st.sampled_from(NAMES), st.sampled_from(PLANTS), max_size=2))
    events = draw(
        st.lists(
            st.tuples(st.sampled_from(EVENTS), st.integers(1, 120), st.integers(0, 6000)),
            max_size=7,
        )
    )
    rotate = draw(st.sampled_from([0.01, 0.01, 100.0]))  # 10 kB: a rotation every ~90 rows
    return plants, events, rotate


class _FailingDisk:
    def __init__(self):
        self.room: int | None = None  # None: no limit

    def __call__(self, fd, data, offset):
        if self.room is None:
            return os.pwrite(fd, data, offset)
        if self.room <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = os.pwrite(fd, bytes(data[: self.room]), offset)
        self.room -= n
        return n


def _plant(path: str, kind: str, victim_file: str, victim_dir: str) -> None:
    if kind == "ours_rows":
        with open(path, "w") as f:
            f.write(",".join(COLUMNS) + "\n")
            for k in range(5):  # a run before, with its own cycle numbers
                f.write(",".join(str(c) for c in _fs_row(10**6 + k)) + "\n")
    elif kind == "ours_header":
        with open(path, "w") as f:
            f.write(",".join(COLUMNS) + "\n")
    elif kind == "link_file":
        os.symlink(victim_file, path)
    elif kind == "link_dir":
        os.symlink(victim_dir, path)
    elif kind == "dangling":
        os.symlink(os.path.join(victim_dir, "created-through-a-link"), path)
    elif kind == "hardlink":
        os.link(victim_file, path)
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "dir":
        os.mkdir(path)
    elif kind == "theirs":
        with open(path, "w") as f:
            f.write("another user's file\n")
        os.chown(path, OTHER, OTHER)
        return
    if kind not in ("ours_rows", "ours_header") and AS_ROOT:
        os.lchown(path, OTHER, OTHER)  # another user planted it


def _ours(d: str, foreign: set[str]) -> list[str]:
    """The writer's files in ``d``: its regular files at run*.csv that were not planted."""
    out = []
    for n in sorted(os.listdir(d)) if os.path.isdir(d) else []:
        p = os.path.join(d, n)
        mine = n.startswith("run") and n.endswith(".csv") and p not in foreign
        if mine and stat.S_ISREG(os.lstat(p).st_mode):
            out.append(p)
    return out


def _whole_rows(path: str) -> list[int]:
    """The cycles of the writer's rows in ``path``; fails on a torn or glued row."""
    with open(path, "rb") as f:
        data = f.read()
    if not data:
        return []
    assert data.endswith(b"\n"), f"{path}: a torn row at the end"
    lines = data.decode("ascii").split("\n")[:-1]
    assert lines[0] == ",".join(COLUMNS), f"{path}: no header"
    cycles = []
    for i, line in enumerate(lines[1:]):
        cells = line.split(",")
        assert len(cells) == len(COLUMNS), f"{path}: line {i + 2}: {len(cells)} cells"
        cycles.append(int(cells[1]))
    return [c for c in cycles if c < 10**6]


def _drained(w: TelemetryWriter, timeout: float = 20.0) -> None:
    """Wait until the writer thread has finished every batch handed to it (rotation too)."""
    deadline = time.monotonic() + timeout
    while w.batches_done != w.batches_queued:
        assert time.monotonic() < deadline, "the writer did not take its rows"
        time.sleep(0.002)


@FS
@given(case=fs_runs())
def test_the_writer_touches_only_its_own_files_and_keeps_rows_whole(small_fs, case):
    plants, events, rotate = case
    root, real_disk = small_fs
    base = os.path.join(root, "case")
    shutil.rmtree(base, ignore_errors=True)
    victim_dir = os.path.join(base, "victim")
    os.makedirs(os.path.join(victim_dir, "sub"))
    victim_file = os.path.join(victim_dir, "precious.txt")
    with open(victim_file, "w") as f:
        f.write("not telemetry\n")
    shared = os.path.join(base, "shared")  # P: like /tmp
    tel = os.path.join(shared, "tel")  # D
    os.makedirs(tel)
    for d in (shared, tel):
        os.chmod(d, 0o1777 if AS_ROOT else 0o755)
    for d in (shared, tel):
        with open(os.path.join(d, "bystander.txt"), "w") as f:
            f.write("leave me\n")
    foreign = set()
    for name, kind in plants.items():
        _plant(os.path.join(tel, name), kind, victim_file, victim_dir)
        if kind not in ("ours_rows", "ours_header"):
            foreign.add(os.path.join(tel, name))
    protected = {**_entries(victim_dir), **{p: v for p, v in _entries(tel).items() if p in foreign}}
    for d in (shared, tel):
        b = os.path.join(d, "bystander.txt")
        protected[b] = _entries(d)[b]
    filler = os.path.join(root, "filler")

    path = os.path.join(tel, "run.csv")
    w = TelemetryWriter(TelemetryConfig(rotate_mb=rotate, keep=50, batch_rows=10), path)
    w.retry_s = 0.0
    w.check_s = 0.0  # check the place with every batch: deterministic
    disk = _FailingDisk()
    if not real_disk:
        w._pwrite = disk
    removed: set[str] = set()  # entries the test itself removed
    rotated_rows_removed = 0
    try:
        with watchdog():
            w.open()
    except OSError as exc:
        count("filesystem", "clean_errors")
        assert "\n" not in str(exc) and (exc.filename or "").startswith(tel), repr(exc)
        events = []
        w = None
    else:
        count("filesystem", "accepted")
    k = 0
    try:
        for kind, n, room in events:
            if kind == "rows":
                for _ in range(n):
                    w.record(_fs_row(k))
                    k += 1
                if w._batch:  # hand over what is left, as close() would
                    w._queue.put(w._batch)
                    w.batches_queued += 1
                    w._batch = []
                _drained(w)
                continue
            _drained(w)
            if kind == "rm_file":  # (a planted one too: the name is then free again)
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(path)
                    removed.add(path)
                    foreign.discard(path)
            elif kind == "rm_lock":
                with contextlib.suppress(FileNotFoundError):
                    if path + ".lock" not in foreign:
                        os.unlink(path + ".lock")
            elif kind in ("rm_dir", "replant_dir"):
                if os.path.isdir(tel) and not os.path.islink(tel):
                    for p in _ours(tel, foreign):
                        if p != path:
                            rotated_rows_removed += len(_whole_rows(p))
                    removed |= set(_entries(tel))
                    foreign -= removed  # names there from now on are the writer's again
                    shutil.rmtree(tel)
                elif os.path.islink(tel):
                    os.unlink(tel)
                if kind == "replant_dir":  # the other user puts a link to the victim there
                    os.symlink(victim_dir, tel)
                    os.lchown(tel, OTHER, OTHER)
            elif kind == "plant":  # mid-run, at a free name: the next use must refuse it
                name = NAMES[n % len(NAMES)]
                at = os.path.join(tel, name)
                what = ("link_file", "hardlink", "fifo", "dangling")[room % 4]
                if os.path.isdir(tel) and not os.path.lexists(at):
                    _plant(at, what, victim_file, victim_dir)
                    foreign.add(at)
                    removed.discard(at)
                    protected[at] = _entries(tel)[at]
                    protected[victim_file] = _entries(victim_dir)[victim_file]  # its nlink
            elif kind == "full":
                if real_disk:
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(filler)
                    sv = os.statvfs(root)
                    free = sv.f_bavail * sv.f_frsize
                    with open(filler, "wb") as f, contextlib.suppress(OSError):
                        f.write(b"\0" * max(0, free - room))
                else:
                    disk.room = room
            elif kind == "space":
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(filler)
                disk.room = None
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(filler)
        if w is not None:
            with watchdog():
                w.close()
    # 1. nothing outside the writer's own files was written or removed
    now = {**_entries(victim_dir), **_entries(tel)} if os.path.isdir(victim_dir) else {}
    for d in (shared,):
        now.update(_entries(d))
    for p, before in protected.items():
        if p in removed:
            continue
        assert now.get(p) == before, f"{p} was changed or removed by the writer"
    if w is None:
        return
    # 2. whole rows only, as many as counted, each row once and in order within a file
    assert w.rows_written + w.rows_dropped + w.rows_rejected == w.rows_recorded == k
    found: list[int] = []
    if os.path.isdir(tel) and not os.path.islink(tel):
        for p in _ours(tel, foreign):
            rows = _whole_rows(p)
            assert rows == sorted(rows), p
            found += rows
    assert len(found) + rotated_rows_removed == w.rows_written, (w.error, found[:5])
    assert len(set(found)) == len(found)
