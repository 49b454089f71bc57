"""Faults the loop detects itself (regenctl.runtime.loop.FaultDetection), against fake HAL parts:
each fails safe in the cycle it is detected where it threatens control, and clears."""

from __future__ import annotations

import dataclasses

from hal.base import VirtualClock
from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.loop import FaultDetection, LiveChange
from regenctl.runtime.telemetry.schema import FAULT_FROZEN, FAULT_OVERRUN, FAULT_RHEOSTAT

from .conftest import Cmd, EventLog, StallingClock, make_loop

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
    # 40 deg commanded from cycle 30; a measured angle may lag one command (20 deg is inside
    # [the previous command, 40] in cycle 31), so the 4 cycles of 20 deg error count from 32
    assert first == 32 + 3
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


def test_a_measured_angle_one_command_behind_is_not_a_tracking_fault():
    """A serial reply or CAN status frame read in a cycle may show the motor where the command
    before last put it (the bench measured exactly that): a ramp of 15 deg steps followed one
    command late is healthy; the same ramp with the motor stuck is not."""
    det = FaultDetection(tracking_tol_deg=3.0, tracking_cycles=4)

    def run(follow: bool) -> list[int]:
        loop, sensors, rheo, ctl, rec = make_loop(detection=det)
        ramp = [min(95.0, 20.0 + 5.0 * k) for k in range(200)]  # 500 deg/s, then holds
        orig_read, orig_step = sensors.read, ctl.step

        def read():
            s = orig_read()
            n = len(rheo.angles)
            angle = rheo.angles[n - 2] if follow and n >= 2 else 20.0
            return dataclasses.replace(s, rheostat_angle_deg=angle)

        def step(sample):
            orig_step(sample)
            return Cmd(angle_cmd_deg=ramp[ctl.steps])

        sensors.read, ctl.step = read, step
        loop.run(1.0)
        return [r[17] for r in rec.rows]

    assert FAULT_RHEOSTAT not in run(follow=True)
    assert FAULT_RHEOSTAT in run(follow=False)
