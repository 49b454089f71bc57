"""The seat's side of the CAN bus: sensor nodes and rheostat controller in one object.

The bench's plant process (``regenctl plant``) uses :class:`SeatCanNode` to speak exactly the
frames of ``config/seat.dbc`` that the real laser, IMU, power board and rheostat controller send,
with alive counters and CRCs, and to receive the daemon's rheostat command. It is the mirror of
:mod:`hal.can.backend`: it sends every DBC frame that ``params.node`` (the daemon) does not send,
and receives the ones it does. The optional PREVIEW frame (the floor ahead, from a cab or
front-axle sensor) goes out only when the seat has a preview to give.

Fault knobs for tests and for bench fault scenarios (:meth:`SeatCanNode.inject`): skip frames (the
counter still advances, so the receiver counts them lost), repeat a counter, corrupt a CRC,
truncate a frame (wrong DLC). A sensor that froze or dropped out is published as its ECU would
show it (``frozen`` / ``silent`` of :meth:`SeatCanNode.publish`): a frozen ECU repeats its last
frame, counter and all; a dropped-out one sends nothing (its counter does not advance).

Commands: the rheostat controller takes ``RHEO_CMD`` through the same E2E checks as the daemon's
sensor frames (:mod:`hal.can.e2e`, without the timing checks: the daemon's commands follow its
cycle, not a fixed schedule). While the command frame kind is INVALID (two commanders on the
id: their counters conflict) no command is taken; the controller holds where it is, as a motor
controller that cannot tell whose command is meant. :meth:`SeatCanNode.wait_commands` waits on
the bus for the next commands, for a loop that acts on commands as they arrive.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Collection, Mapping
from typing import Any, NamedTuple

from hal.base import CHANNELS, Health, Preview
from hal.can.bus import CanLink
from hal.can.codec import OK, FrameCodec
from hal.can.e2e import INVALID, E2EState
from hal.can.params import CanParams
from hal.can.receiver import locate, preview_signals

#: Fault kinds of :meth:`SeatCanNode.inject`.
FAULTS: tuple[str, ...] = ("skip", "repeat", "corrupt", "truncate")


class Command(NamedTuple):
    """A rheostat command taken from the bus."""

    angle_deg: float
    #: python-can's receive time stamp of its frame, s (the kernel's, on the wall clock)
    t_rx: float
    #: its alive counter
    counter: int


class SeatCanNode:
    """Sends the seat's sensor and rheostat-status frames; receives the rheostat command.

    Args:
        params: the same CAN section the daemon uses (interface, channel, DBC, signal names).
        log: structlog-style logger or None (bus errors and recoveries are logged).
        record_path: record this side's traffic (.blf, .asc, .log); ``params.record_path``
            belongs to the daemon and is not used here (two writers on one file would corrupt
            it when both sides load the same section).
        bus_factory: passed to :class:`CanLink` (tests).
    """

    def __init__(
        self,
        params: CanParams,
        log: Any = None,
        *,
        record_path: str = "",
        bus_factory: Any = None,
    ) -> None:
        # params.record_path is the daemon's recording; the node records only when asked
        params = dataclasses.replace(params, record_path=record_path)
        self.params = params
        self.codec = FrameCodec.from_file(params.dbc)
        self._log = log
        daemon_tx = self.codec.ids_sent_by(params.node)
        self.tx_ids = tuple(fid for fid in self.codec.frames if fid not in daemon_tx)
        self.link = CanLink(params, daemon_tx, now=time.monotonic, log=log, bus_factory=bus_factory)
        # channel -> (frame id, signal), plus the rheostat status signal
        refs = {ch: getattr(params.signals, ch) for ch in CHANNELS}
        refs["rheostat_status"] = params.signals.rheostat_status
        self._targets: dict[str, tuple[int, str]] = {}
        for key, ref in refs.items():
            spec, sig = locate(self.codec, params, key, ref)
            self._targets[key] = (spec.frame_id, sig.name)
        carrying = {fid for fid, _ in self._targets.values()}
        #: the frames every publish sends: those of the node's side carrying a channel or the
        #: rheostat status (a frame it has nothing to put in, such as PREVIEW without a
        #: preview, is not sent)
        self.cyclic_ids = tuple(fid for fid in self.tx_ids if fid in carrying)
        pv = preview_signals(self.codec, params)
        #: the preview's frame id, sent only with a preview (None: no preview channel)
        self.preview_id: int | None = None
        if pv is not None:
            spec, vel, lead = pv
            self._targets["preview"] = (spec.frame_id, vel.name)
            self._targets["preview_lead"] = (spec.frame_id, lead.name)
            if spec.frame_id in self.tx_ids and spec.frame_id not in carrying:
                self.preview_id = spec.frame_id
        cmd_spec, cmd_sig = self.codec.locate(params.signals.command)
        self._cmd_id = cmd_spec.frame_id
        self._cmd_signal = cmd_sig.name
        self._faults: dict[int, list[str]] = {}
        self._last_counter: dict[int, int] = {}
        self._last_data: dict[int, bytes] = {}
        self._cmd_guard = self.codec.guards[self._cmd_id]
        cycle = self.codec.frames[self._cmd_id].cycle_time_s or 0.01
        #: no command for this long: the next one starts a new sequence (E2E NODATA)
        self.command_timeout_s = 3.0 * cycle
        # time.monotonic() of the last command frame the E2E guard accepted (OK), taken or
        # refused: while the kind is INVALID its good frames count towards recovery, and an
        # expiry timed from the last *taken* command would reset that count every poll
        self._cmd_t = -math.inf
        self.published = 0
        self.send_failures = 0
        self.commands = 0
        #: good command frames not taken because the command kind was INVALID
        self.commands_refused = 0
        self.frames_frozen = 0
        self.frames_silent = 0

    def open(self) -> None:
        """Open the bus. Raises HalInitError."""
        self.link.open()

    def close(self) -> None:
        """Close the bus; safe to call twice."""
        self.link.close()

    def __enter__(self) -> SeatCanNode:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- faults -------------------------------------------------------------------------------
    def inject(self, frame: str | int, fault: str, count: int = 1) -> None:
        """Apply ``fault`` to the next ``count`` sends of ``frame`` (name or id).

        ``skip``: not sent (its counter value is used up, so the receiver sees a jump);
        ``repeat``: sent with the previous frame's counter; ``corrupt``: CRC byte inverted;
        ``truncate``: the last payload byte dropped (DLC one short).
        """
        if fault not in FAULTS:
            raise ValueError(f"fault must be one of {FAULTS}, got {fault!r}")
        fid = self.codec.frame(frame).frame_id
        self._faults.setdefault(fid, []).extend([fault] * int(count))

    # --- traffic ------------------------------------------------------------------------------
    def publish(
        self,
        *,
        deflection_m: float,
        seat_acc_mps2: float,
        base_acc_mps2: float,
        current_a: float,
        voltage_v: float,
        rheostat_angle_deg: float,
        rheostat_status: int = 0,
        preview: Preview | None = None,
        frozen: Collection[str] = (),
        silent: Collection[str] = (),
    ) -> None:
        """Send one set of sensor frames (counters advanced, checksums computed).

        Values outside a signal's DBC range are sent as they are (saturated at what the bit
        field holds), so the daemon sees them out of range; NaN is sent as SNA. A frame the bus
        refuses is counted in ``send_failures`` (the link logs and recovers), never raised.
        ``frozen`` and ``silent`` name channels (of :data:`hal.base.CHANNELS`, or
        ``"preview"``) whose sensor froze or dropped out: the frame carrying one is sent again
        exactly as last time (same counter, same payload), or not at all (its counter stays
        where it was).

        ``preview`` (:class:`hal.base.Preview`) goes out in the preview's frame (PREVIEW): its
        floor velocity (SNA when NaN or when its health is INVALID) and its lead. Without one
        that frame is not sent, as on a vehicle without a preview sensor.
        """
        values: dict[str, Any] = {
            "deflection": deflection_m,
            "seat_acc": seat_acc_mps2,
            "base_acc": base_acc_mps2,
            "current": current_a,
            "voltage": voltage_v,
            "rheostat_angle": rheostat_angle_deg,
            "rheostat_status": rheostat_status,
        }
        frames: dict[int, dict[str, Any]] = {fid: {} for fid in self.cyclic_ids}
        if preview is not None and "preview" in self._targets:
            vel = preview.floor_vel_mps
            values["preview"] = math.nan if preview.health == Health.INVALID else vel
            values["preview_lead"] = preview.lead_s
            if self.preview_id is not None:
                frames[self.preview_id] = {}
        for key, value in values.items():
            fid, sig = self._targets[key]
            if fid in frames:
                frames[fid][sig] = value
        hold = {self._targets[c][0] for c in frozen if c in self._targets}
        mute = {self._targets[c][0] for c in silent if c in self._targets}
        for fid, sigs in frames.items():
            if fid in mute:
                self.frames_silent += 1
                continue
            last = self._last_data.get(fid)
            if fid in hold and last is not None:
                self.frames_frozen += 1
                if not self.link.send(fid, last):
                    self.send_failures += 1
                continue
            self._send(fid, sigs)
        self.published += 1

    def send_frame(self, frame: str | int, values: Mapping[str, Any]) -> None:
        """Send one frame of the DBC with the given signal values (counter and CRC filled in)."""
        self._send(self.codec.frame(frame).frame_id, dict(values))

    def _send(self, fid: int, sigs: Mapping[str, Any]) -> None:
        pending = self._faults.get(fid)
        fault = pending.pop(0) if pending else None
        counter = None
        if fault == "repeat" and fid in self._last_counter:
            counter = self._last_counter[fid]
        used = self.codec.next_counter(fid) if counter is None else counter
        fid, data = self.codec.encode(fid, sigs, counter=counter)
        spec = self.codec.frames[fid]
        self._last_counter[fid] = used
        if fault == "skip":
            return
        if fault == "corrupt":
            data[spec.crc_byte] ^= 0xFF
        elif fault == "truncate":
            data = data[:-1]
        else:
            self._last_data[fid] = bytes(data)
        if not self.link.send(fid, data):
            self.codec.withdraw(fid, used)
            self.send_failures += 1

    def poll_command(self) -> float | None:
        """Latest rheostat angle command (deg) received since the last poll, or None. Never
        blocks. Corrupted, repeated and SNA commands are counted and ignored, and so is every
        command while the command frame kind is E2E INVALID (two commanders)."""
        cmds = self._commands(self.link.drain())
        return cmds[-1].angle_deg if cmds else None

    def wait_commands(self, timeout_s: float) -> list[Command]:
        """The good commands that arrived, in order, waiting up to ``timeout_s`` on the bus for
        the first frame (any frame ends the wait: the list may be empty); see
        :meth:`poll_command`."""
        return self._commands(self.link.receive(timeout_s))

    @property
    def command_state(self) -> E2EState:
        """The E2E state of the command frame kind (INVALID: two commanders)."""
        return self._cmd_guard.state

    def _commands(self, msgs: list[Any]) -> list[Command]:
        now = time.monotonic()
        if now - self._cmd_t > self.command_timeout_s:
            self._cmd_guard.expire()  # no command for a while: the next starts anew
        out: list[Command] = []
        guard = self._cmd_guard
        counter_signal = self.codec.frames[self._cmd_id].counter_signal
        for msg in msgs:
            if msg.is_error_frame or msg.arbitration_id != self._cmd_id:
                continue
            status, values = self.codec.decode(msg.arbitration_id, msg.data, msg.dlc)
            if status != OK or values is None:
                continue
            self._cmd_t = now
            if guard.state == INVALID:
                self.commands_refused += 1
                continue
            v = values.get(self._cmd_signal)
            if isinstance(v, (int, float)) and math.isfinite(v):
                out.append(Command(float(v), msg.timestamp, int(values[counter_signal])))
                self.commands += 1
        return out

    def diagnostics(self) -> dict[str, int | float | str]:
        """Bus state, frames published, commands received, per-frame receive counters."""
        d = self.link.diagnostics()
        d.update(self.codec.stats_dict())
        d.update(self.codec.states_dict())
        d["published"] = self.published
        d["send_failures"] = self.send_failures
        d["commands"] = self.commands
        d["commands_refused"] = self.commands_refused
        d["frames_frozen"] = self.frames_frozen
        d["frames_silent"] = self.frames_silent
        return d
