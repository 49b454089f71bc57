"""The CAN backend: sensors and (optionally) the rheostat drive on one python-can bus.

``create(role, params, ctx)`` is the registry's factory (``hal.registry``: backend ``can``):

* ``sensors`` -> :class:`CanSensorSource`: each ``read()`` drains the frames that have arrived
  (``recv(timeout=0)``, never waiting), checks them (id format, DLC, CRC, the E2E checks of
  :mod:`hal.can.e2e`, DBC range) and returns the latest value of each channel with its health
  (see :mod:`hal.can.receiver`). A frame kind entering or leaving E2E INVALID is logged once
  (``can_e2e_invalid`` with the reason, ``can_e2e_valid``);
* ``rheostat`` -> :class:`CanRheostatDrive`: ``command_angle()`` sends ``RHEO_CMD`` (counter and
  CRC filled in); ``feedback()`` reports the measured angle of ``RHEO_STATUS``.

When both roles are on CAN they share one :class:`CanSession` (one bus, one set of counters)
through ``ctx.shared["can"]``. Freshness uses ``ctx.clock.now()`` (the loop's clock): a frame is
stamped with the clock's time when it is drained.

Latency: the drive records, for each command, the time from the receive timestamp of the newest
sensor frame before it to the moment the command left (``rx_to_tx_p50_us``/``_p99_us`` in
``diagnostics()``, over the last 4096 commands): the "sensor frame arrival -> command leaving"
figure of the daemon's CAN path, read from a running daemon.

Bus errors and bus-off never stop the loop: the link logs the episode once, re-opens the bus
every ``recovery_interval_s`` from a helper thread, and meanwhile reads return stale channels and
commands raise :class:`hal.base.HalIOError` (the loop records it and commands again next cycle).
"""

from __future__ import annotations

import math
import select
import time
from array import array
from collections import deque
from typing import Any

from hal.base import Clock, HalInitError, HalIOError, Health, RheostatDrive, Sample, SensorSource
from hal.can.bus import CanLink
from hal.can.codec import FrameCodec
from hal.can.e2e import INVALID, E2EState
from hal.can.params import CanParams
from hal.can.receiver import ChannelReceiver


class CanSession:
    """The bus, codec and channel state of one ``hal.can`` section, shared by both roles.

    Args:
        params: the section.
        clock: time for freshness and recovery (the loop's clock).
        log: structlog-style logger or None.
        bus_factory: builds the python-can bus (default ``can.Bus``; tests inject failures).
        rx_timestamps: judge E2E timing on the frames' receive time stamps (default: when the
            clock is the wall clock; on a virtual clock the clock's time when drained).
    """

    def __init__(
        self,
        params: CanParams,
        clock: Clock,
        log: Any = None,
        *,
        bus_factory: Any = None,
        rx_timestamps: bool | None = None,
    ) -> None:
        self.params = params
        self.clock = clock
        self.log = log
        self.codec = FrameCodec.from_file(params.dbc, params.e2e)
        self.receiver = ChannelReceiver(self.codec, params)
        self._rx_frames = frozenset(self.receiver.frame_ids)
        self._guards = tuple(self.codec.guards[fid] for fid in self.receiver.frame_ids)
        self._e2e_seen: dict[int, E2EState] = {}
        self._rx_stamped = bool(clock.realtime) if rx_timestamps is None else rx_timestamps
        #: True when frames are judged on their receive time stamps (python-can's, on the wall
        #: clock: ``time.time()``), False when on the session clock's time when drained
        self.rx_timestamps = self._rx_stamped
        ids = params.receive_ids or self.codec.ids_received_by(params.node)
        if not ids:
            raise HalInitError(
                f"hal.can: the DBC names no frame received by node {params.node!r} and "
                f"receive_ids is empty: nothing to receive"
            )
        unknown = [i for i in params.receive_ids if i not in self.codec.frames]
        if unknown:
            raise HalInitError(
                f"hal.can.receive_ids: 0x{unknown[0]:03X} is not a frame of {params.dbc}"
            )
        pv = self.receiver.preview
        if pv is not None and params.receive_ids and pv[0].frame_id not in params.receive_ids:
            raise HalInitError(
                f"{params.dbc}: hal.can.receive_ids: the preview's frame {pv[0].name} "
                f"(0x{pv[0].frame_id:03X}) is not received: add it, or set "
                f'hal.can.signals.preview to "" (no preview channel)'
            )
        cmd_spec, cmd_sig = self.codec.locate(params.signals.command)
        self.cmd_id = cmd_spec.frame_id
        self.cmd_name = cmd_spec.name
        # the command id is received too: a command this session did not send is another
        # commander's (one commander per rheostat)
        self.link = CanLink(
            params, (*ids, self.cmd_id), now=clock.now, log=log, bus_factory=bus_factory
        )
        self._sent: deque[bytes] = deque(maxlen=64)  # payloads sent lately (echoes come back)
        #: RHEO_CMD frames received that this session did not send
        self.foreign_commands = 0
        self._foreign_t = -math.inf  # the clock's time of the last one
        self._foreign_episode = False
        #: True while this session's rheostat drive is open (commands on the bus matter)
        self.commanding = False
        #: a foreign command this recent (s) makes every command of this session fail
        self.commander_hold_s = 3.0 * (cmd_spec.cycle_time_s or 0.01)
        self.cmd_signal = cmd_sig.name
        self.cmd_lo = cmd_sig.minimum
        self.cmd_hi = cmd_sig.maximum
        self._users = 0
        #: receive timestamp (msg.timestamp, s) of the newest sensor frame not yet followed by
        #: a command; NaN once a command went out after it
        self.rx_stamp = math.nan
        self.latency = LatencyRing()

    def acquire(self) -> None:
        """Open the bus for one more user (the first opens it). Raises HalInitError."""
        if self._users == 0:
            self.link.open()
        self._users += 1

    def release(self) -> None:
        """Drop one user (the last closes the bus)."""
        if self._users > 0:
            self._users -= 1
            if self._users == 0:
                self.link.close()

    def poll(self) -> None:
        """Take every frame waiting on the bus (never waits)."""
        msgs = self.link.drain()
        if self._foreign_episode and self.clock.now() - self._foreign_t > 1.0:
            self._foreign_episode = False
            if self.log is not None:
                self.log.info(
                    "can_second_commander_gone", frame=self.cmd_name, frames=self.foreign_commands
                )
        if not msgs:
            return
        now = self.clock.now()
        frame = self.receiver.frame
        stamp = self.rx_stamp
        # E2E timing on the frames' own receive time stamps (the kernel's), so frames drained
        # together keep their spacing; on a virtual clock (tests) the clock's time instead
        stamped = self._rx_stamped
        changes = self._e2e_changes()
        cmd_id = self.cmd_id
        for msg in msgs:
            if msg.is_error_frame:
                continue
            if msg.arbitration_id == cmd_id:
                self._command_heard(msg, now)
                continue
            ts = msg.timestamp
            frame(msg.arbitration_id, msg.data, msg.dlc, now, ts if stamped else now)
            if not stamp >= ts:  # also when stamp is NaN
                stamp = ts
        self.rx_stamp = stamp
        if self._e2e_changes() != changes:
            self._log_e2e()

    def _command_heard(self, msg: Any, now: float) -> None:
        """A command frame on the bus: this session's own (an interface that hands sent frames
        back, such as udp_multicast) or another commander's."""
        if bytes(msg.data) in self._sent:
            return
        self.foreign_commands += 1
        self._foreign_t = now
        if self.commanding and not self._foreign_episode:
            self._foreign_episode = True
            if self.log is not None:
                self.log.warning(
                    "can_second_commander",
                    frame=self.cmd_name,
                    frame_id=f"0x{self.cmd_id:03X}",
                    detail="another node sends rheostat commands on this bus",
                )

    def commanded(self, data: bytes | bytearray) -> None:
        """This session sent a command with this payload (its echo is not another's)."""
        self._sent.append(bytes(data))

    def second_commander(self, now: float) -> bool:
        """True while another commander's frames come (one within ``commander_hold_s``)."""
        return now - self._foreign_t <= self.commander_hold_s

    def _e2e_changes(self) -> int:
        return sum(g.changes for g in self._guards)

    def _log_e2e(self) -> None:
        """Log each frame kind that entered or left INVALID since the last look (once per
        change: an attack or a noisy bus does not flood the log)."""
        for fid, guard in self.codec.guards.items():
            state = guard.state
            before = self._e2e_seen.get(fid)
            if state == before:
                continue
            self._e2e_seen[fid] = state
            if self.log is None or fid not in self._rx_frames:
                continue
            name = self.codec.frames[fid].name
            st = guard.stats
            if state == INVALID:
                self.log.warning(
                    "can_e2e_invalid",
                    frame=name,
                    frame_id=f"0x{fid:03X}",
                    reason=guard.reason,
                    conflicts=st.conflicts,
                    wrong_sequence=st.wrong_sequence,
                    early=st.early,
                    rate_exceeded=st.rate_exceeded,
                    corrupted=st.corrupted,
                )
            elif before == INVALID:
                self.log.info("can_e2e_valid", frame=name, frame_id=f"0x{fid:03X}")

    def sent_command(self) -> None:
        """A command went out: record the time since the newest frame received before it."""
        stamp = self.rx_stamp
        if stamp == stamp:
            self.rx_stamp = math.nan
            self.latency.add(time.time() - stamp)

    def diagnostics(self) -> dict[str, int | float | str]:
        d = self.link.diagnostics()
        d.update(self.codec.stats_dict())
        d.update(self.codec.states_dict())
        d["foreign_commands"] = self.foreign_commands
        st = self.receiver.rheostat_status
        d["rheostat_status"] = "none" if st is None else str(st)
        d.update(self.latency.summary())
        return d


class LatencyRing:
    """The last ``size`` frame-arrival -> command-sent times, s, with percentiles on demand.

    The arrival is the frame's receive timestamp from python-can (``Message.timestamp``: the
    kernel's receive time on socketcan and udp_multicast, the send time on virtual), the
    departure ``time.time()`` right after ``bus.send`` returned. Interfaces whose timestamps
    are not on the wall clock (some vendors' hardware clocks) give values outside [0, 1) s,
    which are counted as ``rx_to_tx_discarded`` instead.
    """

    def __init__(self, size: int = 4096) -> None:
        self._buf = array("d", bytes(8 * size))
        self._size = size
        self._n = 0
        self.discarded = 0

    def add(self, dt_s: float) -> None:
        if not 0.0 <= dt_s < 1.0:
            self.discarded += 1
            return
        self._buf[self._n % self._size] = dt_s
        self._n += 1

    def summary(self) -> dict[str, int | float]:
        """``rx_to_tx_n``, ``rx_to_tx_p50_us``, ``rx_to_tx_p99_us``, ``rx_to_tx_max_us`` over
        the last ``size`` commands (NaN when none), ``rx_to_tx_discarded``."""
        n = min(self._n, self._size)
        xs = sorted(self._buf[:n])
        out: dict[str, int | float] = {"rx_to_tx_n": self._n, "rx_to_tx_discarded": self.discarded}
        if xs:
            out["rx_to_tx_p50_us"] = round(xs[n // 2] * 1e6, 1)
            out["rx_to_tx_p99_us"] = round(xs[min(n - 1, int(0.99 * n))] * 1e6, 1)
            out["rx_to_tx_max_us"] = round(xs[-1] * 1e6, 1)
        else:
            out["rx_to_tx_p50_us"] = out["rx_to_tx_p99_us"] = out["rx_to_tx_max_us"] = math.nan
        return out


class _SessionUser:
    """One user of a shared :class:`CanSession`: open and close acquire and release it once."""

    def __init__(self, session: CanSession) -> None:
        self.session = session
        self._open = False

    def open(self) -> None:
        if not self._open:
            self.session.acquire()
            self._open = True

    def close(self) -> None:
        if self._open:
            self._open = False
            self.session.release()


class CanSensorSource(_SessionUser, SensorSource):
    """Sensor channels from the frames of the DBC (see the module docstring).

    :meth:`wait_until` is a waker for the control loop's wait stage
    (``ControlLoop.wait_until``): a frame-driven cycle. It returns as soon as every expected
    frame kind has brought a good frame since the last :meth:`read`, woken by the bus's
    descriptor (each frame is taken, checked and decoded as it comes), and at the grid point
    when they have not: a period whose frames are late, lost or rejected runs as before. A
    period's frames are those received (kernel time stamp) within half a frame cycle before
    its grid point; the cycle never starts earlier than that, so it keeps its place on the
    grid, the loop its accounting, and a late set of the period before cannot pull the cycles
    half a period early onto old frames. Off (a plain sleep to the grid point)
    with ``frame_driven: false``, on a virtual clock, or on an interface without a descriptor
    (python-can's ``virtual``).

    The frames waited for (:attr:`wake_frames`) are those of a channel the sample needs whose
    DBC cycle time (``GenMsgCycleTime``) is at most the control period ``period_s``: a period
    brings one of each. A slower or event-driven frame is read as it is, never waited for (it
    would hold most cycles to the grid point); with none left, the cycle is not frame-driven.
    """

    def __init__(self, session: CanSession, period_s: float = 0.0) -> None:
        super().__init__(session)
        self._last_read = -math.inf
        frames = session.codec.frames
        limit = period_s * (1.0 + 1e-9) if period_s > 0.0 else math.inf
        cycle = {fid: frames[fid].cycle_time_s or 0.0 for fid in session.receiver.expected_frames}
        #: the frame ids a frame-driven cycle waits for (see the class docstring)
        self.wake_frames: tuple[int, ...] = tuple(
            fid for fid, c in cycle.items() if 0.0 < c <= limit
        )
        slowest = max((cycle[fid] for fid in self.wake_frames), default=0.0)
        #: how long before its grid point a frame-driven cycle may start, s (half a frame cycle,
        #: at most half a period)
        self.early_s = 0.5 * min(slowest, period_s if period_s > 0.0 else slowest)
        #: cycles started by their frames / at their grid point (frame-driven waits only)
        self.frame_wakes = 0
        self.grid_wakes = 0

    def open(self) -> None:
        """Open the bus; with ``frame_driven``, log what the cycle waits for
        (``can_frame_driven``), or why it cannot be (``can_frame_driven_off``, a warning)."""
        was_open = self._open
        super().open()
        s = self.session
        if was_open or not s.params.frame_driven or s.log is None or not s.clock.realtime:
            return
        names = [s.codec.frames[fid].name for fid in self.wake_frames]
        if self.early_s <= 0.0:
            s.log.warning(
                "can_frame_driven_off",
                reason="no sensor frame has a DBC cycle time (GenMsgCycleTime) of at most the "
                "control period: each cycle starts at its grid point",
            )
        elif s.link.fileno() < 0:
            s.log.warning(
                "can_frame_driven_off",
                reason=f"interface {s.params.interface!r} has no descriptor to wait on: each "
                "cycle starts at its grid point",
            )
        else:
            s.log.info("can_frame_driven", frames=names, early_ms=round(self.early_s * 1e3, 3))

    def read(self) -> Sample:
        s = self.session
        s.poll()
        now = s.clock.now()
        self._last_read = now  # frames taken from here on belong to the next cycle
        return s.receiver.sample(now)

    def wait_until(self, deadline_s: float) -> float:
        """Wait until this period's sensor frames are all in, or until ``deadline_s``, whichever
        comes first (see the class docstring); returns the wake-up time on the session's
        clock."""
        s = self.session
        clock = s.clock
        if not (s.params.frame_driven and clock.realtime and self.early_s > 0.0):
            return clock.sleep_until(deadline_s)
        earliest = deadline_s - self.early_s
        spin = float(getattr(clock, "spin_s", 0.0))
        fresh = s.receiver.fresh_since
        wake_frames = self.wake_frames
        since = self._last_read
        # this period's frames are those received within the window before the grid point:
        # a set received earlier (a late one of the period before) does not start the cycle,
        # which would then run half a period early on old frames, and stay there
        since_rx = earliest + (time.time() - clock.now()) if s.rx_timestamps else -math.inf
        while True:
            fd = s.link.fileno()
            if fd < 0:  # no descriptor, or the bus is down: the grid point
                break
            s.poll()
            now = clock.now()
            if fresh(since, since_rx, wake_frames):
                self.frame_wakes += 1
                return clock.sleep_until(earliest) if now < earliest else now
            left = deadline_s - spin - now
            if left <= 0.0:
                break
            try:
                select.select([fd], [], [], left)
            except (OSError, ValueError):  # closed under us: the grid point
                break
        self.grid_wakes += 1
        return clock.sleep_until(deadline_s)

    def diagnostics(self) -> dict[str, int | float | str]:
        d = self.session.diagnostics()
        d["frame_wakes"] = self.frame_wakes
        d["grid_wakes"] = self.grid_wakes
        return d


class CanRheostatDrive(_SessionUser, RheostatDrive):
    """The rheostat motor controller on CAN: ``RHEO_CMD`` out, ``RHEO_STATUS`` back.

    One commander per rheostat. Before its first command the drive listens for
    ``commander_probe_s`` for another node's ``RHEO_CMD``; one heard refuses the start
    (HalInitError), as the serial drive's exclusive lock refuses a second daemon. Once running
    it cannot silence another commander: while one is heard (within ``commander_hold_s``) every
    command still goes out and then raises HalIOError naming it, so the loop records a write
    fault in each row and the fault log says why; the rheostat controller's own E2E check takes
    neither commander's frames while their counters conflict (the bench plant holds still).
    """

    def __init__(self, session: CanSession) -> None:
        super().__init__(session)
        self.commands_sent = 0
        self.commands_clipped = 0
        self.commands_failed = 0

    def open(self) -> None:
        """Open the bus and make sure no other node commands this rheostat. Raises
        HalInitError."""
        if self._open:
            return
        super().open()
        s = self.session
        s.commanding = True
        probe = s.params.commander_probe_s
        if probe <= 0.0:
            return
        seen = s.foreign_commands
        end = time.monotonic() + probe
        while s.foreign_commands == seen and time.monotonic() < end:
            s.poll()
            time.sleep(0.002)
        s.poll()
        if s.foreign_commands != seen:
            heard = s.foreign_commands - seen
            self.close()
            raise HalInitError(
                f"hal.can: another commander sends {s.cmd_name} (0x{s.cmd_id:03X}) on "
                f"{s.params.interface} {s.params.channel} ({heard} frame(s) in "
                f"{probe:g} s): one commander per rheostat; stop the other one first"
            )

    def command_angle(self, angle_deg: float) -> None:
        """Send one command frame. An angle outside the DBC range [0, 100] deg is clipped (and
        counted); NaN or infinity, a bus that is down or a full transmit queue raise
        HalIOError, and so does a command sent while another commander is heard (after it
        went out)."""
        s = self.session
        a = float(angle_deg)
        if not math.isfinite(a):
            self.commands_failed += 1
            raise HalIOError(f"rheostat command {angle_deg!r} deg is not a finite number")
        if a < s.cmd_lo or a > s.cmd_hi:
            self.commands_clipped += 1
            a = min(max(a, s.cmd_lo), s.cmd_hi)
        counter = s.codec.next_counter(s.cmd_id)
        fid, data = s.codec.encode(s.cmd_id, {s.cmd_signal: a})
        s.commanded(data)
        if not s.link.send(fid, data):
            s.codec.withdraw(fid, counter)  # the next command takes its place in the sequence
            self.commands_failed += 1
            raise HalIOError(
                f"CAN rheostat command not sent (bus {s.link.state}: {s.link.last_error})"
            )
        s.sent_command()
        self.commands_sent += 1
        if s.second_commander(s.clock.now()):
            raise HalIOError(
                f"another commander sends {s.cmd_name} (0x{s.cmd_id:03X}): "
                f"{s.foreign_commands} of its frames heard; the rheostat may follow either"
            )

    def close(self) -> None:
        if self._open:
            self.session.commanding = False
        super().close()

    def feedback(self) -> tuple[float, Health]:
        """The angle of the latest ``RHEO_STATUS``, deg, and its health (STALE after the
        rheostat_angle timeout; INVALID on SNA or status SENSOR_FAULT)."""
        s = self.session
        s.poll()
        return s.receiver.angle(s.clock.now())

    def diagnostics(self) -> dict[str, int | float | str]:
        d = self.session.diagnostics()
        d["commands_sent"] = self.commands_sent
        d["commands_clipped"] = self.commands_clipped
        d["commands_failed"] = self.commands_failed
        return d


def create(role: str, params: CanParams, ctx: Any) -> SensorSource | RheostatDrive:
    """Registry factory: the ``sensors`` or ``rheostat`` device of the ``hal.can`` section.

    ``ctx`` is a :class:`hal.registry.BuildContext`; both roles share ``ctx.shared["can"]``.
    ``ctx.options["can.bus_factory"]`` may replace ``can.Bus`` (tests);
    ``ctx.options["can.rx_timestamps"]`` forces E2E timing on (or off) the frames' own time
    stamps (tests that feed time-stamped frames on a virtual clock).
    """
    session = ctx.shared.get("can")
    if session is None:
        session = CanSession(
            params,
            ctx.clock,
            ctx.log,
            bus_factory=ctx.options.get("can.bus_factory"),
            rx_timestamps=ctx.options.get("can.rx_timestamps"),
        )
        ctx.shared["can"] = session
    if role == "sensors":
        return CanSensorSource(session, ctx.period_s)
    if role == "rheostat":
        return CanRheostatDrive(session)
    raise HalInitError(f"hal.can cannot provide role {role!r}")
