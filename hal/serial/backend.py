"""The rheostat motor controller on a serial line (pyserial), as a :class:`RheostatDrive`.

Timing contract. :meth:`SerialRheostatDrive.command_angle` sends a SET_ANGLE request and waits
for the reply with the same sequence number at most ``reply_timeout_s``; after a timeout it sends
a fresh request (new seq), at most ``retries`` times, while the rest of ``cycle_budget_s``
(counted from the call) still holds one exchange on the line plus a 0.1 ms margin
(:func:`hal.serial.params.min_attempt_s`, 1.84 ms at 115200 baud). Each attempt waits until
``reply_timeout_s`` after its start or the end of the budget, whichever is first, so the call
returns within ``cycle_budget_s`` (plus one ``select`` wake-up) whatever the line does, and never
sleeps. A late reply to an earlier attempt that arrives during a later one carries the old seq:
it is counted as stale and discarded.

Failures, decided here:

* no valid reply in the budget: :class:`hal.base.HalTimeout` is raised (the loop records a write
  error and keeps its rate); the angle may or may not have been taken by the device. Feedback
  keeps the newest measured angle and turns STALE once it is older than ``stale_after_s``.
* the port fails (pyserial ``SerialException`` / ``OSError``: unplugged adapter, closed pty,
  dropped socket): the port is closed, a background thread tries to reopen it every
  ``reconnect_interval_s`` (opening a ``socket://`` URL can block for seconds, so never on the
  control thread), and every command meanwhile raises :class:`hal.base.HalIOError` at once.
  Feedback is STALE while the port is down. The reopened port is taken over by the next command.
* a reply with a fault status (``OVERTEMP`` or ``FAULT``): the command succeeded on the line,
  the feedback health is INVALID until a reply without those bits arrives.

Everything unusual is counted in :meth:`~SerialRheostatDrive.diagnostics` and, when it starts
or stops (port lost and regained, device fault set and cleared, stall), logged once.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import select
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import serial

from hal.base import HalInitError, HalIOError, HalTimeout, Health, RheostatDrive
from hal.serial.params import SerialParams, min_attempt_s
from hal.serial.protocol import (
    FAULT_BITS,
    REPLY_LEN,
    REPLY_SOF,
    REQUEST_LEN,
    REQUEST_SOF,
    Command,
    FrameScanner,
    Reply,
    Status,
    decode_reply,
    encode_request,
)

#: Poll step for ports without a file descriptor (``loop://``), s.
_POLL_S = 50e-6
#: Bytes read from the port at once.
_CHUNK = 4096


def _fileno(port: Any) -> int | None:
    try:
        fd = port.fileno()
    except (AttributeError, OSError, io.UnsupportedOperation, ValueError):
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None


class SerialRheostatDrive(RheostatDrive):
    """The rheostat's motor controller, spoken to with :mod:`hal.serial.protocol`.

    Args:
        params: the ``hal.serial`` section.
        log: a structlog-style logger, or None.
        monotonic: the time source for deadlines and freshness, s (tests pass a fake one).
        open_port: opens a port from ``params`` (default: ``serial.serial_for_url``); tests use it
            to stand in a misbehaving port.
    """

    def __init__(
        self,
        params: SerialParams,
        log: Any = None,
        monotonic: Callable[[], float] = time.monotonic,
        open_port: Callable[[SerialParams], Any] | None = None,
    ) -> None:
        self.params = params
        self.log = log
        self._now = monotonic
        self._open_port = open_port or _open_pyserial
        self._port: Any = None
        self._fd: int | None = None
        self._scanner = FrameScanner({REPLY_SOF: REPLY_LEN, REQUEST_SOF: REQUEST_LEN})
        self._seq = 0
        self._lock = threading.Lock()  # guards _spare (the port the reconnect thread opened)
        self._spare: Any = None
        self._reconnector: threading.Thread | None = None
        self._closing = threading.Event()
        self._opened = False
        # feedback
        self._angle = math.nan
        self._target = math.nan
        self._status = 0
        self._t_reply = -math.inf
        self._device_rx_errors = 0
        # counters
        self.requests = 0
        self.replies = 0
        self.timeouts = 0
        self.retries = 0
        self.stale_replies = 0
        self.echoes = 0
        self.bad_replies = 0
        self.io_errors = 0
        self.reconnects = 0
        self.port_losses = 0
        self.open_failures = 0
        self.writes_blocked = 0
        self.commands = 0
        self.commands_failed = 0
        self.fault_replies = 0
        self.stall_replies = 0
        self.last_exchange_s = math.nan
        self.max_exchange_s = 0.0
        self.last_command_s = math.nan
        self.max_command_s = 0.0
        self._last_error = ""

    # --- lifecycle --------------------------------------------------------------------------
    def open(self) -> None:
        """Open the port and ask the device once for its status (answer or not: logged).

        Raises HalInitError when the port cannot be opened at all.
        """
        if self._opened:
            return
        self._closing.clear()
        try:
            self._attach(self._open_port(self.params))
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HalInitError(f"serial rheostat: cannot open {self.params.url!r}: {exc}") from exc
        self._opened = True
        probe = self.params.open_probe_timeout_s
        reply = None
        if probe > 0:
            try:
                reply = self._exchange(Command.READ, 0.0, self._now() + probe)
            except HalIOError as exc:
                self._last_error = str(exc)
        if self.log is not None:
            if reply is not None:
                self.log.info(
                    "serial_rheostat_open",
                    url=self.params.url,
                    angle_deg=round(reply.angle_deg, 2),
                    status=_status_names(reply.status),
                )
            else:
                self.log.warning(
                    "serial_rheostat_not_answering",
                    url=self.params.url,
                    waited_s=probe,
                    error=self._last_error or None,
                )

    def close(self) -> None:
        """Close the port and stop reconnecting. Safe to call twice."""
        self._closing.set()
        t = self._reconnector
        if t is not None:
            t.join(timeout=max(1.0, 2 * self.params.reconnect_interval_s))
            self._reconnector = None
        self._detach()
        with self._lock:
            spare, self._spare = self._spare, None
        if spare is not None:
            with contextlib.suppress(Exception):
                spare.close()
        self._opened = False

    # --- the RheostatDrive interface --------------------------------------------------------
    def command_angle(self, angle_deg: float) -> None:
        """Send SET_ANGLE ``angle_deg`` and take the reply's measured angle as feedback.

        Returns within ``cycle_budget_s``. Raises HalIOError for a non-finite angle or a port
        that is down (reconnecting), HalTimeout when no valid reply came in the budget.
        """
        a = float(angle_deg)
        if not math.isfinite(a):
            raise HalIOError(f"rheostat command is not finite: {angle_deg!r}")
        t0 = self._now()
        self.commands += 1
        try:
            self._exchange(Command.SET_ANGLE, a, t0 + self.params.cycle_budget_s)
        except HalIOError:
            self.commands_failed += 1
            raise
        finally:
            dt = self._now() - t0
            self.last_command_s = dt
            if dt > self.max_command_s:
                self.max_command_s = dt

    def read_status(self, timeout_s: float | None = None) -> Reply:
        """Ask for the angle and status without moving (READ); bounded like a command.

        Raises HalIOError / HalTimeout as :meth:`command_angle`.
        """
        budget = self.params.cycle_budget_s if timeout_s is None else timeout_s
        return self._exchange(Command.READ, 0.0, self._now() + budget)

    def feedback(self) -> tuple[float, Health]:
        """The newest measured angle, deg, and its health.

        OK: fresh (newer than ``stale_after_s``) and no fault bit; INVALID: the device reports
        OVERTEMP or FAULT; STALE: too old, or the port is down; MISSING: never heard from.
        """
        if math.isnan(self._angle):
            return (math.nan, Health.MISSING)
        if self._port is None or self._now() - self._t_reply > self.params.stale_after_s:
            return (self._angle, Health.STALE)
        if self._status & FAULT_BITS:
            return (self._angle, Health.INVALID)
        return (self._angle, Health.OK)

    def diagnostics(self) -> dict[str, int | float | str]:
        """Counters and state (plain numbers and strings; safe from another thread)."""
        sc = self._scanner
        age = self._now() - self._t_reply
        return {
            "url": self.params.url,
            "connected": int(self._port is not None),
            "commands": self.commands,
            "commands_failed": self.commands_failed,
            "requests": self.requests,
            "replies": self.replies,
            "timeouts": self.timeouts,
            "retries": self.retries,
            "bytes_received": sc.bytes_fed,
            "bytes_discarded": sc.discarded_bytes,
            "crc_errors": sc.crc_errors,
            "junk_bytes": sc.junk_bytes,
            "truncated": sc.truncated,
            "stale_replies": self.stale_replies,
            "echoes": self.echoes,
            "bad_replies": self.bad_replies,
            "io_errors": self.io_errors,
            "port_losses": self.port_losses,
            "reconnects": self.reconnects,
            "open_failures": self.open_failures,
            "writes_blocked": self.writes_blocked,
            "fault_replies": self.fault_replies,
            "stall_replies": self.stall_replies,
            "device_rx_errors": self._device_rx_errors,
            "angle_deg": self._angle,
            "target_deg": self._target,
            "status": self._status,
            "status_names": _status_names(self._status),
            "reply_age_s": age if math.isfinite(age) else -1.0,
            "at_target": int(self.at_target()),
            "last_exchange_s": self.last_exchange_s,
            "max_exchange_s": self.max_exchange_s,
            "last_command_s": self.last_command_s,
            "max_command_s": self.max_command_s,
            "last_error": self._last_error,
        }

    # --- state -------------------------------------------------------------------------------
    def at_target(self, target_deg: float | None = None) -> bool:
        """True when the newest fresh measured angle is within ``angle_tolerance_deg`` of
        ``target_deg`` (default: the target the device last reported)."""
        target = self._target if target_deg is None else target_deg
        angle, health = self.feedback()
        return health == Health.OK and abs(angle - target) <= self.params.angle_tolerance_deg

    # --- internals --------------------------------------------------------------------------
    def _attach(self, port: Any) -> None:
        self._port = port
        self._fd = fd = _fileno(port)
        if fd is not None:
            os.set_blocking(fd, False)  # pyserial opens ttys O_NONBLOCK; make sure of it
        self._scanner.flush()
        with contextlib.suppress(Exception):
            port.reset_input_buffer()

    def _detach(self) -> None:
        port, self._port, self._fd = self._port, None, None
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()

    def _lost(self, exc: BaseException) -> None:
        """The port failed: close it, start reconnecting, log once."""
        self.io_errors += 1
        self.port_losses += 1
        self._last_error = f"{type(exc).__name__}: {exc}"
        self._detach()
        if self.log is not None:
            self.log.warning("serial_port_lost", url=self.params.url, error=self._last_error)
        self._start_reconnector()

    def _start_reconnector(self) -> None:
        if self._closing.is_set():
            return
        t = self._reconnector
        if t is not None and t.is_alive():
            return
        t = threading.Thread(target=self._reconnect_loop, name="serial-reconnect", daemon=True)
        self._reconnector = t
        t.start()

    def _reconnect_loop(self) -> None:
        """Off the control thread: try to open the port every ``reconnect_interval_s``."""
        interval = self.params.reconnect_interval_s
        while not self._closing.wait(interval):
            try:
                port = self._open_port(self.params)
            except (serial.SerialException, OSError, ValueError):
                self.open_failures += 1
                continue
            with self._lock:
                if self._closing.is_set():
                    with contextlib.suppress(Exception):
                        port.close()
                    return
                self._spare = port
            return

    def _take_spare(self) -> bool:
        """Adopt a port the reconnect thread opened; True if there is one now."""
        if self._spare is None:
            return False
        with self._lock:
            port, self._spare = self._spare, None
        if port is None:
            return False
        self._attach(port)
        self.reconnects += 1
        if self.log is not None:
            self.log.info(
                "serial_port_reconnected", url=self.params.url, after_losses=self.port_losses
            )
        return True

    def _exchange(self, cmd: int, angle_deg: float, deadline: float) -> Reply:
        """Request/reply with bounded retries before ``deadline``; see the module docstring."""
        if self._port is None and not self._take_spare():
            if self._opened:
                self._start_reconnector()
            raise HalIOError(
                f"serial port {self.params.url!r} is down; reopening every "
                f"{self.params.reconnect_interval_s:g} s ({self._last_error})"
            )
        p = self.params
        least = min_attempt_s(p.baudrate)  # a further attempt needs this much of the budget
        attempts = 0
        while True:
            now = self._now()
            if attempts and (attempts > p.retries or deadline - now < least):
                break
            if attempts:
                self.retries += 1
            attempts += 1
            try:
                reply = self._attempt(cmd, angle_deg, min(now + p.reply_timeout_s, deadline))
            except (serial.SerialException, OSError) as exc:
                self._lost(exc)
                raise HalIOError(f"serial port {p.url!r} failed: {exc}") from exc
            if reply is not None:
                return reply
            self.timeouts += 1
            if self._now() >= deadline:
                break
        self._last_error = f"no valid reply in {attempts} attempt(s)"
        raise HalTimeout(
            f"serial rheostat {p.url!r}: no valid reply to {Command(cmd).name} in "
            f"{attempts} attempt(s) of at most {p.reply_timeout_s * 1e3:g} ms"
        )

    def _attempt(self, cmd: int, angle_deg: float, until: float) -> Reply | None:
        """One request; the matching reply, or None when ``until`` passed without one."""
        port = self._port
        # whatever arrived since the last exchange is late (counted as stale/echo/junk)
        self._drain(port, None)
        self._scanner.flush()
        self._seq = seq = (self._seq + 1) & 0xFF
        frame = encode_request(seq, cmd, angle_deg)
        t_sent = self._now()
        fd = self._fd
        if not self._send(port, fd, frame):
            return None  # output blocked (device not reading): a timeout, not a lost port
        self.requests += 1
        while True:
            reply = self._drain(port, seq, cmd)
            if reply is not None:
                dt = self._now() - t_sent
                self.last_exchange_s = dt
                if dt > self.max_exchange_s:
                    self.max_exchange_s = dt
                return reply
            left = until - self._now()
            if left <= 0:
                self._scanner.flush()
                return None
            if fd is not None:
                select.select([fd], [], [], left)
            else:
                time.sleep(min(_POLL_S, left))  # in-process ports only (loop://)

    def _send(self, port: Any, fd: int | None, frame: bytes) -> bool:
        """Write one frame without ever waiting; False when the output is full.

        With a descriptor (tty, pty, socket; non-blocking) one ``os.write``: pyserial's own
        write with a timeout selects again after a complete write and may report a timeout for
        data that went out. Ports without one (``loop://``) never block.
        """
        if fd is None:
            port.write(frame)
            return True
        try:
            n = os.write(fd, frame)
        except BlockingIOError:
            n = 0
        if n == len(frame):
            return True
        self.writes_blocked += 1
        return False

    def _drain(self, port: Any, seq: int | None, cmd: int = -1) -> Reply | None:
        """Read what is there; handle every complete frame; return the reply to request
        ``seq`` (which must echo ``cmd``) if among them. Other replies are stale."""
        data = port.read(_CHUNK)
        if not data:
            return None
        found = None
        for sof, raw in self._scanner.feed(data):
            if sof == REQUEST_SOF:
                self.echoes += 1
                continue
            reply = decode_reply(raw)
            if seq is None or reply.seq != seq or found is not None:
                self.stale_replies += 1
                continue
            if reply.cmd != cmd:
                self.bad_replies += 1
                continue
            found = reply
            self._take(reply)
        return found

    def _take(self, reply: Reply) -> None:
        """A valid reply to the awaited request: update feedback, count, log transitions."""
        self.replies += 1
        old = self._status
        self._angle = reply.angle_deg
        self._target = reply.target_deg
        self._status = reply.status
        self._t_reply = self._now()
        self._device_rx_errors = reply.rx_errors
        if reply.status & FAULT_BITS:
            self.fault_replies += 1
        if reply.status & Status.STALLED:
            self.stall_replies += 1
        changed = (old ^ reply.status) & (FAULT_BITS | Status.STALLED)
        if changed and self.log is not None:
            self.log.warning(
                "serial_rheostat_status",
                status=_status_names(reply.status),
                was=_status_names(old),
                angle_deg=round(reply.angle_deg, 2),
            )


def _status_names(status: int) -> str:
    """``"MOVING|AT_LIMIT"`` for a status byte; ``""`` for none."""
    return "|".join(s.name or "" for s in Status if status & s)


def _open_pyserial(params: SerialParams) -> Any:
    """Open ``params.url`` with pyserial: non-blocking reads, writes bounded by the budget.

    A device path is locked (``flock``, pyserial's ``exclusive``): a second daemon on the same
    motor controller fails at open instead of interleaving its commands with ours.
    """
    port = serial.serial_for_url(
        params.url,
        baudrate=params.baudrate,
        bytesize=serial.EIGHTBITS,
        parity=serial.PARITY_NONE,
        stopbits=serial.STOPBITS_ONE,
        timeout=0,
        write_timeout=params.cycle_budget_s,
        exclusive=True,
    )
    sock = getattr(port, "_socket", None)  # socket:// (pyserial leaves Nagle on)
    if params.tcp_nodelay and isinstance(sock, socket.socket):
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return port


def create(role: str, params: SerialParams, ctx: Any) -> SerialRheostatDrive:
    """Registry factory: the ``rheostat`` role only (see :mod:`hal.registry`).

    Raises HalInitError when the budget does not fit inside the control period.
    """
    if role != "rheostat":
        raise HalInitError(f"the serial backend provides only the rheostat, not {role}")
    period = float(getattr(ctx, "period_s", 0.01))
    if params.cycle_budget_s >= period:
        raise HalInitError(
            f"hal.serial.cycle_budget_s ({params.cycle_budget_s:g} s) must be below the control "
            f"period ({period:g} s): a command would hold the cycle past its deadline"
        )
    return SerialRheostatDrive(params, log=getattr(ctx, "log", None))
