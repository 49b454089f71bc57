"""The loop's one mailbox for a live change (ControlLoop.apply): applied whole, in the loop
thread, between two cycles; ``done`` once it is in effect, ``failed`` when nothing was."""

from __future__ import annotations

import threading

from hal.base import VirtualClock
from regenctl.runtime import app
from regenctl.runtime.config import Config
from regenctl.runtime.control.laws import FixedResistanceLaw, HInfinityLaw
from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.loop import ControlLoop, FaultDetection, LiveChange
from regenctl.runtime.telemetry.schema import FAULT_OVERRUN

from .conftest import (
    EventLog,
    FakeRheostat,
    FakeSensors,
    Recorder,
    StallingClock,
    make_loop,
)


def _real_loop(clock=None):
    cfg = Config()
    clock = clock or VirtualClock()
    ctl = app.build_controller(cfg, app.build_law(cfg, "hinf"))
    rec = Recorder()
    sensors = FakeSensors(clock)
    loop = ControlLoop(
        sensors, FakeRheostat(), ctl, clock, 0.01, telemetry=rec, stats_interval_s=0.0
    )
    return loop, sensors, ctl, rec


def test_done_runs_in_the_loop_thread_once_the_change_is_in_effect():
    """The reload race of issue 13: 'applied' while the old gains still ran. ``done`` now sees
    the new law in the controller, and every cycle after it runs with it."""
    loop, sensors, _ctl, rec = _real_loop()
    new = FixedResistanceLaw(33.0)
    seen = {}
    orig = sensors.read

    def done(lp):
        seen["thread"] = threading.current_thread()
        seen["law"] = lp.controller.law
        seen["fail_safe_ohm"] = lp.controller.fail_safe_ohm
        seen["rows"] = len(rec.rows)

    def read():
        if sensors.n == 20:  # another thread hands the change in, mid-run
            t = threading.Thread(
                target=loop.apply, args=(LiveChange(law=new, fail_safe_ohm=7.0, done=done),)
            )
            t.start()
            t.join()
        return orig()

    sensors.read = read
    loop.run(0.5)
    assert seen["thread"] is threading.main_thread()
    assert seen["law"] is new and seen["fail_safe_ohm"] == 7.0
    n = seen["rows"]  # the boundary before cycle n
    assert n == 21
    assert all(r[9] == Branch.FIXED and r[10] == 33.0 for r in rec.rows[n:])
    assert all(r[9] != Branch.FIXED for r in rec.rows[:n])


def test_a_change_replaced_before_the_boundary_is_reported_superseded():
    loop, _sensors, ctl, _rec = _real_loop()
    calls = []
    first = LiveChange(
        law=FixedResistanceLaw(10.0),
        done=lambda lp: calls.append("first done"),
        failed=lambda lp, why: calls.append(f"first failed: {why}"),
    )
    second = LiveChange(law=FixedResistanceLaw(20.0), done=lambda lp: calls.append("second done"))
    loop.apply(first)
    loop.apply(second)
    loop.run(0.05)
    assert calls == ["first failed: superseded", "second done"]
    assert ctl.law == FixedResistanceLaw(20.0)


def test_a_refused_change_applies_nothing_and_says_why():
    log = EventLog()
    log.error = lambda event, **kw: log._add("error", event, **kw)
    loop, _sensors, ctl, _rec = _real_loop()
    loop.log = log
    calls = []
    bad = LiveChange(
        law=FixedResistanceLaw(10.0),
        fail_safe_ohm=80.0,  # outside [r_min, r_max]: the controller refuses it whole
        detection=FaultDetection(stuck_cycles=3),
        done=lambda lp: calls.append("done"),
        failed=lambda lp, why: calls.append(why),
    )
    loop.apply(bad)
    loop.run(0.1)
    assert len(calls) == 1 and calls[0].startswith("ValueError: fail_safe_ohm 80")
    assert ctl.law == HInfinityLaw() and ctl.fail_safe_ohm == 5.0
    assert loop.detection == FaultDetection()
    assert log.named("live_change_failed")


def test_an_exception_in_done_is_logged_and_the_loop_goes_on():
    log = EventLog()
    log.error = lambda event, **kw: log._add("error", event, **kw)
    loop, *_rest, rec = make_loop(log=log)

    def done(lp):
        raise RuntimeError("the caller's bug")

    loop.apply(LiveChange(detection=FaultDetection(), done=done))
    res = loop.run(0.2)
    assert res.cycles == 20 == len(rec.rows)
    assert log.named("live_change_callback_failed")[0][2]["error"].startswith("RuntimeError")


def test_new_thresholds_during_a_storm_end_it_in_the_log_too():
    stalls = {n: 0.015 for n in range(10, 200)}  # every wake-up 1.5 periods late
    log = EventLog()
    det = FaultDetection(storm_window=20, storm_overruns=5)
    loop, sensors, *_rest, rec = make_loop(clock=StallingClock(stalls), detection=det, log=log)
    orig = sensors.read

    def read():
        if sensors.n == 60:
            loop.apply(LiveChange(detection=FaultDetection()))  # storm detection off
        return orig()

    sensors.read = read
    loop.run(2.0)
    codes = [r[17] for r in rec.rows]
    assert FAULT_OVERRUN in codes[:61] and FAULT_OVERRUN not in codes[62:]
    assert "overrun_storm" not in loop.faults.active
    assert log.named("fault_cleared")[-1][2]["fault"] == "overrun_storm"


def test_a_change_handed_in_between_runs_waits_for_the_next_run():
    loop, _sensors, ctl, rec = _real_loop()
    loop.run(0.05)
    calls = []
    loop.apply(LiveChange(law=FixedResistanceLaw(12.0), done=lambda lp: calls.append(1)))
    assert ctl.law == HInfinityLaw() and not calls
    loop.run(0.05)
    assert calls == [1] and rec.rows[-1][10] == 12.0
