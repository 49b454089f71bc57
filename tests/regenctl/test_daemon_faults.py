"""Faults the loop detects itself (regenctl.loop.FaultDetection), against fake HAL parts:
each fails safe in the cycle it is detected where it threatens control, and clears."""

from __future__ import annotations

from hal.base import VirtualClock
from regenctl.control.mapping import Branch
from regenctl.loop import (
    FAULT_FROZEN,
    FAULT_OVERRUN,
    FAULT_RHEOSTAT,
    FaultDetection,
    LiveChange,
)
from tests.regenctl.test_loop import Cmd, EventLog, StallingClock, make_loop

FS = Branch.FAIL_SAFE


def test_a_channel_stuck_at_an_ok_value_fails_safe_after_stuck_cycles_and_clears():
    # FakeSensors gives deflection 0.001 n (moving) and seat/base acc 0.0 (stuck) while OK
    loop, _s, _r, ctl, rec = make_loop(detection=FaultDetection(stuck_cycles=10))
    loop.run(0.3)
    faults = [r[17] for r in rec.rows]
    assert faults[:10] == [0] * 10  # 10 repeats are needed
    assert faults[10] == FAULT_FROZEN and rec.rows[10][9] == FS
    assert ctl.fail_safes == len(rec.rows) - 10  # the loop's call: one estimator update
    assert loop.faults.counts["frozen_sensor"] == len(rec.rows) - 10


def test_frozen_detection_off_by_default():
    loop, _s, _r, ctl, rec = make_loop()
    loop.run(1.0)
    assert ctl.fail_safes == 0 and {r[17] for r in rec.rows} == {0}


def test_a_rheostat_that_does_not_follow_fails_safe_after_tracking_cycles():
    # FakeSensors measures 20 deg always; from cycle 30 the controller commands 40 deg
    det = FaultDetection(tracking_tol_deg=3.0, tracking_cycles=4)
    loop, _s, _r, ctl, rec = make_loop(detection=det)
    step = ctl.step

    def moved(sample):
        cmd = step(sample)
        return Cmd(angle_cmd_deg=40.0) if ctl.steps > 30 else cmd

    ctl.step = moved
    loop.run(0.6)
    codes = [r[17] for r in rec.rows]
    first = codes.index(FAULT_RHEOSTAT)
    assert first == 31 + 3  # 40 deg commanded in cycle 30; 4 cycles of 20 deg error from 31
    assert all(c == FAULT_RHEOSTAT for c in codes[first:])
    assert all(r[9] == FS for r in rec.rows[first:])  # fail-safe: 10 deg, still 10 deg off
    assert ctl.fail_safes == len(rec.rows) - first


def test_an_overrun_storm_fails_safe_and_clears_when_the_window_empties():
    stalls = {n: 0.015 for n in range(50, 80)}  # 30 wake-ups 1.5 periods late
    log = EventLog()
    det = FaultDetection(storm_window=20, storm_overruns=5)
    loop, *_rest, rec = make_loop(clock=StallingClock(stalls), detection=det, log=log)
    loop.run(3.0)
    codes = [r[17] for r in rec.rows]
    assert FAULT_OVERRUN in codes
    first = codes.index(FAULT_OVERRUN)
    assert rec.rows[first][9] == FS
    assert codes[-1] == 0 and rec.rows[-1][9] != FS  # cleared
    assert log.named("fault_cleared")[-1][2]["fault"] == "overrun_storm"


def test_a_live_change_of_the_detection_applies_at_the_next_cycle():
    loop, sensors, _r, _c, rec = make_loop()
    orig = sensors.read

    def read():
        if sensors.n == 20:
            loop.apply(LiveChange(detection=FaultDetection(stuck_cycles=5)))
        return orig()

    sensors.read = read
    loop.run(0.5)
    codes = [r[17] for r in rec.rows]
    assert codes[:26] == [0] * 26 and codes[26] == FAULT_FROZEN


def test_virtual_clock_never_counts_overruns():
    loop, *_ = make_loop(clock=VirtualClock(), detection=FaultDetection(storm_window=10))
    assert loop.run(1.0).overruns == 0
