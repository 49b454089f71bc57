"""Telemetry: one CSV row per control cycle, written off the hot path, never over a run.

The control thread only appends a tuple to a list (about 0.1 us) and, every ``batch_rows``
cycles, hands the list to a writer thread through a :class:`queue.SimpleQueue`. The writer
formats and writes whole batches, so it takes the GIL in short bursts right after a cycle,
while the control thread sleeps to its next deadline. (A thread that formats row by row takes the
GIL all the time and was measured to push a 100 Hz loop's median lateness to 8-12 ms; batches of
10 rows were harmless: see shared/notes/platform-facts.md and ``benchmarks/bench_loop.py``.)

**Every batch goes to the OS as it comes** (one ``pwrite``, no buffer in the process; a writer
that fell behind joins the batches waiting, up to :data:`COALESCE_ROWS` rows, into one write),
so what a killed, crashed or watchdog-restarted daemon recorded is in the file up to its last
batch. The control thread's side is as before: ``record`` appends a tuple.

**No run is overwritten.** A file is never truncated once it holds rows. At the start of a run,
a file at the path that holds rows (the run before: stopped, killed, crashed) is rotated aside
like a full one (``run.csv`` -> ``run.1.csv`` -> ``run.2.csv`` ..., at most ``keep`` of them) and
the run gets a new file; a file holding nothing but (part of) the header is reused. Files rotate
by size (``rotate_mb``) as well, each with the header. So the live run is always ``run.csv``, the
newest rotated file ``run.1.csv`` ends where the previous file stopped (after a restart: at the
crash), and the disk holds at most ``keep + 1`` files of about ``rotate_mb`` each.
:attr:`TelemetryWriter.previous_run` names where the start put the run before.

**Rows whole, or not at all.** The writer keeps the offset of the last complete row it wrote.
A write that fails part way (a full disk) keeps the complete rows that landed, cuts the file back
to the last of them (``ftruncate``), and counts the rest as dropped; should the cut fail too, the
next write cuts first. So a torn row cannot be glued to the next one, and ``rows_written`` is
the number of complete rows in the files. (A torn row can only remain at the end of a file whose
daemon died mid-write; :func:`~regenctl.runtime.telemetry.reader.read_telemetry` skips it with a
warning.)

**Only its own files** (:mod:`hal.files`). The directory is walked and checked once per (re)open
(not a link another user planted, owned by us or root, not writable by others unless sticky) and
held by a descriptor; every file is created, opened, renamed and removed relative to it, never
following a link, and only when it is a regular file with one link (owned by us in a shared
directory). A link, FIFO, device or another user's file at ``run.csv``, at a rotated name or at
the ``.lock`` is refused with one line (:class:`~hal.files.UnsafePath`) and left as it is: the
daemon never creates a link, so one at its own names was put there by someone else, and neither
writing through it nor removing it is the daemon's decision to make. A rotated name refused in
mid-run postpones the rotation (the live file grows on; the error is reported), no row is lost.

**One writer per file.** :meth:`TelemetryWriter.open` takes an advisory lock (``flock``) on
``<file>.lock`` beside the file (it holds the PID, for the message a second instance prints)
before anything is rotated, and a ``flock`` on the live file itself. A second daemon given the
same path gets :class:`TelemetryBusy` naming the holder's PID and starts nothing. Whenever the
writer reopens (the file or its directory removed, the directory replaced), it takes both locks
again in the directory it then writes, so a second daemon cannot slip in through a recreated
directory; if one did meanwhile, this writer stops writing (``TelemetryBusy`` as its error) and
leaves that file alone. The locks go with the process: a killed daemon leaves none behind.

Counts: ``rows_written`` (complete rows in the files), ``rows_dropped`` (lost to write errors,
to a file removed while open, or shed), ``rows_rejected`` (could not be formatted), and
``rows_written + rows_dropped + rows_rejected == rows_recorded`` after ``close()``. The queue is
bounded (:data:`MAX_QUEUED_ROWS`, minutes of rows): a writer stuck in a write that never returns
(a hung network file system) must not grow the daemon's memory without bound, so beyond it the
control thread sheds whole batches, counted in ``rows_shed`` (and in ``rows_dropped`` after
``close()``). A write error (disk full, device or directory gone) is kept in ``error`` and counted
in ``errors`` for the loop to report; rows are dropped (counted) until the writer tries again
``RETRY_S`` later. The writer checks every ``flush_interval_s`` (and when idle) that its file
and directory are still at the path, and syncs the file to the device at rotation and close.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import os
import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hal import files
from hal.params import param
from regenctl.runtime.telemetry.schema import COLUMNS, ROW_FORMAT

#: Seconds between attempts to write again after a write error.
RETRY_S = 5.0
#: Rows queued for the writer beyond which new batches are shed (5 minutes at 100 Hz).
MAX_QUEUED_ROWS = 30_000
#: Rows the writer thread joins into one write when batches wait in the queue (a writer
#: behind, as in a flood of rows; at 100 Hz each batch is written alone). A file may exceed
#: ``rotate_mb`` by one write.
COALESCE_ROWS = 250
#: The first line of every telemetry file.
HEADER = (",".join(COLUMNS) + "\n").encode("ascii")


@dataclass(frozen=True)
class TelemetryConfig:
    """Where and how the per-cycle rows are recorded."""

    enabled: bool = param(True, doc="record one CSV row per cycle")
    path: str = param("telemetry/regenctl.csv", doc="CSV file; rotated copies get .1, .2, ...")
    rotate_mb: float = param(
        100.0, unit="MB", lo=0.01, hi=1000.0, doc="rotate when a file exceeds this size"
    )
    keep: int = param(
        5,
        lo=1,
        hi=1000,
        doc="rotated files kept besides the current one (at least 1: a restart rotates the "
        "run before aside, it never truncates it)",
    )
    flush_interval_s: float = param(
        1.0, unit="s", lo=0.0, hi=1.0, doc="check the file is still in place at least this often"
    )
    batch_rows: int = param(10, lo=1, hi=1000, doc="rows handed to the writer thread at once")


class TelemetryBusy(OSError):
    """Another process holds the telemetry file's lock (``errno.EBUSY``)."""


#: Character devices accepted as a telemetry path, named literally (nothing recorded / always
#: full, for tests): no lock, no rotation.
NULL_DEVICES = ("/dev/null", "/dev/full")


def _is_null_device(path: str | os.PathLike[str]) -> bool:
    return os.path.normpath(os.fspath(path)) in NULL_DEVICES


def rotated_name(name: str, i: int) -> str:
    """The ``i``-th rotated copy of file name ``name`` (``run.csv``, 2 -> ``run.2.csv``)."""
    p = Path(name)
    return f"{p.stem}.{i}{p.suffix}"


def lock_path(path: str | os.PathLike[str]) -> Path:
    """The lock file beside telemetry file ``path`` (``run.csv`` -> ``run.csv.lock``)."""
    p = Path(path)
    return p.with_name(p.name + ".lock")


def check_writable_file(path: str | os.PathLike[str], what: str = "file") -> None:
    """Raise OSError (naming ``path``) unless the daemon may create or append to a regular file
    there under the rules of :mod:`hal.files`.

    Refused: an empty name or one naming a directory, a NUL or unencodable character; a
    directory on the way that another user could control (a link planted in a shared directory,
    owned by another user, writable by group or others and not sticky), a parent that is not a
    directory; at the name itself a directory, FIFO, device, link, a file with several hard
    links or, in a shared directory, another user's file; a place this process cannot write.
    :data:`NULL_DEVICES` are accepted. Nothing is created or truncated. Used by ``check-config``
    and ``run`` (through :func:`regenctl.runtime.config.check_paths`), so a file check-config
    passes is one start-up can use.
    """
    check_names(path, [], what)


def check_names(path: str | os.PathLike[str], siblings: Sequence[str], what: str) -> None:
    """:func:`check_writable_file` for ``path`` and for ``siblings``, other names in the same
    directory the daemon would create, rename or remove (rotated copies, the lock)."""
    p = os.fspath(path)
    if _is_null_device(p):
        return
    try:
        folder, name = files.split(p)
    except files.FileRefused as exc:
        raise files.FileRefused(exc.errno, f"{what} {exc.strerror}", p) from None
    d, missing = files.walk(folder)
    with d:
        if not os.access(".", os.W_OK | os.X_OK, dir_fd=d.fd):
            raise PermissionError(
                errno.EACCES, f"{what}: cannot create files in {d.path_walked}", p
            )
        if missing:
            return  # made at start-up, by this process: nothing in them yet
        for n in (name, *siblings):
            d.own(n)


def check_telemetry_path(path: str | os.PathLike[str], keep: int) -> None:
    """:func:`check_names` for a telemetry file: the file, its ``keep`` rotated copies and its
    lock file (what :class:`TelemetryWriter` will touch)."""
    name = Path(path).name
    siblings = [rotated_name(name, i) for i in range(1, keep + 1)] + [name + ".lock"]
    check_names(path, siblings, "telemetry path")


def _busy(path: Path, holder: str | int | None, what: str) -> TelemetryBusy:
    who = f"pid {holder}" if str(holder or "").isdigit() else "another process"
    return TelemetryBusy(
        errno.EBUSY,
        f"telemetry file in use by another regenctl ({who} holds {what}); "
        "give this instance its own --telemetry path",
        str(path),
    )


def _flock(fd: int) -> bool:
    """Take an exclusive ``flock`` without waiting; False when another holds it."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return False
        raise
    return True


def _ident(st: os.stat_result) -> tuple[int, int]:
    return st.st_dev, st.st_ino


def _close(fd: int | None) -> None:
    if fd is not None:
        with contextlib.suppress(OSError):
            os.close(fd)


class TelemetryWriter:
    """Background CSV writer. ``record`` is called from the control thread only."""

    def __init__(self, config: TelemetryConfig, path: str | os.PathLike[str] | None = None):
        self.config = config
        self.path = Path(path if path is not None else config.path)
        self.rows_written = 0  # complete rows in the files (handed to the OS)
        self.rows_recorded = 0  # rows handed over by the control thread
        self.rows_rejected = 0  # rows that could not be formatted (a bug upstream), skipped
        self.rows_dropped = 0  # rows lost to write errors or to a file removed while open
        self.rows_shed = 0  # rows the control thread shed: the writer was stuck (queue full)
        self.max_queued_rows = MAX_QUEUED_ROWS
        self.batches_queued = 0  # batches handed to the writer thread (control thread)
        self.batches_done = 0  # batches the writer thread has finished with (writer thread)
        self.errors = 0  # write errors so far (the writer tries again after each)
        self.error: BaseException | None = None  # the latest write error
        self.retry_s = RETRY_S
        #: Seconds between checks that the file is still in place (``flush_interval_s``).
        self.check_s = config.flush_interval_s
        #: Where :meth:`open` rotated the run before (a file at the path holding rows), or None.
        self.previous_run: Path | None = None
        self._batch: list[Sequence[float]] = []
        self._queue: queue.SimpleQueue[list[Sequence[float]] | None] = queue.SimpleQueue()
        self._rotate_bytes = int(config.rotate_mb * 1e6)
        self._thread: threading.Thread | None = None
        # writer-thread state (open() sets it up before the thread starts)
        self._null = False  # a NULL_DEVICES path: plain writes, nothing else
        self._dir: files.Directory | None = None  # the checked directory, held open
        self._fd: int | None = None  # the live file
        self._ident: tuple[int, int] | None = None  # (st_dev, st_ino) of the live file
        self._offset = 0  # end of the last complete row in the live file (bytes)
        self._torn = False  # bytes past _offset may be in the file: cut them before writing
        self._rows_in_file = 0  # rows written to the live file (lost with it if it is removed)
        self._lock_fd: int | None = None
        self._lock_ident: tuple[int, int] | None = None
        self._retry_at = 0.0  # after a write error: rows are dropped until then
        self._rotate_retry_at = 0.0  # after a refused rotation: appending goes on until then
        self._pwrite = os.pwrite  # (the one write call; a seam for fault injection in tests)

    # -- control-thread side ---------------------------------------------------------------
    def open(self) -> None:
        """Check the directory, take the locks, rotate a previous run aside, create the file
        (with header), start the writer thread. Raises :class:`TelemetryBusy` when another
        writer holds the file, :class:`hal.files.UnsafePath` for a path it will not write
        through, OSError for the rest."""
        if _is_null_device(self.path):
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CLOEXEC | os.O_NOCTTY)
            self._null = True
        else:
            try:
                self._acquire(starting=True)
            except BaseException:
                self._finish()  # the lock, if it was taken, and the directory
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
                self.batches_queued += 1
            self._batch = []

    def close(self) -> None:
        """Hand over the last rows, wait for the writer to drain, sync and close."""
        if self._thread is None:
            return
        if self._batch:
            self._queue.put(self._batch)
            self.batches_queued += 1
            self._batch = []
        self._queue.put(None)
        self._thread.join()
        self._thread = None
        self.rows_dropped += self.rows_shed  # one thread left: the counts can be merged
        self.rows_shed = 0

    def __enter__(self) -> TelemetryWriter:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the place: directory, locks, live file --------------------------------------------
    def _acquire(self, starting: bool) -> None:
        """(Re)open the live file: walk and check the directory, take the locks there, rotate
        a foreign run aside, open or create the file. On failure nothing changes but what was
        rotated aside (old state is kept for the caller to drop)."""
        folder, name = files.split(self.path)
        d = files.open_directory(folder, create=True)
        try:
            self._take_lock(d, name + ".lock")
            fd, ident, offset, rows = self._open_live(d, name, starting)
        except BaseException:
            if self._dir is not d:
                d.close()
            raise
        _close(self._fd)
        if self._dir is not None and self._dir is not d:
            self._dir.close()
        self._dir, self._fd, self._ident, self._offset = d, fd, ident, offset
        self._rows_in_file = rows
        self._torn = False

    def _take_lock(self, d: files.Directory, lname: str) -> None:
        """Hold the ``flock`` on ``lname`` in ``d``: keep the one held while it is still that
        entry, else take the entry there now (:class:`TelemetryBusy` when another has it)."""
        if self._lock_fd is not None:
            st = d.entry(lname)
            if st is not None and _ident(st) == self._lock_ident:
                return
        for _ in range(5):
            opened = d.open(lname, os.O_RDWR)
            if opened is None:
                try:
                    fd = d.create(lname, os.O_RDWR, 0o644)
                except FileExistsError:
                    continue
                st = os.fstat(fd)
            else:
                fd, st = opened
            try:
                if not _flock(fd):
                    holder = ""
                    with contextlib.suppress(OSError, ValueError):
                        holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
                    raise _busy(self.path, holder, lname)
                now = d.entry(lname)
                if now is None or _ident(now) != _ident(st):  # rotated or removed meanwhile
                    _close(fd)
                    continue
                with contextlib.suppress(OSError):
                    os.ftruncate(fd, 0)
                    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            except BaseException:
                _close(fd)
                raise
            _close(self._lock_fd)  # the old one (its entry is gone or replaced)
            self._lock_fd, self._lock_ident = fd, _ident(st)
            return
        raise OSError(errno.EAGAIN, "lock file kept changing while being taken", str(self.path))

    def _open_live(
        self, d: files.Directory, name: str, starting: bool
    ) -> tuple[int, tuple[int, int], int, int]:
        """Open or create the live file ``name`` in ``d`` and lock it; return (fd, identity,
        committed offset, rows already counted in it). A file holding rows that is not this
        writer's own is rotated aside first, never truncated."""
        for _ in range(5):
            opened = d.open(name, os.O_RDWR)
            if opened is None:
                try:
                    fd = d.create(name, os.O_RDWR, 0o644)
                except FileExistsError:
                    continue
                st, created = os.fstat(fd), True
            else:
                (fd, st), created = opened, False
            try:
                if not _flock(fd):
                    raise _busy(self.path, files.lock_holder(fd), name)
                now = d.entry(name)
                if now is None or _ident(now) != _ident(st):
                    _close(fd)
                    continue
                size = os.fstat(fd).st_size
                if not created and _ident(st) == self._ident:  # our own, found again
                    if size != self._offset:
                        os.ftruncate(fd, self._offset)  # a torn row past the last whole one
                    return fd, _ident(st), self._offset, self._rows_in_file
                if not created and self._holds_rows(fd, size):
                    moved = self._shift(d, name)
                    if starting and moved:
                        self.previous_run = self.path.with_name(rotated_name(name, 1))
                    _close(fd)
                    continue
                if size:  # nothing but (part of) a header: start it again
                    os.ftruncate(fd, 0)
                self._write_all(fd, HEADER, 0)
                return fd, _ident(st), len(HEADER), 0
            except BaseException:
                _close(fd)
                raise
        raise OSError(errno.EAGAIN, "telemetry file kept changing while opened", str(self.path))

    @staticmethod
    def _holds_rows(fd: int, size: int) -> bool:
        """Whether a file holds anything beyond (a prefix of) the header: then it is kept."""
        if size > len(HEADER):
            return True
        return os.pread(fd, size, 0) != HEADER[:size]

    def _shift(self, d: files.Directory, name: str) -> bool:
        """Rotate: ``name`` -> ``.1`` -> ``.2`` ... -> ``.keep`` (the oldest replaced). Every name
        is checked first, so a refused one (UnsafePath) moves nothing. True if ``name`` moved."""
        names = [name] + [rotated_name(name, i) for i in range(1, self.config.keep + 1)]
        for n in names:
            d.own(n)
        for i in range(len(names) - 1, 0, -1):
            d.rename(names[i - 1], names[i])
        return d.entry(name) is None

    def _check_place(self, now: float) -> None:
        """Is the live file still at the path, in the directory we hold, under our lock? A file
        removed or replaced loses its rows (moved from written to dropped) and is recreated at
        once; a directory no longer at the path (removed, replaced, renamed) is walked again."""
        if self._null or self._fd is None or self._dir is None:
            return
        name = self.path.name
        try:
            st = self._dir.entry(name)
        except OSError:
            st = None
        if st is None or _ident(st) != self._ident or st.st_size < self._offset:
            # removed, replaced, or cut short by someone else: its rows are gone
            self.rows_written -= self._rows_in_file
            self.rows_dropped += self._rows_in_file
            self._rows_in_file = 0
            _close(self._fd)
            self._fd = None
            self._ident = None
            self._note(
                FileNotFoundError(
                    errno.ENOENT,
                    "telemetry file was removed or replaced while open",
                    str(self.path),
                )
            )
            self._retry_at = now  # recreate it with the next batch
            return
        if not self._dir.still_at_path():
            _close(self._fd)  # its rows stay where the directory went: still written
            self._fd = None
            self._note(
                FileNotFoundError(
                    errno.ENOENT,
                    "telemetry directory was moved or replaced while open",
                    str(self.path),
                )
            )
            self._retry_at = now
            return
        try:
            self._take_lock(self._dir, name + ".lock")  # the .lock removed: take it again
        except OSError as exc:
            self._note(exc)

    # -- writer-thread side ----------------------------------------------------------------
    def _note(self, exc: BaseException) -> None:
        self.error = exc
        self.errors += 1

    def _fail(self, exc: OSError, now: float) -> None:
        """A write failed: report it, drop rows until RETRY_S from now."""
        self._note(exc)
        self._retry_at = now + self.retry_s

    def _format(self, batch: list[Sequence[float]]) -> tuple[bytes, int]:
        """The batch as CSV bytes; a row that cannot be formatted is counted and skipped."""
        fmt = ROW_FORMAT
        try:
            text, n = "".join([fmt % row + "\n" for row in batch]), len(batch)
        except (TypeError, ValueError):
            lines = []
            for row in batch:
                try:
                    lines.append(fmt % row + "\n")
                except (TypeError, ValueError):
                    self.rows_rejected += 1
            text, n = "".join(lines), len(lines)
        try:
            return text.encode("ascii"), n
        except UnicodeEncodeError:  # cannot come from numbers; counted like any bad row
            self.rows_rejected += n
            return b"", 0

    def _write_all(self, fd: int, data: bytes, offset: int) -> int:
        """Write ``data`` at ``offset``; return the bytes written before an error (then raised
        as ``exc.written``-carrying OSError) or ``len(data)``."""
        done = 0
        view = memoryview(data)
        while done < len(data):
            try:
                n = self._pwrite(fd, view[done:], offset + done)
            except OSError as exc:
                exc.written = done  # type: ignore[attr-defined]
                raise
            if n <= 0:
                exc = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.path))
                exc.written = done  # type: ignore[attr-defined]
                raise exc
            done += n
        return done

    def _append(self, data: bytes, n: int, now: float) -> None:
        """Write ``n`` rows (``data``) after the last complete row, or count them dropped."""
        if now < self._retry_at:  # after an error: drop until the next attempt
            self.rows_dropped += n
            return
        if self._null:
            if n:
                try:
                    os.write(self._fd, data)  # type: ignore[arg-type]
                    self.rows_written += n
                except OSError as exc:
                    self.rows_dropped += n
                    self._fail(exc, now)
            return
        if self._fd is None:
            try:
                self._acquire(starting=False)
            except OSError as exc:
                self.rows_dropped += n
                self._fail(exc, now)
                return
        fd = self._fd
        assert fd is not None
        try:
            if self._torn:  # a failed write left bytes past the last whole row: cut them
                os.ftruncate(fd, self._offset)
                self._torn = False
            if n:
                self._write_all(fd, data, self._offset)
        except OSError as exc:
            written = getattr(exc, "written", 0)
            whole = data.rfind(b"\n", 0, written) + 1  # bytes of the complete rows that landed
            rows = data.count(b"\n", 0, whole)
            if written > whole:  # a torn row: cut it now, or before the next write
                self._torn = True
                with contextlib.suppress(OSError):
                    os.ftruncate(fd, self._offset + whole)
                    self._torn = False
            self._offset += whole
            self.rows_written += rows
            self._rows_in_file += rows
            self.rows_dropped += n - rows
            self._fail(exc, now)
            return
        self._offset += len(data)
        self.rows_written += n
        self._rows_in_file += n

    def _maybe_rotate(self, now: float) -> None:
        if (
            self._null
            or self._fd is None
            or self._offset < self._rotate_bytes
            or now < self._rotate_retry_at
        ):
            return
        d, name, old = self._dir, self.path.name, self._fd
        assert d is not None
        with contextlib.suppress(OSError):
            os.fdatasync(old)
        try:
            self._shift(d, name)
        except OSError as exc:  # a foreign name in the way: grow on, say so, try again later
            self._note(exc)
            self._rotate_retry_at = now + self.retry_s
            return
        try:
            fd, ident, offset, rows = self._open_live(d, name, starting=False)
        except OSError as exc:
            _close(old)
            self._fd = None
            self._fail(exc, now)
            return
        _close(old)
        self._fd, self._ident, self._offset, self._rows_in_file = fd, ident, offset, rows
        self._torn = False

    def _run(self) -> None:
        last_check = time.monotonic()
        while True:
            interval = self.check_s
            try:
                batch = self._queue.get(timeout=interval if interval > 0 else None)
            except queue.Empty:  # nothing new for a while: check the file is still there
                batch = []
            if batch is None:
                break
            taken = 1 if batch else 0
            while batch and len(batch) < COALESCE_ROWS:  # behind: one write for what waits
                try:
                    more = self._queue.get_nowait()
                except queue.Empty:
                    break
                if more is None:
                    self._queue.put(None)  # the end: after this write
                    break
                batch = batch + more
                taken += 1
            now = time.monotonic()
            data, n = self._format(batch) if batch else (b"", 0)
            if not batch or now - last_check >= self.check_s:
                self._check_place(now)
                last_check = now
            self._append(data, n, now)
            self._maybe_rotate(now)
            self.batches_done += taken
        self._finish()

    def _finish(self) -> None:
        """At close: a last check of the file, sync it to the device, release everything."""
        self._check_place(time.monotonic())
        if self._fd is not None and not self._null:
            try:
                os.fsync(self._fd)
            except OSError as exc:
                self._note(exc)
        _close(self._fd)
        self._fd = None
        _close(self._lock_fd)
        self._lock_fd = None
        if self._dir is not None:
            self._dir.close()
            self._dir = None


def replace_path(config: TelemetryConfig, path: str | None) -> TelemetryConfig:
    """``config`` with its path replaced (``None`` keeps it; ``""`` disables telemetry)."""
    if path is None:
        return config
    if path == "":
        return dataclasses.replace(config, enabled=False)
    return dataclasses.replace(config, path=path, enabled=True)
