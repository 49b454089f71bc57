"""Recording raw traffic (BLF, ASC, candump .log) and replaying a trace in trace time."""

from __future__ import annotations

import math
import time
from pathlib import Path

import can
import pytest

from hal.base import HalInitError, Health, VirtualClock
from hal.can.codec import FrameCodec
from hal.can.replay import RecordingDrive, TraceSensorSource, compare_commands, trace_duration_s

from .conftest import DBC, make_params
from .test_backend import Rig

SUFFIXES = (".blf", ".asc", ".log")


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_recording_holds_every_frame_both_ways(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"drive{suffix}"
    rig = Rig(make_params(record_path=str(path)))
    try:
        sent = []
        for k in range(10):
            rig.step(deflection_m=0.001 * k)
            rig.drive.command_angle(10.0 + k)
            sent.append(10.0 + k)
        rig.node.inject("IMU_ACCEL", "corrupt")
        rig.step()
    finally:
        rig.close()  # finishes the file
    msgs = list(can.LogReader(str(path)))
    ids = [m.arbitration_id for m in msgs]
    assert ids.count(0x110) == 11 and ids.count(0x120) == 11 and ids.count(0x100) == 10
    rx = FrameCodec.from_file(DBC)
    angles = []
    for m in msgs:
        _status, values = rx.decode(m.arbitration_id, m.data, m.dlc)
        if m.arbitration_id == 0x100:
            angles.append(values["RheoCmd_Angle"])
    assert angles == pytest.approx(sent, abs=0.005)
    assert rx.stats[0x120].corrupted == 1  # recorded as it was on the bus


def _write_trace(path: Path, frames: list[tuple[float, int, bytes]]) -> None:
    with can.Logger(str(path)) as writer:
        for t, fid, data in frames:
            writer.on_message_received(
                can.Message(timestamp=t, arbitration_id=fid, data=data, is_extended_id=False)
            )


def _drive(t0: float, n: int, gap: range = range(0), corrupt: int | None = None):
    """n periods of the five frames at 100 Hz from t0; periods in ``gap`` are missing."""
    tx = FrameCodec.from_file(DBC)
    out = []
    for k in range(n):
        t = t0 + 0.01 * k
        wave = math.sin(0.3 * k)  # no channel frozen (the loop detects frozen sensors)
        frames = [
            ("LASER_DEFLECTION", {"Deflection": 0.001 * (k % 50)}),
            ("IMU_ACCEL", {"SeatAcc": 0.1 * wave, "BaseAcc": -0.2 * wave}),
            ("LOAD_POWER", {"LoadCurrent": 0.5 + 0.1 * wave, "LoadVoltage": 10.0 + wave}),
            ("RHEO_STATUS", {"RheoAngle": 40.0 + wave, "RheoSt_Status": 0}),
            ("RHEO_CMD", {"RheoCmd_Angle": 40.0 + (k % 10)}),
        ]
        for j, (name, values) in enumerate(frames):
            fid, data = tx.encode(name, values)
            if k in gap:
                continue
            if corrupt == k and name == "LOAD_POWER":
                data[1] ^= 0x80
            out.append((t + 0.001 + 0.0002 * j, fid, bytes(data)))
    return out


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_replay_steps_through_the_trace_in_trace_time(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"vehicle{suffix}"
    _write_trace(path, _drive(1765830000.0, 100, gap=range(40, 46), corrupt=70))
    assert trace_duration_s(path) == pytest.approx(0.99 + 0.0008, abs=1e-6)
    clock = VirtualClock(500.0)
    ended = []
    src = TraceSensorSource(path, make_params(), clock, on_end=lambda: ended.append(1))
    drive = RecordingDrive(clock)
    src.open()
    samples = []
    for _ in range(105):
        s = src.read()
        samples.append(s)
        drive.command_angle(12.0)
        clock.advance(0.01)
    src.close()
    # the first read has every channel's first frame (the E2E reference: not confirmed yet,
    # so stale), the second its next; values follow the trace period by period
    assert samples[0].health == (Health.STALE,) * 6
    assert samples[0].deflection_m == pytest.approx(0.0, abs=1e-5)
    assert samples[10].deflection_m == pytest.approx(0.010, abs=1e-5)
    assert all(s.healthy for s in samples[1:40])
    # the 60 ms recording gap: stale after the 30 ms timeout, a new reference after it, then
    # healthy again
    gap_health = [s.channel_health("deflection") for s in samples[40:48]]
    assert Health.STALE in gap_health
    assert not samples[46].healthy and samples[47].healthy
    assert samples[71].healthy  # one corrupted power frame does not outlast the timeout
    assert ended == [1] and src.finished
    # after the end of the trace the channels age
    assert samples[-1].channel_health("deflection") == Health.STALE
    d = src.diagnostics()
    assert d["LOAD_POWER.corrupted"] == 1
    assert d["LASER_DEFLECTION.timeouts"] == 2  # the gap and the end
    assert d["LASER_DEFLECTION.lost"] == 6  # a 6-frame gap is counted from the counter jump
    assert len(src.recorded_angle) == 94
    assert src.recorded_angle[0] == pytest.approx(40.0)
    assert len(drive.angle_deg) == 105 and drive.feedback()[1] == Health.MISSING
    cmp = compare_commands(src, drive)
    assert cmp["recorded_commands"] == 94 and cmp["replayed_commands"] == 105
    # recorded 40 + (k % 10) deg against a constant 12 deg: every difference is 28..37 deg
    assert 28.0 <= cmp["command_rms_diff_deg"] <= 37.0
    assert cmp["command_max_diff_deg"] == pytest.approx(37.0, abs=0.01)


def test_replay_of_a_missing_or_empty_trace_is_an_init_error(tmp_path: Path) -> None:
    clock = VirtualClock()
    with pytest.raises(HalInitError, match="cannot read"):
        TraceSensorSource(tmp_path / "none.blf", make_params(), clock).open()
    empty = tmp_path / "empty.asc"
    _write_trace(empty, [])
    with pytest.raises(HalInitError, match="no frames"):
        TraceSensorSource(empty, make_params(), clock).open()


def test_recording_drive_rejects_nan() -> None:
    from hal.base import HalIOError

    with pytest.raises(HalIOError):
        RecordingDrive(VirtualClock()).command_angle(math.nan)


def test_live_recording_replays_to_the_same_values(tmp_path: Path) -> None:
    """What the backend saw live is what the replay sees (values; the trace's times are the
    wall times of this test, so only the values and counters are compared)."""
    path = tmp_path / "live.blf"
    rig = Rig(make_params(record_path=str(path)))
    try:
        live = []
        for k in range(5):  # 10 ms apart in wall time too: the trace's E2E timing is real
            live.append(rig.step(deflection_m=0.002 * k).deflection_m)
            time.sleep(0.01)
        rig.node.inject("LOAD_POWER", "corrupt")
        rig.step(deflection_m=0.0123)
    finally:
        rig.close()
    clock = VirtualClock(0.0)
    src = TraceSensorSource(path, make_params(), clock, lead_s=0.0)
    src.open()
    seen = [src.read().deflection_m]
    while (t := src.next_frame_s) is not None:  # frame by frame to the end of the trace
        clock.sleep_until(t)
        seen.append(src.read().deflection_m)
    src.close()
    assert src.finished
    replayed = [v for i, v in enumerate(seen) if i == 0 or v != seen[i - 1]]
    assert replayed == pytest.approx([*live, 0.0123], abs=1e-5)
    d = src.diagnostics()
    assert d["LASER_DEFLECTION.lost"] == 0 and d["LOAD_POWER.corrupted"] == 1


def test_a_trace_damaged_part_way_ends_there_with_the_reason(tmp_path: Path) -> None:
    path = tmp_path / "cut.asc"
    _write_trace(path, _drive(1765830000.0, 30))
    lines = path.read_text().splitlines(keepends=True)
    body = [i for i, line in enumerate(lines) if " Rx " in line]
    lines[body[60]] = " 0.601000 1  110 Rx d 4 ZZ\n"  # a garbled line part-way
    path.write_text("".join(lines))
    clock = VirtualClock()
    ended = []
    src = TraceSensorSource(path, make_params(), clock, on_end=lambda: ended.append(1))
    src.open()
    for _ in range(40):
        src.read()
        clock.advance(0.01)
    src.close()
    assert ended == [1] and src.finished
    assert src.frames_read == 60  # the frames before the damage
    assert "ZZ" in src.error and src.diagnostics()["trace_error"] == src.error
