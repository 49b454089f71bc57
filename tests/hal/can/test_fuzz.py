"""Fuzzing the receive path: random ids, DLCs and payloads, truncated and mangled real frames.

Run for ``FUZZ_EXAMPLES`` examples (300; ``make test`` runs it as part of the suite). Asserts no
exception escapes ``read()``, ``read()`` returns (the test has a timeout), and every frame is
accounted for: filtered by id, or counted for its frame as valid, repeated, corrupted, or one
of the E2E verdicts (wrong sequence, conflict, early).
"""

from __future__ import annotations

import math

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hal.base import CHANNELS, Health, Sample, VirtualClock
from hal.can.backend import create
from hal.can.codec import FrameCodec, frame_crc
from hal.registry import BuildContext

from .conftest import DBC, make_preview_params
from .test_bus_errors import Factory

FUZZ_EXAMPLES = 300
DBC_IDS = (0x100, 0x110, 0x120, 0x130, 0x140, 0x150)
SENSOR_IDS = frozenset((0x110, 0x120, 0x130, 0x140, 0x150))  # the PREVIEW frame too
_TX = FrameCodec.from_file(DBC)
_VALID = {
    0x110: ("LASER_DEFLECTION", {"Deflection": 0.01}),
    0x120: ("IMU_ACCEL", {"SeatAcc": 0.1, "BaseAcc": -0.2}),
    0x130: ("LOAD_POWER", {"LoadCurrent": 0.3, "LoadVoltage": 4.0}),
    0x140: ("RHEO_STATUS", {"RheoAngle": 50.0, "RheoSt_Status": 0}),
    0x150: ("PREVIEW", {"PreviewFloorVel": -0.3, "PreviewLead": 0.1}),
}


@st.composite
def frames(draw) -> can.Message:
    kind = draw(
        st.sampled_from(
            ["random", "random_dbc_id", "real", "truncated", "bitflip", "random_preview"]
        )
    )
    if kind == "random_preview":  # any signal bits under a good CRC: SNA, range, any lead
        spec = _TX.frames[0x150]
        body = bytearray(draw(st.binary(min_size=spec.length, max_size=spec.length)))
        body[0] = frame_crc(0x150, body, 0)
        return can.Message(arbitration_id=0x150, data=bytes(body), is_extended_id=False)
    if kind in ("random", "random_dbc_id"):
        fid = draw(st.integers(0, 0x7FF)) if kind == "random" else draw(st.sampled_from(DBC_IDS))
        data = draw(st.binary(min_size=0, max_size=8))
    else:
        fid = draw(st.sampled_from(sorted(_VALID)))
        name, values = _VALID[fid]
        counter = draw(st.integers(0, 15))
        _, payload = _TX.encode(name, values, counter=counter)
        data = bytes(payload)
        if kind == "truncated":
            data = data[: draw(st.integers(0, len(data) - 1))]
        elif kind == "bitflip":
            bit = draw(st.integers(0, 8 * len(data) - 1))
            flipped = bytearray(data)
            flipped[bit // 8] ^= 1 << (bit % 8)
            data = bytes(flipped)
    dlc = draw(st.one_of(st.none(), st.integers(0, 8)))
    return can.Message(arbitration_id=fid, data=data, dlc=dlc, is_extended_id=False)


@pytest.mark.timeout(120)
@settings(
    max_examples=FUZZ_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(batch=st.lists(frames(), min_size=1, max_size=40), advance=st.floats(0.0, 0.05))
def test_random_frames_never_escape_read_and_are_all_counted(
    batch: list[can.Message], advance: float
) -> None:
    factory = Factory()
    clock = VirtualClock(1.0)
    ctx = BuildContext(clock=clock, options={"can.bus_factory": factory})
    sensors = create("sensors", make_preview_params(max_frames_per_read=16), ctx)
    sensors.open()
    try:
        factory.bus.inbox.extend(batch)
        reads = 0
        while factory.bus.inbox:  # 16 frames per read: several reads drain the batch
            clock.advance(advance)
            sample = sensors.read()
            reads += 1
            assert isinstance(sample, Sample)
            assert len(sample.health) == len(CHANNELS)
            for i, h in enumerate(sample.health):
                value = getattr(sample, Sample.__slots__[i + 1])
                if h == Health.OK:
                    assert math.isfinite(value)
            pv = sample.preview
            assert pv is not None  # the preview channel is on
            if pv.health == Health.OK:
                assert math.isfinite(pv.floor_vel_mps) and abs(pv.floor_vel_mps) <= 2.0
                assert 0.0 <= pv.lead_s <= 2.0
        assert reads <= math.ceil(len(batch) / 16)
        d = sensors.diagnostics()
        assert d["rx_frames"] == len(batch)
        wanted = [m for m in batch if m.arbitration_id in SENSOR_IDS]
        commands = [m for m in batch if m.arbitration_id == 0x100]
        assert d["rx_filtered"] == len(batch) - len(wanted) - len(commands)
        # a rheostat command the daemon did not send is another commander's, counted
        assert d["foreign_commands"] == len(commands)
        total = 0
        for fid in SENSOR_IDS:
            name = _TX.frames[fid].name
            st_ = sensors.session.codec.stats[fid]
            assert st_.received == (
                st_.valid
                + st_.repeated
                + st_.corrupted
                + st_.wrong_sequence
                + st_.conflicts
                + st_.early
            )
            assert d[f"{name}.received"] == st_.received
            total += st_.received
        assert total == len(wanted)
        # a frame that is not byte-for-byte a real one (wrong DLC or length, bad CRC) is corrupted
        bad = sum(
            1
            for m in wanted
            if len(m.data) != _TX.frames[m.arbitration_id].length
            or m.dlc != len(m.data)
            or m.data[0] != _crc(m)
        )
        assert sum(sensors.session.codec.stats[f].corrupted for f in SENSOR_IDS) == bad
    finally:
        sensors.close()


def _crc(m: can.Message) -> int:
    return frame_crc(m.arbitration_id, m.data, 0)
