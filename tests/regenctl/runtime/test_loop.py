"""The fixed-rate cycle against fake HAL parts: grid, skipping, faults, rows."""

from __future__ import annotations

import dataclasses

import pytest

from hal.base import CHANNEL_INDEX, Sample, VirtualClock
from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.loop import ControlLoop
from regenctl.runtime.telemetry.schema import FAULT_AUX, FAULT_READ, FAULT_SAMPLE, FAULT_WRITE

from .conftest import (
    Cmd,
    EventLog,
    FakeController,
    FakeRheostat,
    FakeSensors,
    Recorder,
    StallingClock,
    make_loop,
)


def test_runs_one_cycle_per_period_in_virtual_time():
    loop, _s, rheo, ctl, rec = make_loop()
    res = loop.run(2.0)
    assert res.cycles == 200
    assert res.missed_deadlines == 0
    assert len(rec.rows) == 200 == ctl.steps == len(rheo.angles)
    times = [r[0] for r in rec.rows]
    assert times[1] - times[0] == pytest.approx(0.01)
    assert times[-1] - times[0] == pytest.approx(1.99)


def test_late_wake_skips_missed_periods_and_stays_on_grid():
    clock = StallingClock({50: 0.035})  # 3.5 periods late on the 51st wake-up
    loop, _s, _r, _c, rec = make_loop(clock)
    res = loop.run(1.0)
    assert res.missed_deadlines == 3
    assert res.cycles + res.missed_deadlines == 100
    assert len(rec.rows) == res.cycles
    cycles = [r[1] for r in rec.rows]
    assert cycles[50] - cycles[49] == 4  # three grid points skipped, no burst
    assert rec.rows[50][22] == 3  # the row says how many were skipped
    # after the stall the deadlines are back on the original grid
    t0 = rec.rows[0][0]
    for row in rec.rows:
        assert row[0] == pytest.approx(t0 + row[1] * 0.01)
    # lateness of the late cycle is the remainder past its grid point (0.5 period)
    assert rec.rows[50][18] == pytest.approx(5000.0, rel=1e-6)


def test_read_error_commands_fail_safe_and_loop_keeps_going():
    log = EventLog()
    plan = {n: "raise" for n in range(10, 20)}
    loop, _s, rheo, ctl, rec = make_loop(plan=plan, log=log, fault_log_interval_s=1.0)
    res = loop.run(1.0)
    assert res.cycles == 100 and len(rec.rows) == 100
    assert ctl.fail_safes == 10 and ctl.steps == 90
    assert rheo.angles[10:20] == [10.0] * 10
    assert [r[17] for r in rec.rows[10:20]] == [FAULT_READ] * 10
    assert res.faults["read_error"] == 10
    assert len(log.named("fault")) == 1  # logged once, not ten times
    assert len(log.named("fault_cleared")) == 1


def test_ongoing_fault_is_logged_throttled():
    log = EventLog()
    plan = {n: "raise" for n in range(0, 350)}
    loop, *_ = make_loop(plan=plan, log=log, fault_log_interval_s=1.0)
    loop.run(4.0)
    assert len(log.named("fault")) == 1
    assert len(log.named("fault_ongoing")) == 3  # at 1, 2, 3 s into the fault


def test_unhealthy_control_channel_goes_fail_safe_other_channel_does_not():
    plan = {5: "seat_acc", 6: "current"}
    loop, _s, _r, ctl, rec = make_loop(plan=plan)
    loop.run(0.1)
    assert rec.rows[5][17] == FAULT_SAMPLE and rec.rows[5][9] == Branch.FAIL_SAFE
    # current: its own fault code (an event and a count), control goes on
    assert rec.rows[6][17] == FAULT_AUX and rec.rows[6][9] == 0
    assert rec.rows[5][16] == 1 << CHANNEL_INDEX["seat_acc"]
    assert rec.rows[6][16] == 1 << CHANNEL_INDEX["current"]
    assert ctl.fail_safes == 0  # the controller decided; the loop did not call it twice


def test_write_error_is_recorded_and_does_not_stop_the_loop():
    loop, _s, rheo, _c, rec = make_loop(fail_on={3, 4})
    res = loop.run(0.1)
    assert res.cycles == 10 and len(rheo.angles) == 10
    assert [r[17] for r in rec.rows[3:5]] == [FAULT_WRITE, FAULT_WRITE]
    assert res.faults["write_error"] == 2


def test_request_stop_ends_after_the_current_cycle():
    loop, sensors, *_ = make_loop()
    orig = sensors.read

    def read():
        if sensors.n == 42:
            loop.request_stop()
        return orig()

    sensors.read = read
    res = loop.run(10.0)
    assert res.cycles == 43


def test_stats_line_once_per_interval():
    log = EventLog()
    loop, *_ = make_loop(log=log, stats_interval_s=1.0)
    loop.run(5.0)
    stats = log.named("stats")
    assert len(stats) in (4, 5)
    assert stats[0][2]["cycles"] == 100


def test_swapped_controller_takes_over_at_a_cycle_boundary():
    loop, sensors, _r, ctl, _rec = make_loop()
    other = FakeController()
    orig = sensors.read

    def read():
        if sensors.n == 30:
            loop.swap_controller(other)
        return orig()

    sensors.read = read
    loop.run(0.5)
    assert ctl.steps == 31 and other.steps == 19


def test_fault_that_comes_and_goes_is_logged_at_most_once_per_interval():
    log = EventLog()
    plan = {n: "raise" for n in range(0, 300, 2)}  # every other cycle for 3 s
    loop, *_ = make_loop(plan=plan, log=log, fault_log_interval_s=1.0)
    res = loop.run(3.0)
    assert res.faults["read_error"] == 150  # every cycle is counted...
    starts = log.named("fault")
    assert len(starts) == 3  # ...but one line per second is logged
    assert starts[1][2]["episodes_not_logged"] == 49
    assert len(log.named("fault_cleared")) <= 3


@pytest.mark.parametrize("exc", [OSError("ttyUSB0 vanished"), ValueError("bad frame")])
def test_any_exception_from_the_hal_is_a_read_fault_not_a_crash(exc):
    loop, sensors, _r, ctl, rec = make_loop()
    orig = sensors.read

    def read():
        if 5 <= sensors.n < 8:
            sensors.n += 1
            raise exc
        return orig()

    sensors.read = read
    res = loop.run(0.2)
    assert res.cycles == 20 and len(rec.rows) == 20
    assert [r[17] for r in rec.rows[5:8]] == [FAULT_READ] * 3
    assert ctl.fail_safes == 3


def test_a_backend_returning_nothing_is_a_read_fault():
    loop, sensors, _r, _c, rec = make_loop()
    sensors.read = lambda: None
    res = loop.run(0.05)
    assert res.cycles == 5 and res.fail_safe_cycles == 5
    assert all(r[17] == FAULT_READ for r in rec.rows)


def test_nan_marked_healthy_is_caught_as_an_unhealthy_sample():
    clock = VirtualClock()
    loop, sensors, _r, _c, rec = make_loop(clock)
    orig = sensors.read

    def read():
        s = orig()
        if sensors.n == 4:
            return Sample(s.t_s, float("nan"), s.seat_acc_mps2, float("inf"), 0.0, 0.0, 0.0)
        return s

    sensors.read = read
    loop.run(0.1)
    row = rec.rows[3]
    assert row[17] == FAULT_SAMPLE and row[9] == Branch.FAIL_SAFE
    assert row[16] == (1 << CHANNEL_INDEX["deflection"]) | (1 << CHANNEL_INDEX["base_acc"])


def test_fixed_law_is_not_overridden_by_an_unhealthy_sample():
    loop, _s, rheo, ctl, rec = make_loop(plan={3: "seat_acc"})
    ctl.step = lambda sample: Cmd(branch=Branch.FIXED, re_cmd_ohm=50.0, angle_cmd_deg=100.0)
    loop.run(0.1)
    assert rec.rows[3][17] == FAULT_SAMPLE  # the fault is still recorded
    assert rec.rows[3][9] == Branch.FIXED and rheo.angles[3] == 100.0
    assert ctl.fail_safes == 0


def test_controller_exception_fails_safe_and_the_loop_goes_on():
    log = EventLog()
    loop, _s, _r, ctl, rec = make_loop(log=log)
    orig = ctl.step

    def step(sample):
        if ctl.steps == 2:
            ctl.steps += 1
            raise ZeroDivisionError("bug")
        return orig(sample)

    ctl.step = step
    res = loop.run(0.1)
    assert res.cycles == 10 and rec.rows[2][9] == Branch.FAIL_SAFE
    assert log.named("fault")[0][2]["fault"] == "controller_error"


def test_progress_is_reported_every_interval_of_loop_time():
    calls = []
    loop, *_ = make_loop(
        progress=lambda d, t: calls.append((round(d, 6), t)), progress_interval_s=1.0
    )
    loop.run(3.5)
    assert calls == [(1.0, 3.5), (2.0, 3.5), (3.0, 3.5)]


def test_non_finite_value_on_any_channel_sets_its_health_bit():
    loop, sensors, _r, _c, rec = make_loop()
    orig = sensors.read

    def read():
        s = orig()
        if sensors.n == 3:
            return Sample(s.t_s, s.deflection_m, 0.0, 0.0, float("inf"), float("nan"), 20.0)
        return s

    sensors.read = read
    loop.run(0.1)
    row = rec.rows[2]
    assert row[16] == (1 << CHANNEL_INDEX["current"]) | (1 << CHANNEL_INDEX["voltage"])
    assert row[17] == FAULT_AUX  # not a control channel: control goes on, the row says what
    assert row[9] == 0


def test_real_controller_gets_one_estimator_update_per_cycle_through_faults(monkeypatch):
    from regenctl.runtime import app
    from regenctl.runtime.config import Config

    cfg = Config()
    # let the estimator coast over short gaps: the loop must not override it (and update twice)
    est = dataclasses.replace(cfg.control.estimator, max_coast_s=0.05)
    cfg = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, estimator=est))
    ctl = app.build_controller(cfg, app.build_law(cfg, "hinf"))
    from regenctl.runtime.control.estimator import StateEstimator

    calls = []
    orig = StateEstimator.update_sample

    def counted(self, sample):
        calls.append(sample.t_s)
        return orig(self, sample)

    monkeypatch.setattr(StateEstimator, "update_sample", counted)
    clock = VirtualClock()
    sensors = FakeSensors(clock, {n: "seat_acc" for n in range(10, 20)})
    loop = ControlLoop(
        sensors, FakeRheostat(), ctl, clock, 0.01, telemetry=Recorder(), stats_interval_s=0.0
    )
    res = loop.run(0.5)
    assert res.cycles == 50
    assert len(calls) == len(set(calls)) == 50
    assert 0 < res.fail_safe_cycles < 10  # coasted first, then failed safe
