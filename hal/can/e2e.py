"""End-to-end protection of received frames, in the manner of AUTOSAR E2E profiles 1 and 2.

Every frame of ``config/seat.dbc`` carries a CRC-8 (over its id and payload) and a 4-bit alive
counter that its one sender advances by 1 per frame (see :mod:`hal.can.codec`). A CRC alone does
not tell a stale or spoofed frame from a good one: a frame captured on the bus and sent again
has a valid CRC. What one sender cannot do is what this module checks, per frame kind (one DBC
frame: arbitration id, 11-bit id, classic CAN, its DBC length), with one :class:`FrameGuard`:

Verdict on each frame whose CRC and DLC are right, against the last *accepted* frame (the
reference: its counter, payload and receive time):

* ``OK`` -- the counter advanced by ``k`` = 1 to ``max_delta_counter`` (``k - 1`` frames lost),
  and not sooner than one sender at the DBC cycle time ``T`` can send it: for ``k = 1`` at least
  ``early_ratio * T`` after the reference, for ``k >= 2`` at least ``(k - 1) * T``. The frame
  becomes the reference.
* ``REPEATED`` -- the same counter and the same payload, at a plausible time: no new data (a
  frozen sender). The channel is not refreshed, so it goes stale at its timeout.
* ``CONFLICT`` -- the same counter with another payload: two senders on one id. INVALID at once.
* ``WRONG_SEQUENCE`` -- a counter step beyond ``max_delta_counter`` within the timeout: not one
  sender's sequence (a second sender, or a sender that restarted). INVALID at once.
* ``EARLY`` -- sooner than that (or a copy of the reference sooner than ``early_ratio * T``
  after the previous frame): discarded and counted. Not an error by itself: a frame delayed by
  more than ``(1 - early_ratio) * T`` makes the on-time one after it look early, once (the
  bound for ``k >= 2`` lets the sequence go on from a late reference).

``CORRUPTED`` (CRC or DLC wrong, or undecodable) is decided by the codec and counted here as an
error in the window. The reference never moves on a rejected frame, so a second sender cannot
take the sequence over: its frames keep failing against the real sender's, and the real
sender's frames reveal any one of its frames that was accepted (the next real frame repeats
its counter with other contents, or steps backwards).

Rate: one sender sends one frame per cycle, late by less than a cycle, so ``window`` frames of
one kind (with a right CRC or not) never come within ``(window - 2) * T``. More is a second
sender (a flood of copies, a counter sweep): INVALID at once (``rate_exceeded``).

States (AUTOSAR E2E state machine), per frame kind:

* ``NODATA`` -- no frame yet, or none accepted for longer than the frame's timeout. The next
  frame is taken as the new reference (``OK``) and the kind enters ``INIT``; a copy of the old
  reference (a frozen sender) is ``REPEATED`` and changes nothing.
* ``INIT`` -- fewer than ``init_frames`` consecutive good frames since then.
* ``VALID`` -- the channels of the frame carry their values (with their own range health).
* ``INVALID`` -- after a conflict or a wrong sequence, or more than ``max_errors`` errors among
  the last ``window`` frames (in any state); ``recovery_frames`` consecutive good frames make
  it ``VALID`` again. A timeout does not end it: the first frame after it is a new reference
  and counts as the first of those good frames.

Timing uses each frame's receive time stamp (python-can's ``Message.timestamp``: the kernel's
on socketcan and udp_multicast), so frames drained together in one cycle keep their own times.
A time stamp that goes backwards (a clock step) skips the timing check for that frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from hal.can.params import CanE2EParams

# --- verdicts on one frame ---------------------------------------------------------------------
#: Passed every check; its values are fresh.
OK = 0
#: The frame's DLC is not the DBC length, or its CRC does not match (or cantools refused it).
CORRUPTED = 1
#: Same counter and payload as the reference: no new data.
REPEATED = 2
#: The id is not one this codec decodes.
UNKNOWN = 3
#: A counter step beyond ``max_delta_counter`` (within the timeout).
WRONG_SEQUENCE = 4
#: The reference's counter with another payload: two senders.
CONFLICT = 5
#: Sooner than one sender at the frame's cycle time can send it.
EARLY = 6

VERDICTS: dict[int, str] = {
    OK: "ok",
    CORRUPTED: "corrupted",
    REPEATED: "repeated",
    UNKNOWN: "unknown",
    WRONG_SEQUENCE: "wrong_sequence",
    CONFLICT: "conflict",
    EARLY: "early",
}


class E2EState(IntEnum):
    """State of one frame kind (AUTOSAR E2E state machine)."""

    NODATA = 0
    INIT = 1
    VALID = 2
    INVALID = 3


NODATA, INIT, VALID, INVALID = E2EState.NODATA, E2EState.INIT, E2EState.VALID, E2EState.INVALID


@dataclass
class FrameStats:
    """Counters of one frame id (plain ints, readable from another thread)."""

    received: int = 0  # frames with this id that arrived (good or bad)
    valid: int = 0  # passed every check (verdict OK)
    lost: int = 0  # frames missed, from counter steps (a step of k counts k - 1)
    repeated: int = 0  # counter and payload unchanged
    corrupted: int = 0  # DLC or CRC wrong, or undecodable
    wrong_sequence: int = 0  # counter step beyond the window
    conflicts: int = 0  # counter repeated with another payload
    early: int = 0  # sooner than one sender can send
    rate_exceeded: int = 0  # times more frames came than one sender sends
    invalid_episodes: int = 0  # times the kind entered INVALID
    out_of_range: int = 0  # valid frames with a signal outside its DBC range (or SNA)
    timeouts: int = 0  # times the frame went older than its freshness timeout
    last_counter: int = -1  # counter of the reference frame; -1: none yet


class FrameGuard:
    """E2E checks and state of one frame kind (see the module docstring).

    Args:
        cycle_s: the frame's DBC cycle time, s (None or 0: no timing check).
        params: the ``hal.can.e2e`` section.
        stats: the counters to update.
    """

    __slots__ = (
        "_ai",
        "_arrivals",
        "_early_since",
        "_errors",
        "_have_ref",
        "_need",
        "_payload",
        "_run",
        "_t",
        "_t_last",
        "_wi",
        "_window",
        "changes",
        "cycle_s",
        "early_s",
        "init_frames",
        "max_delta",
        "max_errors",
        "reason",
        "recovery_frames",
        "state",
        "stats",
    )

    def __init__(self, cycle_s: float | None, params: CanE2EParams, stats: FrameStats) -> None:
        self.cycle_s = float(cycle_s) if cycle_s else 0.0
        self.early_s = params.early_ratio * self.cycle_s
        self.max_delta = params.max_delta_counter
        self.init_frames = params.init_frames
        self.recovery_frames = params.recovery_frames
        self.max_errors = params.max_errors
        self.stats = stats
        self.state = NODATA
        #: why the kind last became INVALID (a verdict name, or "errors")
        self.reason = ""
        #: state changes so far (a reader compares it to notice one)
        self.changes = 0
        self._payload = b""
        self._t = math.nan
        self._run = 0
        self._need = params.init_frames
        self._window = bytearray(params.window)
        self._wi = 0
        self._errors = 0
        self._have_ref = False
        self._t_last = math.nan  # receive time of the last frame with a right CRC
        # receive times of the last ``window`` frames of the kind (any CRC), for the rate
        self._arrivals = [math.nan] * params.window
        self._ai = 0
        self._early_since = 0  # early frames since the reference (not lost, only rejected)

    # --- the window of errors -----------------------------------------------------------------
    def _push(self, error: int) -> None:
        w = self._window
        i = self._wi
        self._errors += error - w[i]
        w[i] = error
        self._wi = (i + 1) % len(w)

    def _clear(self) -> None:
        self._window[:] = bytes(len(self._window))
        self._errors = 0

    def _set(self, state: E2EState) -> None:
        if state != self.state:
            self.state = state
            self.changes += 1

    def _invalidate(self, reason: str) -> None:
        self._run = 0
        self._need = self.recovery_frames
        self.reason = reason
        if self.state != INVALID:
            self.stats.invalid_episodes += 1
            self._set(INVALID)

    # --- verdicts -----------------------------------------------------------------------------
    def corrupted(self, t_rx: float = math.nan) -> None:
        """A frame of this kind failed the CRC or DLC check (received at ``t_rx``, s)."""
        self.stats.corrupted += 1
        self._arrival(t_rx)
        self._error("corrupted")

    def _arrival(self, t_rx: float) -> None:
        """The rate check: ``window`` frames of one kind (any CRC) sooner than
        ``window - 2`` cycle times are more than one sender sends (it sends one frame per
        cycle, late by less than a cycle): a second sender, INVALID at once."""
        arr = self._arrivals
        n = len(arr)
        i = self._ai
        arr[i] = t_rx
        self._ai = (i + 1) % n
        oldest = arr[self._ai]  # the first of the last n frames, this one included
        if n >= 3 and self.cycle_s > 0.0 and 0.0 <= t_rx - oldest < (n - 2) * self.cycle_s:
            self.stats.rate_exceeded += 1
            self._arrivals = [math.nan] * n  # count the next window afresh
            self._invalidate(f"rate: {n} frames in {1e3 * (t_rx - oldest):.1f} ms")

    def _error(self, reason: str) -> None:
        self._run = 0
        self._push(1)
        if self._errors > self.max_errors:
            self._invalidate(f"{reason} ({self._errors} errors in the last {len(self._window)})")

    def check(self, counter: int, payload: bytes, t_rx: float) -> int:
        """Judge one frame whose CRC and DLC are right; return its verdict (``OK`` means its
        values are fresh; whether they are usable is :attr:`state`)."""
        st = self.stats
        since_last = t_rx - self._t_last
        self._t_last = t_rx
        self._arrival(t_rx)
        if not self._have_ref:
            if counter == st.last_counter and payload == self._payload:
                st.repeated += 1  # a frozen sender's frame is no new reference
                return REPEATED
            self._resync(counter, t_rx)
            self._have_ref = True
            self._accept(counter, payload, t_rx)
            self._push(0)
            if self.state == NODATA:
                self._set(INIT)
            self._settle()
            return OK
        delta = (counter - st.last_counter) & 0x0F
        dt = t_rx - self._t
        cycle = self.cycle_s
        timed = cycle > 0.0 and dt >= 0.0  # False for NaN and for a clock step backwards
        if delta == 0:
            if payload != self._payload:
                verdict = CONFLICT
            elif cycle > 0.0 and 0.0 <= since_last < self.early_s:
                verdict = EARLY  # copies faster than one sender sends any frame
            else:
                verdict = REPEATED
        elif delta > self.max_delta:
            verdict = WRONG_SEQUENCE
        elif timed and dt < (self.early_s if delta == 1 else (delta - 1) * cycle):
            verdict = EARLY
        else:
            st.lost += max(0, delta - 1 - self._early_since)
            self._accept(counter, payload, t_rx)
            self._push(0)
            self._settle()
            return OK
        if verdict == REPEATED:
            st.repeated += 1
            self._push(0)
            return REPEATED
        if verdict == EARLY:
            st.early += 1  # discarded; a late reference makes the next frame look early once
            self._early_since += 1
            return EARLY
        if verdict == CONFLICT:
            st.conflicts += 1
        else:
            st.wrong_sequence += 1
        self._push(1)
        self._invalidate(VERDICTS[verdict])
        return verdict

    def _accept(self, counter: int, payload: bytes, t_rx: float) -> None:
        st = self.stats
        st.valid += 1
        st.last_counter = counter
        self._payload = payload
        self._t = t_rx
        self._run += 1
        self._early_since = 0

    def _settle(self) -> None:
        if self.state in (INIT, INVALID) and self._run >= self._need:
            self._need = self.init_frames
            self._clear()
            self._set(VALID)

    def _resync(self, counter: int, t_rx: float) -> None:
        """After a timeout: count the frames lost across the gap while a 4-bit counter can
        tell (the step agrees with the time passed, within 15 cycles)."""
        last = self.stats.last_counter
        cycle = self.cycle_s
        if last < 0 or cycle <= 0.0:
            return
        gap = t_rx - self._t
        if not 0.0 < gap <= 15.5 * cycle:
            return
        delta = (counter - last) & 0x0F
        if delta and abs(delta - gap / cycle) <= 1.0:
            self.stats.lost += delta - 1

    def expire(self) -> None:
        """The frame kind timed out (nothing accepted for its timeout): NODATA, and the next
        frame is a new reference. An INVALID kind stays INVALID (its channels are stale by
        their timeouts anyway) until ``recovery_frames`` good frames."""
        self._have_ref = False
        self._run = 0
        if self.state != INVALID:
            self._set(NODATA)

    @property
    def usable(self) -> bool:
        """True while the kind is VALID."""
        return self.state == VALID
