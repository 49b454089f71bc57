"""One python-can bus that survives bus errors: non-blocking drain, send, re-open, recording.

:class:`CanLink` owns a ``can.BusABC``. It never blocks its caller for long:

* ``drain()`` reads with ``recv(timeout=0)`` until nothing is waiting (at most
  ``max_frames_per_read`` frames), so a cycle takes what has arrived and goes on;
* ``send()`` waits at most ``send_timeout_s`` for room in the transmit queue; a failed send
  (timeout, full queue) fails that frame only, ``send_errors_to_reopen`` in a row count as a
  bus fault;
* an error frame (not bus-off) is counted and logged once until a good frame arrives
  (``can_bus_error`` kind ``error_frame``, then ``can_bus_error_cleared``);
* a ``can.CanError`` from a receive (bus-off, adapter unplugged, socket error), such a run of
  failed sends, or an error frame reporting bus-off, starts an *episode*: it is logged once
  (``can_bus_error``), the bus is shut down, and every ``recovery_interval_s`` a helper thread
  tries to open a new one. The caller's next drain/send after a successful re-open picks it up;
  the episode ends (``can_bus_recovered``, with the time it was down) with the first frame
  received or sent through the new bus, so an adapter that opens but fails again stays one
  episode. While down, drains return nothing and sends fail at once.

On socketcan the controller's own bus-off recovery is the kernel's: configure it with
``ip link set can0 type can bitrate 500000 restart-ms 100``; re-opening the socket then finds a
restarted controller. python-can's socketcan socket receives error frames (bus-off among them).

Only classic data frames with 11-bit ids reach the caller (the DBC has no other kind): a 29-bit
frame with the same number as a DBC frame, a CAN-FD frame or a remote frame is counted as
``rx_other_format`` and dropped.

Receive filters: the ids to accept are passed to python-can as ``can_filters`` when the interface
filters in the kernel or hardware (it overrides ``BusABC._apply_filters``: socketcan, kvaser,
vector, ...). For interfaces that filter in software (virtual, udp_multicast) the ids are
checked here instead: python-can's software filter makes ``recv(timeout=0)`` return None after a
non-matching frame even when more are queued, which would stop a drain early.

Recording: with ``record_path`` every frame received (before filtering by id) and sent is
queued (``SimpleQueue.put_nowait``, about 0.2 us) and a writer thread hands it to ``can.Logger``
(BLF, ASC or candump .log by suffix) in batches, so file I/O and BLF compression stay off the
caller's thread.
"""

from __future__ import annotations

import contextlib
import queue
import select
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from hal.base import HalInitError
from hal.can.params import CanParams
from hal.can.pycan import can

#: Error-frame class bit for bus-off (linux/can/error.h CAN_ERR_BUSOFF).
CAN_ERR_BUSOFF = 0x40

STATE_CLOSED = "closed"
STATE_ACTIVE = "active"
STATE_DOWN = "down"  # after an error, waiting to re-open

BusFactory = Callable[..., can.BusABC]


def _filters_in_software(bus: can.BusABC) -> bool:
    return type(bus)._apply_filters is can.BusABC._apply_filters


class _Recorder:
    """Writes frames to ``can.Logger(path)`` on its own thread, in batches."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._q: queue.SimpleQueue[can.Message | None] = queue.SimpleQueue()
        try:
            self._writer = can.Logger(path)
        except Exception as exc:  # OSError, ValueError (suffix) from python-can
            raise HalInitError(f"cannot record CAN traffic to {path!r}: {exc}") from exc
        self.written = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="can-recorder", daemon=True)
        self._thread.start()

    def put(self, msg: can.Message) -> None:
        self._q.put_nowait(msg)

    def _run(self) -> None:
        q = self._q
        while True:
            item = q.get()
            batch = [item]
            while True:
                try:
                    batch.append(q.get_nowait())
                except queue.Empty:
                    break
            for msg in batch:
                if msg is None:
                    self._finish()
                    return
                try:
                    self._writer.on_message_received(msg)
                    self.written += 1
                except Exception:  # a full disk must not kill the thread
                    self.errors += 1
            time.sleep(0.01)

    def _finish(self) -> None:
        try:
            self._writer.stop()
        except Exception:
            self.errors += 1

    def close(self) -> None:
        if self._thread.is_alive():
            self._q.put_nowait(None)
            self._thread.join(timeout=5.0)


class CanLink:
    """A python-can bus opened from :class:`CanParams`, re-opened after errors.

    Args:
        params: the bus settings.
        receive_ids: frame ids to accept (others are dropped and counted as ``rx_filtered``).
        now: monotonic time, s (the loop clock's ``now``; recovery is timed with it).
        log: structlog-style logger or None.
        bus_factory: builds the bus (default ``can.Bus``); tests pass a wrapper that fails.
    """

    def __init__(
        self,
        params: CanParams,
        receive_ids: Iterable[int],
        *,
        now: Callable[[], float] = time.monotonic,
        log: Any = None,
        bus_factory: BusFactory | None = None,
    ) -> None:
        self.params = params
        self.receive_ids = frozenset(receive_ids)
        self._now = now
        self._log = log
        self._factory: BusFactory = bus_factory or can.Bus
        self.bus: can.BusABC | None = None
        self.state = STATE_CLOSED
        self._soft_filter = True
        self._recorder: _Recorder | None = None
        self._next_try = 0.0
        self._down_since = 0.0
        self._reopen: threading.Thread | None = None
        self._pending: can.BusABC | None = None
        self._pending_error = ""
        self.last_error = ""
        self._error_frame_episode = False
        self._recovering = False  # down, or re-opened with no frame through it yet
        # the state changes (down, re-opened, recovered) may come from two threads: one that
        # sends (the bench plant's publisher) and one that receives (its command thread)
        self._state_lock = threading.RLock()
        # counters
        self.rx_frames = 0
        self.rx_filtered = 0
        self.rx_other_format = 0
        self.tx_frames = 0
        self.tx_errors = 0
        self.tx_timeouts = 0
        self._tx_fail_run = 0
        self.bus_errors = 0
        self.error_frames = 0
        self.bus_off = 0
        self.episodes = 0
        self.reopen_attempts = 0
        self.reopens = 0

    # --- lifecycle ----------------------------------------------------------------------------
    def _make_bus(self) -> can.BusABC:
        p = self.params
        kwargs: dict[str, Any] = dict(p.bus_kwargs())
        if p.bitrate:
            kwargs["bitrate"] = p.bitrate
        bus = self._factory(interface=p.interface, channel=p.channel, **kwargs)
        if not _filters_in_software(bus) and self.receive_ids:
            bus.set_filters(
                [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in self.receive_ids]
            )
        return bus

    def _install(self, bus: can.BusABC) -> None:
        self.bus = bus
        self._tx_fail_run = 0
        self._soft_filter = _filters_in_software(bus)
        self.state = STATE_ACTIVE

    def open(self) -> None:
        """Open the bus (and the recording). Raises HalInitError when it cannot be opened."""
        if self.state != STATE_CLOSED:
            return
        try:
            bus = self._make_bus()
        except Exception as exc:  # CanError, ImportError (missing driver), OSError, ValueError
            raise HalInitError(
                f"cannot open CAN bus interface={self.params.interface!r} "
                f"channel={self.params.channel!r}: {exc}"
            ) from exc
        self._install(bus)
        if self.params.record_path:
            try:
                self._recorder = _Recorder(self.params.record_path)
            except HalInitError:
                self._shutdown_bus(bus)
                self.bus = None
                self.state = STATE_CLOSED
                raise

    def close(self) -> None:
        """Shut the bus down and finish the recording; safe to call twice."""
        if self._reopen is not None:
            self._reopen.join(timeout=5.0)
            self._reopen = None
        for bus in (self.bus, self._pending):
            if bus is not None:
                self._shutdown_bus(bus)
        self.bus = None
        self._pending = None
        self.state = STATE_CLOSED
        if self._recorder is not None:
            self._recorder.close()
            self._recorder = None

    @staticmethod
    def _shutdown_bus(bus: can.BusABC) -> None:
        # shutting down a broken bus may fail; it is being dropped anyway
        with contextlib.suppress(Exception):
            bus.shutdown()

    # --- errors and recovery ------------------------------------------------------------------
    def _fault(self, kind: str, detail: str) -> None:
        """Enter (or stay in) a down episode; log once per episode."""
        with self._state_lock:
            self._fault_locked(kind, detail)

    def _fault_locked(self, kind: str, detail: str) -> None:
        self.last_error = detail
        if self.state == STATE_DOWN:
            return
        now = self._now()
        self._next_try = now + self.params.recovery_interval_s
        bus, self.bus = self.bus, None
        self.state = STATE_DOWN
        if bus is not None:
            self._shutdown_bus(bus)
        if self._recovering:  # a re-opened bus that failed before any traffic: same episode
            return
        self.episodes += 1
        self._down_since = now
        self._recovering = True
        if self._log is not None:
            self._log.warning(
                "can_bus_error",
                kind=kind,
                error=detail,
                interface=self.params.interface,
                channel=self.params.channel,
                retry_in_s=self.params.recovery_interval_s,
            )

    def _try_reopen(self) -> None:
        try:
            self._pending = self._make_bus()
        except Exception as exc:
            self._pending_error = f"{type(exc).__name__}: {exc}"

    def _service(self) -> None:
        """While down: pick up a bus opened by the helper thread, or start the next attempt."""
        with self._state_lock:
            if self.state == STATE_DOWN:
                self._service_locked()

    def _service_locked(self) -> None:
        t = self._reopen
        if t is not None:
            if t.is_alive():
                return
            self._reopen = None
            bus, self._pending = self._pending, None
            if bus is not None:
                self._install(bus)
                self.reopens += 1
                return
            self.last_error = self._pending_error
            self._next_try = self._now() + self.params.recovery_interval_s
            return
        if self._now() >= self._next_try:
            self.reopen_attempts += 1
            self._reopen = threading.Thread(target=self._try_reopen, name="can-reopen", daemon=True)
            self._reopen.start()

    def _recovered(self) -> None:
        """The first frame through a re-opened bus ends the episode."""
        with self._state_lock:
            if not self._recovering:
                return
            self._recovering = False
        if self._log is not None:
            self._log.info(
                "can_bus_recovered",
                interface=self.params.interface,
                channel=self.params.channel,
                down_s=round(self._now() - self._down_since, 3),
                attempts=self.reopen_attempts,
            )

    def wait_reopen(self, timeout_s: float = 5.0) -> None:
        """Wait for a running re-open attempt to finish (for tests and orderly shutdown)."""
        t = self._reopen
        if t is not None:
            t.join(timeout=timeout_s)

    # --- traffic ------------------------------------------------------------------------------
    def drain(self) -> list[can.Message]:
        """Every frame waiting now (classic 11-bit data frames of the accepted ids, and error
        frames), at most ``max_frames_per_read``; never waits. Empty while the bus is down.
        29-bit, CAN-FD and remote frames are counted (``rx_other_format``) and dropped."""
        out: list[can.Message] = []
        if self._ready():
            self._drain_into(out, self.params.max_frames_per_read)
        return out

    def receive(self, timeout_s: float) -> list[can.Message]:
        """As :meth:`drain`, but waiting up to ``timeout_s`` for the first frame (select on the
        bus's descriptor, or python-can's own blocking receive where there is none). For a
        thread that acts on frames as they arrive; a down bus waits at most 10 ms."""
        out = self.drain()
        if out or timeout_s <= 0.0:
            return out
        if not self._ready():
            time.sleep(min(timeout_s, 0.01))
            return out
        fd = self.fileno()
        if fd >= 0:
            try:
                ready, _, _ = select.select([fd], [], [], timeout_s)
            except (OSError, ValueError):  # closed under us: the next call finds it down
                return out
            if ready:
                self._drain_into(out, self.params.max_frames_per_read)
            return out
        bus = self.bus
        assert bus is not None
        try:
            msg = bus.recv(timeout=timeout_s)
        except Exception as exc:  # can.CanError, or OSError from a driver
            self.bus_errors += 1
            self._fault("recv", f"{type(exc).__name__}: {exc}")
            return out
        if msg is not None and not self._take(msg, out):
            self._drain_into(out, self.params.max_frames_per_read - 1)
        return out

    def _ready(self) -> bool:
        if self.state != STATE_ACTIVE:
            if self.state == STATE_DOWN:
                self._service()
            if self.state != STATE_ACTIVE:
                return False
        return True

    def _drain_into(self, out: list[can.Message], limit: int) -> None:
        bus = self.bus
        if bus is None:
            return
        for _ in range(limit):
            try:
                msg = bus.recv(timeout=0)
            except Exception as exc:  # can.CanError, or OSError etc. from a driver: a bus fault
                self.bus_errors += 1
                self._fault("recv", f"{type(exc).__name__}: {exc}")
                return
            if msg is None or self._take(msg, out):
                return

    def _take(self, msg: can.Message, out: list[can.Message]) -> bool:
        """One received frame: counted, recorded, filtered into ``out``. True when the bus
        went down with it (bus-off): stop reading."""
        if self._recovering:
            self._recovered()
        msg.is_rx = True  # some interfaces (virtual) pass on the sender's flag
        rec = self._recorder
        if rec is not None:
            rec.put(msg)
        if msg.is_error_frame:
            self.error_frames += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.bus_off += 1
                self._fault("bus_off", f"error frame 0x{msg.arbitration_id:X}: bus-off")
                return True
            if not self._error_frame_episode:
                self._error_frame_episode = True
                if self._log is not None:
                    self._log.warning(
                        "can_bus_error",
                        kind="error_frame",
                        error=f"error frame 0x{msg.arbitration_id:X}",
                        interface=self.params.interface,
                        channel=self.params.channel,
                    )
            out.append(msg)
            return False
        self.rx_frames += 1
        if self._error_frame_episode:
            self._error_frame_episode = False
            if self._log is not None:
                self._log.info(
                    "can_bus_error_cleared",
                    interface=self.params.interface,
                    channel=self.params.channel,
                    error_frames=self.error_frames,
                )
        if msg.is_extended_id or msg.is_fd or msg.is_remote_frame:
            # a 29-bit, CAN-FD or remote frame is no frame of the DBC, whatever its number
            self.rx_other_format += 1
            return False
        if self._soft_filter and self.receive_ids and msg.arbitration_id not in self.receive_ids:
            self.rx_filtered += 1
            return False
        out.append(msg)
        return False

    def send(self, arbitration_id: int, data: bytes | bytearray) -> bool:
        """Send one classic 11-bit frame; False (counted) when the bus is down or refused it."""
        if self.state != STATE_ACTIVE:
            if self.state == STATE_DOWN:
                self._service()
            if self.state != STATE_ACTIVE:
                self.tx_errors += 1
                return False
        bus = self.bus
        assert bus is not None
        msg = can.Message(
            arbitration_id=arbitration_id,
            data=data,
            is_extended_id=False,
            is_rx=False,
            channel=self.params.channel,
            timestamp=time.time(),
        )
        try:
            bus.send(msg, timeout=self.params.send_timeout_s)
        except Exception as exc:  # can.CanError, or OSError from a driver
            self.tx_errors += 1
            self._tx_fail_run += 1
            detail = f"{type(exc).__name__}: {exc}"
            self.last_error = detail
            if isinstance(exc, can.CanTimeoutError):
                self.tx_timeouts += 1
            if self._tx_fail_run >= self.params.send_errors_to_reopen:
                self.bus_errors += 1
                self._fault("send", f"{self._tx_fail_run} sends failed in a row, last {detail}")
            return False
        self._tx_fail_run = 0
        self.tx_frames += 1
        if self._recovering:
            self._recovered()
        if self._recorder is not None:
            self._recorder.put(msg)
        return True

    def fileno(self) -> int:
        """The bus's file descriptor for select/poll, or -1 (down, or not supported)."""
        bus = self.bus
        if bus is None:
            return -1
        try:
            return int(bus.fileno())
        except (NotImplementedError, AttributeError, OSError):
            return -1

    def diagnostics(self) -> dict[str, int | float | str]:
        d: dict[str, int | float | str] = {
            "bus_state": self.state,
            "interface": self.params.interface,
            "channel": self.params.channel,
            "rx_frames": self.rx_frames,
            "rx_filtered": self.rx_filtered,
            "rx_other_format": self.rx_other_format,
            "tx_frames": self.tx_frames,
            "tx_errors": self.tx_errors,
            "tx_timeouts": self.tx_timeouts,
            "bus_errors": self.bus_errors,
            "error_frames": self.error_frames,
            "bus_off": self.bus_off,
            "error_episodes": self.episodes,
            "reopen_attempts": self.reopen_attempts,
            "reopens": self.reopens,
            "last_error": self.last_error,
        }
        if self._recorder is not None:
            d["recorded"] = self._recorder.written
            d["record_errors"] = self._recorder.errors
        return d
