"""The Wk-shaped clipped-optimal LQ law, its energy blend, and the rate-aware planner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from regenctl.runtime.control import laws
from regenctl.runtime.control.laws import parse_controller
from regenctl.runtime.control.laws.lq import LQParams
from regenctl.runtime.control.lq import LQDesign, LQLaw, PlannedLQLaw, wk_velocity_filter
from regenctl.runtime.control.mapping import force_at_resistance
from regenctl.runtime.control.model import SeatModel
from regenctl.studies.evaluation.iso2631 import weighting_gain


@pytest.mark.parametrize("f_hz", [0.3, 1.0, 2.0, 5.0, 8.0, 16.0])
def test_wk_filter_on_velocity_is_wk_times_s(f_hz: float) -> None:
    a, b, c, d = wk_velocity_filter()
    w = 2 * math.pi * f_hz
    g = (c @ np.linalg.solve(1j * w * np.eye(a.shape[0]) - a, b) + d)[0, 0]
    # |G(jw)| / w is the acceleration weighting; the 100 Hz low-pass left out costs < 0.1 %
    assert abs(g) / w == pytest.approx(weighting_gain("Wk", f_hz), rel=1e-3)
    assert np.all(np.linalg.eigvals(a).real < 0)


def test_design_is_stabilising_for_a_range_of_weights() -> None:
    for q, rho in [(0.0, 1e-3), (100.0, 0.05), (1e4, 10.0)]:
        design = LQDesign.solve(SeatModel(), 0.01, LQParams(q_defl=q, rho=rho))
        assert max(abs(z) for z in design.closed_loop_poles) < 1.0
        assert len(design.gain) == 8


def test_gentler_weight_asks_for_less_force() -> None:
    hard = LQLaw(LQParams(rho=1e-3))
    soft = LQLaw(LQParams(rho=10.0))
    assert abs(soft.comfort_force(0.01, 0.2)) < abs(hard.comfort_force(0.01, 0.2))


def test_force_is_minus_k_x_and_the_filter_advances_then_resets() -> None:
    law = LQLaw()
    k = law.design.gain
    assert law.force(0.01, 0.2, 0.1) == pytest.approx(-k[0] * 0.01 - k[1] * 0.2)
    state = law.filter_state
    assert any(s != 0.0 for s in state)
    fb = law.design.filter_b
    assert state == pytest.approx([b * 0.2 for b in fb])  # one ZOH step from rest
    expected = -k[0] * 0.01 - k[1] * 0.2 - sum(k[2 + i] * s for i, s in enumerate(state))
    assert law.force(0.01, 0.2, 0.1) == pytest.approx(expected)
    law.reset()
    assert law.filter_state == (0.0,) * len(fb)


def test_energy_blend_goes_from_comfort_force_to_the_harvesting_resistance() -> None:
    m = SeatModel()
    x1, x2, hd = 0.012, -0.15, 0.3
    comfort = LQLaw(LQParams(energy=0.0)).force(x1, x2, hd)
    full = LQLaw(LQParams(energy=1.0, harvest_ohm=5.0)).force(x1, x2, hd)
    half = LQLaw(LQParams(energy=0.5, harvest_ohm=5.0)).force(x1, x2, hd)
    f5 = force_at_resistance(5.0, x1, hd, m)
    assert full == pytest.approx(f5)
    assert half == pytest.approx(0.5 * comfort + 0.5 * f5)


def test_spec_round_trips_through_parse_controller() -> None:
    law = parse_controller("lq:q=300,rho=0.2,energy=0.25,harvest=6,lead=0.01")
    assert isinstance(law, LQLaw)
    assert law.params == LQParams(300.0, 0.2, 0.25, 6.0, 0.01)
    assert parse_controller(law.spec()) == law
    plan = parse_controller("PLAN:horizon=12,friction=60,tau=0.1")
    assert isinstance(plan, PlannedLQLaw)
    assert plan.params.horizon == 12 and plan.params.friction_n == 60.0
    assert parse_controller(plan.spec()) == plan
    assert parse_controller("lq") == LQLaw()


def test_model_and_period_reach_the_design() -> None:
    heavy = SeatModel(mass_kg=120.0)
    a = parse_controller("lq", model=heavy, period_s=0.005)
    assert a.model == heavy and a.period_s == 0.005
    assert a != LQLaw()


@pytest.mark.parametrize(
    "args",
    ["q", "x=1", "q=1,q=2", "rho=abc", "rho=0", "energy=1.5", "horizon=2.5", "q=-1", ""],
)
def test_bad_lq_parameters_are_rejected(args: str) -> None:
    lq = laws.kind("lq")
    with pytest.raises(ValueError):
        lq.with_values(lq.parse_args(args))
    with pytest.raises(ValueError, match="bad controller"):
        parse_controller(f"lq:{args}")


def test_laws_are_immutable_apart_from_their_filter() -> None:
    law = LQLaw()
    with pytest.raises(AttributeError):
        law.params = LQParams()  # type: ignore[misc]


def test_planner_stays_within_one_rate_step_of_the_rheostat() -> None:
    law = PlannedLQLaw()
    rng = np.random.default_rng(1)
    for _ in range(200):
        x1, x2, hd = rng.normal(0, 0.02), rng.normal(0, 0.2), rng.normal(0, 0.2)
        r0 = float(rng.uniform(0, 50))
        re = law.resistance(x1, x2, hd, r0, 3.0)
        assert 0.0 <= re <= 50.0
        assert abs(re - r0) <= 3.0 + 1e-9


def test_planner_damps_like_skyhook_where_the_device_can_and_goes_soft_where_it_cannot() -> None:
    law = PlannedLQLaw()
    # seat rising fast relative to a still floor, at rest position: the device should resist
    hard = law.resistance(0.0, 0.3, 0.3, 25.0, 30.0)
    law.reset()
    # the floor rises faster than the seat (h' < 0) while the seat moves up: the damper
    # force would push the seat further up (it can only oppose h'), so the plan goes soft
    soft = law.resistance(0.0, 0.2, -0.2, 25.0, 30.0)
    assert hard < 25.0 < soft


def test_planner_cycle_advances_the_wk_filter_like_the_lq_law() -> None:
    plan = PlannedLQLaw()
    lq = LQLaw()
    plan.resistance(0.01, 0.2, 0.1, 10.0, 3.0)
    lq.force(0.01, 0.2, 0.1)
    assert plan.filter_state == pytest.approx(lq.filter_state)


# --- in the controller and the closed loop ------------------------------------------------------
def _controller(law, rate_deg_s: float = 600.0):
    from regenctl.runtime.control.controller import Controller
    from regenctl.runtime.control.estimator import EstimatorParams

    return Controller(law, SeatModel(), EstimatorParams(), 0.01, rate_deg_s)


def _samples(n: int = 300):
    from hal.base import CHANNEL_INDEX, Health, Sample

    ok = tuple(Health.OK for _ in CHANNEL_INDEX)
    out = []
    for i in range(n):
        t = i * 0.01
        w = 2 * math.pi * 1.5
        h = 0.02 * math.sin(w * t)
        zv_acc = -0.5 * w * w * 0.01 * math.sin(w * t + 0.3)
        zs_acc = zv_acc - w * w * h
        out.append(Sample(t, h, zs_acc, zv_acc, 0.0, 0.0, math.nan, ok))
    return out


def test_controller_runs_the_planner_within_the_rate_limit_and_marks_it_planned() -> None:
    from regenctl.runtime.control.mapping import Branch

    c = _controller(PlannedLQLaw(), rate_deg_s=600.0)
    angles = []
    branches = set()
    for s in _samples():
        cmd = c.step(s)
        angles.append(cmd.angle_cmd_deg)
        branches.add(cmd.branch)
        assert 0.0 <= cmd.re_cmd_ohm <= 50.0
    assert Branch.PLANNED in branches
    steps = np.abs(np.diff(angles))
    assert steps.max() <= 6.0 + 1e-9  # 600 deg/s x 10 ms
    assert steps.max() > 1.0  # and it does move


def test_controller_reset_and_a_swap_clear_the_law_filter() -> None:
    law = LQLaw()
    c = _controller(law)
    for s in _samples(50):
        c.step(s)
    assert any(v != 0.0 for v in law.filter_state)
    c.reset()
    assert law.filter_state == (0.0,) * 6
    for s in _samples(50):
        c.step(s)
    other = LQLaw(LQParams(rho=1.0))
    other.force(0.01, 0.3, 0.0)  # a stale state from elsewhere
    c.swap_law(other)
    c.step(_samples(1)[0])
    assert other.filter_state == pytest.approx(
        [b * c.estimator.zs_dot_mps for b in other.design.filter_b]
    )


def test_config_selects_the_laws_with_their_parameters_and_model() -> None:
    import dataclasses

    from regenctl.runtime import app
    from regenctl.runtime.config import Config

    cfg = Config()
    heavy = dataclasses.replace(cfg.control.model, mass_kg=95.0)
    ctl = dataclasses.replace(
        cfg.control, law="plan", lq=LQParams(q_defl=50.0, horizon=9), model=heavy
    )
    cfg = dataclasses.replace(cfg, control=ctl)
    law = app.build_law(cfg)
    assert isinstance(law, PlannedLQLaw)
    assert law.params.q_defl == 50.0 and law.params.horizon == 9 and law.model == heavy
    spec = app.build_law(cfg, "lq:rho=0.5")
    assert isinstance(spec, LQLaw) and spec.model == heavy and spec.params.rho == 0.5
    ctl = app.build_controller(cfg, law)
    assert ctl.mapping_rule == "closest"


def test_plan_beats_every_fixed_resistance_on_a_frictionless_seat_with_the_slow_rheostat() -> None:
    import dataclasses

    from hal.sim.excitation import parse_scenario
    from regenctl.runtime import app
    from regenctl.runtime.config import Config
    from regenctl.studies.evaluation import compare

    cfg = app.with_overrides(Config(), plant="simplified", seed=2)
    sim = cfg.hal.sim
    sim = dataclasses.replace(
        sim,
        simplified=dataclasses.replace(sim.simplified, f0_n=0.0),
        rheostat=dataclasses.replace(sim.rheostat, rate_limit_deg_s=600.0),
    )
    ctl = dataclasses.replace(
        cfg.control, rheostat=dataclasses.replace(cfg.control.rheostat, rate_limit_deg_s=600.0)
    )
    cfg = dataclasses.replace(cfg, hal=cfg.hal.with_section("sim", sim), control=ctl)
    exc = parse_scenario(compare.STANDARD_RANDOM_SCENARIO)

    def fw(spec: str) -> float:
        return compare.simulate_run(cfg, exc, spec, spec, 10.0, 2.0, keep_traces=False).metrics[
            "fw_rms"
        ]

    fixed = min(fw(f"fixed:{r}") for r in (4.0, 8.0, 12.0))  # best fixed is near 8 Ohm
    assert fw("plan") < 0.95 * fixed
