"""The serial rheostat protocol: fixed short frames, a sequence number, CRC-16/CCITT-FALSE.

Host (the daemon) and device (the rheostat's motor controller) exchange fixed-length frames; the
host asks, the device answers every valid request with exactly one reply. All multi-byte fields
are big-endian; angles are signed 16-bit centidegrees (0.01 deg, -327.68 .. 327.67 deg).

Request, host -> device, :data:`REQUEST_LEN` = 8 bytes::

    0     0xA5          start of a request (:data:`REQUEST_SOF`)
    1     seq           0..255, incremented by the host per request (wraps)
    2     cmd           0x01 SET_ANGLE (drive to the angle in bytes 3-4), 0x02 READ (status only)
    3-4   angle         int16 target angle, 0.01 deg (0 for READ)
    5     reserved      0
    6-7   crc           CRC-16/CCITT-FALSE of bytes 0-5

Reply, device -> host, :data:`REPLY_LEN` = 12 bytes::

    0     0x5A          start of a reply (:data:`REPLY_SOF`)
    1     seq           the seq of the request answered
    2     cmd           the cmd of the request answered
    3-4   angle         int16 measured angle, 0.01 deg
    5-6   target        int16 target angle in force, 0.01 deg
    7     status        bit field, :class:`Status`
    8     rx_errors     requests the device dropped (bad CRC, junk), mod 256
    9     reserved      0
    10-11 crc           CRC-16/CCITT-FALSE of bytes 0-9

Every reply carries the measured angle, so each SET_ANGLE also updates the host's feedback.
Requests and replies start with different bytes, so a host on a half-duplex line (RS-485, or
pyserial's ``loop://``) that hears its own request discards it as an echo. A reply whose seq is
not the one awaited (a late reply to an earlier request) is recognised and discarded; 256
requests (2.56 s at 100 Hz) pass before a seq repeats, far beyond any reply timeout.

At 115200 baud 8N1 (10 bits a byte, 86.8 us) a request takes 0.69 ms on the line and a reply
1.04 ms: 1.74 ms per exchange plus the device's turnaround.

The CRC is ``binascii.crc_hqx(data, 0xFFFF)`` (polynomial 0x1021, initial value 0xFFFF, not
reflected, no final xor: the check value of ``b"123456789"`` is 0x29B1).
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag

REQUEST_SOF = 0xA5
REPLY_SOF = 0x5A
REQUEST_LEN = 8
REPLY_LEN = 12
#: Angle resolution on the wire, deg per count.
ANGLE_LSB_DEG = 0.01
ANGLE_MIN_DEG = -32768 * ANGLE_LSB_DEG
ANGLE_MAX_DEG = 32767 * ANGLE_LSB_DEG
CRC_INIT = 0xFFFF

_REQ = struct.Struct(">BBBhB")  # sof, seq, cmd, angle, reserved (6 bytes, CRC follows)
_REP = struct.Struct(">BBBhhBBB")  # sof, seq, cmd, angle, target, status, rx_errors, reserved
_CRC = struct.Struct(">H")


class Command(IntEnum):
    """Request commands (byte 2)."""

    SET_ANGLE = 0x01
    READ = 0x02


class Status(IntFlag):
    """Status bits of a reply (byte 7).

    MOVING: the motor is turning towards the target. REACHED: within the device's tolerance of
    the target. STALLED: commanded to move but not moving (blocked shaft, stuck motor).
    OVERTEMP: the motor driver is over temperature and has stopped. FAULT: any other device
    fault (driver, encoder); the angle cannot be trusted. AT_LIMIT: at an end of travel (the
    target was clamped to it). REJECTED: the request was not carried out (unknown command or a
    target outside the travel the device accepts).
    """

    MOVING = 0x01
    REACHED = 0x02
    STALLED = 0x04
    OVERTEMP = 0x08
    FAULT = 0x10
    AT_LIMIT = 0x20
    REJECTED = 0x40


#: Status bits after which the device's measured angle is not trusted (Health.INVALID).
FAULT_BITS = Status.OVERTEMP | Status.FAULT


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE of ``data``."""
    return binascii.crc_hqx(data, CRC_INIT)


def angle_to_counts(angle_deg: float) -> int:
    """Angle, deg -> int16 centidegree counts (rounded, clamped to the int16 range).

    Raises ValueError for a non-finite angle.
    """
    if not math.isfinite(angle_deg):
        raise ValueError(f"angle is not finite: {angle_deg!r}")
    counts = round(angle_deg / ANGLE_LSB_DEG)
    return -32768 if counts < -32768 else (32767 if counts > 32767 else counts)


@dataclass(frozen=True, slots=True)
class Request:
    """A decoded request."""

    seq: int
    cmd: int
    angle_deg: float


@dataclass(frozen=True, slots=True)
class Reply:
    """A decoded reply."""

    seq: int
    cmd: int
    angle_deg: float
    target_deg: float
    status: int
    rx_errors: int


def encode_request(seq: int, cmd: int, angle_deg: float = 0.0) -> bytes:
    """The 8-byte request frame."""
    body = _REQ.pack(REQUEST_SOF, seq & 0xFF, cmd & 0xFF, angle_to_counts(angle_deg), 0)
    return body + _CRC.pack(crc16(body))


def encode_reply(
    seq: int, cmd: int, angle_deg: float, target_deg: float, status: int, rx_errors: int = 0
) -> bytes:
    """The 12-byte reply frame (non-finite angles are sent as 0 with Status.FAULT set)."""
    if not (math.isfinite(angle_deg) and math.isfinite(target_deg)):
        status |= Status.FAULT
        angle_deg = angle_deg if math.isfinite(angle_deg) else 0.0
        target_deg = target_deg if math.isfinite(target_deg) else 0.0
    body = _REP.pack(
        REPLY_SOF,
        seq & 0xFF,
        cmd & 0xFF,
        angle_to_counts(angle_deg),
        angle_to_counts(target_deg),
        int(status) & 0xFF,
        rx_errors & 0xFF,
        0,
    )
    return body + _CRC.pack(crc16(body))


def decode_request(frame: bytes | bytearray) -> Request:
    """A request from its 8 bytes (CRC already checked by :class:`FrameScanner`)."""
    _sof, seq, cmd, counts, _res = _REQ.unpack_from(frame)
    return Request(seq, cmd, counts * ANGLE_LSB_DEG)


def decode_reply(frame: bytes | bytearray) -> Reply:
    """A reply from its 12 bytes (CRC already checked by :class:`FrameScanner`)."""
    _sof, seq, cmd, counts, target, status, rx_errors, _res = _REP.unpack_from(frame)
    return Reply(seq, cmd, counts * ANGLE_LSB_DEG, target * ANGLE_LSB_DEG, status, rx_errors)


class FrameScanner:
    """Finds valid frames in a byte stream; every byte that is not part of one is counted.

    ``frames`` maps a start byte to its frame length. Bytes are appended with :meth:`feed`; each
    call returns the valid frames completed so far as ``(start_byte, frame_bytes)``. A candidate
    whose CRC does not match costs one ``crc_errors`` and its start byte is discarded (the real
    frame may start inside it). Bytes before a start byte are ``junk_bytes``.

    Accounting (checked by the fuzz test): every byte fed is exactly one of: part of a returned
    frame, counted in :attr:`discarded_bytes`, or still :attr:`pending` (fewer than one frame).
    """

    def __init__(self, frames: dict[int, int]) -> None:
        if not frames or min(frames.values()) < 3:
            raise ValueError("need at least one frame kind of 3 bytes or more")
        self._lengths = dict(frames)
        self._buf = bytearray()
        self.bytes_fed = 0
        self.frames_ok = 0
        self.crc_errors = 0
        self.junk_bytes = 0
        self.discarded_bytes = 0
        self.truncated = 0

    @property
    def pending(self) -> int:
        """Bytes held back: a frame's start seen, not all of it yet."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray) -> list[tuple[int, bytes]]:
        """Add ``data``; return the complete valid frames found, in order."""
        self.bytes_fed += len(data)
        buf = self._buf
        buf += data
        out: list[tuple[int, bytes]] = []
        lengths = self._lengths
        while buf:
            i = 0
            n = len(buf)
            while i < n and buf[i] not in lengths:
                i += 1
            if i:
                del buf[:i]
                self.junk_bytes += i
                self.discarded_bytes += i
                if not buf:
                    break
            length = lengths[buf[0]]
            if len(buf) < length:
                break
            if crc16(memoryview(buf)[: length - 2]) == (buf[length - 2] << 8 | buf[length - 1]):
                out.append((buf[0], bytes(buf[:length])))
                del buf[:length]
                self.frames_ok += 1
            else:
                self.crc_errors += 1
                self.discarded_bytes += 1
                del buf[:1]
        return out

    def flush(self) -> int:
        """Drop the pending bytes (a frame cut short); return how many. Counts ``truncated``."""
        n = len(self._buf)
        if n:
            self.truncated += 1
            self.discarded_bytes += n
            self._buf.clear()
        return n
