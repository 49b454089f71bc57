"""The motor controller's side of :mod:`hal.serial.protocol`, for the bench and the tests.

:class:`RheostatServer` answers requests on a thread: SET_ANGLE calls ``set_angle(deg)``, every
request is answered with ``get_state() -> (measured angle deg, status bits)``. ``byte_time_s``
delays each reply by the time the request and the reply would take on a real line (a pty moves
bytes at once whatever its baud rate); :func:`byte_time_s` gives it for a baud rate.

:func:`open_pty_pair` makes the serial line of the bench: a pty in raw mode whose slave (the
side the daemon opens with pyserial) is reachable through a symlink at a fixed path. The server
keeps its own descriptor on the slave open, so the master does not see a hang-up (EIO) every
time the daemon closes and reopens the port.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from collections.abc import Callable
from typing import Any

from hal.base import WallClock
from hal.serial.protocol import (
    REPLY_LEN,
    REPLY_SOF,
    REQUEST_LEN,
    REQUEST_SOF,
    Command,
    FrameScanner,
    Request,
    Status,
    decode_request,
    encode_reply,
)

#: How often the serving thread looks at its stop flag, s.
_STOP_POLL_S = 0.05
#: Bits per byte on an 8N1 line.
_BITS_PER_BYTE = 10


def byte_time_s(baudrate: int) -> float:
    """Time one byte takes on an 8N1 line at ``baudrate``, s (86.8 us at 115200)."""
    return _BITS_PER_BYTE / baudrate


class PtyMaster:
    """The device side of a pty pair, with the symlink to its slave.

    Attributes:
        slave_path: the pty's slave device (``/dev/pts/N``).
        link_path: the symlink pointing at it (the path the daemon's ``hal.serial.url`` names).
    """

    def __init__(self, master_fd: int, keeper_fd: int, slave_path: str, link_path: str) -> None:
        self._fd = master_fd
        self._keeper = keeper_fd
        self.slave_path = slave_path
        self.link_path = link_path

    def fileno(self) -> int:
        return self._fd

    @property
    def closed(self) -> bool:
        return self._fd < 0

    def close(self) -> None:
        """Close both descriptors and remove the symlink if it still points at this pty (the
        daemon's port then fails with EIO: the line "disappears"). Safe to call twice."""
        if self._fd < 0:
            return
        with contextlib.suppress(OSError):
            if os.readlink(self.link_path) == self.slave_path:
                os.unlink(self.link_path)
        for fd in (self._fd, self._keeper):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._fd = self._keeper = -1


def open_pty_pair(link_path: str | os.PathLike[str]) -> tuple[PtyMaster, str]:
    """A raw pty pair; its slave is symlinked (atomically replaced) at ``link_path``.

    Returns ``(master, slave_path)``: serve on ``master`` (a :class:`PtyMaster`, which has
    ``fileno()`` and ``close()``), let the daemon open ``link_path`` (or ``slave_path``).
    """
    link = os.fspath(link_path)
    master, slave = os.openpty()
    try:
        tty.setraw(slave)  # no echo, no line editing, no CR/LF translation, 8 bit
        slave_path = os.ttyname(slave)
        parent = os.path.dirname(os.path.abspath(link))
        os.makedirs(parent, exist_ok=True)
        tmp = f"{link}.{os.getpid()}.tmp"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(slave_path, tmp)
        os.replace(tmp, link)
    except BaseException:
        os.close(master)
        os.close(slave)
        raise
    return PtyMaster(master, slave, slave_path, link), slave_path


class RheostatServer:
    """Answers protocol requests on ``port`` from a thread.

    Args:
        port: an int file descriptor, an object with ``fileno()`` (a :class:`PtyMaster`, a
            socket) or a pyserial port (read with its own timeout).
        set_angle: called with the target of every valid SET_ANGLE, deg.
        get_state: returns ``(measured angle deg, Status bits)`` for every reply.
        byte_time_s: line time per byte, s; the reply goes out
            ``(REQUEST_LEN + REPLY_LEN) * byte_time_s`` after the request arrived. None: at once.
        log: a structlog-style logger, or None.
        on_request: called with each valid request and its arrival time (``time.monotonic()``),
            before it is carried out (the bench records command latency with it).
        realtime_priority: SCHED_FIFO priority of the serving thread (0: normal scheduling).

    Fault knobs (for tests and the bench), changeable while serving: ``mute`` (read requests,
    answer none), ``corrupt`` (a function applied to each reply's bytes before sending),
    ``extra_delay_s`` (added to every reply's delay).
    """

    def __init__(
        self,
        port: Any,
        set_angle: Callable[[float], None],
        get_state: Callable[[], tuple[float, int]],
        byte_time_s: float | None = None,
        log: Any = None,
        on_request: Callable[[Request, float], None] | None = None,
        realtime_priority: int = 0,
    ) -> None:
        self.port = port
        self.realtime_priority = realtime_priority
        self.set_angle = set_angle
        self.get_state = get_state
        self.byte_time_s = byte_time_s
        self.log = log
        self.on_request = on_request
        self.mute = False
        self.corrupt: Callable[[bytes], bytes] | None = None
        self.extra_delay_s = 0.0
        self.scanner = FrameScanner({REQUEST_SOF: REQUEST_LEN, REPLY_SOF: REPLY_LEN})
        self.requests = 0
        self.replies = 0
        self.rejected = 0
        self.io_errors = 0
        self.target_deg: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._clock = WallClock(spin_s=0.0, timer_slack_ns=None)
        if isinstance(port, int):
            self._fd: int | None = port
        elif hasattr(port, "fileno") and not hasattr(port, "in_waiting"):
            self._fd = port.fileno()
        else:
            self._fd = None  # a pyserial port

    @property
    def rx_errors(self) -> int:
        """Bad input seen: CRC failures plus junk and truncated runs (reported mod 256)."""
        sc = self.scanner
        return sc.crc_errors + sc.junk_bytes + sc.truncated

    def start(self) -> None:
        """Serve on a daemon thread."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name="rheostat-server", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop serving (within about 50 ms); the port stays open. Safe to call twice."""
        self._stop.set()
        t = self._thread
        if t is not None:
            t.join(timeout=2.0)
        self._thread = None

    # --- serving ----------------------------------------------------------------------------
    def _read(self) -> bytes:
        fd = self._fd
        if fd is not None:
            ready, _, _ = select.select([fd], [], [], _STOP_POLL_S)
            if not ready:
                return b""
            return os.read(fd, 4096)
        return self.port.read(4096)

    def _write(self, data: bytes) -> None:
        if self._fd is not None:
            view = memoryview(data)
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
        else:
            self.port.write(data)

    def _serve(self) -> None:
        # sleeps to absolute times with 1 ns timer slack (for this thread), never spinning: the
        # thread shares its process's GIL with the plant's loop (bench) or the driver (tests)
        self._clock = WallClock(spin_s=0.0, timer_slack_ns=1)
        if self.realtime_priority > 0:
            set_fifo(self.realtime_priority, self.log, "rheostat-server")
        while not self._stop.is_set():
            try:
                data = self._read()
            except OSError as exc:
                # a closed master, or a slave nobody holds: note it, do not spin
                self.io_errors += 1
                if self.log is not None and self.io_errors == 1:
                    self.log.warning("rheostat_server_io_error", error=str(exc))
                self._stop.wait(_STOP_POLL_S)
                continue
            if not data:
                continue
            t_rx = time.monotonic()
            for sof, raw in self.scanner.feed(data):
                if sof != REQUEST_SOF:
                    continue  # a reply heard back (half-duplex echo)
                self._answer(decode_request(raw), t_rx)

    def _answer(self, req: Request, t_rx: float) -> None:
        self.requests += 1
        if self.on_request is not None:
            self.on_request(req, t_rx)
        if self.mute:
            return
        bt = self.byte_time_s or 0.0
        clock = self._clock
        if bt:
            # the request's last byte lands REQUEST_LEN byte times after its first
            clock.sleep_until(t_rx + REQUEST_LEN * bt)
        extra = 0
        if req.cmd == Command.SET_ANGLE:
            self.set_angle(req.angle_deg)
            self.target_deg = req.angle_deg
        elif req.cmd != Command.READ:
            extra = Status.REJECTED
            self.rejected += 1
        angle, status = self.get_state()
        target = self.target_deg if self.target_deg is not None else angle
        frame = encode_reply(req.seq, req.cmd, angle, target, int(status) | extra, self.rx_errors)
        if self.corrupt is not None:
            frame = self.corrupt(frame)
        delay = (REQUEST_LEN + REPLY_LEN) * bt + self.extra_delay_s
        if delay > 0:
            clock.sleep_until(t_rx + delay)  # absolute: the time taken above is not added
        try:
            self._write(frame)
            self.replies += 1
        except OSError as exc:
            self.io_errors += 1
            if self.log is not None:
                self.log.warning("rheostat_server_write_error", error=str(exc))


def set_fifo(priority: int, log: Any = None, who: str = "") -> bool:
    """SCHED_FIFO at ``priority`` for the calling thread; False (logged) when refused."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        if log is not None:
            log.warning("realtime_unavailable", thread=who, priority=priority, error=str(exc))
        return False
    return True
