"""CanSensorSource and CanRheostatDrive against SeatCanNode over python-can's virtual bus:
values, freshness, lost / late / repeated / corrupted frames, ranges, the shared session."""

from __future__ import annotations

import dataclasses
import math

import pytest

from hal.base import CHANNELS, Health, VirtualClock
from hal.can.backend import CanRheostatDrive, CanSensorSource, create
from hal.can.node import SeatCanNode
from hal.can.params import CanParams
from hal.registry import BuildContext
from hal.registry import create as registry_create

from .conftest import make_params

PERIOD = 0.01
VALUES = dict(
    deflection_m=-0.0151,
    seat_acc_mps2=0.75,
    base_acc_mps2=-2.5,
    current_a=0.42,
    voltage_v=12.5,
    rheostat_angle_deg=37.2,
)
OK_ALL = (Health.OK,) * len(CHANNELS)


class Rig:
    """A daemon side (sensors + rheostat on one session) and the seat node on one channel."""

    def __init__(self, params: CanParams) -> None:
        self.clock = VirtualClock(100.0)
        self.ctx = BuildContext(clock=self.clock, period_s=PERIOD)
        self.sensors = create("sensors", params, self.ctx)
        self.drive = create("rheostat", params, self.ctx)
        self.node = SeatCanNode(params)
        self.node.open()
        self.sensors.open()
        self.drive.open()

    def start(self) -> None:
        """Two periods: the first frames set the E2E reference, the second confirm it
        (``e2e.init_frames``)."""
        self.step()
        assert self.step().healthy

    def step(self, publish: bool = True, **overrides: float):
        """One 10 ms period: the clock advances, the node publishes, the daemon reads."""
        self.clock.advance(PERIOD)
        if publish:
            self.node.publish(**{**VALUES, **overrides})
        return self.sensors.read()

    def health(self, sample, channel: str) -> Health:
        return sample.channel_health(channel)

    def close(self) -> None:
        self.drive.close()
        self.sensors.close()
        self.node.close()


@pytest.fixture
def rig():
    r = Rig(make_params())
    r.start()
    yield r
    r.close()


def test_factory_shares_one_session_and_the_registry_accepts_it() -> None:
    params = make_params()
    ctx = BuildContext(clock=VirtualClock())
    s = registry_create("sensors", "can", params, ctx)
    d = registry_create("rheostat", "can", params, ctx)
    assert isinstance(s, CanSensorSource) and isinstance(d, CanRheostatDrive)
    assert s.session is d.session is ctx.shared["can"]
    s.open()
    d.open()
    s.close()
    assert s.session.link.state == "active"  # the drive still uses the bus
    d.close()
    d.close()
    assert s.session.link.state == "closed"


def test_round_trip_values_command_and_feedback(rig: Rig) -> None:
    sample = rig.step()
    assert sample.health == OK_ALL
    assert sample.t_s == pytest.approx(rig.clock.now())
    assert sample.deflection_m == pytest.approx(-0.0151, abs=1e-5)
    assert sample.seat_acc_mps2 == pytest.approx(0.75, abs=1e-3)
    assert sample.base_acc_mps2 == pytest.approx(-2.5, abs=1e-3)
    assert sample.current_a == pytest.approx(0.42, abs=2e-4)
    assert sample.voltage_v == pytest.approx(12.5, abs=4e-3)
    assert sample.rheostat_angle_deg == pytest.approx(37.2, abs=0.01)
    angle, health = rig.drive.feedback()
    assert health == Health.OK and angle == pytest.approx(37.2, abs=0.01)
    rig.drive.command_angle(64.5)
    assert rig.node.poll_command() == pytest.approx(64.5, abs=0.005)
    rig.drive.command_angle(130.0)  # beyond the DBC range: clipped, counted
    assert rig.node.poll_command() == pytest.approx(100.0)
    d = rig.drive.diagnostics()
    assert d["commands_sent"] == 2 and d["commands_clipped"] == 1
    assert rig.node.diagnostics()["RHEO_CMD.lost"] == 0


def test_a_nan_command_is_an_io_error_and_not_sent(rig: Rig) -> None:
    from hal.base import HalIOError

    with pytest.raises(HalIOError, match="not a finite number"):
        rig.drive.command_angle(math.nan)
    assert rig.node.poll_command() is None


def test_never_received_is_stale_and_absent_is_missing() -> None:
    params = make_params(absent=("current", "voltage"))
    r = Rig(params)
    try:
        s = r.step(publish=False)
        assert s.channel_health("deflection") == Health.STALE
        assert math.isnan(s.deflection_m)
        assert s.channel_health("current") == Health.MISSING
        s = r.step()  # the first frame sets the reference: not confirmed yet
        assert s.channel_health("deflection") == Health.STALE
        assert s.deflection_m == pytest.approx(-0.0151, abs=1e-5)
        s = r.step()
        assert s.channel_health("deflection") == Health.OK
        assert s.channel_health("voltage") == Health.MISSING and math.isnan(s.voltage_v)
    finally:
        r.close()


def test_late_frames_make_every_channel_stale_then_healthy_again(rig: Rig) -> None:
    assert rig.step().healthy
    for _ in range(3):  # up to 30 ms (the 0.03 s timeout's boundary)
        rig.step(publish=False)
    s = rig.step(publish=False)  # 40 ms since the last frame: stale
    assert all(h == Health.STALE for h in s.health)
    assert s.deflection_m == pytest.approx(-0.0151, abs=1e-5)  # the last value is kept
    assert rig.drive.feedback()[1] == Health.STALE
    assert not rig.step().healthy  # after a timeout, a new reference ...
    assert rig.step().healthy  # ... confirmed by the next frame
    d = rig.sensors.diagnostics()
    for frame in ("LASER_DEFLECTION", "IMU_ACCEL", "LOAD_POWER", "RHEO_STATUS"):
        assert d[f"{frame}.timeouts"] == 1
        assert d[f"{frame}.lost"] == 0  # the sender was late, nothing was skipped


def test_lost_frames_are_counted_and_a_long_gap_is_stale(rig: Rig) -> None:
    assert rig.step().healthy
    rig.node.inject("LASER_DEFLECTION", "skip", count=5)
    seen = [rig.step().channel_health("deflection") for _ in range(5)]
    assert seen[:2] == [Health.OK, Health.OK]  # one or two lost frames pass
    assert seen[3:] == [Health.STALE, Health.STALE]
    assert rig.step().channel_health("deflection") == Health.STALE  # a new reference
    assert rig.step().healthy
    d = rig.sensors.diagnostics()
    assert d["LASER_DEFLECTION.lost"] == 5
    assert d["IMU_ACCEL.lost"] == 0


def test_repeated_counters_do_not_refresh_and_are_counted(rig: Rig) -> None:
    assert rig.step().healthy
    rig.node.inject("IMU_ACCEL", "repeat", count=6)
    seen = [rig.step() for _ in range(6)]
    assert seen[-1].channel_health("seat_acc") == Health.STALE
    assert seen[-1].channel_health("base_acc") == Health.STALE
    assert seen[-1].channel_health("deflection") == Health.OK
    assert not rig.step().healthy  # timed out: a new reference, then confirmed
    assert rig.step().healthy
    d = rig.sensors.diagnostics()
    assert d["IMU_ACCEL.repeated"] == 6 and d["IMU_ACCEL.lost"] == 0
    assert d["IMU_ACCEL.invalid_episodes"] == 0  # a frozen sender is stale, not a spoof


@pytest.mark.parametrize("fault", ["corrupt", "truncate"])
def test_corrupted_frames_are_discarded_counted_then_healthy(rig: Rig, fault: str) -> None:
    assert rig.step().healthy
    rig.node.inject("LOAD_POWER", fault, count=6)
    seen = [rig.step() for _ in range(6)]
    assert seen[-1].channel_health("current") == Health.STALE
    assert seen[-1].channel_health("voltage") == Health.STALE
    assert seen[-1].channel_health("seat_acc") == Health.OK
    # 3 errors among the last 10 frames (e2e.max_errors 2): INVALID, and e2e.recovery_frames
    # good frames make it VALID again
    recovery = [rig.step().channel_health("current") for _ in range(10)]
    assert recovery == [Health.INVALID] * 9 + [Health.OK]
    d = rig.sensors.diagnostics()
    assert d["LOAD_POWER.corrupted"] == 6
    assert d["LOAD_POWER.received"] == 3 + 6 + 10
    assert d["LOAD_POWER.invalid_episodes"] == 1
    assert d["LOAD_POWER.e2e"] == "VALID"


def test_out_of_range_and_sna_values(rig: Rig) -> None:
    s = rig.step(deflection_m=0.09, voltage_v=-140.0)
    assert s.channel_health("deflection") == Health.OUT_OF_RANGE
    assert s.deflection_m == pytest.approx(0.09, abs=1e-5)
    assert s.channel_health("voltage") == Health.OUT_OF_RANGE
    assert s.channel_health("current") == Health.OK
    s = rig.step(seat_acc_mps2=math.nan)
    assert s.channel_health("seat_acc") == Health.INVALID and math.isnan(s.seat_acc_mps2)
    assert s.channel_health("deflection") == Health.OK
    assert rig.step().healthy
    d = rig.sensors.diagnostics()
    assert d["LASER_DEFLECTION.out_of_range"] == 1
    assert d["LOAD_POWER.out_of_range"] == 1
    assert d["IMU_ACCEL.out_of_range"] == 0  # SNA is invalid, not out of range


def test_rheostat_sensor_fault_status_invalidates_the_angle(rig: Rig) -> None:
    rig.clock.advance(PERIOD)
    rig.node.publish(**VALUES, rheostat_status=3)
    s = rig.sensors.read()
    assert s.channel_health("rheostat_angle") == Health.INVALID
    assert rig.drive.feedback()[1] == Health.INVALID
    assert rig.sensors.diagnostics()["rheostat_status"] == "SENSOR_FAULT"
    rig.clock.advance(PERIOD)
    rig.node.publish(**VALUES, rheostat_status=0)
    assert rig.sensors.read().healthy


def test_freshness_timeout_is_per_channel() -> None:
    params = make_params()
    params = dataclasses.replace(
        params, timeouts=dataclasses.replace(params.timeouts, deflection=0.015)
    )
    r = Rig(params)
    try:
        r.start()
        s = r.step(publish=False)
        assert s.channel_health("deflection") == Health.OK
        s = r.step(publish=False)
        assert s.channel_health("deflection") == Health.STALE
        assert s.channel_health("seat_acc") == Health.OK
    finally:
        r.close()


def test_frame_arrival_to_command_latency_is_recorded() -> None:
    rig = Rig(make_params())
    try:
        _latency_is_recorded(rig)
    finally:
        rig.close()


def _latency_is_recorded(rig: Rig) -> None:
    d = rig.drive.diagnostics()
    assert d["rx_to_tx_n"] == 0 and math.isnan(d["rx_to_tx_p50_us"])
    rig.drive.command_angle(10.0)  # no frame before it: nothing to measure
    assert rig.drive.diagnostics()["rx_to_tx_n"] == 0
    for _ in range(5):
        rig.step()
        rig.drive.command_angle(10.0)
        rig.drive.command_angle(11.0)  # a second command after the same frames: not counted
    d = rig.drive.diagnostics()
    assert d["rx_to_tx_n"] == 5 and d["rx_to_tx_discarded"] == 0
    assert 0.0 <= d["rx_to_tx_p50_us"] <= d["rx_to_tx_p99_us"] <= d["rx_to_tx_max_us"] < 1e6
