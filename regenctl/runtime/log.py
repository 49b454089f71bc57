"""Event logging with structlog: one JSON line (or console line) per thing that happened.

Events are rare (start, stop, faults, config, the 1 Hz stats line); 100 Hz data goes to
telemetry. A log sink must never stop or stall the control cycle, whatever happens to it:
standard error may be a pipe whose reader went away (EPIPE), a full disk or ``/dev/full``
(ENOSPC), a journald socket that is restarting, or a reader that stops reading (a full pipe
blocks the writer). So the logger the control thread calls only renders the line and puts it
on a bounded queue (:class:`LogSink`, ``put_nowait``; a few microseconds); a writer thread
drains the queue to the file descriptor. When the queue is full the line is dropped and
counted; a write that fails is counted too, and the next line that gets through is preceded
by a ``log_lines_dropped`` line saying how many were lost. ``log_drops()`` gives the count for
the daemon's status.

Under journald (``$JOURNAL_STREAM`` names standard error) the writer thread sends each line as
a native journal entry instead (:mod:`regenctl.runtime.journal`): the priority of its level,
``SYSLOG_IDENTIFIER=regenctl``, the event's keys as fields, the JSON line as ``MESSAGE``. Off
journald the JSON lines are written as they always were.

The libraries the daemon uses (python-can, pyserial, numba, the Foxglove SDK) log through the
standard ``logging`` module; with no handler, Python's last-resort handler would print their
warnings to standard error as plain text, breaking "one JSON object per line". ``configure``
installs :class:`StdlibBridge` on the root logger: each of their records at ``warning`` or above
(or at the configured level, if higher) becomes a ``library_log`` event with the logger's name,
its level and its message, through the same sink and the same journal priority.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import logging
import os
import queue
import sys
import threading
import time
from typing import Any, TextIO

import structlog

from regenctl.runtime import journal

_LEVELS = {
    "debug": logging.DEBUG,
    "info": logging.INFO,
    "warning": logging.WARNING,
    "error": logging.ERROR,
}

#: Lines held for the writer thread; beyond this, lines are dropped (and counted).
QUEUE_LINES = 1000
#: Seconds ``close()`` (and interpreter exit) waits for queued lines to be written.
DRAIN_TIMEOUT_S = 1.0


class LogSink:
    """A line sink whose :meth:`write` never raises and never blocks.

    Lines go through a bounded queue to a writer thread that writes them to ``fd`` with
    ``os.write``. Counters (read from any thread): ``lines_queued``, ``lines_written``,
    ``dropped_full`` (queue full: the writer is stuck or slow), ``dropped_error`` (the write
    failed: EPIPE, ENOSPC, EBADF, ...), ``errors`` (failed writes), ``last_error``.

    Args:
        fd: file descriptor to write to (not closed by the sink unless ``owns_fd``).
        fmt: ``json`` or ``console``: the form of the ``log_lines_dropped`` report line.
        max_lines: capacity of the queue (lines).
    """

    def __init__(
        self,
        fd: int,
        fmt: str = "json",
        max_lines: int = QUEUE_LINES,
        owns_fd: bool = False,
        journal_socket: journal.JournalSocket | None = None,
    ):
        self.fd = fd
        #: where the lines go as journal entries (None: written to ``fd``)
        self.journal = journal_socket
        self.fmt = fmt
        self.owns_fd = owns_fd
        self.lines_queued = 0
        self.lines_written = 0
        self.dropped_full = 0
        self.dropped_error = 0
        self.errors = 0
        self.last_error: str | None = None
        self._reported = 0  # drops already reported in a log_lines_dropped line
        self._queue: queue.Queue[tuple[bytes, str] | None] = queue.Queue(maxsize=max_lines)
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="log-writer", daemon=True)
        self._thread.start()

    @property
    def dropped(self) -> int:
        """Lines lost so far (queue full or write failed)."""
        return self.dropped_full + self.dropped_error

    # -- any thread ------------------------------------------------------------------------
    def write(self, line: str, level: str = "info") -> None:
        """Queue one line (a newline is added) of ``level``. Never raises, never blocks."""
        if self._closed:
            self.dropped_full += 1
            return
        try:
            data = (line + "\n").encode("utf-8", "replace")
            self._queue.put_nowait((data, level))
            self.lines_queued += 1
        except queue.Full:
            self.dropped_full += 1
        except Exception:
            self.dropped_error += 1

    def close(self, timeout_s: float = DRAIN_TIMEOUT_S) -> bool:
        """Stop taking lines; wait up to ``timeout_s`` for the queued ones. True when drained."""
        if self._closed:
            return not self._thread.is_alive()
        self._closed = True
        try:
            self._queue.put(None, timeout=timeout_s)
        except queue.Full:
            return False
        self._thread.join(timeout_s)
        done = not self._thread.is_alive()
        if self.journal is not None:  # read by journald while this process is still there
            self.journal.settle(timeout_s)
        if done and self.owns_fd:
            with contextlib.suppress(OSError):
                os.close(self.fd)
        return done

    # -- writer thread ---------------------------------------------------------------------
    def _write_all(self, data: bytes, level: str = "warning") -> bool:
        js = self.journal
        if js is not None:
            line = data.decode("utf-8", "replace").rstrip("\n")
            message, level, fields = journal.entry_for_line(line, level)
            if js.send(message, level, fields):
                return True
            self.errors += 1
            self.last_error = js.last_error
            return False
        view = memoryview(data)
        try:
            while view:
                n = os.write(self.fd, view)
                view = view[n:]
            return True
        except OSError as exc:  # EPIPE, ENOSPC, EBADF, EIO ...
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc.strerror or exc}"
            return False

    def _drop_report(self) -> bytes:
        lost = self.dropped - self._reported
        ts = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        if self.fmt == "json":
            text = json.dumps(
                {
                    "event": "log_lines_dropped",
                    "lines": lost,
                    "total": self.dropped,
                    "last_error": self.last_error,
                    "level": "warning",
                    "timestamp": ts,
                }
            )
        else:
            text = f"{ts} [warning  ] log_lines_dropped lines={lost} total={self.dropped}"
        return (text + "\n").encode()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            data, level = item
            if self.dropped > self._reported:
                seen = self.dropped
                if self._write_all(self._drop_report()):
                    self._reported = seen
            if self._write_all(data, level):
                self.lines_written += 1
            else:
                self.dropped_error += 1


class _SinkLogger:
    """The structlog logger: every level method hands the rendered line, with its level (the
    journal's priority), to the sink."""

    def __init__(self, sink: LogSink) -> None:
        self._sink = sink

    def msg(self, message: str) -> None:
        self._sink.write(message, "info")

    log = info = msg

    def debug(self, message: str) -> None:
        self._sink.write(message, "debug")

    def warning(self, message: str) -> None:
        self._sink.write(message, "warning")

    warn = warning

    def error(self, message: str) -> None:
        self._sink.write(message, "error")

    err = exception = failure = error

    def critical(self, message: str) -> None:
        self._sink.write(message, "critical")

    fatal = critical


_SINK: LogSink | None = None


def log_drops() -> int:
    """Log lines lost so far by the configured sink (0 before :func:`configure`)."""
    return _SINK.dropped if _SINK is not None else 0


def current_sink() -> LogSink | None:
    """The sink :func:`configure` set up last (None before)."""
    return _SINK


def shutdown(timeout_s: float = DRAIN_TIMEOUT_S) -> None:
    """Write out the queued lines (waiting at most ``timeout_s``) and stop the writer."""
    global _SINK
    if _SINK is not None:
        _SINK.close(timeout_s)
        _SINK = None


atexit.register(shutdown)


def open_log_file(path: str) -> int:
    """Open (create) ``path`` for appending as a log file and return its descriptor.

    The file is one of the daemon's own, handled as the telemetry is (:mod:`hal.files`): its
    directory is checked on the way and created where missing, and the file itself is opened
    without following a link and must be a regular file of ours (a link, FIFO, device or another
    user's file planted there is refused with an OSError naming it, never written through).
    ``/dev/null`` and ``/dev/full`` are accepted as they are (for tests and for "no log file").
    """
    import stat

    from hal import files

    if path in ("/dev/null", "/dev/full"):
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
        if not stat.S_ISCHR(os.fstat(fd).st_mode):
            os.close(fd)
            raise OSError(22, "not the null device", path)
        return fd
    parent, name = files.split(path)
    with files.open_directory(parent or ".", create=True) as d:
        flags = os.O_WRONLY | os.O_APPEND
        opened = d.open(name, flags)
        if opened is None:
            try:
                fd = d.create(name, flags)
            except FileExistsError:  # made meanwhile: opened (and checked) as it is
                opened = d.open(name, flags)
                if opened is None:
                    raise OSError(2, "vanished while being opened", d.name(name)) from None
                fd = opened[0]
        else:
            fd = opened[0]
    try:
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd


#: Lowest level of a library's records that reach the log (their info and debug are chatter).
LIBRARY_LEVEL = logging.WARNING


class StdlibBridge(logging.Handler):
    """A ``logging`` handler that turns each record into a ``library_log`` event of the
    ``regenctl`` structlog logger (so a library's warning is one JSON line, or a journal entry
    with its priority). Never raises into the library's caller."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            try:
                message = record.getMessage()
            except Exception:  # a format string and arguments that do not match
                message = f"{record.msg!r} % {record.args!r}"
            kw: dict[str, Any] = {"logger": record.name, "message": message[:2000]}
            if record.exc_info:
                kw["exc"] = logging.Formatter().formatException(record.exc_info)[-2000:]
            lvl = record.levelno
            name = (
                "error"
                if lvl >= logging.ERROR
                else "warning"
                if lvl >= logging.WARNING
                else ("info" if lvl >= logging.INFO else "debug")
            )
            getattr(structlog.get_logger("regenctl"), name)("library_log", **kw)
        except Exception:  # the log must never raise into python-can's receive thread
            self.handleError(record)


def _bridge_stdlib(level: str) -> None:
    """Route the standard ``logging`` records into this log (see the module docstring)."""
    root = logging.getLogger()
    for h in list(root.handlers):
        if isinstance(h, StdlibBridge):
            root.removeHandler(h)
    bridge = StdlibBridge(max(LIBRARY_LEVEL, _LEVELS[level]))
    root.addHandler(bridge)
    if root.level == logging.NOTSET or root.level > bridge.level:
        root.setLevel(bridge.level)


def configure(
    level: str = "info", fmt: str = "json", path: str = "", stream: TextIO | None = None
) -> Any:
    """Configure structlog and return a bound logger named ``regenctl``.

    Args:
        level: minimum level (debug, info, warning, error).
        fmt: ``json`` (JSON lines) or ``console`` (human-readable).
        path: log file to append to; empty means ``stream`` (default standard error).
        stream: where lines go without ``path``: an object with ``fileno()`` is written to
            through a :class:`LogSink` (never blocks the caller); one without (a StringIO in a
            test) is written to directly.
    """
    global _SINK
    if _SINK is not None:
        _SINK.close(0.2)
        _SINK = None
    logger: Any
    if path:
        _SINK = LogSink(open_log_file(path), fmt, owns_fd=True)
        logger = _SinkLogger(_SINK)
    else:
        out = stream or sys.stderr
        fd = None
        try:
            fd = out.fileno()
        except (AttributeError, OSError, ValueError):
            fd = None
        if fd is not None:
            with contextlib.suppress(OSError, ValueError):
                out.flush()
            js = journal.shared(fd) if journal.under_journald(fd) else None
            _SINK = LogSink(fd, fmt, journal_socket=js)
            logger = _SinkLogger(_SINK)
        else:
            logger = structlog.WriteLogger(out)
    inner: Any = (
        structlog.processors.JSONRenderer()
        if fmt == "json"
        else structlog.dev.ConsoleRenderer(colors=False)
    )

    def renderer(logger: Any, name: str, event: dict) -> str:
        """The renderer, made total: a value that cannot be rendered costs its line's
        details, never an exception in the caller (the control loop)."""
        try:
            return inner(logger, name, event)
        except Exception as exc:  # a __repr__ that raises, a recursive structure ...
            safe = {"event": str(event.get("event", "?"))[:200], "level": event.get("level")}
            safe["render_error"] = type(exc).__name__
            return json.dumps(safe)

    structlog.configure(
        processors=[
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(_LEVELS[level]),
        logger_factory=lambda *_args: logger,
        cache_logger_on_first_use=False,
    )
    _bridge_stdlib(level)
    return structlog.get_logger("regenctl")
