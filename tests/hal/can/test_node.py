"""SeatCanNode, the seat's side of the bus: the frames it publishes, the command it polls, its
fault knobs. Checked against a plain python-can virtual bus and a separate codec."""

from __future__ import annotations

import math
import time

import can
import pytest

from hal.base import Health, Preview
from hal.can.codec import CORRUPTED, OK, REPEATED, FrameCodec
from hal.can.e2e import INVALID, VALID
from hal.can.node import SeatCanNode
from hal.can.params import CanParams

from .conftest import DBC, make_preview_params

VALUES = dict(
    deflection_m=0.0123,
    seat_acc_mps2=-1.5,
    base_acc_mps2=2.25,
    current_a=0.8,
    voltage_v=24.0,
    rheostat_angle_deg=61.3,
    rheostat_status=0,
)


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout=0)) is not None:
        out.append(msg)
    return out


@pytest.fixture
def node_and_peer(params: CanParams):
    node = SeatCanNode(params)
    node.open()
    peer = can.Bus(interface="virtual", channel=params.channel)
    yield node, peer
    peer.shutdown()
    node.close()


def test_publish_sends_every_sensor_frame_once_with_its_values(node_and_peer) -> None:
    node, peer = node_and_peer
    rx = FrameCodec.from_file(DBC)
    node.publish(**VALUES)
    msgs = _drain(peer)
    assert sorted(m.arbitration_id for m in msgs) == [0x110, 0x120, 0x130, 0x140]
    got = {}
    for m in msgs:
        assert not m.is_extended_id
        status, values = rx.decode(m.arbitration_id, m.data, m.dlc)
        assert status == OK
        got.update(values)
    assert got["Deflection"] == pytest.approx(0.0123, abs=1e-5)
    assert got["SeatAcc"] == pytest.approx(-1.5, abs=1e-3)
    assert got["BaseAcc"] == pytest.approx(2.25, abs=1e-3)
    assert got["LoadCurrent"] == pytest.approx(0.8, abs=2e-4)
    assert got["LoadVoltage"] == pytest.approx(24.0, abs=4e-3)
    assert got["RheoAngle"] == pytest.approx(61.3, abs=1e-2)
    assert str(got["RheoSt_Status"]) == "OK"


def test_counters_advance_per_publish(node_and_peer) -> None:
    node, peer = node_and_peer
    rx = FrameCodec.from_file(DBC)
    for _ in range(40):
        node.publish(**VALUES)
    for m in _drain(peer):
        assert rx.decode(m.arbitration_id, m.data, m.dlc)[0] == OK
    for fid in (0x110, 0x120, 0x130, 0x140):
        st = rx.stats[fid]
        assert (st.valid, st.lost, st.repeated, st.corrupted) == (40, 0, 0, 0)
    assert node.diagnostics()["published"] == 40


def test_nan_and_out_of_range_values_are_published_as_such(node_and_peer) -> None:
    node, peer = node_and_peer
    rx = FrameCodec.from_file(DBC)
    node.publish(**{**VALUES, "deflection_m": math.nan, "seat_acc_mps2": 30.0})
    got = {}
    for m in _drain(peer):
        got.update(rx.decode(m.arbitration_id, m.data, m.dlc)[1])
    assert str(got["Deflection"]) == "SNA"
    assert got["SeatAcc"] > 19.6133


def test_poll_command_returns_the_latest_and_then_none(node_and_peer) -> None:
    node, peer = node_and_peer
    tx = FrameCodec.from_file(DBC)
    assert node.poll_command() is None
    for angle in (10.0, 20.0, 33.33):
        fid, data = tx.encode("RHEO_CMD", {"RheoCmd_Angle": angle})
        peer.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    assert node.poll_command() == pytest.approx(33.33, abs=0.005)
    assert node.poll_command() is None
    assert node.diagnostics()["commands"] == 3


def test_commands_refused_while_invalid_recover_after_the_command_timeout(node_and_peer) -> None:
    """Two commanders for a moment make the command kind INVALID; the good frames after it
    count towards recovery even when INVALID outlasted the command timeout (an expiry timed
    from the last command *taken* reset that count at every poll: the seat refused its only
    commander for good)."""
    node, peer = node_and_peer
    node.command_timeout_s = 0.2  # a stall of the test's process shorter than this is harmless
    tx = FrameCodec.from_file(DBC)

    def send(angle: float, counter: int | None = None) -> None:
        fid, data = tx.encode("RHEO_CMD", {"RheoCmd_Angle": angle}, counter=counter)
        peer.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    send(10.0, counter=0)
    send(11.0, counter=1)
    assert node.poll_command() == pytest.approx(11.0, abs=0.005)
    send(66.0, counter=1)  # the reference's counter, another angle: a second commander
    assert node.poll_command() is None and node.command_state == INVALID
    time.sleep(0.25)  # longer than the command timeout
    got = []
    for k in range(node.codec.guards[node._cmd_id].recovery_frames + 1):
        send(20.0 + k, counter=2 + k)
        got.append(node.poll_command())
    assert node.command_state == VALID
    assert got[-1] == pytest.approx(20.0 + len(got) - 1, abs=0.005), got


def test_a_frame_the_bus_refused_leaves_no_gap_in_the_alive_counter(params: CanParams) -> None:
    node = SeatCanNode(params)
    node.open()
    try:
        before = node.codec.next_counter("LASER_DEFLECTION")
        node.link.close()  # down: every send refused
        node.publish(**VALUES)
        assert node.send_failures > 0
        assert node.codec.next_counter("LASER_DEFLECTION") == before
    finally:
        node.close()


def test_poll_command_ignores_corrupted_and_foreign_frames(node_and_peer) -> None:
    node, peer = node_and_peer
    tx = FrameCodec.from_file(DBC)
    fid, data = tx.encode("RHEO_CMD", {"RheoCmd_Angle": 50.0})
    data[2] ^= 0x40
    peer.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    peer.send(can.Message(arbitration_id=0x7AB, data=b"\x01\x02", is_extended_id=False))
    assert node.poll_command() is None
    d = node.diagnostics()
    assert d["RHEO_CMD.corrupted"] == 1
    assert d["rx_filtered"] == 1


@pytest.mark.parametrize(
    ("fault", "expect_status", "counter", "lost"),
    [
        ("repeat", REPEATED, "repeated", 0),
        # a discarded frame also leaves a gap in the sequence of valid counters
        ("corrupt", CORRUPTED, "corrupted", 1),
        ("truncate", CORRUPTED, "corrupted", 1),
    ],
)
def test_fault_knobs_reach_the_receiver_as_counted_faults(
    node_and_peer, fault: str, expect_status: int, counter: str, lost: int
) -> None:
    node, peer = node_and_peer
    rx = FrameCodec.from_file(DBC)
    node.publish(**VALUES)
    node.inject("IMU_ACCEL", fault)
    node.publish(**VALUES)
    node.publish(**VALUES)
    statuses = [
        (m.arbitration_id, rx.decode(m.arbitration_id, m.data, m.dlc)[0]) for m in _drain(peer)
    ]
    assert [s for fid, s in statuses if fid == 0x120] == [OK, expect_status, OK]
    assert getattr(rx.stats[0x120], counter) == 1
    assert rx.stats[0x120].lost == lost
    assert rx.stats[0x110].valid == 3  # other frames untouched


def test_skip_leaves_a_counter_gap_counted_as_lost(node_and_peer) -> None:
    node, peer = node_and_peer
    rx = FrameCodec.from_file(DBC)
    node.publish(**VALUES)
    node.inject("LASER_DEFLECTION", "skip", count=2)  # a step of 3: e2e.max_delta_counter
    for _ in range(3):
        node.publish(**VALUES)
    ids = [m.arbitration_id for m in _drain(peer) if rx.decode(m.arbitration_id, m.data)[0] == OK]
    assert ids.count(0x110) == 2
    assert rx.stats[0x110].lost == 2


def test_inject_rejects_unknown_fault(params: CanParams) -> None:
    node = SeatCanNode(params)
    with pytest.raises(ValueError, match="fault must be"):
        node.inject("IMU_ACCEL", "explode")


def _preview_frames(peer: can.BusABC, rx: FrameCodec) -> list[tuple[int, dict | None]]:
    return [
        rx.decode(m.arbitration_id, m.data, m.dlc)
        for m in _drain(peer)
        if m.arbitration_id == 0x150
    ]


@pytest.fixture
def preview_node_and_peer():
    params = make_preview_params()
    with SeatCanNode(params) as node:
        peer = can.Bus(interface="virtual", channel=params.channel)
        yield node, peer
        peer.shutdown()


def test_the_preview_goes_out_only_with_a_preview_value_health_and_lead(
    preview_node_and_peer,
) -> None:
    node, peer = preview_node_and_peer
    rx = FrameCodec.from_file(DBC)
    node.publish(**VALUES)  # a seat without a preview: no PREVIEW frame
    assert _preview_frames(peer, rx) == []
    node.publish(**VALUES, preview=Preview(-0.4321, 0.15))
    node.publish(**VALUES, preview=Preview(0.25, 0.15, Health.INVALID))  # its sensor failed
    node.publish(**VALUES, preview=Preview(math.nan, 0.15, Health.OUT_OF_RANGE))
    (s1, v1), (s2, v2), (s3, v3) = _preview_frames(peer, rx)
    assert (s1, s2, s3) == (OK, OK, OK)
    assert v1["PreviewFloorVel"] == pytest.approx(-0.4321, abs=5e-5)
    assert v1["PreviewLead"] == pytest.approx(0.15, abs=5e-4)
    assert str(v2["PreviewFloorVel"]) == "SNA" and str(v3["PreviewFloorVel"]) == "SNA"
    assert v2["PreviewLead"] == pytest.approx(0.15, abs=5e-4)


def test_a_frozen_preview_repeats_its_frame_and_a_dropped_out_one_sends_none(
    preview_node_and_peer,
) -> None:
    node, peer = preview_node_and_peer
    rx = FrameCodec.from_file(DBC)
    pv = Preview(0.1, 0.2)
    node.publish(**VALUES, preview=pv)
    node.publish(**VALUES, preview=Preview(0.3, 0.2), frozen=("preview",))
    node.publish(**VALUES, preview=Preview(0.5, 0.2), silent=("preview",))
    node.publish(**VALUES, preview=Preview(0.7, 0.2))
    got = _preview_frames(peer, rx)
    assert [s for s, _ in got] == [OK, REPEATED, OK]  # the frozen copy is no new data
    assert got[2][1]["PreviewFloorVel"] == pytest.approx(0.7, abs=5e-5)
    assert rx.stats[0x150].lost == 0  # the dropped-out reading left no counter gap
    assert (node.frames_frozen, node.frames_silent) == (1, 1)


def test_a_node_without_a_preview_channel_never_sends_the_preview_frame(
    params: CanParams,
) -> None:
    p = params  # the default: no preview channel
    assert p.signals.preview == ""
    with SeatCanNode(p) as node:
        assert node.preview_id is None
        peer = can.Bus(interface="virtual", channel=p.channel)
        try:
            node.publish(**VALUES, preview=Preview(0.1, 0.2))
            ids = sorted(m.arbitration_id for m in _drain(peer))
        finally:
            peer.shutdown()
    assert ids == [0x110, 0x120, 0x130, 0x140]
