"""Telemetry: one CSV row per control cycle, written off the hot path.

The control thread only appends a tuple to a list (about 0.1 us) and, every ``batch_rows``
cycles, hands the list to a writer thread through a :class:`queue.SimpleQueue`. The writer
formats and writes whole batches, so it takes the GIL in short bursts right after a cycle,
while the control thread sleeps to its next deadline. (A thread that formats row by row takes the
GIL all the time and was measured to push a 100 Hz loop's median lateness to 8-12 ms; batches of
10 rows were harmless: see shared/notes/platform-facts.md and ``benchmarks/bench_loop.py``.)

Rows are never dropped: the queue is unbounded, ``close()`` drains it, and ``rows_written``
counts the rows flushed to the file so a test can compare it with the cycles run. A write error
(disk full, device or directory gone, the file removed under the writer) is kept in ``error``
and counted in ``errors`` for the loop to report; the rows it cost are counted in
``rows_dropped``, and the writer reopens the file (appending) every ``RETRY_S`` until it works.
``rows_written + rows_dropped + rows_rejected == rows_recorded`` after ``close()``.

Files rotate by size (``run.csv``, ``run.1.csv``, ...), each with the header. The file is
flushed after a batch that comes ``flush_interval_s`` or more after the previous flush, after
``flush_interval_s`` without any batch, and on close: what the loop recorded is on disk within
about a second.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import os
import queue
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hal.params import param

#: Seconds between attempts to reopen the file after a write error.
RETRY_S = 5.0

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
    "branch",  # mapping branch (regenctl.control.mapping.Branch)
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
    rotate_mb: float = param(100.0, unit="MB", lo=0.01, doc="rotate when a file exceeds this size")
    keep: int = param(5, lo=0, hi=1000, doc="rotated files kept besides the current one")
    flush_interval_s: float = param(
        1.0, unit="s", lo=0.0, hi=1.0, doc="flush to disk at least this often"
    )
    batch_rows: int = param(10, lo=1, hi=1000, doc="rows handed to the writer thread at once")


_FMT = ",".join(
    "%d" if c in ("cycle", "branch", "health", "fault", "missed") else "%.9g" for c in COLUMNS
)


class TelemetryWriter:
    """Background CSV writer. ``record`` is called from the control thread only."""

    def __init__(self, config: TelemetryConfig, path: str | os.PathLike[str] | None = None):
        self.config = config
        self.path = Path(path if path is not None else config.path)
        self.rows_written = 0  # rows flushed to the file (durable as far as the OS goes)
        self.rows_recorded = 0  # rows handed over by the control thread
        self.rows_rejected = 0  # rows that could not be formatted (a bug upstream), skipped
        self.rows_dropped = 0  # rows lost to write errors or to a file removed while open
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

    # -- control-thread side ---------------------------------------------------------------
    def open(self) -> None:
        """Create the directory and the file (with header), start the writer thread."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self._open_new()
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    def record(self, row: Sequence[float]) -> None:
        """Append one row (a tuple in :data:`COLUMNS` order). Never blocks."""
        batch = self._batch
        batch.append(row)
        self.rows_recorded += 1
        if len(batch) >= self.config.batch_rows:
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


def read_telemetry(path: str | os.PathLike[str]):
    """Load a telemetry CSV as a dict of float64 numpy arrays keyed by column name.

    A last line cut short (the daemon was killed or lost power mid-write) is dropped, so a
    record is readable up to its last complete row. Raises ValueError naming the file when it is not
    a regenctl telemetry file (missing columns, no rows, cells that are not numbers).
    """
    import warnings

    import numpy as np

    name = os.fspath(path)
    with open(path, encoding="ascii", errors="replace") as f:
        lines = f.read().splitlines(keepends=True)
    header = lines[0].strip().split(",") if lines else []
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise ValueError(
            f"{name}: not a regenctl telemetry file (missing columns: "
            f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''})"
        )
    rows = lines[1:]
    if rows and (not rows[-1].endswith("\n") or rows[-1].count(",") != len(header) - 1):
        rows = rows[:-1]
    if not rows:
        raise ValueError(f"{name}: telemetry file has no rows")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # genfromtxt warns on ragged input
        try:
            data = np.genfromtxt([lines[0], *rows], delimiter=",", names=True, dtype=float)
        except (ValueError, UserWarning) as exc:
            raise ValueError(f"{name}: unreadable telemetry: {exc}") from None
    data = data.reshape(-1)
    return {col: np.asarray(data[col], dtype=float) for col in data.dtype.names}


def replace_path(config: TelemetryConfig, path: str | None) -> TelemetryConfig:
    """``config`` with its path replaced (``None`` keeps it; ``""`` disables telemetry)."""
    if path is None:
        return config
    if path == "":
        return dataclasses.replace(config, enabled=False)
    return dataclasses.replace(config, path=path, enabled=True)
