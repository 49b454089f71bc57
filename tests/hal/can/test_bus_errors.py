"""Bus errors and bus-off: logged once per episode, the bus re-opened after the recovery
interval (from a helper thread), no exception escaping read(), commands failing as HalIOError."""

from __future__ import annotations

import collections

import can
import pytest

from hal.base import HalInitError, HalIOError, Health, VirtualClock
from hal.can.backend import create
from hal.can.codec import OK, FrameCodec
from hal.registry import BuildContext

from .conftest import DBC, make_params


class RecordingLog:
    """A structlog-style logger that keeps (level, event, fields)."""

    def __init__(self) -> None:
        self.events: list[tuple[str, str, dict]] = []

    def _add(self, level: str, event: str, **kw: object) -> None:
        self.events.append((level, event, kw))

    def warning(self, event: str, **kw: object) -> None:
        self._add("warning", event, **kw)

    def info(self, event: str, **kw: object) -> None:
        self._add("info", event, **kw)

    def names(self) -> list[str]:
        return [e for _, e, _ in self.events]


class FakeBus(can.BusABC):
    """An in-memory bus whose receive and send can be made to fail."""

    def __init__(self, channel: str = "fake", **kwargs: object) -> None:
        super().__init__(channel=channel, **kwargs)
        self.inbox: collections.deque[can.Message] = collections.deque()
        self.sent: list[can.Message] = []
        self.fail_recv = False
        self.fail_send = False
        self.shut = False

    def _recv_internal(self, timeout):
        if self.fail_recv:
            raise can.CanOperationError("adapter gone (test)")
        if self.inbox:
            return self.inbox.popleft(), False
        return None, False

    def send(self, msg, timeout=None):
        if self.fail_send:
            raise can.CanOperationError("transmit buffer full / bus-off (test)")
        self.sent.append(msg)

    def shutdown(self):
        self.shut = True
        super().shutdown()


class Factory:
    """can.Bus replacement: hands out FakeBus objects, can refuse to open."""

    def __init__(self) -> None:
        self.buses: list[FakeBus] = []
        self.refuse = False

    def __call__(self, interface: str, channel: str, **kwargs: object) -> FakeBus:
        if self.refuse:
            raise can.CanInitializationError("no such device (test)")
        bus = FakeBus(channel)
        self.buses.append(bus)
        return bus

    @property
    def bus(self) -> FakeBus:
        return self.buses[-1]


@pytest.fixture
def setup():
    factory = Factory()
    clock = VirtualClock(10.0)
    log = RecordingLog()
    params = make_params(recovery_interval_s=0.5)
    ctx = BuildContext(clock=clock, log=log, options={"can.bus_factory": factory})
    sensors = create("sensors", params, ctx)
    drive = create("rheostat", params, ctx)
    sensors.open()
    drive.open()
    tx = FrameCodec.from_file(DBC)
    yield factory, clock, log, sensors, drive, tx
    drive.close()
    sensors.close()


def _feed_confirmed(bus: FakeBus, tx: FrameCodec, clock: VirtualClock, sensors) -> None:
    """Two sets of the four sensor frames a period apart, the first read at once: the E2E
    reference and its confirmation (``e2e.init_frames``), so the next read is healthy."""
    _feed(bus, tx)
    sensors.read()
    clock.advance(0.01)
    _feed(bus, tx)


def _feed(bus: FakeBus, tx: FrameCodec) -> None:
    for name, values in (
        ("LASER_DEFLECTION", {"Deflection": 0.01}),
        ("IMU_ACCEL", {"SeatAcc": 0.1, "BaseAcc": 0.2}),
        ("LOAD_POWER", {"LoadCurrent": 0.3, "LoadVoltage": 4.0}),
        ("RHEO_STATUS", {"RheoAngle": 50.0, "RheoSt_Status": 0}),
    ):
        fid, data = tx.encode(name, values)
        bus.inbox.append(can.Message(arbitration_id=fid, data=data, is_extended_id=False))


def _recover(factory: Factory, clock: VirtualClock, sensors, interval: float = 0.5) -> None:
    clock.advance(interval)
    sensors.read()  # starts the re-open attempt on the helper thread
    sensors.session.link.wait_reopen()
    sensors.read()  # picks up the new bus


def test_receive_error_is_logged_once_and_the_bus_reopened(setup) -> None:
    factory, clock, log, sensors, drive, tx = setup
    _feed_confirmed(factory.bus, tx, clock, sensors)
    assert sensors.read().healthy
    first = factory.bus
    first.fail_recv = True
    for _ in range(5):  # no exception escapes, the episode is logged once
        clock.advance(0.01)
        s = sensors.read()
    assert all(h == Health.STALE for h in s.health)
    assert log.names().count("can_bus_error") == 1
    assert first.shut
    with pytest.raises(HalIOError, match="bus down"):
        drive.command_angle(10.0)
    assert sensors.diagnostics()["bus_state"] == "down"
    _recover(factory, clock, sensors)
    assert len(factory.buses) == 2
    assert sensors.diagnostics()["bus_state"] == "active"
    assert "can_bus_recovered" not in log.names()  # not before a frame came through
    clock.advance(0.01)
    _feed(factory.bus, tx)
    sensors.read()  # a new E2E reference after the outage ...
    assert log.names().count("can_bus_recovered") == 1
    clock.advance(0.01)
    _feed(factory.bus, tx)
    assert sensors.read().healthy  # ... confirmed by the next frames
    drive.command_angle(10.0)
    assert len(factory.bus.sent) == 1
    d = sensors.diagnostics()
    assert d["error_episodes"] == 1 and d["reopens"] == 1 and d["bus_errors"] == 1


def test_no_reopen_before_the_recovery_interval(setup) -> None:
    factory, clock, _log, sensors, _drive, _tx = setup
    factory.bus.fail_recv = True
    sensors.read()
    for _ in range(4):
        clock.advance(0.1)
        sensors.read()
    sensors.session.link.wait_reopen()
    assert len(factory.buses) == 1
    _recover(factory, clock, sensors, interval=0.2)
    assert len(factory.buses) == 2


def test_send_error_starts_an_episode_and_a_failed_reopen_retries(setup) -> None:
    factory, clock, log, sensors, drive, _tx = setup
    factory.bus.fail_send = True
    for _ in range(4):  # a few failed sends fail those commands only
        with pytest.raises(HalIOError, match="bus active"):
            drive.command_angle(20.0)
    assert log.names().count("can_bus_error") == 0
    with pytest.raises(HalIOError):  # the fifth in a row is a bus fault
        drive.command_angle(20.0)
    with pytest.raises(HalIOError, match="bus down"):
        drive.command_angle(20.0)
    assert log.names().count("can_bus_error") == 1
    assert sensors.diagnostics()["tx_errors"] == 6
    factory.refuse = True  # the adapter is still gone at the first attempt
    _recover(factory, clock, sensors)
    assert sensors.diagnostics()["bus_state"] == "down"
    assert "no such device" in sensors.diagnostics()["last_error"]
    factory.refuse = False
    _recover(factory, clock, sensors)
    assert sensors.diagnostics()["bus_state"] == "active"
    assert sensors.diagnostics()["reopen_attempts"] == 2
    drive.command_angle(20.0)
    assert log.names().count("can_bus_error") == 1
    assert log.names().count("can_bus_recovered") == 1


def test_a_send_that_fails_once_does_not_drop_the_bus(setup) -> None:
    factory, _clock, log, sensors, drive, _tx = setup
    factory.bus.fail_send = True
    with pytest.raises(HalIOError):
        drive.command_angle(20.0)
    factory.bus.fail_send = False
    for _ in range(10):
        drive.command_angle(20.0)
    assert len(factory.bus.sent) == 10 and len(factory.buses) == 1
    assert sensors.diagnostics()["bus_state"] == "active" and "can_bus_error" not in log.names()


def test_commands_not_sent_leave_no_gap_in_the_alive_counter(setup) -> None:
    """An outage of 16 k command periods must not bring the rheostat back the reference's
    counter with a new angle (E2E: a second commander) or any other jump (a wrong sequence):
    the counter moves only with frames that went out."""
    factory, clock, _log, sensors, drive, _tx = setup
    rx = FrameCodec.from_file(DBC)
    drive.command_angle(10.0)
    factory.bus.fail_send = True
    for _ in range(15):  # 15 failed, then the 16th the first after the outage
        with pytest.raises(HalIOError):
            drive.command_angle(30.0)
    _recover(factory, clock, sensors)
    drive.command_angle(40.0)
    sent = [m for b in factory.buses for m in b.sent]
    assert len(sent) == 2
    verdicts = [rx.decode(m.arbitration_id, m.data, m.dlc)[0] for m in sent]
    counters = [rx.unpack(m.arbitration_id, m.data, m.dlc)[1]["RheoCmd_Counter"] for m in sent]
    assert verdicts == [OK, OK] and (counters[1] - counters[0]) % 16 == 1, counters


def test_a_reopened_bus_that_fails_again_is_the_same_episode(setup) -> None:
    factory, clock, log, sensors, _drive, tx = setup
    factory.bus.fail_recv = True
    sensors.read()
    for _ in range(3):  # each re-opened bus fails at once
        _recover(factory, clock, sensors)
        factory.bus.fail_recv = True
        sensors.read()
    assert len(factory.buses) == 4
    assert log.names().count("can_bus_error") == 1
    _recover(factory, clock, sensors)
    _feed_confirmed(factory.bus, tx, clock, sensors)
    assert sensors.read().healthy
    d = sensors.diagnostics()
    assert d["error_episodes"] == 1 and d["reopens"] == 4
    assert log.names().count("can_bus_recovered") == 1


def test_bus_off_error_frame_reopens_the_bus(setup) -> None:
    factory, clock, log, sensors, _drive, _tx = setup
    factory.bus.inbox.append(
        can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8), is_extended_id=False)
    )
    sensors.read()
    d = sensors.diagnostics()
    assert d["bus_off"] == 1 and d["bus_state"] == "down"
    [(level, _event, fields)] = [e for e in log.events if e[1] == "can_bus_error"]
    assert level == "warning" and fields["kind"] == "bus_off"
    _recover(factory, clock, sensors)
    assert sensors.diagnostics()["bus_state"] == "active"


def test_other_error_frames_are_counted_and_logged_once_per_episode(setup) -> None:
    factory, clock, log, sensors, _drive, tx = setup
    for _ in range(3):
        factory.bus.inbox.append(
            can.Message(arbitration_id=0x04, is_error_frame=True, is_extended_id=False)
        )
    sensors.read()
    _feed_confirmed(factory.bus, tx, clock, sensors)
    assert sensors.read().healthy
    assert sensors.diagnostics()["error_frames"] == 3
    assert sensors.diagnostics()["bus_state"] == "active"
    assert log.names().count("can_bus_error") == 1
    assert log.names().count("can_bus_error_cleared") == 1


def test_an_interface_that_cannot_open_is_an_init_error() -> None:
    params = make_params(interface="no_such_interface_xyz")
    ctx = BuildContext(clock=VirtualClock())
    sensors = create("sensors", params, ctx)
    with pytest.raises(HalInitError, match="cannot open CAN bus"):
        sensors.open()
