"""End-stop protection: hard near the stroke ends when the swing would reach them, nothing in
the middle of the stroke; changed live through the controller's one live path."""

from __future__ import annotations

import dataclasses
import math

import pytest

from regenctl.runtime import app
from regenctl.runtime.config import load_config
from regenctl.runtime.control.controller import Controller, EndStopParams
from regenctl.runtime.control.estimator import EstimatorParams
from regenctl.runtime.control.laws import FixedResistanceLaw
from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.control.model import SeatModel

MODEL = SeatModel()
W = math.sqrt(MODEL.k0 / MODEL.mass_kg)  # rad/s


def controller(enabled: bool = True) -> Controller:
    return Controller(
        FixedResistanceLaw(50.0),
        MODEL,
        EstimatorParams(),
        0.01,
        600.0,
        end_stop=EndStopParams(enabled=enabled),
    )


def guarded(c: Controller, h: float, h_dot: float) -> tuple[float, int]:
    est = c.estimator
    est.h_m, est.h_dot_mps, est.initialised = h, h_dot, True
    return c._guard(50.0, int(Branch.FIXED))


@pytest.mark.parametrize(
    ("h", "h_dot", "hard"),
    [
        (0.0, 0.0, False),  # at rest
        (0.03, 0.1, False),  # mid-stroke, small swing
        (0.0, 0.057 * W, True),  # through the middle fast enough to reach the upper zone
        (0.0, -0.057 * W, True),  # the same downward
        (0.05, -0.05, False),  # near the end, coming back slowly (no reach to the other end)
        (0.05, -0.3, True),  # coming back fast enough to reach the other end
        (0.057, 0.01, True),  # in the zone, moving out
        (math.nan, 0.0, False),  # no estimate: the law's resistance stands
    ],
)
def test_r_min_only_when_the_swing_reaches_a_zone_moving_toward_it(h, h_dot, hard):
    re, branch = guarded(controller(), h, h_dot)
    assert (re == MODEL.r_min and branch == Branch.HARD_LIMIT) is hard
    if not hard:
        assert (re, branch) == (50.0, Branch.FIXED)


def test_disabled_protection_never_acts_and_apply_live_switches_it_on():
    c = controller(enabled=False)
    assert guarded(c, 0.059, 0.5) == (50.0, Branch.FIXED)
    c.apply_live(end_stop=EndStopParams(enabled=True), fail_safe_ohm=7.0)
    assert guarded(c, 0.059, 0.5)[0] == MODEL.r_min and c.fail_safe_ohm == 7.0
    with pytest.raises(ValueError):
        c.apply_live(fail_safe_ohm=80.0)
    assert c.fail_safe_ohm == 7.0


def test_fewer_end_stop_hits_on_the_fig15_sweep_for_the_soft_seat():
    from hal.sim.excitation import parse_scenario

    cfg = load_config("config/sim.yaml")
    exc = parse_scenario("sweep", cfg.hal.sim.excitation)
    on = dataclasses.replace(
        cfg, control=dataclasses.replace(cfg.control, end_stop=EndStopParams(enabled=True))
    )
    off_run = app.simulate(cfg, excitation=exc, controller_spec="fixed:50", duration_s=12.0)
    on_run = app.simulate(on, excitation=exc, controller_spec="fixed:50", duration_s=12.0)
    assert off_run.end_stop_hits > 10  # 24 in 12 s
    assert on_run.end_stop_hits < off_run.end_stop_hits / 4
