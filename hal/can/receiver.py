"""Latest value and health of each sensor channel, from checked frames.

:class:`ChannelReceiver` takes frames (id, payload, DLC, receive time) one by one, checks them
through :class:`hal.can.codec.FrameCodec` and keeps, per channel, the latest valid value and the
time of its frame. :meth:`ChannelReceiver.sample` turns that into a :class:`hal.base.Sample` at a
given time:

* a channel whose last valid frame is older than its timeout (or that never had one) is
  ``STALE``; its value is the last one received (NaN if none). A lost, repeated, early or
  corrupted frame does not refresh the channel, so a run of them makes it stale once the timeout
  passes;
* the E2E state of the frame kind that carries the channel (:mod:`hal.can.e2e`) comes next: a
  kind in ``INIT`` (not yet confirmed by ``e2e.init_frames`` good frames) makes its channels
  ``STALE``; a kind in ``INVALID`` (a second sender, a wrong sequence, too many errors) makes
  them ``INVALID``, whatever their last value, until ``e2e.recovery_frames`` good frames;
* a channel configured ``absent`` is ``MISSING`` (value NaN);
* a value outside the signal's DBC range is ``OUT_OF_RANGE`` (the value is kept);
* SNA (signal not available), or a rheostat status ``SENSOR_FAULT`` for the angle, is ``INVALID``
  (value NaN).

The optional preview channel (``hal.can.signals.preview``: the PREVIEW frame's floor velocity
and preview time, :class:`hal.base.Preview`) follows the same rules with its own timeout
(``hal.can.timeouts.preview``), apart from the channels: its frame is never one of the
:attr:`ChannelReceiver.expected_frames` (a frame-driven cycle does not wait for it) and its
faults never touch ``Sample.health``. A preview time that is SNA or outside its DBC range makes
the preview INVALID; the lead given is the frame's preview time less the frame's age.
``Sample.preview`` is None without a preview channel (the default).

Used by the live backend (frames drained from the bus) and by the trace replay (frames read from
a file), so both judge frames the same way.
"""

from __future__ import annotations

import math
from typing import Any

from hal.base import CHANNELS, HalInitError, Health, Preview, Sample
from hal.can.codec import OK, FrameCodec, FrameSpec, SignalSpec, in_range
from hal.can.e2e import INIT, INVALID, FrameGuard
from hal.can.params import CanParams

_NAN = math.nan
_N = len(CHANNELS)
_PV = _N  # slot of the preview's floor velocity
_PL = _N + 1  # slot of the preview's lead
_ANGLE = CHANNELS.index("rheostat_angle")
_OK, _STALE, _OOR, _INVALID, _MISSING = (
    Health.OK,
    Health.STALE,
    Health.OUT_OF_RANGE,
    Health.INVALID,
    Health.MISSING,
)


def locate(
    codec: FrameCodec, params: CanParams, key: str, ref: str
) -> tuple[FrameSpec, SignalSpec]:
    """``hal.can.signals.<key>`` (``ref``, ``FRAME.Signal``) -> its frame and signal in the DBC;
    HalInitError naming the key, the DBC file and what is missing."""
    try:
        return codec.locate(ref)
    except HalInitError as exc:
        raise HalInitError(f"{params.dbc}: hal.can.signals.{key}: {exc}") from None


def preview_signals(
    codec: FrameCodec, params: CanParams
) -> tuple[FrameSpec, SignalSpec, SignalSpec] | None:
    """The preview's frame, floor velocity and lead signals (``hal.can.signals.preview``,
    ``preview_lead``), or None for a config without a preview channel (``preview: ""``, the
    default). A name not in the DBC is a HalInitError naming the key and the file."""
    if not params.signals.preview:
        return None
    spec, vel = locate(codec, params, "preview", params.signals.preview)
    _, lead = locate(codec, params, "preview_lead", params.signals.preview_lead)
    return spec, vel, lead


class ChannelReceiver:
    """Per-channel state fed by frames; see the module docstring for the health rules."""

    def __init__(self, codec: FrameCodec, params: CanParams) -> None:
        self.codec = codec
        self.params = params
        self._absent = frozenset(CHANNELS.index(c) for c in params.absent)
        #: the preview's frame, floor velocity and lead signals (None: no preview channel)
        self.preview = preview_signals(codec, params)
        slots = _N if self.preview is None else _N + 2
        self._timeout = [float(getattr(params.timeouts, c)) for c in CHANNELS]
        refs = [(ch, getattr(params.signals, ch)) for ch in CHANNELS]
        if self.preview is not None:
            self._timeout += [float(params.timeouts.preview)] * 2
            refs += [("preview", params.signals.preview)]
            refs += [("preview_lead", params.signals.preview_lead)]
        #: frame id -> [(slot, signal)] carried by that frame (slots: the channels of
        #: :data:`CHANNELS`, then the preview's floor velocity and lead)
        self._by_frame: dict[int, list[tuple[int, SignalSpec]]] = {}
        self._frame_of: list[int] = []
        for i, (key, ref) in enumerate(refs):
            spec, sig = locate(codec, params, key, ref)
            self._by_frame.setdefault(spec.frame_id, []).append((i, sig))
            self._frame_of.append(spec.frame_id)
        status_spec, status_sig = locate(
            codec, params, "rheostat_status", params.signals.rheostat_status
        )
        self._status_frame = status_spec.frame_id
        self._status_signal = status_sig.name
        #: the latest rheostat controller status (its DBC choice name, or the number)
        self.rheostat_status: str | int | None = None
        # smallest timeout of the channels of each frame (for its timeout counter)
        self._frame_timeout: dict[int, float] = {
            fid: min(self._timeout[i] for i, _ in chans) for fid, chans in self._by_frame.items()
        }
        #: the E2E guard of the frame carrying each slot
        self._guard: list[FrameGuard] = [codec.guards[fid] for fid in self._frame_of]
        self._frame_t: dict[int, float] = dict.fromkeys(self._by_frame, -math.inf)
        # receive time stamp (t_rx) of the last good frame of each kind
        self._frame_rx: dict[int, float] = dict.fromkeys(self._by_frame, -math.inf)
        #: the frames carrying a channel that is not absent (what a period's sample needs; the
        #: preview's frame is not one of them: it is optional, never waited for)
        self.expected_frames: tuple[int, ...] = tuple(
            sorted({self._frame_of[i] for i in range(_N) if i not in self._absent})
        )
        self._frame_stale: dict[int, bool] = dict.fromkeys(self._by_frame, True)
        self._value = [_NAN] * slots
        self._t = [-math.inf] * slots
        self._quality = [_OK] * slots  # from the last valid frame: OK, OUT_OF_RANGE or INVALID
        self.last_rx_s = -math.inf

    @property
    def frame_ids(self) -> tuple[int, ...]:
        """Ids of the frames carrying channels (and the preview)."""
        return tuple(sorted(self._by_frame))

    def frame(
        self,
        frame_id: int,
        data: bytes | bytearray,
        dlc: int | None,
        t_s: float,
        t_rx: float | None = None,
    ) -> int:
        """Take one received classic 11-bit data frame (any id, any bytes; never raises).

        ``t_s`` is the time it is taken at on the freshness clock (the loop's), ``t_rx`` its
        receive time stamp for the E2E timing checks (default ``t_s``). Returns the codec's
        verdict."""
        chans = self._by_frame.get(frame_id)
        if chans is not None and t_s - self._frame_t[frame_id] > self._frame_timeout[frame_id]:
            self.codec.expire(frame_id)
        status, values = self.codec.decode(frame_id, data, dlc, t_s if t_rx is None else t_rx)
        if status != OK or values is None or chans is None:
            return status
        self.last_rx_s = t_s
        self._frame_t[frame_id] = t_s
        self._frame_rx[frame_id] = t_s if t_rx is None else t_rx
        self._frame_stale[frame_id] = False
        bad_range = False
        for i, sig in chans:
            v = values.get(sig.name)
            ok = in_range(sig, v)
            if ok is None:
                self._value[i] = _NAN
                self._quality[i] = _INVALID
            else:
                self._value[i] = float(v)  # type: ignore[arg-type]
                if ok:
                    self._quality[i] = _OK
                else:
                    self._quality[i] = _OOR
                    bad_range = True
            self._t[i] = t_s
        if frame_id == self._status_frame:
            st: Any = values.get(self._status_signal)
            self.rheostat_status = str(st) if hasattr(st, "value") else st
            if self.rheostat_status == "SENSOR_FAULT":
                self._value[_ANGLE] = _NAN
                self._quality[_ANGLE] = _INVALID
        if bad_range:
            self.codec.stats[frame_id].out_of_range += 1
        return status

    def fresh_since(
        self, t_s: float, t_rx: float = -math.inf, frames: tuple[int, ...] | None = None
    ) -> bool:
        """True when every frame kind of ``frames`` (default :attr:`expected_frames`) brought a
        good frame (E2E verdict OK) taken after ``t_s`` (the freshness clock's time) and
        received after ``t_rx`` (its receive time stamp's clock)."""
        ft = self._frame_t
        fr = self._frame_rx
        ids = self.expected_frames if frames is None else frames
        return all(ft[fid] > t_s and fr[fid] > t_rx for fid in ids)

    def _update_timeouts(self, now: float) -> None:
        for fid, t in self._frame_t.items():
            if not self._frame_stale[fid] and now - t > self._frame_timeout[fid]:
                self._frame_stale[fid] = True
                self.codec.stats[fid].timeouts += 1
                self.codec.expire(fid)

    def health(self, index: int, now: float) -> Health:
        """Health of channel ``index`` (of :data:`hal.base.CHANNELS`; the slots after them are
        the preview's floor velocity and lead) at ``now``."""
        if index in self._absent:
            return _MISSING
        if now - self._t[index] > self._timeout[index]:
            return _STALE
        state = self._guard[index].state
        if state == INVALID:
            return _INVALID
        if state == INIT:
            return _STALE
        return self._quality[index]

    def sample(self, now: float) -> Sample:
        """The latest value of every channel with its health at ``now`` (s, the same clock as
        the receive times)."""
        self._update_timeouts(now)
        v = self._value
        health = tuple(self.health(i, now) for i in range(_N))
        values = [_NAN if h is _MISSING else v[i] for i, h in enumerate(health)]
        preview = None if self.preview is None else self._preview_at(now)
        return Sample(now, *values, health=health, preview=preview)

    def _preview_at(self, now: float) -> Preview:
        """The preview at ``now``: STALE (timeout, E2E INIT) or INVALID (E2E INVALID, SNA) as a
        channel; OUT_OF_RANGE for a floor velocity outside the DBC range; INVALID for a preview
        time that is SNA or outside its DBC range (a preview of an unknown time is unusable).

        The lead is the frame's preview time less the frame's age at ``now`` (taken at ``t``,
        it told the floor at ``t + PreviewLead``, which is ``now + lead``): a frame not renewed
        this period (one lost, within the timeout) still gives the floor at the time it meant,
        not a period later. A frame whose preview time has passed is STALE."""
        hv = self.health(_PV, now)
        hl = self.health(_PL, now)
        lead = self._value[_PL]
        if hv is _STALE or hl is _STALE:
            h = _STALE
        elif hl is not _OK:
            h = _INVALID
        else:
            h = hv
            age = now - self._t[_PL]
            if age > 0.0:
                lead -= age
                if lead < 0.0:
                    h = _STALE
        return Preview(self._value[_PV], lead, h)

    def angle(self, now: float) -> tuple[float, Health]:
        """The measured rheostat angle, deg, and its health (for ``RheostatDrive.feedback``)."""
        self._update_timeouts(now)
        h = self.health(_ANGLE, now)
        return (_NAN if h is _MISSING else self._value[_ANGLE], h)

    def frame_spec(self, frame_id: int) -> FrameSpec:
        return self.codec.frames[frame_id]
