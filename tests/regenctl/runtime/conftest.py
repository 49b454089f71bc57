"""Fake HAL parts, a fake controller and a loop built on them, shared by the loop's tests
(test_loop.py, test_loop_detection.py): virtual time, scripted faults, rows kept in a list."""

from __future__ import annotations

import math
from dataclasses import dataclass

from hal.base import ALL_OK, CHANNEL_INDEX, HalIOError, Health, Sample, VirtualClock
from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.loop import ControlLoop


class EventLog:
    def __init__(self):
        self.events: list[tuple[str, str, dict]] = []

    def _add(self, level, event, **kw):
        self.events.append((level, event, kw))

    def info(self, event, **kw):
        self._add("info", event, **kw)

    def warning(self, event, **kw):
        self._add("warning", event, **kw)

    def named(self, name):
        return [e for e in self.events if e[1] == name]


@dataclass
class Cmd:
    x1_m: float = 0.0
    h_dot_mps: float = 0.0
    x2_mps: float = 0.0
    u_n: float = 0.0
    u_lim2_n: float = 0.0
    branch: int = 0
    re_cmd_ohm: float = 10.0
    angle_cmd_deg: float = 20.0
    re_at_angle_ohm: float = 10.0
    u_dev_n: float = 0.0


class FakeController:
    def __init__(self):
        self.steps = 0
        self.fail_safes = 0

    def step(self, sample):
        """Like regenctl's Controller with max_coast_s = 0: fail safe on a bad control channel."""
        self.steps += 1
        if any(sample.health[CHANNEL_INDEX[c]] for c in ("deflection", "seat_acc", "base_acc")):
            return Cmd(branch=Branch.FAIL_SAFE, re_cmd_ohm=5.0, angle_cmd_deg=10.0)
        if not all(
            map(math.isfinite, (sample.deflection_m, sample.seat_acc_mps2, sample.base_acc_mps2))
        ):
            return Cmd(branch=Branch.FAIL_SAFE, re_cmd_ohm=5.0, angle_cmd_deg=10.0)
        return Cmd(x1_m=sample.deflection_m)

    def fail_safe(self, sample):
        self.fail_safes += 1
        return Cmd(branch=Branch.FAIL_SAFE, re_cmd_ohm=5.0, angle_cmd_deg=10.0)


class FakeSensors:
    """Returns healthy samples; ``plan`` maps cycle number -> 'raise' | channel to mark bad."""

    def __init__(self, clock, plan=None):
        self.clock = clock
        self.plan = plan or {}
        self.n = 0

    def read(self):
        n = self.n
        self.n += 1
        what = self.plan.get(n)
        if what == "raise":
            raise HalIOError("bus off")
        health = ALL_OK
        if what:
            h = list(ALL_OK)
            h[CHANNEL_INDEX[what]] = Health.STALE
            health = tuple(h)
        return Sample(self.clock.now(), 0.001 * n, 0.0, 0.0, 0.1, 1.0, 20.0, health)


class FakeRheostat:
    def __init__(self, fail_on=()):
        self.angles = []
        self.fail_on = set(fail_on)

    def command_angle(self, angle_deg):
        n = len(self.angles)
        self.angles.append(angle_deg)
        if n in self.fail_on:
            raise HalIOError("serial timeout")


class Recorder:
    error = None
    errors = 0

    def __init__(self):
        self.rows = []

    def record(self, row):
        self.rows.append(row)


class StallingClock(VirtualClock):
    """Virtual clock that oversleeps by ``stall_s`` on the given wake-ups."""

    def __init__(self, stalls):
        super().__init__()
        self.stalls = dict(stalls)
        self.wakes = 0

    def sleep_until(self, deadline_s):
        t = super().sleep_until(deadline_s)
        extra = self.stalls.get(self.wakes, 0.0)
        self.wakes += 1
        self.advance(extra)
        return t + extra


def make_loop(clock=None, plan=None, fail_on=(), log=None, **kw):
    clock = clock or VirtualClock()
    sensors = FakeSensors(clock, plan)
    rheo = FakeRheostat(fail_on)
    ctl = FakeController()
    rec = Recorder()
    loop = ControlLoop(
        sensors,
        rheo,
        ctl,
        clock,
        0.01,
        telemetry=rec,
        log=log,
        stats_interval_s=kw.pop("stats_interval_s", 0.0),
        **kw,
    )
    return loop, sensors, rheo, ctl, rec
