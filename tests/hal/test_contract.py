"""One contract, every backend: the same assertions on each HAL backend (python-can's
``back2back`` way). Each rig builds the backend through :mod:`hal.registry` and plays the far
side of its interface:

* ``sim``: the in-process simulated seat on a virtual clock (both roles);
* ``can``: sensors and rheostat on a python-can ``virtual`` bus, the seat's side played by
  :class:`hal.can.node.SeatCanNode` (an instant rheostat that echoes its command);
* ``serial``: the rheostat motor controller on a pty pair served by
  :class:`hal.serial.server.RheostatServer` (sensors from the simulated seat).
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from hal import registry
from hal.base import (
    CHANNELS,
    Clock,
    DriveFeedbackSource,
    HalIOError,
    Health,
    Preview,
    RheostatDrive,
    Sample,
    SensorSource,
    VirtualClock,
)

PERIOD = 0.01
DBC = str(Path(__file__).resolve().parents[2] / "config" / "seat.dbc")


@dataclass
class Rig:
    """A backend under test and the far side of its interfaces."""

    name: str
    sensors: SensorSource
    drive: RheostatDrive
    clock: Clock
    far: Any = None
    silence: Any = None  # callable that makes the far side stop answering, or None
    angle: float = 0.0
    silent: bool = False
    closers: list[Any] = field(default_factory=list)
    #: the preview channel's lead, s, when the backend gives one (None: no preview channel)
    preview_lead_s: float | None = None

    def step(self, n: int = 1) -> None:
        """Let ``n`` periods pass, the far side answering as hardware would."""
        for _ in range(n):
            if isinstance(self.clock, VirtualClock):
                self.clock.advance(PERIOD)
            else:
                time.sleep(PERIOD)
            if self.far is not None and not self.silent:
                self.far(self)

    def measured(self) -> tuple[float, Health]:
        s = self.source().read()
        return s.rheostat_angle_deg, s.channel_health("rheostat_angle")

    def source(self) -> SensorSource:
        if self.sensors is self.drive:
            return self.sensors
        return DriveFeedbackSource(self.sensors, self.drive)


def _sim_params(preview_lead_s: float | None = None, preview_fault: str = "none") -> Any:
    import dataclasses

    from hal.sim.params import ChannelFaultParams, PreviewParams, SimSeatParams

    p = SimSeatParams()
    if preview_lead_s is None:
        return p
    faults = dataclasses.replace(
        p.faults, preview=ChannelFaultParams(mode=preview_fault, start_s=0.1)
    )
    pv = PreviewParams(enabled=True, lead_s=preview_lead_s, noise_std_mps=0.01)
    return dataclasses.replace(p, preview=pv, faults=faults)


def _sim_rig(tmp_path: Path, preview_lead_s: float | None = None, fault: str = "none") -> Rig:
    clock = VirtualClock()
    ctx = registry.BuildContext(clock, PERIOD)
    p = _sim_params(preview_lead_s, fault)
    sensors = registry.create("sensors", "sim", p, ctx)
    drive = registry.create("rheostat", "sim", p, ctx)
    return Rig("sim", sensors, drive, clock, preview_lead_s=preview_lead_s)


def _can_rig(tmp_path: Path, preview_lead_s: float | None = None, fault: str = "none") -> Rig:
    """With ``preview_lead_s``: the preview channel on (``hal.can.signals.preview``), its sensor
    a simulated seat's preview (with ``fault``), sent as the bench's plant sends it."""
    from hal.can.node import SeatCanNode
    from hal.can.params import PREVIEW_SIGNAL, CanParams, CanSignalsParams
    from hal.sim.bench import sensor_faults

    channel = f"contract-{os.getpid()}-{tmp_path.name}"
    p = CanParams(interface="virtual", channel=channel, bitrate=0, dbc=DBC)
    if preview_lead_s is not None:
        p = CanParams(
            interface="virtual",
            channel=channel,
            bitrate=0,
            dbc=DBC,
            signals=CanSignalsParams(preview=PREVIEW_SIGNAL),
        )
    node = SeatCanNode(p)
    node.open()
    clock = VirtualClock(100.0)
    ctx = registry.BuildContext(clock, PERIOD)
    sensors = registry.create("sensors", "can", p, ctx)
    drive = registry.create("rheostat", "can", p, ctx)
    seat: Any = None
    sim = _sim_params(preview_lead_s, fault)
    if preview_lead_s is not None:
        seat = registry.create("sensors", "sim", sim, registry.BuildContext(clock, PERIOD))
        seat.open()

    def far(rig: Rig) -> None:
        cmd = node.poll_command()
        if cmd is not None:
            rig.angle = cmd
        preview, frozen, silent = None, [], []
        if seat is not None:
            s = seat.read()
            preview = s.preview
            frozen, silent = sensor_faults(s, sim.faults)
        node.publish(
            deflection_m=0.001,
            seat_acc_mps2=0.1,
            base_acc_mps2=-0.1,
            current_a=0.2,
            voltage_v=2.0,
            rheostat_angle_deg=rig.angle,
            preview=preview,
            frozen=frozen,
            silent=silent,
        )
        if seat is not None:
            # the daemon's side reads every period, as its loop does: periods of frames drained
            # at one instant would be more frames than one sender sends (E2E INVALID)
            sensors.read()

    rig = Rig("can", sensors, drive, clock, far=far, angle=10.0, preview_lead_s=preview_lead_s)
    rig.silence = lambda: setattr(rig, "silent", True)
    rig.closers.append(node.close)
    if seat is not None:
        rig.closers.append(seat.close)
    return rig


def _serial_rig(tmp_path: Path, preview_lead_s: float | None = None, fault: str = "none") -> Rig:
    from hal.serial.params import SerialParams
    from hal.serial.protocol import Status
    from hal.serial.server import RheostatServer, open_pty_pair

    link = os.fspath(tmp_path / "rheostat")
    master, _ = open_pty_pair(link)
    state = {"angle": 10.0}

    def set_angle(a: float) -> None:
        state["angle"] = a

    server = RheostatServer(master, set_angle, lambda: (state["angle"], int(Status.REACHED)))
    server.start()
    clock = VirtualClock()
    ctx = registry.BuildContext(clock, 0.2)  # a slow loop, for the generous budget below
    sensors = registry.create("sensors", "sim", _sim_params(preview_lead_s, fault), ctx)
    # Generous reply timeouts: the contract is about behaviour, and a shared VM stalls for
    # tens of ms (the driver's timing is tested in tests/hal/serial).
    p = SerialParams(
        url=link,
        open_probe_timeout_s=0.0,
        reconnect_interval_s=0.02,
        reply_timeout_s=0.05,
        cycle_budget_s=0.1,
        stale_after_s=0.2,
    )
    drive = registry.create("rheostat", "serial", p, ctx)
    rig = Rig("serial", sensors, drive, clock, preview_lead_s=preview_lead_s)
    rig.silence = server.stop
    rig.closers += [server.stop, master.close]
    return rig


RIGS = {"sim": _sim_rig, "can": _can_rig, "serial": _serial_rig}
#: Backends with the preview channel on (lead 0.2 s); ``fault`` makes it stale from 0.1 s.
PREVIEW_RIGS = {
    "sim": lambda tmp_path, fault: _sim_rig(tmp_path, 0.2, fault),
    "serial": lambda tmp_path, fault: _serial_rig(tmp_path, 0.2, fault),  # sim sensors
    "can": lambda tmp_path, fault: _can_rig(tmp_path, 0.2, fault),  # the PREVIEW frame
}


@contextlib.contextmanager
def _opened(r: Rig) -> Iterator[Rig]:
    r.sensors.open()
    r.drive.open()
    r.step()
    try:
        yield r
    finally:
        r.drive.close()
        r.sensors.close()
        for c in r.closers:
            c()


@pytest.fixture(params=list(RIGS))
def rig(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Rig]:
    with _opened(RIGS[request.param](tmp_path)) as r:
        yield r


def test_a_read_gives_a_sample_with_one_health_per_channel(rig: Rig) -> None:
    s = rig.source().read()
    assert isinstance(s, Sample)
    assert len(s.health) == len(CHANNELS)
    assert all(isinstance(h, Health) for h in s.health)
    assert math.isfinite(s.t_s)
    for name, h in zip(CHANNELS, s.health, strict=True):
        if h == Health.OK:
            value = {
                "deflection": s.deflection_m,
                "seat_acc": s.seat_acc_mps2,
                "base_acc": s.base_acc_mps2,
                "current": s.current_a,
                "voltage": s.voltage_v,
                "rheostat_angle": s.rheostat_angle_deg,
            }[name]
            assert math.isfinite(value), name


def test_the_measured_angle_follows_the_command(rig: Rig) -> None:
    for target in (30.0, 72.0):
        for _ in range(60):  # 0.6 s: the slowest rheostat (sim, 600 deg/s) needs < 0.1 s
            # a reply lost to a stall: the loop records it and commands again
            with contextlib.suppress(HalIOError):
                rig.drive.command_angle(target)
            rig.step()
            angle, health = rig.measured()
            if health == Health.OK and abs(angle - target) < 0.5:
                break
        assert health == Health.OK, rig.name
        assert angle == pytest.approx(target, abs=0.5), rig.name


def test_a_non_finite_command_is_refused_with_a_hal_error(rig: Rig) -> None:
    for bad in (math.nan, math.inf):
        with pytest.raises(HalIOError):
            rig.drive.command_angle(bad)
    rig.drive.command_angle(20.0)  # and the drive still works


def test_diagnostics_are_plain_values(rig: Rig) -> None:
    for d in (rig.sensors.diagnostics(), rig.drive.diagnostics()):
        assert all(isinstance(k, str) for k in d)
        assert all(isinstance(v, (int, float, str)) for v in d.values())


def test_close_twice_is_safe(rig: Rig) -> None:
    rig.drive.close()
    rig.drive.close()
    rig.sensors.close()
    rig.sensors.close()


def test_a_silent_far_side_makes_the_angle_unhealthy_not_an_exception(rig: Rig) -> None:
    if rig.silence is None:
        pytest.skip("the in-process plant cannot fall silent (its faults are tested in hal/sim)")
    rig.drive.command_angle(40.0)
    rig.step(3)
    rig.silence()
    health = Health.OK
    for _ in range(60):
        # a drive may report the missing reply; the loop records it and goes on
        with contextlib.suppress(HalIOError):
            rig.drive.command_angle(40.0)
        rig.step()
        _, health = rig.measured()
        if health != Health.OK:
            break
    assert health != Health.OK, rig.name


def test_a_backend_without_a_preview_channel_reports_none_not_a_fake_one(rig: Rig) -> None:
    assert rig.preview_lead_s is None
    for _ in range(3):
        rig.step()
        assert rig.source().read().preview is None


@pytest.mark.parametrize("name", list(PREVIEW_RIGS))
def test_a_preview_channel_gives_the_floor_ahead_with_its_own_health(
    name: str, tmp_path: Path
) -> None:
    with _opened(PREVIEW_RIGS[name](tmp_path, "none")) as r:
        r.step()  # a bus backend's start-up: E2E takes its first frames as reference (INIT)
        for _ in range(5):
            r.step()
            s = r.source().read()
            assert isinstance(s.preview, Preview)
            assert s.preview.lead_s == pytest.approx(r.preview_lead_s)
            assert s.preview.health == Health.OK
            assert math.isfinite(s.preview.floor_vel_mps)
            assert s.healthy  # the preview has its own health, apart from the channels'


@pytest.mark.parametrize("name", list(PREVIEW_RIGS))
def test_a_failing_preview_channel_is_unhealthy_and_the_sample_still_comes(
    name: str, tmp_path: Path
) -> None:
    with _opened(PREVIEW_RIGS[name](tmp_path, "freeze")) as r:
        r.step(20)  # past the fault's start
        s = r.source().read()
        assert s.preview is not None and s.preview.health != Health.OK
        assert s.healthy


@pytest.mark.parametrize("name", list(PREVIEW_RIGS))
@pytest.mark.parametrize(
    ("fault", "health"),
    [("freeze", Health.STALE), ("dropout", Health.STALE), ("nan", Health.INVALID)],
)
def test_a_frozen_or_silent_preview_is_stale_and_a_preview_not_available_invalid(
    name: str, fault: str, health: Health, tmp_path: Path
) -> None:
    with _opened(PREVIEW_RIGS[name](tmp_path, fault)) as r:
        r.step(8)  # before the fault's start at 0.1 s: fresh values
        s = r.source().read()
        assert s.preview is not None and s.preview.health == Health.OK
        r.step(12)  # past the fault's start and a freshness timeout
        s = r.source().read()
        assert s.preview is not None and s.preview.health == health
        assert s.healthy  # the control channels never pay for it
        if health == Health.INVALID:
            assert math.isnan(s.preview.floor_vel_mps)
