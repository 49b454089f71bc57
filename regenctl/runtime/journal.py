"""systemd's journal, spoken natively: one event is one journal entry with its priority, the
identifier ``regenctl`` and every field of the event searchable.

Why the native protocol (``/run/systemd/journal/socket``, documented in systemd's
``systemd.journal-fields(7)`` and "Native Journal Protocol") rather than the ``<N>`` prefix on
standard error: the prefix gives the priority but leaves the event's fields inside one
``MESSAGE`` text, so ``journalctl -u regenctl EVENT=reload_rejected`` or ``FAULT=read_error``
could not find them. The protocol is a datagram of ``KEY=value`` lines (a value holding a newline
is sent as ``KEY``, newline, its length as 64-bit little endian, the bytes, newline); an entry too
large for one datagram goes in a sealed memfd passed with ``SCM_RIGHTS``. That is all of it, so
it is written here with the standard library (python-systemd's ``journal.send`` does the same
in C and would be a compiled dependency of the vehicle daemon).

Each entry has ``MESSAGE`` = the event as one JSON object (what ``journalctl -o cat`` prints, so
``jq`` recipes keep working), ``PRIORITY`` from its level (err 3, warning 4, info 6, debug 7),
``SYSLOG_IDENTIFIER=regenctl`` and one field per top-level key of the event (upper case, nested
values as JSON; a key that is one of the journal's own names is prefixed ``REGENCTL_``).

Under journald means: ``$JOURNAL_STREAM`` names the device and inode of standard error (systemd
sets it for a unit's standard output and error). Off journald nothing here is used.

Standard library only: the start-up path (:mod:`regenctl.runtime.signals`) uses it before any
heavy import.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import os
import socket
import struct
import sys
import time
from typing import Any

#: The journal's native socket.
JOURNAL_SOCKET = "/run/systemd/journal/socket"
#: ``SYSLOG_IDENTIFIER`` of every entry.
IDENTIFIER = "regenctl"
#: syslog priority of each level name (structlog's method names included).
PRIORITIES = {
    "critical": 2,
    "fatal": 2,
    "error": 3,
    "err": 3,
    "exception": 3,
    "failure": 3,
    "warning": 4,
    "warn": 4,
    "notice": 5,
    "info": 6,
    "msg": 6,
    "log": 6,
    "debug": 7,
}
#: Field names the journal gives a meaning of its own: an event key with one of these names is
#: sent as ``REGENCTL_<NAME>``.
RESERVED = frozenset(
    {
        "MESSAGE",
        "MESSAGE_ID",
        "PRIORITY",
        "CODE_FILE",
        "CODE_LINE",
        "CODE_FUNC",
        "ERRNO",
        "INVOCATION_ID",
        "USER_INVOCATION_ID",
        "SYSLOG_FACILITY",
        "SYSLOG_IDENTIFIER",
        "SYSLOG_PID",
        "SYSLOG_TIMESTAMP",
        "SYSLOG_RAW",
        "DOCUMENTATION",
        "TID",
        "UNIT",
        "USER_UNIT",
        "COREDUMP_UNIT",
        "COREDUMP_USER_UNIT",
        "OBJECT_PID",
    }
)
#: Longest field value sent, bytes (a longer one is cut; MESSAGE keeps the whole event).
MAX_FIELD_BYTES = 64 * 1024


def under_journald(fd: int = 2, env: dict[str, str] | None = None) -> bool:
    """True when ``fd`` (standard error) is the journal stream systemd named in
    ``$JOURNAL_STREAM`` (``<device>:<inode>``)."""
    env = os.environ if env is None else env
    value = env.get("JOURNAL_STREAM", "")
    dev, sep, ino = value.partition(":")
    if not sep or not dev.isdigit() or not ino.isdigit():
        return False
    try:
        st = os.fstat(fd)
    except OSError:
        return False
    return st.st_dev == int(dev) and st.st_ino == int(ino)


def field_name(key: str) -> str:
    """A journal field name for an event key: upper case, ``[A-Z0-9_]``, not starting with a
    digit or ``_`` (those are the journal's trusted fields), at most 64 characters."""
    name = "".join(c if c.isascii() and c.isalnum() else "_" for c in key.upper()).lstrip("_")
    if not name or name[0].isdigit():
        name = "F_" + name
    if name in RESERVED:
        name = "REGENCTL_" + name
    return name[:64]


def _value(v: Any) -> bytes:
    if isinstance(v, str):
        b = v.encode("utf-8", "replace")
    elif isinstance(v, bool) or v is None or isinstance(v, (int, float)):
        b = json.dumps(v).encode()
    else:
        try:
            b = json.dumps(v, default=str).encode()
        except (TypeError, ValueError, RecursionError):
            b = repr(v).encode("utf-8", "replace")
    return b[:MAX_FIELD_BYTES]


def _field(name: str, value: bytes) -> bytes:
    if b"\n" in value:
        return name.encode() + b"\n" + struct.pack("<Q", len(value)) + value + b"\n"
    return name.encode() + b"=" + value + b"\n"


def encode_entry(message: str, level: str, fields: dict[str, Any] | None = None) -> bytes:
    """One native-protocol datagram: ``MESSAGE``, ``PRIORITY`` (from ``level``),
    ``SYSLOG_IDENTIFIER`` and a field per key of ``fields``."""
    parts = [
        _field("MESSAGE", message.encode("utf-8", "replace")),
        _field("PRIORITY", str(PRIORITIES.get(str(level).lower(), 6)).encode()),
        _field("SYSLOG_IDENTIFIER", IDENTIFIER.encode()),
    ]
    seen = {"MESSAGE", "PRIORITY", "SYSLOG_IDENTIFIER"}
    for key, value in (fields or {}).items():
        name = field_name(str(key))
        if name in seen:
            continue
        seen.add(name)
        parts.append(_field(name, _value(value)))
    return b"".join(parts)


def entry_for_line(line: str, level: str | None = None) -> tuple[str, str, dict[str, Any]]:
    """(message, level, fields) of one rendered log line: a JSON object gives its keys as the
    fields and its ``level`` (unless ``level`` is given); any other text is sent as it is."""
    fields: dict[str, Any] = {}
    with contextlib.suppress(ValueError, RecursionError):
        obj = json.loads(line)
        if isinstance(obj, dict):
            fields = obj
    if level is None:
        level = str(fields.get("level", "info"))
    return line, level, fields


class JournalSocket:
    """A datagram socket to journald; :meth:`send` never raises.

    ``timeout_s`` bounds a blocking send (0: never block, drop when the socket is full).
    Counters: ``sent``, ``failed``, ``last_error``.
    """

    def __init__(self, path: str | None = None, timeout_s: float = 1.0) -> None:
        path = JOURNAL_SOCKET if path is None else path
        self.path = path
        self.sent = 0
        self.failed = 0
        self.last_error = ""
        self._sock: socket.socket | None = None
        try:
            s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            if timeout_s > 0:
                s.settimeout(timeout_s)
            else:
                s.setblocking(False)
            s.connect(path)
            self._sock = s
        except OSError as exc:
            self.last_error = f"{path}: {exc.strerror or exc}"
            with contextlib.suppress(NameError, OSError):
                s.close()

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def send_raw(self, data: bytes) -> bool:
        """Send one encoded entry (a memfd for one too large for a datagram)."""
        sock = self._sock
        if sock is None:
            self.failed += 1
            return False
        try:
            sock.send(data)
        except OSError as exc:
            if exc.errno in (90, 105):  # EMSGSIZE, ENOBUFS: too large for a datagram
                return self._send_memfd(data)
            self.failed += 1
            self.last_error = f"{type(exc).__name__}: {exc.strerror or exc}"
            return False
        self.sent += 1
        return True

    def _send_memfd(self, data: bytes) -> bool:
        assert self._sock is not None
        import fcntl

        fd = -1
        try:
            fd = os.memfd_create("regenctl-journal", os.MFD_CLOEXEC | os.MFD_ALLOW_SEALING)
            os.write(fd, data)
            seals = fcntl.F_SEAL_SHRINK | fcntl.F_SEAL_GROW | fcntl.F_SEAL_WRITE | fcntl.F_SEAL_SEAL
            fcntl.fcntl(fd, fcntl.F_ADD_SEALS, seals)
            self._sock.sendmsg([], [(socket.SOL_SOCKET, socket.SCM_RIGHTS, struct.pack("i", fd))])
        except (OSError, AttributeError) as exc:
            self.failed += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return False
        finally:
            if fd >= 0:
                os.close(fd)
        self.sent += 1
        return True

    def send(self, message: str, level: str, fields: dict[str, Any] | None = None) -> bool:
        return self.send_raw(encode_entry(message, level, fields))

    def unread_bytes(self) -> int:
        """Bytes sent that journald has not read yet (SIOCOUTQ; -1 when unknown)."""
        if self._sock is None:
            return -1
        import fcntl
        import termios

        try:
            buf = fcntl.ioctl(self._sock.fileno(), termios.TIOCOUTQ, b"\0\0\0\0")
        except OSError:
            return -1
        return struct.unpack("i", buf)[0]

    def settle(self, timeout_s: float = 0.5) -> None:
        """Wait (at most ``timeout_s``) until journald has read every entry sent.

        journald learns which unit an entry belongs to from the sender's process, read when the
        entry is read; an entry read after the process exited (a daemon that fails at once,
        the last lines of a run) could lose its unit and vanish from ``journalctl -u``. So a
        process about to exit waits here first.
        """
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            n = self.unread_bytes()
            if n <= 0:
                break
            time.sleep(0.002)
        time.sleep(0.005)  # journald reads, then looks the sender up: give it that moment

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


_SHARED: JournalSocket | None = None


def shared(fd: int = 2) -> JournalSocket | None:
    """The process's journal connection when ``fd`` (standard error) is a journal stream
    (else None)."""
    global _SHARED
    if _SHARED is None and under_journald(fd):
        js = JournalSocket(JOURNAL_SOCKET)
        if not js.connected:
            return None
        _SHARED = js
    return _SHARED


def write_event(event: dict[str, Any], level: str = "info") -> None:
    """Write one event now, from any context (a signal handler included: no lock is taken):
    a journal entry under journald, else a JSON line on standard error. Never raises."""
    event = {"event": "?", **event, "level": level}
    event.setdefault("timestamp", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    try:
        line = json.dumps(event, default=str)
    except (TypeError, ValueError, RecursionError):
        line = json.dumps({"event": str(event.get("event")), "level": level})
    js = _SHARED if _SHARED is not None else shared()
    if js is not None and js.send(line, level, event):
        return
    with contextlib.suppress(OSError, ValueError):
        os.write(2, (line + "\n").encode("utf-8", "replace"))


class JournalText:
    """A text stream (``sys.stdout`` / ``sys.stderr`` under journald) whose every line becomes
    one journal entry: a JSON object with its fields, any other line as ``{"event": <event>,
    "message": <line>}`` at ``level`` (``warning:`` lines at warning). Never blocks: an entry
    the journal cannot take now is dropped and counted (``journal.failed``)."""

    def __init__(self, journal: JournalSocket, level: str, event: str, fd: int) -> None:
        self.journal = journal
        self.level = level
        self.event = event
        self._fd = fd
        self._buf = ""
        self.encoding = "utf-8"
        self.errors = "replace"

    def write(self, text: str) -> int:
        self._buf += str(text)
        while "\n" in self._buf:
            line, self._buf = self._buf.split("\n", 1)
            self._line(line)
        return len(text)

    def _line(self, line: str) -> None:
        if not line.strip():
            return
        obj = None
        with contextlib.suppress(ValueError, RecursionError):
            obj = json.loads(line)
        if isinstance(obj, dict):
            event = {"event": self.event, **obj}
            level = str(obj.get("level", self.level))
        else:
            level = "warning" if line.startswith("warning:") else self.level
            event = {"event": self.event, "level": level, "message": line}
        event.setdefault("level", level)
        try:
            message = json.dumps(event, default=str)
        except (TypeError, ValueError, RecursionError):
            message = json.dumps({"event": self.event, "level": level, "message": line})
        self.journal.send(message, level, event)

    def flush(self) -> None:
        if self._buf:
            line, self._buf = self._buf, ""
            self._line(line)

    def fileno(self) -> int:
        return self._fd

    def isatty(self) -> bool:
        return False

    def writable(self) -> bool:
        return True

    def close(self) -> None:
        self.flush()


def route_stdio(summary_event: str = "run_summary") -> bool:
    """Under journald, make ``sys.stdout`` and ``sys.stderr`` journal writers (stderr lines at
    err: the CLI's ``error:`` lines, a traceback; stdout lines as ``summary_event``). True when
    done. Writes to the descriptors themselves (a C library's) still reach the journal as stream
    lines."""
    js = shared()
    if js is None:
        return False
    with contextlib.suppress(OSError, ValueError, AttributeError):
        sys.stdout.flush()
        sys.stderr.flush()
    sys.stdout = JournalText(js, "info", summary_event, 1)  # type: ignore[assignment]
    sys.stderr = JournalText(js, "error", "error", 2)  # type: ignore[assignment]
    atexit.register(js.settle)  # the last entries read while the process is still there
    return True
