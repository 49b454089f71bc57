"""Frames of the seat bus: cantools encode/decode plus the end-to-end checks of each frame.

Every frame of ``config/seat.dbc`` carries, after AUTOSAR E2E profile 1:

* ``<frame>_CRC`` (byte 0): CRC-8 SAE J1850 (polynomial 0x1D, initial value 0xFF, final XOR
  0xFF) over the low byte of the frame id followed by the whole payload with the CRC byte set to
  0x00. Including the id detects a frame that arrives under another id with a valid-looking
  payload.
* ``<frame>_Counter`` (4 bits): an alive counter the sender advances by one per frame, 0..15,
  wrapping.

The signals themselves are packed and unpacked by cantools from the DBC (scaling, sign, byte
order); this module only fills in the counter, computes the CRC over cantools' bytes and puts it
into the CRC signal's byte, and checks both on receipt. A frame whose DLC differs from the DBC's
length or whose CRC does not match is *corrupted* and discarded. The counter, the payload and
the receive time of each good frame then go through the E2E checks of its kind
(:class:`hal.can.e2e.FrameGuard`: counter window, repetition, a second sender, timing, the
NODATA / INIT / VALID / INVALID state). A measured signal's raw value
32767 (its ``SNA`` choice in the DBC) means "signal not available"; a decoded value outside the
signal's DBC ``[minimum, maximum]`` is *out of range*.

Costs on this machine (cantools 45, see ``benchmarks/bench_can.py``): decode about 2 us, encode
about 2.5 us (``strict=False``; the range is handled here) per frame, CRC about 1 us.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import cantools
from cantools.database.can import Message, Signal

from hal.base import HalInitError
from hal.can.e2e import (
    CONFLICT,
    CORRUPTED,
    EARLY,
    INVALID,
    OK,
    REPEATED,
    UNKNOWN,
    WRONG_SEQUENCE,
    FrameGuard,
    FrameStats,
)
from hal.can.params import CanE2EParams

# --- CRC-8 SAE J1850 ---------------------------------------------------------------------------
_POLY = 0x1D


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ _POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table()


def crc8_j1850(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8 SAE J1850 of ``data`` (poly 0x1D, init 0xFF, final XOR 0xFF; check "123456789"
    gives 0x4B)."""
    table = _TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc ^ 0xFF


def frame_crc(frame_id: int, data: bytes | bytearray, crc_byte: int) -> int:
    """The E2E CRC of one frame: CRC-8 J1850 over ``[frame_id & 0xFF] + data`` with byte
    ``crc_byte`` of ``data`` taken as 0x00."""
    table = _TABLE
    crc = table[0xFF ^ (frame_id & 0xFF)]
    for i, b in enumerate(data):
        crc = table[crc ^ (0 if i == crc_byte else b)]
    return crc ^ 0xFF


# --- frame descriptions ------------------------------------------------------------------------
# The verdicts of :meth:`FrameCodec.decode` (defined with the E2E checks, re-exported here).
__all__ = [
    "CONFLICT",
    "CORRUPTED",
    "EARLY",
    "OK",
    "REPEATED",
    "UNKNOWN",
    "WRONG_SEQUENCE",
    "FrameCodec",
    "FrameSpec",
    "FrameStats",
    "SignalSpec",
    "crc8_j1850",
    "frame_crc",
    "in_range",
    "is_classic_standard",
    "load_dbc",
]


def is_classic_standard(msg: Any) -> bool:
    """True for a classic CAN data frame with an 11-bit id: the only kind in the DBC. A
    29-bit frame, a CAN-FD frame or a remote frame with the same number is another frame."""
    return not (msg.is_extended_id or msg.is_fd or msg.is_remote_frame or msg.is_error_frame)


@dataclass
class SignalSpec:
    """One measured signal of a frame."""

    name: str
    minimum: float
    maximum: float
    #: The physical values the signal's bit field can carry (raw minimum to the raw value
    #: below SNA), used to saturate an out-of-range value on encode.
    enc_lo: float
    enc_hi: float
    has_sna: bool


@dataclass
class FrameSpec:
    """One DBC frame with its E2E signals located."""

    name: str
    frame_id: int
    length: int
    cycle_time_s: float | None
    senders: tuple[str, ...]
    receivers: tuple[str, ...]
    crc_signal: str
    counter_signal: str
    crc_byte: int
    signals: dict[str, SignalSpec]
    message: Message = field(repr=False)
    #: payload -> {signal: value} as cantools' ``decode(decode_choices=True)`` gives it, for
    #: frames of Intel integer signals only (None: cantools decodes)
    fast_decode: Callable[[bytes], dict[str, Any]] | None = field(default=None, repr=False)


def _signal_range(sig: Signal) -> tuple[float, float]:
    lo = sig.minimum if sig.minimum is not None else -math.inf
    hi = sig.maximum if sig.maximum is not None else math.inf
    return float(lo), float(hi)


def _encodable(sig: Signal, sna_raw: int | None) -> tuple[float, float]:
    raw_lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
    raw_hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    if sna_raw is not None and sna_raw == raw_hi:
        raw_hi -= 1
    a = raw_lo * sig.scale + sig.offset
    b = raw_hi * sig.scale + sig.offset
    return (min(a, b), max(a, b))


def _e2e_signal(msg: Message, suffix: str) -> Signal:
    found = [s for s in msg.signals if s.name.endswith(suffix)]
    if len(found) != 1:
        raise HalInitError(
            f"DBC frame {msg.name} (0x{msg.frame_id:03X}) needs exactly one signal named "
            f"*{suffix}, found {len(found)}"
        )
    return found[0]


def _frame_spec(msg: Message) -> FrameSpec:
    crc = _e2e_signal(msg, "_CRC")
    counter = _e2e_signal(msg, "_Counter")
    if crc.length != 8 or crc.start % 8 or crc.byte_order != "little_endian" or crc.is_signed:
        raise HalInitError(
            f"DBC frame {msg.name}: {crc.name} must be an unsigned 8-bit Intel signal on a "
            f"byte boundary (start {crc.start}, length {crc.length})"
        )
    if counter.length != 4 or counter.is_signed:
        raise HalInitError(f"DBC frame {msg.name}: {counter.name} must be an unsigned 4-bit signal")
    signals: dict[str, SignalSpec] = {}
    for sig in msg.signals:
        if sig in (crc, counter):
            continue
        sna = None
        if sig.choices:
            sna = next((int(k) for k, v in sig.choices.items() if str(v) == "SNA"), None)
        lo, hi = _signal_range(sig)
        enc_lo, enc_hi = _encodable(sig, sna)
        signals[sig.name] = SignalSpec(sig.name, lo, hi, enc_lo, enc_hi, sna is not None)
    cycle = msg.cycle_time / 1000.0 if msg.cycle_time else None
    return FrameSpec(
        fast_decode=_fast_decoder(msg),
        name=msg.name,
        frame_id=msg.frame_id,
        length=msg.length,
        cycle_time_s=cycle,
        senders=tuple(msg.senders),
        receivers=tuple(sorted({r for s in msg.signals for r in s.receivers})),
        crc_signal=crc.name,
        counter_signal=counter.name,
        crc_byte=crc.start // 8,
        signals=signals,
        message=msg,
    )


def _fast_decoder(msg: Message) -> Callable[[bytes], dict[str, Any]] | None:
    """A decoder of ``msg`` that unpacks its signals with one ``int.from_bytes`` and shifts, then
    scales each as cantools' conversions do (choices first, then ``raw * scale + offset``):
    the values of ``msg.decode(data, decode_choices=True)``, about twice as fast. None for a
    frame with a big-endian, float or multiplexed signal (cantools decodes those)."""
    if msg.is_multiplexed() or any(
        sig.byte_order != "little_endian" or sig.is_float for sig in msg.signals
    ):
        return None
    fields = tuple(
        (
            sig.name,
            sig.start,
            (1 << sig.length) - 1,
            (1 << (sig.length - 1)) if sig.is_signed else 0,
            1 << sig.length,
            sig.conversion.choices or None,
            sig.conversion.scale,
            sig.conversion.offset,
        )
        for sig in msg.signals
    )

    def decode(data: bytes) -> dict[str, Any]:
        raw_all = int.from_bytes(data, "little")
        out: dict[str, Any] = {}
        for name, start, mask, sign, span, choices, scale, offset in fields:
            raw = (raw_all >> start) & mask
            if sign and raw & sign:
                raw -= span
            if choices is not None and (choice := choices.get(raw)) is not None:
                out[name] = choice
            else:
                out[name] = raw * scale + offset  # as cantools' conversions compute it
        return out

    return decode


def load_dbc(path: str | os.PathLike[str]) -> cantools.database.can.Database:
    """Load a DBC file (strict: overlapping signals are an error). Relative paths resolve
    against the current directory. Raises HalInitError.

    A file already loaded, unchanged since (same path, size and modification time), is not
    parsed again (cantools takes tens of ms; the database is only read afterwards)."""
    name = os.fspath(path)
    try:
        st = os.stat(name)
    except OSError:
        st = None
    if st is not None:
        return _load_dbc(os.path.abspath(name), st.st_size, st.st_mtime_ns)
    return _load_dbc(name, -1, -1)


@functools.lru_cache(maxsize=16)
def _load_dbc(path: str, size: int, mtime_ns: int) -> cantools.database.can.Database:
    try:
        db = cantools.database.load_file(path, database_format="dbc", strict=True)
    except FileNotFoundError:
        raise HalInitError(
            f"DBC file {os.fspath(path)!r} not found (relative paths resolve against the "
            f"current directory {os.getcwd()!r})"
        ) from None
    except Exception as exc:  # cantools raises its own ParseError, UnsupportedDatabaseFormatError
        raise HalInitError(f"cannot read DBC file {os.fspath(path)!r}: {exc}") from None
    return db


class FrameCodec:
    """Encode and check the frames of one DBC, with per-frame counters.

    One instance per receiving side: the counters (``stats``) and the expected counter values
    are state. ``decode`` is called on the receiving thread only; ``stats`` may be read from
    anywhere.
    """

    def __init__(self, db: cantools.database.can.Database, e2e: CanE2EParams | None = None) -> None:
        self.db = db
        self.e2e = e2e if e2e is not None else CanE2EParams()
        self.frames: dict[int, FrameSpec] = {}
        for msg in db.messages:
            if msg.is_extended_frame or msg.is_fd or msg.is_container:
                raise HalInitError(
                    f"DBC frame {msg.name}: only classic CAN frames with 11-bit ids are used"
                )
            self.frames[msg.frame_id] = _frame_spec(msg)
        self.by_name: dict[str, FrameSpec] = {f.name: f for f in self.frames.values()}
        self.stats: dict[int, FrameStats] = {fid: FrameStats() for fid in self.frames}
        #: the E2E checks and state of each frame kind (:mod:`hal.can.e2e`)
        self.guards: dict[int, FrameGuard] = {
            fid: FrameGuard(spec.cycle_time_s, self.e2e, self.stats[fid])
            for fid, spec in self.frames.items()
        }
        self._tx_counter: dict[int, int] = dict.fromkeys(self.frames, 0)
        #: Frames with an id not in the DBC.
        self.unknown: int = 0

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], e2e: CanE2EParams | None = None) -> FrameCodec:
        return cls(load_dbc(path), e2e)

    def frame(self, name_or_id: str | int) -> FrameSpec:
        """The frame named (or with id) ``name_or_id``; KeyError otherwise."""
        if isinstance(name_or_id, str):
            return self.by_name[name_or_id]
        return self.frames[name_or_id]

    def locate(self, ref: str) -> tuple[FrameSpec, SignalSpec]:
        """``"FRAME.Signal"`` -> its frame and signal; HalInitError naming what is missing."""
        frame_name, _, signal_name = ref.partition(".")
        spec = self.by_name.get(frame_name)
        if spec is None:
            raise HalInitError(
                f"signal {ref!r}: no frame {frame_name!r} in the DBC "
                f"(frames: {', '.join(self.by_name)})"
            )
        sig = spec.signals.get(signal_name)
        if sig is None:
            raise HalInitError(
                f"signal {ref!r}: frame {frame_name} has no measured signal {signal_name!r} "
                f"(signals: {', '.join(spec.signals)})"
            )
        return spec, sig

    def ids_received_by(self, node: str) -> tuple[int, ...]:
        """Ids of the frames whose signals ``node`` receives (DBC receivers)."""
        return tuple(sorted(f.frame_id for f in self.frames.values() if node in f.receivers))

    def ids_sent_by(self, node: str) -> tuple[int, ...]:
        """Ids of the frames ``node`` sends (DBC senders)."""
        return tuple(sorted(f.frame_id for f in self.frames.values() if node in f.senders))

    # --- encode -----------------------------------------------------------------------------
    def encode(
        self, name_or_id: str | int, values: Mapping[str, Any], *, counter: int | None = None
    ) -> tuple[int, bytearray]:
        """(frame id, payload) of one frame with its counter advanced and CRC filled in.

        ``values`` maps the frame's measured signals to physical values; NaN (or a missing
        value) is sent as the signal's SNA raw value where the DBC defines one. A value beyond
        what the bit field carries saturates there (still out of the DBC range, so the receiver
        sees it as out of range). ``counter`` overrides the alive counter (fault injection).
        """
        spec = self.frame(name_or_id)
        fid = spec.frame_id
        if counter is None:
            counter = self._tx_counter[fid]
            self._tx_counter[fid] = (counter + 1) & 0x0F
        data: dict[str, Any] = {spec.crc_signal: 0, spec.counter_signal: counter & 0x0F}
        for name, sig in spec.signals.items():
            v = values.get(name, math.nan)
            if isinstance(v, str):
                data[name] = v
            elif v != v:  # NaN
                if not sig.has_sna:
                    raise ValueError(f"{spec.name}.{name}: NaN but the DBC defines no SNA value")
                data[name] = "SNA"
            else:
                data[name] = min(max(float(v), sig.enc_lo), sig.enc_hi)
        payload = bytearray(spec.message.encode(data, strict=False))
        payload[spec.crc_byte] = frame_crc(fid, payload, spec.crc_byte)
        return fid, payload

    # --- decode -----------------------------------------------------------------------------
    def unpack(
        self, frame_id: int, data: bytes | bytearray, dlc: int | None = None
    ) -> tuple[int, dict[str, Any] | None]:
        """Check the DLC and CRC of one frame and decode it, without the E2E state: ``(OK,
        values)``, ``(CORRUPTED, None)`` or ``(UNKNOWN, None)``. Never raises for any bytes."""
        spec = self.frames.get(frame_id)
        if spec is None:
            return UNKNOWN, None
        n = len(data)
        if n != spec.length or (dlc is not None and dlc != n):
            return CORRUPTED, None
        if data[spec.crc_byte] != frame_crc(frame_id, data, spec.crc_byte):
            return CORRUPTED, None
        try:
            fast = spec.fast_decode
            if fast is not None:
                values = fast(data)
            else:
                values = spec.message.decode(bytes(data), decode_choices=True)
        except Exception:  # cantools DecodeError and anything odd: the frame is unusable
            return CORRUPTED, None
        return OK, values

    def decode(
        self,
        frame_id: int,
        data: bytes | bytearray,
        dlc: int | None = None,
        t_rx: float = math.nan,
    ) -> tuple[int, dict[str, Any] | None]:
        """Check and decode one received classic 11-bit frame, with the E2E checks of its kind.

        ``t_rx`` is its receive time stamp, s (NaN: no timing check). Returns ``(verdict,
        values)``: ``(OK, {signal: value})`` for a frame that passed every check (a value may be
        a string, the SNA choice; range checks are the caller's, see :func:`in_range`; whether
        the kind is usable is ``guards[frame_id].state``); ``(REPEATED, values)`` when counter
        and payload did not change; ``(CONFLICT | WRONG_SEQUENCE | EARLY, values)`` for a
        frame one sender could not have sent; ``(CORRUPTED, None)``; ``(UNKNOWN, None)``.
        Never raises for any bytes.
        """
        guard = self.guards.get(frame_id)
        if guard is None:
            self.unknown += 1
            return UNKNOWN, None
        guard.stats.received += 1
        status, values = self.unpack(frame_id, data, dlc)
        if status != OK or values is None:
            guard.corrupted(t_rx)
            return CORRUPTED, None
        counter = int(values[self.frames[frame_id].counter_signal])
        return guard.check(counter, bytes(data), t_rx), values

    def expire(self, frame_id: int) -> None:
        """The frame kind timed out: the next frame starts a new reference (E2E NODATA)."""
        guard = self.guards.get(frame_id)
        if guard is not None:
            guard.expire()

    def next_counter(self, name_or_id: str | int) -> int:
        """The alive counter the next :meth:`encode` of this frame will use."""
        return self._tx_counter[self.frame(name_or_id).frame_id]

    def withdraw(self, name_or_id: str | int, counter: int) -> None:
        """The frame just encoded with alive counter ``counter`` was not sent (the bus was
        down or refused it): the next :meth:`encode` uses ``counter`` again. A receiver then
        sees no gap in the sequence that no frame on the bus made: after an outage of 16 k
        cycles, an alive counter advanced per attempt would come back with the reference's
        counter and a new payload, which E2E rightly reads as a second sender (CONFLICT);
        after any other outage shorter than the frame's timeout, as a wrong sequence."""
        self._tx_counter[self.frame(name_or_id).frame_id] = counter & 0x0F

    def reset_tx_counters(self) -> None:
        """Start every frame's alive counter at 0 again."""
        for fid in self._tx_counter:
            self._tx_counter[fid] = 0

    def states_dict(self) -> dict[str, str]:
        """The E2E state of each frame kind: ``<FRAME>.e2e`` -> ``NODATA``, ``INIT``, ``VALID``
        or ``INVALID`` (with the reason after INVALID: ``INVALID conflict``)."""
        out: dict[str, str] = {}
        for fid, guard in self.guards.items():
            state = guard.state.name
            if guard.state == INVALID and guard.reason:
                state = f"{state} {guard.reason}"
            out[f"{self.frames[fid].name}.e2e"] = state
        return out

    def stats_dict(self) -> dict[str, int]:
        """Flat counters for diagnostics: ``<FRAME>.<counter>``, plus ``unknown_id`` (E2E states
        are in :meth:`states`)."""
        out: dict[str, int] = {"unknown_id": self.unknown}
        for fid, st in self.stats.items():
            name = self.frames[fid].name
            out[f"{name}.received"] = st.received
            out[f"{name}.lost"] = st.lost
            out[f"{name}.repeated"] = st.repeated
            out[f"{name}.corrupted"] = st.corrupted
            out[f"{name}.wrong_sequence"] = st.wrong_sequence
            out[f"{name}.conflicts"] = st.conflicts
            out[f"{name}.early"] = st.early
            out[f"{name}.rate_exceeded"] = st.rate_exceeded
            out[f"{name}.invalid_episodes"] = st.invalid_episodes
            out[f"{name}.out_of_range"] = st.out_of_range
            out[f"{name}.timeouts"] = st.timeouts
        return out


def in_range(sig: SignalSpec, value: Any) -> bool | None:
    """True inside the DBC range, False outside it, None when not a number (SNA)."""
    if not isinstance(value, (int, float)):
        return None
    return sig.minimum <= value <= sig.maximum
