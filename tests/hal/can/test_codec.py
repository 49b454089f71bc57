"""The DBC and the codec: round trips, ranges, CRC-8 J1850, alive counters, corrupted frames."""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.base import HalInitError
from hal.can.codec import (
    CORRUPTED,
    OK,
    REPEATED,
    UNKNOWN,
    FrameCodec,
    crc8_j1850,
    frame_crc,
    in_range,
)
from hal.sim.params import PreviewParams, SensorsParams

from .conftest import DBC

SENSOR_RANGE = {  # DBC signal -> the simulated sensor channel whose measuring range it carries
    "Deflection": "deflection",
    "SeatAcc": "seat_acc",
    "BaseAcc": "base_acc",
    "LoadCurrent": "current",
    "LoadVoltage": "voltage",
    "RheoAngle": "rheostat_angle",
}


@pytest.fixture
def codec() -> FrameCodec:
    return FrameCodec.from_file(DBC)


def test_crc8_j1850_check_value() -> None:
    # The catalogued check value of CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF).
    assert crc8_j1850(b"123456789") == 0x4B


def test_frame_crc_covers_the_id_low_byte_and_skips_the_crc_byte() -> None:
    data = bytearray(b"\x00\x05\x10\x20")
    crc = frame_crc(0x110, data, 0)
    assert crc == crc8_j1850(b"\x10" + bytes(data))
    data[0] = 0xAB  # the CRC byte's own content does not enter the CRC
    assert frame_crc(0x110, data, 0) == crc
    assert frame_crc(0x120, data, 0) != crc


def test_every_frame_is_periodic_11_bit_with_crc_and_counter(codec: FrameCodec) -> None:
    assert {f.name for f in codec.frames.values()} == {
        "RHEO_CMD",
        "LASER_DEFLECTION",
        "IMU_ACCEL",
        "LOAD_POWER",
        "RHEO_STATUS",
        "PREVIEW",
    }
    for f in codec.frames.values():
        assert f.frame_id <= 0x7FF
        assert f.cycle_time_s == pytest.approx(0.01)
        assert f.crc_byte == 0
        assert f.length <= 8
        assert f.message.get_signal_by_name(f.counter_signal).length == 4


def test_dbc_ranges_are_the_sensor_measuring_ranges(codec: FrameCodec) -> None:
    sensors = SensorsParams()
    for f in codec.frames.values():
        for name, sig in f.signals.items():
            if name not in SENSOR_RANGE:
                continue
            ch = getattr(sensors, SENSOR_RANGE[name])
            assert (sig.minimum, sig.maximum) == pytest.approx((ch.range_lo, ch.range_hi))
            # the bit field reaches beyond the range, so an out-of-range value can be sent
            assert sig.enc_lo < sig.minimum and sig.enc_hi > sig.maximum
    cmd = codec.frame("RHEO_CMD").signals["RheoCmd_Angle"]
    assert (cmd.minimum, cmd.maximum) == (0.0, 100.0)


def test_sensor_node_and_daemon_sides_from_the_dbc(codec: FrameCodec) -> None:
    assert codec.ids_received_by("REGENCTL") == (0x110, 0x120, 0x130, 0x140, 0x150)
    assert codec.ids_sent_by("REGENCTL") == (0x100,)
    assert codec.ids_sent_by("PREVIEW_SENSOR") == (0x150,)


def test_the_preview_frame_carries_a_cab_floor_velocity_and_its_preview_time(
    codec: FrameCodec,
) -> None:
    spec = codec.frame("PREVIEW")
    assert (spec.crc_signal, spec.counter_signal) == ("Preview_CRC", "Preview_Counter")
    assert spec.senders == ("PREVIEW_SENSOR",) and spec.receivers == ("REGENCTL",)
    vel = spec.signals["PreviewFloorVel"]
    lead = spec.signals["PreviewLead"]
    # at least +-2 m/s in 0.1 mm/s steps; the preview time 0..2 s in 1 ms steps; both with SNA
    assert (vel.minimum, vel.maximum) == (-2.0, 2.0) and vel.has_sna
    assert spec.message.get_signal_by_name("PreviewFloorVel").scale <= 1e-4
    assert (lead.minimum, lead.maximum) == (0.0, 2.0) and lead.has_sna
    assert spec.message.get_signal_by_name("PreviewLead").scale == pytest.approx(1e-3)
    # the bit fields reach beyond the ranges: an out-of-range value or a negative lead is sent
    assert vel.enc_lo < -2.0 and vel.enc_hi > 2.0 and lead.enc_lo < 0.0
    # the simulated preview's default measuring range is the DBC's
    assert PreviewParams().range_mps == vel.maximum


@pytest.mark.parametrize(
    ("frame", "values"),
    [
        ("LASER_DEFLECTION", {"Deflection": -0.01234}),
        ("IMU_ACCEL", {"SeatAcc": 3.141, "BaseAcc": -19.6}),
        ("LOAD_POWER", {"LoadCurrent": 1.2672, "LoadVoltage": -63.5}),
        ("RHEO_STATUS", {"RheoAngle": 99.99, "RheoSt_Status": 2}),
        ("RHEO_CMD", {"RheoCmd_Angle": 42.42}),
        ("PREVIEW", {"PreviewFloorVel": -1.23456, "PreviewLead": 0.2}),
        ("PREVIEW", {"PreviewFloorVel": 1.9999, "PreviewLead": 1.999}),
    ],
)
def test_round_trip_within_one_quantum(codec: FrameCodec, frame: str, values: dict) -> None:
    spec = codec.frame(frame)
    rx = FrameCodec.from_file(DBC)
    for k in range(20):  # through a counter wrap
        fid, data = codec.encode(frame, values)
        status, got = rx.decode(fid, data, len(data))
        assert status == OK
        assert got is not None
        assert got[spec.counter_signal] == k % 16
        for name, v in values.items():
            q = spec.message.get_signal_by_name(name).scale
            raw = got[name]
            assert float(getattr(raw, "value", raw)) == pytest.approx(v, abs=q / 2 + 1e-12)
    st = rx.stats[spec.frame_id]
    assert (st.received, st.valid, st.lost, st.repeated, st.corrupted) == (20, 20, 0, 0, 0)


def test_nan_is_sent_as_sna_and_read_as_not_a_number(codec: FrameCodec) -> None:
    fid, data = codec.encode("IMU_ACCEL", {"SeatAcc": math.nan, "BaseAcc": 1.0})
    status, got = FrameCodec.from_file(DBC).decode(fid, data)
    assert status == OK and got is not None
    sig = codec.frame("IMU_ACCEL").signals["SeatAcc"]
    assert str(got["SeatAcc"]) == "SNA"
    assert in_range(sig, got["SeatAcc"]) is None
    assert in_range(codec.frame("IMU_ACCEL").signals["BaseAcc"], got["BaseAcc"]) is True


def test_a_preview_of_nan_is_sna_and_a_negative_lead_decodes_out_of_range(
    codec: FrameCodec,
) -> None:
    spec = codec.frame("PREVIEW")
    rx = FrameCodec.from_file(DBC)
    fid, data = codec.encode("PREVIEW", {"PreviewFloorVel": math.nan, "PreviewLead": -0.05})
    status, got = rx.decode(fid, data)
    assert status == OK and got is not None
    assert str(got["PreviewFloorVel"]) == "SNA"
    assert in_range(spec.signals["PreviewFloorVel"], got["PreviewFloorVel"]) is None
    assert got["PreviewLead"] == pytest.approx(-0.05)
    assert in_range(spec.signals["PreviewLead"], got["PreviewLead"]) is False


def test_out_of_range_values_are_sent_and_decode_out_of_range(codec: FrameCodec) -> None:
    sig = codec.frame("LASER_DEFLECTION").signals["Deflection"]
    rx = FrameCodec.from_file(DBC)
    for v, expect in ((0.084, 0.084), (5.0, sig.enc_hi), (-5.0, sig.enc_lo)):
        fid, data = codec.encode("LASER_DEFLECTION", {"Deflection": v})
        status, got = rx.decode(fid, data)
        assert status == OK and got is not None
        assert float(got["Deflection"]) == pytest.approx(expect, abs=1e-5)
        assert in_range(sig, got["Deflection"]) is False


def test_counter_jumps_count_lost_frames_and_a_repeat_is_not_fresh(codec: FrameCodec) -> None:
    rx = FrameCodec.from_file(DBC)
    frames = [
        codec.encode("LOAD_POWER", {"LoadCurrent": 0.1, "LoadVoltage": 1.0}) for _ in range(8)
    ]
    statuses = [rx.decode(*frames[i])[0] for i in (0, 1, 4, 4, 5, 7)]
    assert statuses == [OK, OK, OK, REPEATED, OK, OK]
    st = rx.stats[0x130]
    assert (st.lost, st.repeated, st.valid, st.received) == (2 + 1, 1, 5, 6)
    rx.expire(0x130)  # after a timeout the next frame starts a new sequence
    assert rx.decode(*frames[2])[0] == OK
    assert st.lost == 3


def test_bad_crc_wrong_dlc_and_wrong_id_are_corrupted(codec: FrameCodec) -> None:
    rx = FrameCodec.from_file(DBC)
    fid, data = codec.encode("IMU_ACCEL", {"SeatAcc": 1.0, "BaseAcc": 2.0})
    bad = bytearray(data)
    bad[3] ^= 0x01
    assert rx.decode(fid, bad)[0] == CORRUPTED
    assert rx.decode(fid, data[:-1])[0] == CORRUPTED
    assert rx.decode(fid, bytes(data) + b"\x00")[0] == CORRUPTED
    assert rx.decode(fid, data, dlc=8)[0] == CORRUPTED
    # the same payload under the id of another frame of the same length fails the CRC
    assert rx.decode(0x130, data)[0] == CORRUPTED
    assert rx.stats[0x120].corrupted == 4 and rx.stats[0x130].corrupted == 1
    assert rx.decode(0x7FF, data) == (UNKNOWN, None)
    assert rx.unknown == 1
    assert rx.decode(fid, data)[0] == OK


def test_missing_dbc_names_the_directory_it_looked_in(tmp_path: Path) -> None:
    with pytest.raises(HalInitError, match="current directory"):
        FrameCodec.from_file(tmp_path / "nope.dbc")


def test_cantools_command_line_decodes_a_candump_log(codec: FrameCodec) -> None:
    exe = Path(sys.executable).with_name("cantools")
    cmd = [str(exe)] if exe.exists() else [shutil.which("cantools") or "cantools"]
    fid, data = codec.encode("LASER_DEFLECTION", {"Deflection": 0.0125})
    fid2, data2 = codec.encode("RHEO_STATUS", {"RheoAngle": 55.5, "RheoSt_Status": 0})
    fid3, data3 = codec.encode("PREVIEW", {"PreviewFloorVel": -0.4321, "PreviewLead": 0.15})
    log = (
        f"(1765830000.000000) vcan0 {fid:03X}#{data.hex().upper()}\n"
        f"(1765830000.001000) vcan0 {fid2:03X}#{data2.hex().upper()}\n"
        f"(1765830000.002000) vcan0 {fid3:03X}#{data3.hex().upper()}\n"
    )
    out = subprocess.run(
        [*cmd, "decode", DBC], input=log, capture_output=True, text=True, timeout=60, check=True
    ).stdout
    assert "LASER_DEFLECTION" in out and "Deflection: 0.0125 m" in out
    assert "RHEO_STATUS" in out and "RheoAngle: 55.5 deg" in out and "RheoSt_Status: OK" in out
    assert "PREVIEW" in out and re.search(r"PreviewFloorVel: -0\.4321(0000\d*)? m/s", out)
    assert "PreviewLead: 0.15 s" in out


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_the_fast_decoder_gives_exactly_what_cantools_gives(data) -> None:
    codec = FrameCodec.from_file(DBC)
    spec = codec.frames[data.draw(st.sampled_from(sorted(codec.frames)))]
    assert spec.fast_decode is not None  # every seat frame is Intel integers
    payload = data.draw(st.binary(min_size=spec.length, max_size=spec.length))
    want = spec.message.decode(payload, decode_choices=True)
    got = spec.fast_decode(payload)
    assert got == want
    assert {k: type(v) for k, v in got.items()} == {k: type(v) for k, v in want.items()}
