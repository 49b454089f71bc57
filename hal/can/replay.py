"""Re-running a recorded CAN trace: a sensor source fed from a file, and a drive that records.

:class:`TraceSensorSource` reads a trace written by the backend's ``record_path`` (or by any
tool: BLF, ASC, candump .log, anything ``can.LogReader`` reads) and feeds its frames, in trace
time, to the same checks as the live backend (:class:`hal.can.receiver.ChannelReceiver`: DLC,
CRC, alive counter, DBC range, freshness). Trace time follows the loop's clock: at the first
``read()`` the trace's first frame is placed ``lead_s`` before the clock's now, and each later
``read()`` takes every frame up to ``first + (now - start)``. With a
:class:`hal.base.VirtualClock` the loop runs as fast as it goes; with a
:class:`hal.base.WallClock` in real time. A gap in the recording shows as stale channels, as it
did on the vehicle.

:class:`RecordingDrive` takes the replayed controller's commands and keeps them (time, angle);
the trace's own rheostat commands (``RHEO_CMD`` frames recorded from the vehicle's daemon) are
kept by the source in :attr:`TraceSensorSource.recorded_commands` for comparison.

A trace is hostile input, read bounded (:class:`TraceTimes`): every time stamp finite, the
first not negative, each not earlier than the one before by more than
:data:`BACKWARD_TOLERANCE_S` (a frame within it is taken at the previous one's time), no gap
over :data:`MAX_GAP_S` and no span over :data:`MAX_SPAN_S`. A bad first frame is an init
error; a bad later one ends the trace there with the reason in :attr:`TraceSensorSource.error`
(as a file damaged part-way does). A binary trace cut short is reported too: a BLF whose header
announces more bytes than the file holds (or whose header was never finalised), an ASC without
its closing ``End TriggerBlock``; the readable frames are replayed and the reason is kept in
:attr:`TraceSensorSource.error` once the trace ends.
"""

from __future__ import annotations

import bisect
import math
import os
from array import array
from collections.abc import Callable, Iterator
from typing import Any

from hal.base import Clock, HalInitError, HalIOError, Health, RheostatDrive, Sample, SensorSource
from hal.can.codec import OK, FrameCodec, is_classic_standard
from hal.can.params import CanParams
from hal.can.pycan import can
from hal.can.receiver import ChannelReceiver

#: A frame may be this much earlier than the one before it (loggers that merge channels reorder
#: by microseconds), s; it is then taken at the previous one's time. More is an error.
BACKWARD_TOLERANCE_S = 0.001
#: The longest gap between two frames of a trace, s (a longer one is not one recording; a
#: replay would step through it cycle by cycle).
MAX_GAP_S = 300.0
#: The longest trace, s (24 h).
MAX_SPAN_S = 86400.0
#: BLF file header size: the size python-can writes before it finalises the header.
_BLF_HEADER_SIZE = 144


class TraceError(ValueError):
    """A trace's time stamps cannot be replayed (not finite, backwards, too long a gap)."""


class TraceTimes:
    """The checks on a trace's time stamps, frame by frame (see the module docstring)."""

    def __init__(self) -> None:
        self.first: float | None = None
        self.last: float | None = None
        self.n = 0

    def check(self, t: float) -> float:
        """The time stamp to use for the next frame (``t``, or the previous one's within the
        tolerance). Raises TraceError naming the frame (1-based) and what is wrong."""
        n = self.n + 1
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise TraceError(f"frame {n}: time stamp {t!r} is not a number") from None
        if not math.isfinite(t):
            raise TraceError(f"frame {n}: time stamp {t!r} is not finite")
        first, last = self.first, self.last
        if first is None or last is None:
            if t < 0.0:
                raise TraceError(f"frame {n}: time stamp {t!r} is negative")
            self.first = self.last = t
            self.n = n
            return t
        if t < last:
            if last - t > BACKWARD_TOLERANCE_S:
                raise TraceError(
                    f"frame {n}: time runs backwards ({t!r} s after {last!r} s; tolerance "
                    f"{BACKWARD_TOLERANCE_S} s)"
                )
            t = last
        if t - last > MAX_GAP_S:
            raise TraceError(
                f"frame {n}: a gap of {t - last:.6g} s after the frame before it (at most "
                f"{MAX_GAP_S:g} s)"
            )
        if t - first > MAX_SPAN_S:
            raise TraceError(f"frame {n}: the trace spans over {MAX_SPAN_S:g} s")
        self.last = t
        self.n = n
        return t


def cut_short(path: str | os.PathLike[str]) -> str:
    """Why a binary trace looks cut short, or "" (BLF: header size and file size; ASC: the
    closing ``End TriggerBlock``). Other formats: "" (a cut candump line is a parse error)."""
    name = os.fspath(path)
    low = name.lower()
    try:
        size = os.path.getsize(name)
        with open(name, "rb") as f:
            if low.endswith(".blf"):
                head = f.read(_BLF_HEADER_SIZE)
                if len(head) < 64 or head[:4] != b"LOGG":
                    return ""  # not a BLF header: the reader reports it
                # LOGG, header size, application, versions..., then file size (uint64)
                announced = int.from_bytes(head[16:24], "little")
                if announced == _BLF_HEADER_SIZE and size > _BLF_HEADER_SIZE:
                    return (
                        "BLF header never finalised (the recording was not closed, or the "
                        "file was cut short): the end of the trace may be missing"
                    )
                if announced > size:
                    return (
                        f"BLF cut short: its header announces {announced} bytes, the file "
                        f"holds {size}"
                    )
                return ""
            if low.endswith(".asc"):
                f.seek(max(0, size - 4096))
                tail = f.read().decode("latin-1").strip().splitlines()
                if not tail or not tail[-1].strip().lower().startswith("end triggerblock"):
                    return (
                        "ASC without its closing 'End TriggerBlock' (cut short, or the "
                        "recording was not closed): the end of the trace may be missing"
                    )
    except OSError:
        return ""  # unreadable: the reader reports it
    return ""


class TraceSensorSource(SensorSource):
    """Sensor samples from a recorded CAN trace, in trace time following ``clock``.

    Args:
        path: the trace (.blf, .asc, .log, ... by suffix).
        params: the ``hal.can`` section the trace was recorded with (DBC, signals, timeouts,
            absent channels, node); its bus settings are not used.
        clock: the loop's clock.
        lead_s: how long before the first ``read()`` the trace's first frame lies, s (half a
            10 ms frame period by default: the first sample has the frames of the first half
            period; a channel whose first frame comes later is stale in that first cycle).
        on_end: called once, from ``read()``, when the last frame of the trace has been taken.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        params: CanParams,
        clock: Clock,
        *,
        lead_s: float = 0.005,
        on_end: Callable[[], None] | None = None,
    ) -> None:
        self.path = os.fspath(path)
        self.params = params
        self.clock = clock
        self.lead_s = float(lead_s)
        self.on_end = on_end
        self.codec = FrameCodec.from_file(params.dbc, params.e2e)
        self.receiver = ChannelReceiver(self.codec, params)
        self._ids = frozenset(params.receive_ids or self.codec.ids_received_by(params.node))
        cmd_spec, cmd_sig = self.codec.locate(params.signals.command)
        self._cmd_id = cmd_spec.frame_id
        self._cmd_signal = cmd_sig.name
        self._cmd_codec = FrameCodec(self.codec.db)
        self._reader: Any = None
        self._it: Iterator[can.Message] | None = None
        self._next: can.Message | None = None
        self._offset: float | None = None  # clock time minus trace time
        self.first_ts: float | None = None
        self.last_ts: float | None = None
        self.frames_read = 0
        self.finished = False
        #: why the trace ended early (a damaged file), "" when it was read to its end
        self.error = ""
        #: (clock time, angle deg) of the RHEO_CMD frames in the trace
        self.recorded_t = array("d")
        self.recorded_angle = array("d")
        self._times = TraceTimes()
        self._cut = ""

    def open(self) -> None:
        """Open the trace and read its first frame. Raises HalInitError."""
        if self._it is not None:
            return
        try:
            self._reader = can.LogReader(self.path)
            self._it = iter(self._reader)
            self._next = self._pull()
        except HalInitError:
            self.close()
            raise
        except Exception as exc:  # OSError, ValueError (unknown suffix), parse errors
            self.close()
            raise HalInitError(f"cannot read CAN trace {self.path!r}: {exc}") from exc
        if self._next is None:
            self.close()
            raise HalInitError(f"CAN trace {self.path!r} holds no frames")
        self.first_ts = self._next.timestamp
        self._cut = cut_short(self.path)

    def _pull(self) -> can.Message | None:
        """The next frame; None at the end. A file damaged part-way ends the trace there (the
        reason is kept in :attr:`error`); damage before the first frame is an init error."""
        assert self._it is not None
        try:
            msg = next(self._it)
            msg.timestamp = self._times.check(msg.timestamp)
            return msg
        except StopIteration:
            return None
        except Exception as exc:
            if self.first_ts is None:
                raise HalInitError(f"cannot read CAN trace {self.path!r}: {exc}") from exc
            self.error = str(exc) if isinstance(exc, TraceError) else f"{type(exc).__name__}: {exc}"
            return None

    def close(self) -> None:
        reader, self._reader = self._reader, None
        self._it = None
        if reader is not None and hasattr(reader, "stop"):
            reader.stop()

    def read(self) -> Sample:
        """Feed the trace up to the clock's now; return the sample at now."""
        now = self.clock.now()
        if self._it is None:
            raise HalIOError("CAN trace not open")
        if self._offset is None:
            assert self.first_ts is not None
            self._offset = now - self.lead_s - self.first_ts
        upto = now - self._offset
        frame = self.receiver.frame
        msg = self._next
        while msg is not None and msg.timestamp <= upto:
            self.frames_read += 1
            t = msg.timestamp + self._offset
            self.last_ts = msg.timestamp
            if is_classic_standard(msg):
                fid = msg.arbitration_id
                if fid in self._ids:
                    frame(fid, msg.data, msg.dlc, t)
                elif fid == self._cmd_id:
                    self._recorded_command(msg, t)
            msg = self._pull()
        self._next = msg
        if msg is None and not self.finished:
            self.finished = True
            if not self.error and self._cut:
                self.error = self._cut
            if self.on_end is not None:
                self.on_end()
        return self.receiver.sample(now)

    def _recorded_command(self, msg: can.Message, t: float) -> None:
        status, values = self._cmd_codec.unpack(msg.arbitration_id, msg.data, msg.dlc)
        if status == OK and values is not None:
            v = values.get(self._cmd_signal)
            if isinstance(v, (int, float)):
                self.recorded_t.append(t)
                self.recorded_angle.append(float(v))

    @property
    def next_frame_s(self) -> float | None:
        """Clock time at which the next frame of the trace falls due (None before the first
        ``read()`` and at the end): an event-driven replay can jump its clock there."""
        if self._offset is None or self._next is None:
            return None
        return self._next.timestamp + self._offset

    @property
    def end_s(self) -> float | None:
        """Clock time of the last frame taken so far (None before the first ``read()``)."""
        if self._offset is None or self.last_ts is None:
            return None
        return self.last_ts + self._offset

    @property
    def duration_s(self) -> float | None:
        """Trace time taken so far (last frame minus first), s."""
        if self.first_ts is None or self.last_ts is None:
            return None
        return self.last_ts - self.first_ts

    def diagnostics(self) -> dict[str, int | float | str]:
        d: dict[str, int | float | str] = {
            "trace": self.path,
            "frames_read": self.frames_read,
            "finished": int(self.finished),
            "trace_error": self.error,
        }
        d.update(self.codec.stats_dict())
        return d


def trace_duration_s(path: str | os.PathLike[str]) -> float:
    """Time from the first to the last frame of a trace, s (reads the whole file once; the time
    stamps are checked as a replay checks them). Raises HalInitError."""
    times = TraceTimes()
    try:
        with can.LogReader(os.fspath(path)) as reader:
            for msg in reader:
                times.check(msg.timestamp)
    except Exception as exc:
        raise HalInitError(f"cannot read CAN trace {os.fspath(path)!r}: {exc}") from exc
    if times.first is None or times.last is None:
        raise HalInitError(f"CAN trace {os.fspath(path)!r} holds no frames")
    return times.last - times.first


class RecordingDrive(RheostatDrive):
    """A rheostat drive that only records the commanded angles (for replays).

    ``feedback()`` reports MISSING, so the trace's measured angle stays in the sample.
    """

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.t_s = array("d")
        self.angle_deg = array("d")

    def command_angle(self, angle_deg: float) -> None:
        a = float(angle_deg)
        if math.isnan(a):
            raise HalIOError("rheostat command is NaN")
        self.t_s.append(self.clock.now())
        self.angle_deg.append(a)

    def feedback(self) -> tuple[float, Health]:
        return (math.nan, Health.MISSING)

    def diagnostics(self) -> dict[str, int | float | str]:
        n = len(self.angle_deg)
        return {"commands": n, "last_angle_deg": self.angle_deg[-1] if n else math.nan}


def compare_commands(source: TraceSensorSource, drive: RecordingDrive) -> dict[str, float | int]:
    """The replayed commands against the ones recorded in the trace.

    Each replayed command up to the trace's last frame is compared with the latest recorded
    ``RHEO_CMD`` at or before it (the command the vehicle's rheostat was following then); the
    commands after the end (the loop parking the rheostat) are not. Returns the counts, and the
    RMS and largest absolute difference, deg (NaN when either side has no commands).
    """
    rec_t, rec_a = source.recorded_t, source.recorded_angle
    out: dict[str, float | int] = {
        "recorded_commands": len(rec_a),
        "replayed_commands": len(drive.angle_deg),
        "command_rms_diff_deg": math.nan,
        "command_max_diff_deg": math.nan,
    }
    if not rec_a or not drive.angle_deg:
        return out
    sq = 0.0
    worst = 0.0
    n = 0
    end = source.end_s if source.end_s is not None else math.inf
    for t, a in zip(drive.t_s, drive.angle_deg, strict=True):
        if t > end:
            break
        i = bisect.bisect_right(rec_t, t) - 1
        if i < 0:
            continue
        d = abs(a - rec_a[i])
        sq += d * d
        worst = max(worst, d)
        n += 1
    if n:
        out["command_rms_diff_deg"] = math.sqrt(sq / n)
        out["command_max_diff_deg"] = worst
    return out
