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
from regenctl.runtime.telemetry.schema import COLUMNS, ROW_FORMAT

#: Seconds between attempts to reopen the file after a write error.
RETRY_S = 5.0
#: Rows queued for the writer beyond which new batches are shed (5 minutes at 100 Hz).
MAX_QUEUED_ROWS = 30_000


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
        fmt = ROW_FORMAT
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


def replace_path(config: TelemetryConfig, path: str | None) -> TelemetryConfig:
    """``config`` with its path replaced (``None`` keeps it; ``""`` disables telemetry)."""
    if path is None:
        return config
    if path == "":
        return dataclasses.replace(config, enabled=False)
    return dataclasses.replace(config, path=path, enabled=True)
