"""Telemetry: one CSV row per control cycle, written off the hot path.

The control thread only appends a tuple to a list (about 0.1 us) and, every ``batch_rows``
cycles, hands the list to a writer thread through a :class:`queue.SimpleQueue`. The writer
formats and writes whole batches, so it takes the GIL in short bursts right after a cycle,
while the control thread sleeps to its next deadline. (A thread that formats row by row takes the
GIL all the time and was measured to push a 100 Hz loop's median lateness to 8-12 ms; batches of
10 rows were harmless: see shared/notes/platform-facts.md and ``benchmarks/bench_loop.py``.)

Rows are not dropped while the writer keeps up: ``close()`` drains the queue, and
``rows_written`` counts the rows flushed to the file so a test can compare it with the cycles
run. The queue is bounded all the same (:data:`MAX_QUEUED_ROWS`, minutes of rows): a writer
stuck in a write that never returns (a hung network file system) must not grow the daemon's
memory without bound, so beyond it the control thread sheds whole batches, counted in
``rows_shed`` (and in ``rows_dropped`` after ``close()``). A write error
(disk full, device or directory gone, the file removed under the writer) is kept in ``error``
and counted in ``errors`` for the loop to report; the rows it cost are counted in
``rows_dropped``, and the writer reopens the file (appending) every ``RETRY_S`` until it works.
``rows_written + rows_dropped + rows_rejected == rows_recorded`` after ``close()``.

One writer per file: :meth:`TelemetryWriter.open` takes an advisory lock (``fcntl.flock``) on
``<file>.lock`` beside the file before anything is truncated or rotated, and holds it until
``close()``. A second daemon given the same path gets :class:`TelemetryBusy` (an OSError naming
the holder's PID) and starts nothing; the lock goes with the process, so a killed daemon leaves
no stale lock behind.

Files rotate by size (``run.csv``, ``run.1.csv``, ...), each with the header. The file is
flushed after a batch that comes ``flush_interval_s`` or more after the previous flush, after
``flush_interval_s`` without any batch, and on close: what the loop recorded is on disk within
about a second.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import os
import queue
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hal.params import param

#: Seconds between attempts to reopen the file after a write error.
RETRY_S = 5.0
#: Rows queued for the writer beyond which new batches are shed (5 minutes at 100 Hz).
MAX_QUEUED_ROWS = 30_000

#: The columns, with units in the names (SI; degrees at the rheostat; us for timing).
COLUMNS: tuple[str, ...] = (
    "t_s",  # cycle deadline on the loop's clock, s
    "cycle",  # cycle index on the time grid (skipped periods leave gaps)
    "h_m",  # deflection h = zs - zv (x1), m
    "h_dot_mps",  # estimated deflection rate h', m/s
    "zs_dot_est_mps",  # estimated seat absolute velocity (x2), m/s
    "seat_acc_mps2",  # measured seat acceleration zs'', m/s^2
    "base_acc_mps2",  # measured base acceleration zv'', m/s^2
    "u_n",  # desired force u = K X (Eq. 18), N
    "u_lim2_n",  # force at 0 Ohm (Eq. 22), N
    "branch",  # mapping branch (regenctl.runtime.control.mapping.Branch)
    "re_cmd_ohm",  # resistance wanted (Eq. 23-24), Ohm
    "angle_cmd_deg",  # rheostat angle commanded after the rate limit, deg
    "angle_meas_deg",  # rheostat angle measured, deg
    "current_a",  # current through Re, A
    "voltage_v",  # voltage across Re, V
    "power_w",  # harvested power P = Ue Ie, W
    "health",  # bit mask of unhealthy channels (bit i = hal.base.CHANNELS[i]); 0 = all OK
    "fault",  # 0 none, 1 read error, 2 unhealthy sample, 3 write error
    "lateness_us",  # wake-up lateness against the deadline, us
    "read_us",  # HAL read duration, us
    "compute_us",  # estimate + law + map duration, us
    "write_us",  # HAL write (rheostat command) duration, us
    "missed",  # periods skipped just before this cycle
    "u_dev_n",  # force the device gives at the commanded angle (model, Eq. 24 right side), N
)


@dataclass(frozen=True)
class TelemetryConfig:
    """Where and how the per-cycle rows are recorded."""

    enabled: bool = param(True, doc="record one CSV row per cycle")
    path: str = param("telemetry/regenctl.csv", doc="CSV file; rotated copies get .1, .2, ...")
    rotate_mb: float = param(
        100.0, unit="MB", lo=0.01, hi=1000.0, doc="rotate when a file exceeds this size"
    )
    keep: int = param(5, lo=0, hi=1000, doc="rotated files kept besides the current one")
    flush_interval_s: float = param(
        1.0, unit="s", lo=0.0, hi=1.0, doc="flush to disk at least this often"
    )
    batch_rows: int = param(10, lo=1, hi=1000, doc="rows handed to the writer thread at once")


_FMT = ",".join(
    "%d" if c in ("cycle", "branch", "health", "fault", "missed") else "%.9g" for c in COLUMNS
)


class TelemetryBusy(OSError):
    """Another process holds the telemetry file's lock (``errno.EBUSY``)."""


#: Character devices accepted as a telemetry path (nothing recorded / always full, for tests).
NULL_DEVICES = ("/dev/null", "/dev/full")


def check_writable_file(path: str | os.PathLike[str], what: str = "file") -> None:
    """Raise OSError (naming ``path``) unless a regular file can be created or appended there.

    Refused: a directory, a FIFO or device (opening one could block or write to hardware;
    :data:`NULL_DEVICES` excepted), a
    missing or non-directory parent that cannot be created, a place this process cannot
    write. Nothing is created or truncated. Used by the writer and by ``check-config``, so a
    file check-config passes is one start-up can use.
    """
    import stat

    p = Path(path)
    if not p.name:
        raise OSError(errno.EINVAL, f"{what} is empty or names a directory", str(path))
    try:
        if "\0" in os.fspath(path):
            raise ValueError("NUL")
        os.fsencode(path)
    except (ValueError, UnicodeError):
        raise OSError(
            errno.EINVAL,
            f"{what} is not a valid file name (NUL or unencodable character)",
            ascii(os.fspath(path)),
        ) from None
    try:
        st = os.stat(p)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        raise OSError(errno.ENOTDIR, f"{what}: a parent is not a directory", str(path)) from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError(errno.EISDIR, f"{what} is a directory", str(path))
        if stat.S_ISCHR(st.st_mode) and os.path.realpath(p) in NULL_DEVICES:
            return
        if not stat.S_ISREG(st.st_mode):
            raise OSError(errno.EINVAL, f"{what} is not a regular file (FIFO or device)", str(p))
        if not os.access(p, os.W_OK):
            raise PermissionError(errno.EACCES, f"{what} is not writable", str(path))
        return
    parent = p.parent
    while not parent.exists():  # the writer creates missing directories
        if parent == parent.parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        raise OSError(errno.ENOTDIR, f"{what}: {parent} is not a directory", str(path))
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PermissionError(errno.EACCES, f"{what}: cannot create files in {parent}", str(path))


def lock_path(path: str | os.PathLike[str]) -> Path:
    """The lock file beside telemetry file ``path`` (``run.csv`` -> ``run.csv.lock``)."""
    p = Path(path)
    return p.with_name(p.name + ".lock")


def acquire_lock(path: str | os.PathLike[str]) -> int:
    """Take the one-writer lock of telemetry file ``path``; return the lock's descriptor.

    The lock file holds the holder's PID (for the message a second instance prints). Raises
    :class:`TelemetryBusy` naming that PID when another process holds the lock, OSError when
    the lock file cannot be created.
    """
    lp = lock_path(path)
    fd = os.open(lp, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        holder = ""
        with contextlib.suppress(OSError, ValueError):
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        os.close(fd)
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            who = f"pid {holder}" if holder.isdigit() else "another process"
            raise TelemetryBusy(
                errno.EBUSY,
                f"telemetry file in use by another regenctl ({who} holds {lp.name}); "
                "give this instance its own --telemetry path",
                str(path),
            ) from None
        raise
    with contextlib.suppress(OSError):
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def release_lock(fd: int | None) -> None:
    """Drop a lock taken by :func:`acquire_lock` (the lock file stays: removing it races)."""
    if fd is None:
        return
    with contextlib.suppress(OSError):
        fcntl.flock(fd, fcntl.LOCK_UN)
    with contextlib.suppress(OSError):
        os.close(fd)


class TelemetryWriter:
    """Background CSV writer. ``record`` is called from the control thread only."""

    def __init__(self, config: TelemetryConfig, path: str | os.PathLike[str] | None = None):
        self.config = config
        self.path = Path(path if path is not None else config.path)
        self.rows_written = 0  # rows flushed to the file (durable as far as the OS goes)
        self.rows_recorded = 0  # rows handed over by the control thread
        self.rows_rejected = 0  # rows that could not be formatted (a bug upstream), skipped
        self.rows_dropped = 0  # rows lost to write errors or to a file removed while open
        self.rows_shed = 0  # rows the control thread shed: the writer was stuck (queue full)
        self.max_queued_rows = MAX_QUEUED_ROWS
        self.errors = 0  # write errors so far (the writer reopens the file after each)
        self._pending = 0  # rows written to the file object but not flushed yet
        self._rows_in_file = 0
        self._inode = 0
        self._retry_at = 0.0
        self.retry_s = RETRY_S
        self.error: BaseException | None = None  # the latest write error
        self._batch: list[Sequence[float]] = []
        self._queue: queue.SimpleQueue[list[Sequence[float]] | None] = queue.SimpleQueue()
        self._rotate_bytes = int(config.rotate_mb * 1e6)
        self._thread: threading.Thread | None = None
        self._file = None
        self._lock_fd: int | None = None

    # -- control-thread side ---------------------------------------------------------------
    def open(self) -> None:
        """Take the file's lock, create the directory and the file (with header), start the
        writer thread. Raises :class:`TelemetryBusy` when another writer holds the file."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        check_writable_file(self.path, "telemetry path")
        if os.path.realpath(self.path) not in NULL_DEVICES:  # no lock file in /dev
            self._lock_fd = acquire_lock(self.path)
        try:
            self._file = self._open_new()
        except BaseException:
            release_lock(self._lock_fd)
            self._lock_fd = None
            raise
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    def record(self, row: Sequence[float]) -> None:
        """Append one row (a tuple in :data:`COLUMNS` order). Never blocks."""
        batch = self._batch
        batch.append(row)
        self.rows_recorded += 1
        if len(batch) >= self.config.batch_rows:
            if self._queue.qsize() * self.config.batch_rows >= self.max_queued_rows:
                self.rows_shed += len(batch)  # the writer is stuck: bounded memory first
            else:
                self._queue.put(batch)
            self._batch = []

    def close(self) -> None:
        """Hand over the last rows, wait for the writer to drain, flush and close."""
        if self._thread is None:
            return
        if self._batch:
            self._queue.put(self._batch)
            self._batch = []
        self._queue.put(None)
        self._thread.join()
        self._thread = None
        self.rows_dropped += self.rows_shed  # one thread left: the counts can be merged
        self.rows_shed = 0
        release_lock(self._lock_fd)
        self._lock_fd = None

    def __enter__(self) -> TelemetryWriter:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writer-thread side ----------------------------------------------------------------
    def _open_new(self, append: bool = False):
        """Open the file (truncating it at the start of a run, appending after an error) and
        write the header when the file is empty."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        f = open(  # noqa: SIM115 - lives as long as the writer
            self.path, "a" if append else "w", buffering=1 << 16, encoding="ascii", newline=""
        )
        if f.tell() == 0:
            f.write(",".join(COLUMNS) + "\n")
        self._inode = os.fstat(f.fileno()).st_ino
        self._rows_in_file = 0
        return f

    def _rotate(self) -> None:
        assert self._file is not None
        self._flush()
        self._file.close()
        self._file = None
        keep = self.config.keep
        stem, suffix = self.path.stem, self.path.suffix
        if keep == 0:
            self.path.unlink(missing_ok=True)
        else:
            for i in range(keep, 0, -1):
                src = self.path if i == 1 else self.path.with_name(f"{stem}.{i - 1}{suffix}")
                if src.exists():
                    os.replace(src, self.path.with_name(f"{stem}.{i}{suffix}"))
        self._file = self._open_new()

    def _format(self, batch: list[Sequence[float]]) -> tuple[str, int]:
        """The batch as CSV text; a row that cannot be formatted is counted and skipped."""
        fmt = _FMT
        try:
            return "".join([fmt % row + "\n" for row in batch]), len(batch)
        except (TypeError, ValueError):
            lines = []
            for row in batch:
                try:
                    lines.append(fmt % row + "\n")
                except (TypeError, ValueError):
                    self.rows_rejected += 1
            return "".join(lines), len(lines)

    def _flush(self) -> None:
        """Flush to the OS; the rows written before it now count as written.

        Raises FileNotFoundError when the file was removed or replaced under the writer: the
        rows in it are unreachable, so they move from ``rows_written`` to ``rows_dropped``.
        """
        assert self._file is not None
        self._file.flush()
        try:
            gone = os.stat(self.path).st_ino != self._inode
        except FileNotFoundError:
            gone = True
        if gone:
            self.rows_written -= self._rows_in_file
            self.rows_dropped += self._rows_in_file + self._pending
            self._rows_in_file = self._pending = 0
            raise FileNotFoundError(
                errno.ENOENT, "telemetry file was removed or replaced while open", str(self.path)
            )
        self.rows_written += self._pending
        self._rows_in_file += self._pending
        self._pending = 0

    def _fail(self, exc: OSError, now: float) -> None:
        """A write failed: drop the unflushed rows, close, and retry in RETRY_S."""
        self.error = exc
        self.errors += 1
        self.rows_dropped += self._pending
        self._pending = 0
        if self._file is not None:
            # the buffer that failed to flush is what was just counted as dropped
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None
        self._retry_at = now + self.retry_s

    def _run(self) -> None:
        import time

        last_flush = time.monotonic()
        interval = self.config.flush_interval_s
        while True:
            try:
                batch = self._queue.get(timeout=interval if interval > 0 else None)
            except queue.Empty:  # nothing new for a while: make what we have durable
                batch = []
            if batch is None:
                break
            now = time.monotonic()
            if self._file is None:  # after an error: retry now and then, drop meanwhile
                if now >= self._retry_at:
                    try:
                        self._file = self._open_new(append=True)
                    except OSError as exc:
                        self._fail(exc, now)
                if self._file is None:
                    self.rows_dropped += len(batch)
                    continue
            try:
                if batch:
                    text, n = self._format(batch)
                    self._file.write(text)
                    self._pending += n
                if now - last_flush >= interval or not batch:
                    self._flush()
                    last_flush = now
                if self._file.tell() >= self._rotate_bytes:
                    self._rotate()
            except OSError as exc:  # disk full, device or directory gone
                self._fail(exc, now)
        if self._file is not None:
            try:
                self._flush()
                self._file.close()
            except OSError as exc:
                self._fail(exc, time.monotonic())
            self._file = None


#: Largest telemetry file :func:`read_telemetry` loads (bytes); a daemon's files rotate far below.
MAX_READ_BYTES = 2_000_000_000
#: The cycle numbers of a record may span at most this many periods per row (plus
#: :data:`MAX_EXTRA_PERIODS`): the analysis lays the rows on the cycle grid, and a huge jump
#: (a corrupted or hand-edited cycle) must not allocate terabytes.
MAX_PERIODS_PER_ROW = 10
MAX_EXTRA_PERIODS = 1_000_000
#: Largest cycle number accepted (2**53: exact in a float64).
MAX_CYCLE = 2**53
#: Largest magnitude of each numeric column (SI): far beyond any real seat, these only catch
#: corrupt data whose figures would overflow (a^4 in the VDV) and print as inf or NaN.
#: NaN and infinities are allowed outside ``t_s`` and ``cycle`` (a missing channel is NaN);
#: the analysis counts them as unhealthy samples.
COLUMN_LIMITS: dict[str, float] = {
    c: 1e10 if c == "t_s" else 1e6 if c.endswith("acc_mps2") else 1e12 if c.endswith("_us") else 1e9
    for c in COLUMNS
    if c not in ("cycle", "branch", "health", "fault", "missed")
}
#: Whole-number columns and their inclusive ranges.
INTEGER_COLUMNS: dict[str, tuple[int, int]] = {
    "cycle": (0, MAX_CYCLE),
    "branch": (-1000, 1000),
    "health": (0, 2**31 - 1),
    "fault": (0, 255),
    "missed": (0, MAX_CYCLE),
}


class TelemetryFileError(ValueError):
    """A telemetry file that cannot be analysed. ``str()`` gives ``<file>: [line N: ]<what>``."""


def _bad_line(name: str, rows: list[str], ncols: int, first_line: int) -> str:
    """Message for the first row that does not parse as ``ncols`` numbers."""
    for i, row in enumerate(rows):
        cells = row.rstrip("\r\n").split(",")
        if len(cells) != ncols:
            return f"line {first_line + i}: {len(cells)} cells, expected {ncols}"
        for j, cell in enumerate(cells):
            try:
                float(cell)
            except ValueError:
                return f"line {first_line + i}: column {j + 1}: not a number: {cell[:40]!r}"
            if "_" in cell or cell.strip() != cell:
                return f"line {first_line + i}: column {j + 1}: not a plain number: {cell[:40]!r}"
    return "cells that are not numbers"


def read_telemetry(path: str | os.PathLike[str], max_bytes: int = MAX_READ_BYTES):
    """Load a telemetry CSV as a dict of float64 numpy arrays keyed by column name.

    A last line cut short (the daemon was killed or lost power mid-write) is dropped, so a
    record is readable up to its last complete row. Everything else that is wrong is an error
    (:class:`TelemetryFileError`, a ValueError naming the file and the line), never a silent
    substitution: not a regular file (a directory, FIFO or device), larger than ``max_bytes``,
    missing or repeated columns, no rows, a repeated header (two records joined), a cell that is
    not a plain number, ``t_s`` or ``cycle`` not finite or not strictly increasing (time running
    backwards), a whole-number column with a fraction or out of range, a finite value beyond
    :data:`COLUMN_LIMITS`, cycle numbers spanning far more periods than there are rows.
    """
    import stat

    import numpy as np

    name = os.fspath(path)

    def fail(what: str) -> TelemetryFileError:
        return TelemetryFileError(f"{name}: {what}")

    try:
        fd = os.open(name, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise fail("no such file") from None
    except OSError as exc:
        raise fail(f"cannot read: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO, socket or device"
            raise fail(f"not a regular file ({kind})")
        if st.st_size > max_bytes:
            raise fail(f"{st.st_size} bytes, more than the {max_bytes} read at once")
        with os.fdopen(fd, "rb", closefd=True) as f:
            fd = -1
            raw = f.read(max_bytes + 1)
    except OSError as exc:
        raise fail(f"cannot read: {exc.strerror or exc}") from None
    finally:
        if fd >= 0:
            os.close(fd)
    if len(raw) > max_bytes:
        raise fail(f"more than the {max_bytes} bytes read at once")
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise fail(f"line {line}: not ASCII text (byte {exc.start})") from None
    del raw
    lines = text.splitlines(keepends=True)
    del text
    header = lines[0].strip().split(",") if lines else []
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise fail(
            "not a regenctl telemetry file (missing columns: "
            f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''})"
        )
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise fail(f"column {dup[0]!r} appears twice in the header")
    ncols = len(header)
    rows = lines[1:]
    del lines
    if rows and (not rows[-1].endswith("\n") or rows[-1].count(",") != ncols - 1):
        rows = rows[:-1]
    if not rows:
        raise fail("telemetry file has no rows")
    head = header[0] + ","
    for i, row in enumerate(rows):
        if row.startswith(head) or row.strip() == "":
            what = "empty line" if row.strip() == "" else "repeated header (two records joined?)"
            raise fail(f"line {i + 2}: {what}")
    try:
        data = np.loadtxt(rows, delimiter=",", dtype=float, ndmin=2, comments=None)
        if data.shape[1] != ncols:
            raise ValueError("column count")
    except ValueError:
        raise fail(_bad_line(name, rows, ncols, 2)) from None
    if any("_" in r for r in rows):  # numpy may read 1_000 as 1000; a writer never writes it
        raise fail(_bad_line(name, rows, ncols, 2))
    del rows
    out = {col: np.ascontiguousarray(data[:, j]) for j, col in enumerate(header)}
    del data
    n = out["t_s"].size

    def first(mask: np.ndarray) -> int:
        return int(np.flatnonzero(mask)[0]) + 2  # file line number of the first True

    for col in ("t_s", "cycle"):
        bad = ~np.isfinite(out[col])
        if bad.any():
            raise fail(f"line {first(bad)}: {col} is not finite")
    for col, lim in COLUMN_LIMITS.items():
        x = out.get(col)
        if x is None:
            continue
        with np.errstate(invalid="ignore"):
            bad = np.isfinite(x) & (np.abs(x) > lim)
        if bad.any():
            i = first(bad)
            raise fail(f"line {i}: {col} = {x[i - 2]:g} is out of range (|x| <= {lim:g})")
    for col, (lo, hi) in INTEGER_COLUMNS.items():
        x = out.get(col)
        if x is None:
            continue
        fin = np.isfinite(x)
        with np.errstate(invalid="ignore"):
            bad = fin & ((x != np.round(x)) | (x < lo) | (x > hi))
        bad |= ~fin
        if bad.any():
            i = first(bad)
            raise fail(f"line {i}: {col} = {x[i - 2]:.9g} is not a whole number in [{lo}, {hi}]")
    if n > 1:
        for col in ("t_s", "cycle"):
            back = np.diff(out[col]) <= 0
            if back.any():
                i = first(back) + 1
                raise fail(
                    f"line {i}: {col} does not increase ({out[col][i - 3]:.9g} then "
                    f"{out[col][i - 2]:.9g}): time runs backwards or rows repeat"
                )
        span = out["cycle"][-1] - out["cycle"][0] + 1
        if span > MAX_PERIODS_PER_ROW * n + MAX_EXTRA_PERIODS:
            jump = int(np.argmax(np.diff(out["cycle"]))) + 3
            raise fail(
                f"cycle numbers span {span:.0f} periods for {n} rows (largest jump at line "
                f"{jump}): not a continuous record"
            )
    return out


def replace_path(config: TelemetryConfig, path: str | None) -> TelemetryConfig:
    """``config`` with its path replaced (``None`` keeps it; ``""`` disables telemetry)."""
    if path is None:
        return config
    if path == "":
        return dataclasses.replace(config, enabled=False)
    return dataclasses.replace(config, path=path, enabled=True)
