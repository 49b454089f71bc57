"""The wait stage's waker seam (ControlLoop.wait_until) as a frame-driven cycle uses it: cycles
that start early when their input is in, at their grid point when it is late, and late past it
when the machine stalls; the grid, the rate and the accounting hold through all three."""

from __future__ import annotations

import pytest

from hal.base import VirtualClock
from regenctl.runtime.telemetry.schema import COLUMNS

from .conftest import make_loop

T, CYCLE, LATE, SKIPPED = (COLUMNS.index(c) for c in ("t_s", "cycle", "lateness_us", "missed"))


class ScriptedWaker:
    """A waker on a virtual clock: by wake-up number, ``early`` (the period's frames came
    ``early_s`` before the grid point), ``grid`` (late or missing frames: the deadline) or a
    float (a stall: that long past the deadline)."""

    def __init__(self, clock: VirtualClock, script: dict[int, object], early_s: float = 0.003):
        self.clock = clock
        self.script = script
        self.early_s = early_s
        self.n = 0

    def __call__(self, deadline_s: float) -> float:
        what = self.script.get(self.n, "early")
        self.n += 1
        if what == "early":
            return self.clock.sleep_until(deadline_s - self.early_s)
        self.clock.sleep_until(deadline_s)
        if isinstance(what, float):
            self.clock.advance(what)
        return self.clock.now()


def test_cycles_started_early_or_at_the_deadline_keep_the_grid_and_the_accounting() -> None:
    clock = VirtualClock()
    # frames late or lost in cycles 10-19 and every 7th, a 2.5-period stall at 60
    script: dict[int, object] = {n: "grid" for n in (*range(10, 20), *range(0, 100, 7))}
    script[60] = 0.025
    waker = ScriptedWaker(clock, script)
    loop, _s, rheo, _c, rec = make_loop(clock, wait_until=waker)
    res = loop.run(1.0)
    assert res.cycles + res.missed_deadlines == res.periods == 100
    assert res.missed_deadlines == 2  # the stall's, and only those
    assert len(rec.rows) == len(rheo.angles) == res.cycles
    t0 = rec.rows[0][T]
    for row in rec.rows:  # every cycle on its own grid point, early or not
        assert row[T] == pytest.approx(t0 + row[CYCLE] * 0.01)
    cycles = [row[CYCLE] for row in rec.rows]
    assert cycles == sorted(set(cycles))  # no grid point ran twice
    late = {row[CYCLE]: row[LATE] for row in rec.rows}
    assert late[1] == pytest.approx(-3000.0)  # frames in: started 3 ms early
    assert late[14] == pytest.approx(0.0)  # frames late: at its grid point
    stalled = next(row for row in rec.rows if row[SKIPPED])
    assert stalled[SKIPPED] == 2 and stalled[LATE] == pytest.approx(5000.0)


def test_the_default_waker_is_the_clock_s_sleep() -> None:
    clock = VirtualClock()
    loop, *_ = make_loop(clock)
    assert loop.wait_until == clock.sleep_until
