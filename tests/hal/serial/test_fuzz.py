"""Fuzzing the reply path with random bytes: no exception escapes, no hang, every byte counted.

Case counts: 300 random streams into the frame scanner, 300 frames hidden in junk, 300 random
replies into the driver (on a fake clock and a scripted port, so no case waits for real time).
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hal.base import HalTimeout
from hal.serial.backend import SerialRheostatDrive
from hal.serial.protocol import (
    REPLY_LEN,
    REPLY_SOF,
    REQUEST_LEN,
    REQUEST_SOF,
    FrameScanner,
    decode_reply,
    decode_request,
    encode_reply,
)

from .conftest import FakeClock, ScriptedPort, params

N_CASES = 300
_FUZZ = settings(max_examples=N_CASES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
_NO_SOF = st.binary(max_size=64).map(
    lambda b: bytes(x for x in b if x not in (REPLY_SOF, REQUEST_SOF))
)


def _accounted(sc: FrameScanner, lengths: list[int]) -> bool:
    return sc.bytes_fed == sum(lengths) + sc.discarded_bytes + sc.pending


@_FUZZ
@given(chunks=st.lists(st.binary(max_size=200), max_size=8))
def test_random_bytes_into_the_scanner_are_all_accounted_for(chunks):
    sc = FrameScanner({REPLY_SOF: REPLY_LEN, REQUEST_SOF: REQUEST_LEN})
    found: list[int] = []
    for c in chunks:
        found += [len(raw) for _s, raw in sc.feed(c)]
        assert sc.pending < REPLY_LEN
        assert _accounted(sc, found)
    sc.flush()
    assert sc.pending == 0 and _accounted(sc, found)
    if not found:
        assert sc.discarded_bytes == sc.bytes_fed  # every bad byte counted


@_FUZZ
@given(
    before=_NO_SOF,
    after=_NO_SOF,
    seq=st.integers(0, 255),
    angle=st.floats(-300, 300),
    split=st.integers(0, REPLY_LEN + 64),
)
def test_a_frame_hidden_in_junk_is_found_whatever_the_read_boundaries(
    before, after, seq, angle, split
):
    stream = before + encode_reply(seq, 1, angle, 0.0, 0) + after
    sc = FrameScanner({REPLY_SOF: REPLY_LEN, REQUEST_SOF: REQUEST_LEN})
    frames = sc.feed(stream[:split]) + sc.feed(stream[split:])
    assert [decode_reply(raw).seq for _s, raw in frames] == [seq]
    assert sc.junk_bytes == len(before) + len(after)


@_FUZZ
@given(garbage=st.binary(max_size=100), then_valid=st.booleans())
def test_random_replies_into_the_driver_raise_only_timeouts_and_are_counted(garbage, then_valid):
    port_bytes: list[int] = []

    def respond(req: bytes) -> bytes:
        out = garbage
        if then_valid:
            r = decode_request(req)
            out += encode_reply(r.seq, r.cmd, 12.0, r.angle_deg, 0)
        port_bytes.append(len(out))
        return out

    clock = FakeClock(step_s=0.4e-3)
    drive = SerialRheostatDrive(
        params("unused://", reply_timeout_s=0.002, cycle_budget_s=0.0065),
        monotonic=clock,
        open_port=lambda _p: ScriptedPort(respond),
    )
    drive.open()
    t0 = clock.t
    try:
        drive.command_angle(42.0)
        ok = True
    except HalTimeout:
        ok = False
    assert clock.t - t0 <= drive.params.cycle_budget_s + 3 * clock.step_s  # no hang
    d = drive.diagnostics()
    if then_valid:
        # only a chance CRC match in the garbage could shadow the valid reply
        assert ok or d["stale_replies"] + d["bad_replies"] > 0
    if ok:
        assert d["replies"] == 1 and drive.feedback()[0] == pytest.approx(12.0)
    else:
        assert d["timeouts"] >= 1
    # every byte received is in a frame (taken, stale, echo, wrong command) or discarded
    framed = REPLY_LEN * (d["replies"] + d["stale_replies"] + d["bad_replies"])
    framed += REQUEST_LEN * d["echoes"]
    assert d["bytes_received"] == sum(port_bytes)
    assert d["bytes_received"] == framed + d["bytes_discarded"] + drive._scanner.pending
    if framed == 0 and sum(port_bytes):
        assert d["crc_errors"] + d["junk_bytes"] + d["truncated"] > 0
