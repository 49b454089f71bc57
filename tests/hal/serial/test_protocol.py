"""The frame codec: CRC, encode/decode round trips, the scanner's resynchronisation and counts."""

from __future__ import annotations

import math

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.serial.protocol import (
    ANGLE_LSB_DEG,
    REPLY_LEN,
    REPLY_SOF,
    REQUEST_LEN,
    REQUEST_SOF,
    Command,
    FrameScanner,
    Status,
    angle_to_counts,
    crc16,
    decode_reply,
    decode_request,
    encode_reply,
    encode_request,
)


def _scanner() -> FrameScanner:
    return FrameScanner({REPLY_SOF: REPLY_LEN, REQUEST_SOF: REQUEST_LEN})


def test_crc_is_ccitt_false_check_value():
    assert crc16(b"123456789") == 0x29B1


def test_frames_have_fixed_lengths_and_distinct_start_bytes():
    assert len(encode_request(1, Command.SET_ANGLE, 12.5)) == REQUEST_LEN == 8
    assert len(encode_reply(1, Command.SET_ANGLE, 12.5, 13.0, 0)) == REPLY_LEN == 12
    assert encode_request(0, Command.READ)[0] == REQUEST_SOF != REPLY_SOF


@settings(max_examples=200, deadline=None)
@given(
    seq=st.integers(0, 255),
    cmd=st.sampled_from([Command.SET_ANGLE, Command.READ]),
    angle=st.floats(-300.0, 300.0),
)
def test_request_round_trip(seq, cmd, angle):
    (sof, raw), *rest = _scanner().feed(encode_request(seq, cmd, angle))
    req = decode_request(raw)
    assert sof == REQUEST_SOF and not rest
    assert (req.seq, req.cmd) == (seq, cmd)
    assert abs(req.angle_deg - angle) <= ANGLE_LSB_DEG / 2 + 1e-9


@settings(max_examples=200, deadline=None)
@given(
    seq=st.integers(0, 255),
    angle=st.floats(-300.0, 300.0),
    target=st.floats(-300.0, 300.0),
    status=st.integers(0, 0x7F),
    rx_errors=st.integers(0, 1000),
)
def test_reply_round_trip(seq, angle, target, status, rx_errors):
    frame = encode_reply(seq, Command.SET_ANGLE, angle, target, status, rx_errors)
    (_sof, raw), *_ = _scanner().feed(frame)
    rep = decode_reply(raw)
    assert (rep.seq, rep.cmd, rep.status, rep.rx_errors) == (seq, 1, status, rx_errors % 256)
    assert abs(rep.angle_deg - angle) <= ANGLE_LSB_DEG / 2 + 1e-9
    assert abs(rep.target_deg - target) <= ANGLE_LSB_DEG / 2 + 1e-9


def test_angles_beyond_int16_clamp_and_non_finite_is_refused():
    assert angle_to_counts(1e6) == 32767 and angle_to_counts(-1e6) == -32768
    with pytest.raises(ValueError):
        angle_to_counts(math.nan)
    with pytest.raises(ValueError):
        encode_request(0, Command.SET_ANGLE, math.inf)


def test_device_reply_with_non_finite_angle_carries_fault_bit():
    (_s, raw), *_ = _scanner().feed(encode_reply(3, 1, math.nan, 10.0, Status.REACHED))
    assert decode_reply(raw).status & Status.FAULT


def test_scanner_resynchronises_after_junk_and_bad_crc():
    good = encode_reply(7, 1, 10.0, 10.0, 0)
    bad = bytearray(encode_reply(8, 1, 20.0, 20.0, 0))
    bad[-1] ^= 0xFF
    sc = _scanner()
    found = sc.feed(b"\x00\x11" + bytes(bad) + good)
    assert [decode_reply(r).seq for _s, r in found] == [7]
    assert sc.crc_errors >= 1 and sc.junk_bytes >= 2
    assert sc.bytes_fed == REPLY_LEN + sc.discarded_bytes + sc.pending


def test_frame_split_over_reads_is_reassembled():
    frame = encode_reply(9, 2, 33.3, 40.0, Status.MOVING)
    sc = _scanner()
    assert sc.feed(frame[:5]) == [] and sc.pending == 5
    (_s, raw), *_ = sc.feed(frame[5:])
    assert decode_reply(raw).seq == 9 and sc.pending == 0


def test_truncated_frame_is_counted_on_flush():
    sc = _scanner()
    sc.feed(encode_reply(1, 1, 1.0, 1.0, 0)[:7])
    assert sc.flush() == 7
    assert sc.truncated == 1 and sc.discarded_bytes == 7 and sc.pending == 0


def test_frames_round_trip_through_a_pyserial_loop_port():
    port = serial.serial_for_url("loop://", timeout=0.1)
    try:
        frames = [encode_request(1, Command.SET_ANGLE, 42.0), encode_reply(1, 1, 41.5, 42.0, 3)]
        for f in frames:
            port.write(f)
        data = port.read(REQUEST_LEN + REPLY_LEN)
    finally:
        port.close()
    (s1, r1), (s2, r2) = _scanner().feed(data)
    assert (s1, s2) == (REQUEST_SOF, REPLY_SOF)
    assert decode_request(r1).angle_deg == pytest.approx(42.0)
    assert decode_reply(r2).angle_deg == pytest.approx(41.5)
