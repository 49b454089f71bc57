"""The record stage's ``after_row`` hook (the live view's hand-off): every cycle's row, the same
tuple the telemetry writer gets, also without a telemetry writer; a hook that raises is logged
once and detached, and the loop and the telemetry go on as without it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from hal.base import ALL_OK, HalIOError, Sample, VirtualClock
from regenctl.runtime.loop import ControlLoop
from regenctl.runtime.telemetry.schema import COLUMNS
from regenctl.runtime.view import LiveView, ViewConfig


# --- fakes of their own (the loop's shared fakes are moving between test modules) ----------
class EventLog:
    def __init__(self) -> None:
        self.events: list[tuple[str, str, dict]] = []

    def _add(self, level, event, **kw):
        self.events.append((level, event, kw))

    def info(self, event, **kw):
        self._add("info", event, **kw)

    def warning(self, event, **kw):
        self._add("warning", event, **kw)

    def error(self, event, **kw):
        self._add("error", event, **kw)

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
    def step(self, sample):
        return Cmd(x1_m=sample.deflection_m)

    def fail_safe(self, sample=None):
        return Cmd(branch=-1, re_cmd_ohm=5.0, angle_cmd_deg=10.0)


class FakeSensors:
    """Healthy samples whose deflection counts the reads; read ``fail_at`` raises."""

    def __init__(self, clock, fail_at: int = -1) -> None:
        self.clock = clock
        self.n = 0
        self.fail_at = fail_at

    def read(self):
        self.n += 1
        if self.n - 1 == self.fail_at:
            raise HalIOError("bus off")
        return Sample(self.clock.now(), 0.001 * self.n, 0.0, 0.0, 0.1, 1.0, 20.0, ALL_OK)


class FakeRheostat:
    def command_angle(self, angle_deg):
        pass


class Recorder:
    error = None
    errors = 0
    rows_dropped = 0

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def record(self, row):
        self.rows.append(row)


class StallingClock(VirtualClock):
    """A virtual clock that oversleeps by ``stall_s`` on the given wake-ups."""

    def __init__(self, stalls) -> None:
        super().__init__()
        self.stalls = dict(stalls)
        self.wakes = 0

    def sleep_until(self, deadline_s):
        t = super().sleep_until(deadline_s)
        extra = self.stalls.get(self.wakes, 0.0)
        self.wakes += 1
        self.advance(extra)
        return t + extra


def make_loop(clock=None, log=None, telemetry=True, **kw):
    clock = clock or VirtualClock()
    rec = Recorder() if telemetry else None
    loop = ControlLoop(
        FakeSensors(clock, kw.pop("fail_at", -1)),
        FakeRheostat(),
        FakeController(),
        clock,
        0.01,
        telemetry=rec,
        log=log,
        stats_interval_s=0.0,
        **kw,
    )
    return loop, rec


_TIMED = {COLUMNS.index(c) for c in ("read_us", "compute_us", "write_us")}


def _untimed(rows: list[tuple]) -> list[tuple]:
    """The rows without the columns measured with perf_counter (they differ run to run)."""
    return [tuple(v for i, v in enumerate(row) if i not in _TIMED) for row in rows]


def test_after_row_gets_every_row_the_telemetry_gets_in_order():
    loop, rec = make_loop(StallingClock({30: 0.025}), fail_at=40)  # two periods skipped
    got: list[tuple] = []
    loop.after_row = got.append
    res = loop.run(1.0)
    assert res.cycles == 98 and res.missed_deadlines == 2
    assert len(got) == len(rec.rows) == res.cycles
    assert all(a is b for a, b in zip(got, rec.rows, strict=True))  # one tuple for both
    assert all(len(row) == len(COLUMNS) for row in got)
    assert got[30][COLUMNS.index("missed")] == 2
    assert got[40][COLUMNS.index("fault")] == 1  # the read error's row too


def test_after_row_without_a_telemetry_writer_still_gets_the_rows():
    got: list[tuple] = []
    loop, _ = make_loop(telemetry=False, after_row=got.append)
    res = loop.run(0.5)
    assert res.cycles == 50 and [row[1] for row in got] == list(range(50))
    t0 = got[0][0]
    assert all(math.isclose(row[0], t0 + row[1] * 0.01, abs_tol=1e-9) for row in got)
    assert [row[COLUMNS.index("h_m")] for row in got] == [0.001 * n for n in range(1, 51)]


def test_a_hook_that_raises_is_detached_and_the_telemetry_keeps_every_row():
    log = EventLog()
    loop, rec = make_loop(log=log)
    calls = []

    def broken(row: tuple) -> None:
        calls.append(row[1])
        if len(calls) == 10:
            raise RuntimeError("view gone")

    loop.after_row = broken
    res = loop.run(1.0)
    assert res.cycles == 100 and len(rec.rows) == 100 and res.missed_deadlines == 0
    assert calls == list(range(10))  # called no more after it raised
    assert loop.after_row is None and res.faults == {}
    (event,) = log.named("after_row_failed")
    assert event[0] == "error" and "RuntimeError: view gone" in event[2]["error"]


def test_a_view_fed_by_the_loop_holds_the_loops_rows_without_a_server():
    """LiveView.offer as the hook, the view never started (nothing drains its hand-off): the
    loop's rows and the telemetry are the same as without it; the hand-off keeps the newest."""
    plain, plain_rec = make_loop()
    plain.run(2.0)
    loop, rec = make_loop()
    view = LiveView(ViewConfig(enabled=True, queue_rows=50, decimation=2))
    loop.after_row = view.offer
    res = loop.run(2.0)
    assert res.cycles == 200 and _untimed(rec.rows) == _untimed(plain_rec.rows)
    assert view.rows_offered == 200 and view.rows_queued == 100
    assert [row[1] for row in view._queue] == list(range(100, 200, 2))
    assert view.rows_dropped == 50


class FailingWriter(Recorder):
    """A telemetry writer whose 20th row fails to be written (as the real one counts it)."""

    def record(self, row: tuple) -> None:
        self.rows.append(row)
        if len(self.rows) == 20:
            self.errors += 1
            self.error = OSError(28, "No space left on device")
            self.rows_dropped = 3


@pytest.mark.parametrize("with_hook", [False, True])
def test_a_telemetry_write_error_is_the_same_fault_with_or_without_the_hook(with_hook):
    clock = VirtualClock()
    writer = FailingWriter()
    got: list[tuple] = []
    log = EventLog()
    loop = ControlLoop(
        FakeSensors(clock),
        FakeRheostat(),
        FakeController(),
        clock,
        0.01,
        telemetry=writer,
        stats_interval_s=0.0,
        log=log,
        after_row=got.append if with_hook else None,
    )
    res = loop.run(0.5)
    assert res.faults == {"telemetry_error": 1} and len(writer.rows) == 50
    (event,) = log.named("fault")
    assert event[2]["fault"] == "telemetry_error" and event[2]["rows_dropped"] == 3
    assert "No space left" in event[2]["error"]
    assert len(got) == (50 if with_hook else 0)
