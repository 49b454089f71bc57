"""One commander per CAN rheostat: a second daemon commanding the same rheostat id is refused at
start (the drive listens before its first command), and reported while both run."""

from __future__ import annotations

import threading
import time

import pytest

from hal.base import HalInitError, HalIOError, VirtualClock, WallClock
from hal.can.backend import create
from hal.registry import BuildContext

from .conftest import make_params
from .test_bus_errors import RecordingLog


def _drive(params, clock=None, log=None):
    ctx = BuildContext(clock=clock or WallClock(spin_s=0.0), period_s=0.01, log=log)
    return create("rheostat", params, ctx)


def test_a_second_commander_is_refused_at_start() -> None:
    params = make_params()
    first = _drive(params)
    first.open()
    stop = threading.Event()

    def command() -> None:  # the first daemon's cycle
        while not stop.is_set():
            first.command_angle(40.0)
            time.sleep(0.01)

    t = threading.Thread(target=command, daemon=True)
    t.start()
    try:
        second = _drive(params)
        with pytest.raises(HalInitError, match=r"another commander sends RHEO_CMD \(0x100\)"):
            second.open()
        assert second.session.link.state == "closed"  # it let the bus go again
    finally:
        stop.set()
        t.join(timeout=5)
        first.close()
    # with the first one gone, a daemon starts
    third = _drive(params)
    third.open()
    third.command_angle(10.0)
    third.close()


def test_two_commanders_running_both_report_it_until_one_stops() -> None:
    params = make_params()
    clock = VirtualClock(5.0)
    log = RecordingLog()
    a = _drive(params, clock, log)
    b = _drive(params, VirtualClock(5.0))
    a.open()
    b.open()  # neither has commanded yet: both start (they came up together)
    a.command_angle(20.0)  # nothing heard from b yet
    b.command_angle(60.0)
    a.session.poll()  # a hears b's command
    with pytest.raises(HalIOError, match="another commander"):
        a.command_angle(20.0)
    assert a.diagnostics()["commands_sent"] == 2  # the command still went out
    names = [e for _, e, _ in log.events]
    assert names.count("can_second_commander") == 1
    # b stops: after commander_hold_s a's commands are clean again, and the log says so
    clock.advance(a.session.commander_hold_s + 0.001)
    a.session.poll()
    a.command_angle(20.0)
    clock.advance(1.0)
    a.session.poll()
    assert [e for _, e, _ in log.events].count("can_second_commander_gone") == 1
    assert a.diagnostics()["foreign_commands"] == 1
    a.close()
    b.close()


def test_no_probe_when_commander_probe_s_is_0() -> None:
    params = make_params(commander_probe_s=0.0)
    d = _drive(params)
    t0 = time.monotonic()
    d.open()
    assert time.monotonic() - t0 < 0.04
    d.close()
