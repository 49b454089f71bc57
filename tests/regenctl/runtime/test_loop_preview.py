"""The loop and the optional preview channel: a preview that is not OK is a fault like any
other channel's (``aux_channel``, the ``health`` column's preview bit), never a fail-safe."""

from __future__ import annotations

import math

from hal.base import ALL_OK, Health, Preview, Sample, VirtualClock
from regenctl.runtime.loop import ControlLoop
from regenctl.runtime.loop.faults import channel_names, health_mask
from regenctl.runtime.records.messages import unhealthy_channels
from regenctl.runtime.telemetry.schema import FAULT_AUX, FAULT_NONE, HEALTH_BITS, PREVIEW_BIT

from .test_loop import EventLog, FakeController, FakeRheostat, Recorder

HEALTH = 16  # the row's health column
FAULT = 17


class PreviewSensors:
    """Healthy samples whose preview is ``previews(n)`` (a Preview or None) at cycle n."""

    def __init__(self, clock, previews):
        self.clock = clock
        self.previews = previews
        self.n = 0

    def read(self):
        n = self.n
        self.n += 1
        return Sample(self.clock.now(), 0.001, 0.0, 0.0, 0.1, 1.0, 20.0, ALL_OK, self.previews(n))


def run(previews, cycles=100):
    clock = VirtualClock()
    log = EventLog()
    ctl = FakeController()
    rec = Recorder()
    loop = ControlLoop(
        PreviewSensors(clock, previews),
        FakeRheostat(),
        ctl,
        clock,
        0.01,
        telemetry=rec,
        log=log,
        stats_interval_s=0.0,
        fault_log_interval_s=1.0,
    )
    res = loop.run(cycles * 0.01)
    return res, rec, ctl, log


def test_the_preview_bit_follows_the_channels_bits() -> None:
    assert HEALTH_BITS[-1] == "preview" and PREVIEW_BIT == 1 << 6
    assert channel_names(PREVIEW_BIT | 1) == ["deflection", "preview"]
    assert unhealthy_channels(PREVIEW_BIT) == ["preview"]


def test_a_healthy_preview_and_no_preview_are_no_fault() -> None:
    for previews in (lambda n: None, lambda n: Preview(0.05, 0.2)):
        res, rec, ctl, _ = run(previews)
        assert all(r[HEALTH] == 0 and r[FAULT] == FAULT_NONE for r in rec.rows)
        assert "aux_channel" not in res.faults and ctl.fail_safes == 0


def test_a_stale_preview_is_counted_like_any_other_channel_and_control_goes_on() -> None:
    def previews(n):
        health = Health.STALE if 30 <= n < 60 else Health.OK
        return Preview(0.05, 0.2, health)

    res, rec, ctl, log = run(previews)
    bad = [r for r in rec.rows if r[HEALTH]]
    assert len(bad) == 30 and all(r[HEALTH] == PREVIEW_BIT for r in bad)
    assert all(r[FAULT] == FAULT_AUX for r in bad)
    assert res.faults["aux_channel"] == 30
    assert ctl.fail_safes == 0 and ctl.steps == 100  # the law falls back by itself
    started = log.named("fault")
    assert len(started) == 1 and started[0][2]["channels"] == ["preview"]
    assert len(log.named("fault_cleared")) == 1
    assert res.energy_j > 0.0 and math.isclose(res.energy_j, 100 * 0.1 * 1.0 * 0.01)


def test_a_preview_that_says_ok_but_is_not_a_number_is_a_fault_too() -> None:
    for bad in (Preview(math.nan, 0.2), Preview(0.1, math.inf), Preview(0.1, -0.5)):
        s = Sample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0, ALL_OK, bad)
        assert health_mask(s) == PREVIEW_BIT
        res, rec, _, _ = run(lambda n, bad=bad: bad, cycles=5)
        assert all(r[HEALTH] == PREVIEW_BIT for r in rec.rows)
        assert res.faults["aux_channel"] == 5
