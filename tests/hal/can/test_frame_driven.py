"""A frame-driven cycle (CanSensorSource.wait_until, the loop's wait stage): it starts when the
period's sensor frames are all in, woken by the bus (udp_multicast here: a descriptor to wait
on), and at the grid point when they are not. No speed is asserted: a deadline far ahead, and
which side of it the wake-up falls."""

from __future__ import annotations

import contextlib
import os
import random
import threading
import time
from pathlib import Path

import pytest

from hal.base import CHANNELS, HalInitError, Preview, VirtualClock, WallClock
from hal.can.backend import create
from hal.can.node import SeatCanNode
from hal.can.params import PREVIEW_SIGNAL, CanSignalsParams, CanTimeoutsParams
from hal.registry import BuildContext
from regenctl.runtime.app import sensor_waker

from .conftest import DBC, make_params

VALUES = dict(
    deflection_m=0.01,
    seat_acc_mps2=0.2,
    base_acc_mps2=-0.1,
    current_a=0.3,
    voltage_v=5.0,
    rheostat_angle_deg=42.0,
)


class Log:
    def __init__(self):
        self.events: list[tuple[str, str, dict]] = []

    def info(self, event, **kw):
        self.events.append(("info", event, kw))

    def warning(self, event, **kw):
        self.events.append(("warning", event, kw))

    def error(self, event, **kw):
        self.events.append(("error", event, kw))


@contextlib.contextmanager
def _bench(dbc: str = DBC, period_s: float = 0.01, log=None, preview: bool = False):
    """The CAN source on udp_multicast (a descriptor to wait on) and a seat node publishing to
    it; two sets a cycle apart sent (the E2E reference and its confirmation), then a read.
    Freshness timeouts of 5 s: a pause of the loaded VM (tens of ms) between two sends of a
    test must not expire the E2E reference (after a timeout any counter starts a new one)."""
    # a port of its own (a socket bound to a port gets every group's datagrams sent to it)
    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    params = make_params(
        interface="udp_multicast",
        channel=f"239.74.163.{rnd.randint(50, 89)}",
        bus_options=(f"port={rnd.randint(48000, 48999)}",),
        frame_driven=True,
        dbc=dbc,
        timeouts=CanTimeoutsParams(**dict.fromkeys(CHANNELS, 5.0)),
        signals=CanSignalsParams(preview=PREVIEW_SIGNAL if preview else ""),
    )
    clock = WallClock(spin_s=0.0)
    sensors = create("sensors", params, BuildContext(clock=clock, period_s=period_s, log=log))
    node = SeatCanNode(params)
    try:
        node.open()
        sensors.open()
    except HalInitError as exc:
        pytest.skip(f"this machine refuses IPv4 multicast on loopback: {exc}")
    try:
        for _ in range(2):
            node.publish(**VALUES)
            time.sleep(0.01)
        sensors.read()
        yield clock, sensors, node
    finally:
        sensors.close()
        node.close()


@pytest.fixture
def rig():
    with _bench() as r:
        yield r


def _waits_for_the_grid_point(clock, sensors, span_s: float = 0.05) -> None:
    """The wait runs to its grid point, counted as a grid wake-up, not a frame wake-up. The
    window is opened wide (in the loop: half a frame cycle), so that the frames sent before the
    wait would start it if they counted."""
    sensors.early_s = 10.0
    before = sensors.diagnostics()
    deadline = clock.now() + span_s
    assert sensors.wait_until(deadline) >= deadline, sensors.diagnostics()
    after = sensors.diagnostics()
    assert after["grid_wakes"] == before["grid_wakes"] + 1
    assert after["frame_wakes"] == before["frame_wakes"]


def test_the_cycle_starts_when_its_frames_are_in(rig) -> None:
    clock, sensors, node = rig
    sensors.early_s = 10.0  # the grid point is 2 s away here (in the loop: within a period)
    time.sleep(0.01)
    node.publish(**VALUES)
    deadline = clock.now() + 2.0  # well beyond when the frames come
    woke = sensors.wait_until(deadline)
    assert woke < deadline - 1.0, sensors.diagnostics()
    sample = sensors.read()  # the frames that started the cycle are the sample's
    assert (sample.deflection_m, sample.seat_acc_mps2) == pytest.approx((0.01, 0.2))
    d = sensors.diagnostics()
    assert (d["frame_wakes"], d["grid_wakes"]) == (1, 0)


def test_a_period_without_its_preview_frame_still_wakes_on_the_sensor_frames() -> None:
    with _bench(preview=True) as (clock, sensors, node):
        _wakes_without_the_preview(clock, sensors, node)


def _wakes_without_the_preview(clock, sensors, node) -> None:
    assert sensors.session.receiver.preview is not None  # the preview channel is on
    assert 0x150 not in sensors.wake_frames  # optional: never waited for
    sensors.early_s = 10.0
    time.sleep(0.01)
    node.publish(**VALUES, preview=Preview(0.2, 0.1))  # a period with its preview ...
    assert sensors.wait_until(clock.now() + 2.0) < clock.now() + 1.0
    sensors.read()
    time.sleep(0.01)
    node.publish(**VALUES)  # ... and one whose preview sender is silent
    deadline = clock.now() + 2.0
    woke = sensors.wait_until(deadline)
    assert woke < deadline - 1.0, sensors.diagnostics()
    d = sensors.diagnostics()
    assert (d["frame_wakes"], d["grid_wakes"]) == (2, 0)
    assert sensors.read().healthy


def test_a_period_with_a_frame_missing_waits_for_its_grid_point(rig) -> None:
    clock, sensors, node = rig
    time.sleep(0.01)
    node.inject("LASER_DEFLECTION", "skip")
    node.publish(**VALUES)
    _waits_for_the_grid_point(clock, sensors)


def test_a_frame_with_a_bad_crc_does_not_count_as_arrived(rig) -> None:
    clock, sensors, node = rig
    time.sleep(0.01)
    node.inject("IMU_ACCEL", "corrupt")
    node.publish(**VALUES)  # every kind in, the IMU's CRC inverted
    _waits_for_the_grid_point(clock, sensors)
    assert sensors.diagnostics()["IMU_ACCEL.corrupted"] == 1


def test_a_frame_with_a_truncated_payload_does_not_count_as_arrived(rig) -> None:
    clock, sensors, node = rig
    time.sleep(0.01)
    node.inject("LOAD_POWER", "truncate")
    node.publish(**VALUES)
    _waits_for_the_grid_point(clock, sensors)
    assert sensors.diagnostics()["LOAD_POWER.corrupted"] == 1


def test_a_frame_whose_counter_jumps_does_not_count_as_arrived(rig) -> None:
    clock, sensors, node = rig
    time.sleep(0.01)
    node.publish(**VALUES, silent=("seat_acc",))  # the IMU frame sent by hand, below
    jump = (node.codec.next_counter("IMU_ACCEL") + 7) % 16  # beyond max_delta_counter (3)
    fid, data = node.codec.encode("IMU_ACCEL", {"SeatAcc": 0.5, "BaseAcc": -0.1}, counter=jump)
    assert node.link.send(fid, data)
    _waits_for_the_grid_point(clock, sensors)
    assert sensors.diagnostics()["IMU_ACCEL.wrong_sequence"] == 1


def test_a_frame_resent_with_its_old_counter_does_not_count_as_arrived(rig) -> None:
    clock, sensors, node = rig
    time.sleep(0.01)
    node.inject("LASER_DEFLECTION", "repeat")  # the counter of the set before, new contents
    node.publish(**{**VALUES, "deflection_m": 0.02})
    _waits_for_the_grid_point(clock, sensors)
    assert sensors.diagnostics()["LASER_DEFLECTION.conflicts"] == 1


def test_a_frozen_sensor_resending_its_last_frame_does_not_count_as_arrived(rig) -> None:
    clock, sensors, node = rig
    time.sleep(0.01)
    node.publish(**VALUES, frozen=("current",))  # LOAD_POWER again: same counter and bytes
    _waits_for_the_grid_point(clock, sensors)
    assert sensors.diagnostics()["LOAD_POWER.repeated"] == 1


def test_a_flood_of_frames_without_the_whole_set_does_not_start_the_cycle(rig) -> None:
    """Frames pour in during the wait (each one wakes the bus descriptor): every kind but the
    laser's, over and over, and commands of another node; the cycle still waits for its grid
    point."""
    clock, sensors, node = rig
    time.sleep(0.01)
    stop = threading.Event()

    def flood() -> None:
        while not stop.is_set():
            node.publish(**VALUES, silent=("deflection",))
            node.send_frame("RHEO_CMD", {"RheoCmd_Angle": 10.0})

    flooder = threading.Thread(target=flood, daemon=True)
    flooder.start()
    try:
        _waits_for_the_grid_point(clock, sensors, 0.1)
    finally:
        stop.set()
        flooder.join(5.0)
    d = sensors.diagnostics()
    assert d["IMU_ACCEL.received"] > 10  # it was a flood
    assert d["LASER_DEFLECTION.received"] == 2  # the two sets of the fixture


def test_the_frames_of_the_cycle_before_do_not_start_the_next(rig) -> None:
    clock, sensors, _node = rig
    sensors.early_s = 10.0  # the fixture's frames are inside the window, but were read
    deadline = clock.now() + 0.03  # nothing new since the last read
    assert sensors.wait_until(deadline) >= deadline


def test_never_earlier_than_half_a_frame_cycle_before_the_grid_point(rig) -> None:
    clock, sensors, node = rig
    time.sleep(0.01)
    node.publish(**VALUES)
    time.sleep(0.01)  # the frames are in long before
    deadline = clock.now() + 0.2
    assert sensors.wait_until(deadline) >= deadline - sensors.early_s == deadline - 0.005


def test_off_on_a_virtual_clock_and_when_not_frame_driven() -> None:
    clock = VirtualClock(3.0)
    sensors = create("sensors", make_params(frame_driven=True), BuildContext(clock=clock))
    assert sensors.wait_until(3.5) == 3.5  # the virtual clock's own jump
    off = create(
        "sensors",
        make_params(frame_driven=False),
        BuildContext(clock=WallClock(spin_s=0.0)),
    )
    off.open()
    try:
        t = time.monotonic() + 0.02
        assert off.wait_until(t) >= t
    finally:
        off.close()


def test_the_loop_gets_the_waker_of_the_can_sensors() -> None:
    sensors = create("sensors", make_params(), BuildContext(clock=VirtualClock()))
    assert sensor_waker(sensors) == sensors.wait_until
    assert sensor_waker(object()) is None  # type: ignore[arg-type]


def _dbc_with_cycle(tmp_path, frame_id: int, cycle_ms: int) -> str:
    text = Path(DBC).read_text()
    line = f'BA_ "GenMsgCycleTime" BO_ {frame_id} 10;'
    assert line in text
    path = tmp_path / "seat.dbc"
    path.write_text(text.replace(line, f'BA_ "GenMsgCycleTime" BO_ {frame_id} {cycle_ms};'))
    return str(path)


def test_a_frame_slower_than_the_period_is_not_waited_for(tmp_path) -> None:
    """RHEO_STATUS every 100 ms (a status frame): the sensor frames of a period start the cycle
    without it."""
    log = Log()
    with _bench(_dbc_with_cycle(tmp_path, 0x140, 100), log=log) as (clock, sensors, node):
        assert [sensors.session.codec.frames[f].name for f in sensors.wake_frames] == [
            "LASER_DEFLECTION",
            "IMU_ACCEL",
            "LOAD_POWER",
        ]
        assert sensors.early_s == 0.005
        sensors.early_s = 10.0
        time.sleep(0.01)
        node.publish(**VALUES, silent=("rheostat_angle",))
        deadline = clock.now() + 2.0
        assert sensors.wait_until(deadline) < deadline - 1.0, sensors.diagnostics()
    assert ("info", "can_frame_driven") in [(lv, e) for lv, e, _ in log.events]


def test_frames_slower_than_the_period_make_no_frame_driven_cycle() -> None:
    """A 5 ms loop over 10 ms frames: no period brings a whole set; the cycle keeps the grid
    and the log says why."""
    log = Log()
    with _bench(period_s=0.005, log=log) as (clock, sensors, node):
        assert sensors.wake_frames == () and sensors.early_s == 0.0
        time.sleep(0.01)
        node.publish(**VALUES)
        deadline = clock.now() + 0.05
        assert sensors.wait_until(deadline) >= deadline
        d = sensors.diagnostics()
        assert (d["frame_wakes"], d["grid_wakes"]) == (0, 0)  # a plain sleep, not a wait
    off = [kw for lv, e, kw in log.events if e == "can_frame_driven_off"]
    assert len(off) == 1 and "GenMsgCycleTime" in off[0]["reason"]


def test_the_half_frame_window_is_at_most_half_a_period() -> None:
    """10 ms frames in a 20 ms loop: each is waited for, the cycle starts 5 ms early at most."""
    sensors = create("sensors", make_params(), BuildContext(clock=VirtualClock(), period_s=0.02))
    assert len(sensors.wake_frames) == 4 and sensors.early_s == 0.005
    fast = create("sensors", make_params(), BuildContext(clock=VirtualClock(), period_s=0.004))
    assert fast.wake_frames == () and fast.early_s == 0.0
