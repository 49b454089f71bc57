"""The daemon's loop with the rheostat on a serial line that stops answering, then disappears and
comes back: the loop keeps cycling, each episode is logged (start and clear), the drive reconnects
and the device gets commands again. (An integration test of hal.serial with regenctl.runtime.loop.)

Real time (a pty and a wall clock) for about 1.6 s; the fault phases are switched by the loop's
own cycle count, so a VM stall shifts them but cannot skip them, and the run ends once the drive
has reconnected and the law moves the rheostat again (a loaded machine makes it longer, never
shorter: no fixed run time). No timed assertions.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from hal.base import ALL_OK, Sample, SensorSource, WallClock
from hal.serial.backend import SerialRheostatDrive
from regenctl.runtime.app import build_controller, build_law
from regenctl.runtime.config import load_config
from regenctl.runtime.loop import ControlLoop

from .conftest import Motor, params, start_device

ROOT = Path(__file__).resolve().parents[3]
#: Cycles after which the run ends anyway (a minute at 100 Hz: a hang guard, the asserts fail).
HANG_CYCLES = 6000


class ListLog:
    """A structlog-shaped logger that keeps (level, event, fields)."""

    def __init__(self) -> None:
        self.events: list[tuple[str, str, dict]] = []

    def _add(self, level: str, event: str, **kw) -> None:
        self.events.append((level, event, kw))

    def info(self, event: str, **kw) -> None:
        self._add("info", event, **kw)

    def warning(self, event: str, **kw) -> None:
        self._add("warning", event, **kw)

    def error(self, event: str, **kw) -> None:
        self._add("error", event, **kw)

    def debug(self, event: str, **kw) -> None:
        self._add("debug", event, **kw)

    def names(self) -> list[str]:
        return [e for _l, e, _k in self.events]


class SwayingSeat(SensorSource):
    """Healthy samples of a seat swaying at 1.5 Hz (enough for the law to move the rheostat);
    the angle channel reads the motor's shaft."""

    def __init__(self, clock: WallClock, motor: Motor) -> None:
        self.clock = clock
        self.motor = motor  # the rheostat angle channel reads the motor's shaft
        self.reads = 0

    def read(self) -> Sample:
        self.reads += 1
        t = self.clock.now()
        w = 2 * math.pi * 1.5
        h = 0.01 * math.sin(w * t)
        return Sample(
            t,
            h,
            -0.5 * math.sin(w * t + 0.3),
            0.8 * math.sin(w * t),
            0.1,
            1.0,
            self.motor.angle_deg,
            ALL_OK,
        )


def test_loop_rides_out_a_silent_then_vanished_serial_rheostat(tmp_path):
    link = os.fspath(tmp_path / "rheostat")
    motor = Motor()
    devices = [start_device(link, motor)]
    cfg = load_config(ROOT / "config" / "sim.yaml")
    controller = build_controller(cfg, build_law(cfg))
    clock = WallClock(spin_s=0.0)
    log = ListLog()
    drive = SerialRheostatDrive(params(link, reconnect_interval_s=0.05), log=log)
    sensors = SwayingSeat(clock, motor)
    seen: dict[str, int] = {}

    class Phased(SensorSource):
        """Switches the device's faults by cycle: 30-60 mute, 90 gone, 110 back."""

        def read(self) -> Sample:
            n = sensors.reads
            dev = devices[-1]
            if n == 30:
                dev.server.mute = True
            elif n == 60:
                dev.server.mute = False
            elif n == 90:
                dev.stop()
                seen["targets_before_loss"] = len(motor.targets)
            elif n == 110:
                devices.append(start_device(link, motor))
            elif n >= 160 and (resumed() or n >= HANG_CYCLES):
                loop.request_stop()
            return sensors.read()

    def resumed() -> bool:
        """The drive reconnected and the law moved the rheostat to 3 angles since the loss."""
        after = motor.targets[seen["targets_before_loss"] :]
        return drive.reconnects >= 1 and len({round(a, 2) for a in after}) >= 3

    loop = ControlLoop(
        Phased(), drive, controller, clock, cfg.period_s, log=log, fault_log_interval_s=0.05
    )
    drive.open()
    try:
        result = loop.run(None)
    finally:
        drive.close()
        devices[-1].stop()

    assert result.cycles + result.missed_deadlines == result.periods
    assert sensors.reads == result.cycles  # it kept cycling through every fault
    names = log.names()
    # the silent device: write errors logged, then cleared
    writes = [k for _l, e, k in log.events if k.get("fault") == "write_error"]
    assert any("HalTimeout" in str(k.get("error", "")) for k in writes)
    assert "serial_port_lost" in names and "serial_port_reconnected" in names
    assert names.index("serial_port_lost") < names.index("serial_port_reconnected")
    cleared = [i for i, (_l, e, k) in enumerate(log.events) if e == "fault_cleared"]
    assert any(log.events[i][2].get("fault") == "write_error" for i in cleared)
    # after the reconnect the device is commanded again, and the feedback is fresh
    assert len(motor.targets) > seen["targets_before_loss"]
    d = drive.diagnostics()
    assert d["reconnects"] == 1 and d["timeouts"] >= 1 and d["port_losses"] == 1
    assert loop.faults.counts.get("write_error", 0) >= 20
    after = motor.targets[seen["targets_before_loss"] :]
    assert len({round(a, 2) for a in after}) >= 3  # control resumed: the law moves it
