"""Force-to-resistance mapping (Eq. 21-24), the seat model behind it, angle and rate limit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from regenctl.runtime.control.mapping import (
    AngleRateLimiter,
    Branch,
    angle_for_resistance,
    force_at_resistance,
    map_force,
    resistance_for_angle,
    resistance_for_force,
)
from regenctl.runtime.control.model import SeatModel

MODEL = SeatModel()
GRID = np.linspace(MODEL.r_min, MODEL.r_max, 50001)

# Subnormal states are left out: at h = 5e-324 the force rounds so coarsely that an exact root
# is reported as NEAREST (with zero error, so still the closest).
deflections = st.one_of(
    st.just(0.0), st.floats(-0.05, 0.05, allow_nan=False, allow_subnormal=False)
)
rates = st.one_of(st.just(0.0), st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False))
forces = st.one_of(st.just(0.0), st.floats(-2000.0, 2000.0, allow_nan=False, allow_subnormal=False))


def grid_errors(u: float, h: float, h_dot: float, model: SeatModel = MODEL) -> np.ndarray:
    grid = GRID if model is MODEL else np.linspace(model.r_min, model.r_max, 50001)
    return np.abs(force_at_resistance(grid, h, h_dot, model) - u)


def tol(u: float, h: float, h_dot: float) -> float:
    return 1e-7 * (1.0 + abs(u) + 2000.0 * abs(h) + 1000.0 * abs(h_dot))


# --- the model (Eq. 11-12, 15-16) -------------------------------------------------------------
def test_damping_and_stiffness_fall_as_resistance_rises() -> None:
    res = np.linspace(0.0, 50.0, 101)
    assert np.all(np.diff([MODEL.damping(r) for r in res]) < 0)
    assert np.all(np.diff([MODEL.stiffness(r) for r in res]) < 0)


def test_table_2_values_at_the_ends_of_the_range() -> None:
    assert MODEL.dc(0.0) == pytest.approx(4065 / 5.292 - 78.73)
    assert MODEL.dk(0.0) == pytest.approx(3592 / 2.345 - 99.94)
    assert MODEL.dk(50.0) == pytest.approx(-31.318, abs=1e-3)
    assert MODEL.dc(50.0) == pytest.approx(-5.211, abs=1e-3)


def test_state_space_matrices_follow_eq_15_16() -> None:
    ss = MODEL.state_space(alpha=3.0)
    m, k0, c0 = 80.0, 4500.0, 136.16
    np.testing.assert_allclose(ss.A, [[0, 1], [-k0 / m, -c0 / m]])
    np.testing.assert_allclose(ss.B1, [[-1, 0], [c0 / m, -1 / m]])
    np.testing.assert_allclose(ss.B2, [[0], [1 / m]])
    np.testing.assert_allclose(ss.C1, [[3.0, 0], [-k0 / m, -c0 / m]])
    np.testing.assert_allclose(ss.D11, [[0, 0], [c0 / m, -1 / m]])
    np.testing.assert_allclose(ss.D12, [[0], [1 / m]])
    with pytest.raises(ValueError, match="alpha"):
        MODEL.state_space(alpha=0.0)


@pytest.mark.parametrize(
    "kwargs",
    [{"r_min": 10.0, "r_max": 5.0}, {"mass_kg": 0.0}, {"bk": 0.0}, {"ac": math.nan}],
)
def test_inconsistent_model_is_rejected(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="SeatModel"):
        SeatModel(**kwargs)


# --- Eq. 22-23 branches -------------------------------------------------------------------------
def test_u_lim2_is_the_force_at_zero_ohm_of_eq_22() -> None:
    h, hd = 0.012, -0.05
    res = map_force(10.0, h, hd, MODEL)
    expected = -(3592 / 2.345 - 99.94) * h - (4065 / 5.292 - 78.73) * hd
    assert res.u_lim2 == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("rule", ["paper", "closest"])
def test_force_opposing_u_lim2_gets_r_max(rule: str) -> None:
    # h h' > 0: F is monotonic, F(50) = 0.83 N is the largest force of u's sign
    res = map_force(+50.0, 0.01, 0.1, MODEL, rule=rule)  # u_lim2 < 0 here
    assert res.u_lim2 < 0
    assert res.branch is Branch.SOFT_LIMIT
    assert res.re_ohm == 50.0
    assert res.force_at_re == pytest.approx(force_at_resistance(50.0, 0.01, 0.1, MODEL))


@pytest.mark.parametrize("rule", ["paper", "closest"])
def test_force_beyond_u_lim2_gets_r_min(rule: str) -> None:
    h, hd = 0.01, 0.1
    u_lim2 = force_at_resistance(0.0, h, hd, MODEL)
    res = map_force(1.5 * u_lim2, h, hd, MODEL, rule=rule)
    assert res.branch is Branch.HARD_LIMIT
    assert res.re_ohm == 0.0
    assert res.force_at_re == pytest.approx(u_lim2)


@pytest.mark.parametrize("re", [0.0, 0.5, 3.0, 12.0, 30.0])
def test_force_within_range_is_solved_exactly(re: float) -> None:
    h, hd = -0.008, -0.12  # same signs: force monotonic in R
    u = force_at_resistance(re, h, hd, MODEL)
    res = map_force(u, h, hd, MODEL)
    assert res.branch is Branch.SOLVED
    assert res.re_ohm == pytest.approx(re, abs=1e-9)
    assert res.force_at_re == pytest.approx(u, abs=1e-9)


def test_zero_force_is_solved_at_the_resistance_where_the_fitted_force_vanishes() -> None:
    # u = 0 gives u_lim2 * u = 0: the Red case of Eq. 23. Eq. 24's fitted curves give zero
    # force at some R < 50 Ohm (dk and dc cross zero at 33.6 and 46.3 Ohm), not at r_max.
    res = map_force(0.0, 0.01, 0.1, MODEL)
    assert res.branch is Branch.SOLVED
    assert 33.6 < res.re_ohm < 46.4
    assert res.force_at_re == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("u", [0.0, 100.0, -3.0])
def test_zero_state_is_degenerate_and_gets_r_max(u: float) -> None:
    res = map_force(u, 0.0, 0.0, MODEL)
    assert res.branch is Branch.DEGENERATE
    assert res.re_ohm == MODEL.r_max
    assert res.force_at_re == 0.0
    assert res.u_lim2 == 0.0


@pytest.mark.parametrize(
    "args",
    [
        (math.nan, 0.01, 0.1),
        (10.0, math.nan, 0.1),
        (10.0, 0.01, math.nan),
        (math.inf, 0.01, 0.1),
        (10.0, -math.inf, 0.1),
    ],
)
def test_non_finite_input_raises_value_error(args: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError, match="non-finite"):
        map_force(*args, MODEL)
    with pytest.raises(ValueError, match="non-finite"):
        resistance_for_force(*args)


def test_resistance_for_force_uses_table_2_by_default_and_honours_params() -> None:
    h, hd = -0.008, -0.12
    u = force_at_resistance(20.0, h, hd, MODEL)
    assert resistance_for_force(u, h, hd) == pytest.approx(20.0, abs=1e-9)
    narrow = SeatModel(r_min=2.0, r_max=10.0)
    assert resistance_for_force(u, h, hd, narrow) == 10.0  # 20 Ohm's force is out of reach
    assert resistance_for_force(1e4, 0.01, 0.1, narrow) == 10.0  # opposing force -> r_max
    assert resistance_for_force(-1e4, 0.01, 0.1, narrow) == 2.0  # too much force -> r_min


def test_no_root_in_range_takes_the_stationary_point_when_closest() -> None:
    # h and h' of opposite signs: F(0) = -4.02 N, an interior maximum 0.92 N near 7.5 Ohm,
    # F(50) = 0.24 N. Eq. 23's SOFT_LIMIT covers u > 0, so probe the Red case with u_lim2 = 0.
    h = 0.01
    hd = -(3592 / 2.345 - 99.94) * h / (4065 / 5.292 - 78.73)  # makes u_lim2 = 0
    res = map_force(0.0, h, hd, MODEL)
    errs = grid_errors(0.0, h, hd)
    assert res.branch in (Branch.SOLVED, Branch.NEAREST)
    assert abs(res.force_at_re) <= errs.min() + 1e-9


def test_two_exact_roots_choose_the_one_nearest_the_hint() -> None:
    model = SeatModel(ck=-200.0, cc=-150.0)
    h, hd, u = -0.018675716374172962, 0.039039354978451964, 0.06290378283992563
    default = map_force(u, h, hd, model)
    assert default.branch is Branch.SOLVED
    grid = np.linspace(0.0, 50.0, 50001)
    f = force_at_resistance(grid, h, hd, model) - u
    roots = grid[:-1][np.sign(f[1:]) != np.sign(f[:-1])]
    assert len(roots) == 2
    assert default.re_ohm == pytest.approx(roots.max(), abs=2e-3)
    low = map_force(u, h, hd, model, re_hint=0.0)
    assert low.re_ohm == pytest.approx(roots.min(), abs=2e-3)
    assert low.force_at_re == pytest.approx(u, abs=1e-9)


def test_paper_rule_is_kept_where_it_is_not_the_closest() -> None:
    # h h' < 0: F(0) = -4.02 N (u_lim2), max 0.92 N inside. u = 0.5 N opposes u_lim2, so
    # Eq. 23 says 50 Ohm (0.24 N) though 0.5 N is reachable exactly.
    h = 0.01
    hd = -(1.3**2) * 3592 * h / 4065
    res = map_force(0.5, h, hd, MODEL, rule="paper")
    assert res.branch is Branch.SOFT_LIMIT
    assert res.re_ohm == 50.0
    assert grid_errors(0.5, h, hd).min() < 1e-3 < abs(res.force_at_re - 0.5)


def test_closest_rule_is_the_default_and_meets_what_the_paper_rule_misses() -> None:
    h = 0.01
    hd = -(1.3**2) * 3592 * h / 4065
    res = map_force(0.5, h, hd, MODEL)  # the SOFT_LIMIT case above
    assert res.branch is Branch.SOLVED
    assert res.force_at_re == pytest.approx(0.5, abs=1e-9)
    assert resistance_for_force(0.5, h, hd) == res.re_ohm
    assert resistance_for_force(0.5, h, hd, rule="paper") == 50.0
    h, hd = 0.001, -0.003  # the HARD_LIMIT case of the hard-limit test below
    res = map_force(0.7, h, hd, MODEL)
    assert res.branch is Branch.SOLVED
    assert res.force_at_re == pytest.approx(0.7, abs=1e-9)
    assert 0.0 < res.re_ohm < 50.0


def test_unknown_rule_is_rejected() -> None:
    with pytest.raises(ValueError, match="rule"):
        map_force(1.0, 0.01, 0.1, MODEL, rule="nearest")


# --- properties ---------------------------------------------------------------------------------
@settings(max_examples=400, deadline=None)
@given(u=forces, h=deflections, hd=rates)
def test_resistance_is_always_in_range(u: float, h: float, hd: float) -> None:
    res = map_force(u, h, hd, MODEL)
    assert MODEL.r_min <= res.re_ohm <= MODEL.r_max
    assert res.force_at_re == pytest.approx(force_at_resistance(res.re_ohm, h, hd, MODEL), abs=1e-9)


@settings(max_examples=400, deadline=None)
@given(u=forces, h=deflections, hd=rates)
def test_each_eq_23_branch_is_taken_in_its_region(u: float, h: float, hd: float) -> None:
    res = map_force(u, h, hd, MODEL, rule="paper")
    u_lim2 = force_at_resistance(MODEL.r_min, h, hd, MODEL)
    if h == 0.0 and hd == 0.0:
        assert res.branch is Branch.DEGENERATE
    elif u_lim2 * u < 0:
        assert res.branch is Branch.SOFT_LIMIT
        assert res.re_ohm == MODEL.r_max
    elif u_lim2 * u > 0 and abs(u) > abs(u_lim2):
        assert res.branch is Branch.HARD_LIMIT
        assert res.re_ohm == MODEL.r_min
    else:
        assert res.branch in (Branch.SOLVED, Branch.NEAREST)


# The excess of a branch: its force error minus the best error over [r_min, r_max], the best
# taken on GRID (1 mOhm apart, ends included). The grid's best is at most half the largest
# force step between neighbours above the true best, so the grid's excess is that much below
# the true one at worst. The module docstring states what each branch guarantees;
# check_branch_guarantee pins every line of it.
DK0 = MODEL.dk(MODEL.r_min)
DC0 = MODEL.dc(MODEL.r_min)
HARD_WINDOW = (DK0 / DC0, MODEL.ak * MODEL.bc**2 / (MODEL.ac * MODEL.bk**2))  # -h'/h, 1/s
HARD_BOUND = 0.099  # of dk(r_min) |h| + dc(r_min) |h'|
SOFT_BOUND = 0.092


def check_branch_guarantee(u: float, h: float, hd: float) -> tuple[Branch, float]:
    """Assert the documented guarantee of the paper rule's branch taken; return (branch,
    excess)."""
    res = map_force(u, h, hd, MODEL, rule="paper")
    f = force_at_resistance(GRID, h, hd, MODEL)
    err = abs(res.force_at_re - u)
    excess = err - float(np.abs(f - u).min())
    t = tol(u, h, hd)
    grid_t = 0.5 * float(np.abs(np.diff(f)).max())
    scale = DK0 * abs(h) + DC0 * abs(hd)
    if res.branch in (Branch.SOLVED, Branch.NEAREST, Branch.DEGENERATE):
        assert excess <= t
        if res.branch is Branch.SOLVED:
            assert err <= t
    elif res.branch is Branch.HARD_LIMIT:
        s = math.copysign(1.0, res.u_lim2)
        m = float(np.max(s * f))  # the largest |F| of u_lim2's sign
        assert excess == pytest.approx(min(abs(u), m) - abs(res.u_lim2), abs=t + grid_t)
        if excess > t:
            assert h * hd < 0.0
            assert HARD_WINDOW[0] - 1e-6 < -hd / h < HARD_WINDOW[1] + 1e-6
        assert excess <= HARD_BOUND * scale + t
    else:
        assert res.branch is Branch.SOFT_LIMIT
        s = math.copysign(1.0, res.u_lim2)
        f_u = s * float(np.min(s * f))  # the force farthest to u's side
        f_max = force_at_resistance(MODEL.r_max, h, hd, MODEL)
        assert excess <= max(abs(f_max), abs(f_max - f_u)) + t
        if h * hd >= 0.0:
            assert excess <= abs(f_max) + t
        assert excess <= SOFT_BOUND * scale + t
    return res.branch, excess


@settings(max_examples=400, deadline=None)
@given(u=forces, h=deflections, hd=rates)
def test_each_branch_keeps_its_documented_distance_from_the_closest_force(
    u: float, h: float, hd: float
) -> None:
    check_branch_guarantee(u, h, hd)


@settings(max_examples=400, deadline=None)
@given(
    h=st.floats(1e-4, 0.05),
    rho=st.floats(0.5, 8.0),
    k=st.floats(-3.0, 3.0),
    sign=st.sampled_from([1.0, -1.0]),
)
def test_branch_distances_hold_where_the_force_is_not_monotonic(
    h: float, rho: float, k: float, sign: float
) -> None:
    # h h' < 0 with -h'/h around HARD_WINDOW, and u a multiple of u_lim2: both limit branches
    # are taken often, also where the paper's rule is not the closest.
    h, hd = sign * h, -sign * rho * h
    u = k * force_at_resistance(MODEL.r_min, h, hd, MODEL)
    check_branch_guarantee(u, h, hd)


@settings(max_examples=400, deadline=None)
@given(u=forces, h=deflections, hd=rates)
def test_closest_rule_has_no_excess_on_any_branch(u: float, h: float, hd: float) -> None:
    res = map_force(u, h, hd, MODEL)
    f = force_at_resistance(GRID, h, hd, MODEL)
    excess = abs(res.force_at_re - u) - float(np.abs(f - u).min())
    assert excess <= tol(u, h, hd)
    if res.branch is Branch.HARD_LIMIT:
        assert res.re_ohm == MODEL.r_min
    if res.branch is Branch.SOFT_LIMIT:
        assert res.re_ohm == MODEL.r_max


@settings(max_examples=400, deadline=None)
@given(
    h=st.floats(1e-4, 0.05),
    rho=st.floats(0.5, 8.0),
    k=st.floats(-3.0, 3.0),
    sign=st.sampled_from([1.0, -1.0]),
)
def test_closest_rule_has_no_excess_where_the_force_is_not_monotonic(
    h: float, rho: float, k: float, sign: float
) -> None:
    h, hd = sign * h, -sign * rho * h
    u = k * force_at_resistance(MODEL.r_min, h, hd, MODEL)
    res = map_force(u, h, hd, MODEL)
    f = force_at_resistance(GRID, h, hd, MODEL)
    assert abs(res.force_at_re - u) <= float(np.abs(f - u).min()) + tol(u, h, hd)


def test_hard_limit_can_miss_a_force_that_is_met_exactly_inside_the_range() -> None:
    # -h'/h = 3 1/s: F(0) = u_lim2 = 0.636 N, peak 0.729 N near 1.15 Ohm. u = 0.7 N is more
    # than u_lim2, so Eq. 23 says r_min, though u is met exactly at some R inside.
    h, hd = 0.001, -0.003
    u_lim2 = force_at_resistance(MODEL.r_min, h, hd, MODEL)
    peak = force_at_resistance(GRID, h, hd, MODEL).max()
    assert 0.0 < u_lim2 < 0.7 < peak
    branch, excess = check_branch_guarantee(0.7, h, hd)
    assert branch is Branch.HARD_LIMIT
    assert excess == pytest.approx(0.7 - u_lim2, abs=1e-4)  # grid resolution


def test_documented_limit_bounds_are_tight_for_table_2() -> None:
    # The worst excess over all states (it depends only on -h'/h): the documented factors are
    # the suprema rounded up, so a change of the rule or the model shows here.
    grid = np.linspace(MODEL.r_min, MODEL.r_max, 10001)
    hard = soft = 0.0
    for r in np.geomspace(1e-2, 1e2, 4001):
        f = force_at_resistance(grid, 1.0, -r, MODEL)
        s = math.copysign(1.0, f[0])
        g = s * f
        scale = DK0 + DC0 * r
        hard = max(hard, (g.max() - g[0]) / scale)
        soft = max(soft, max(abs(g[-1]), g[-1] - g.min()) / scale)
    assert HARD_BOUND - 0.001 < hard <= HARD_BOUND
    assert SOFT_BOUND - 0.001 < soft <= SOFT_BOUND
    assert pytest.approx((2.0769, 4.5002), abs=1e-4) == HARD_WINDOW


@settings(max_examples=200, deadline=None)
@given(
    re=st.floats(0.0, 50.0, allow_subnormal=False),
    h=st.floats(-0.05, 0.05, allow_subnormal=False),
    hd=st.floats(-1.0, 1.0, allow_subnormal=False),
)
def test_reachable_force_is_met_exactly_in_the_red_case(re: float, h: float, hd: float) -> None:
    u = force_at_resistance(re, h, hd, MODEL)
    closest = map_force(u, h, hd, MODEL)
    if not (h == 0.0 and hd == 0.0):  # closest: every reachable force is met, on any branch
        assert closest.force_at_re == pytest.approx(u, abs=tol(u, h, hd))
    res = map_force(u, h, hd, MODEL, rule="paper")
    if res.branch in (Branch.SOLVED, Branch.NEAREST):
        assert res.branch is Branch.SOLVED
        assert res.force_at_re == pytest.approx(u, abs=tol(u, h, hd))


# --- angle and rate limit -----------------------------------------------------------------------
def test_angle_is_two_degrees_per_ohm() -> None:
    assert angle_for_resistance(25.0) == 50.0
    assert angle_for_resistance(50.0) == 100.0
    assert resistance_for_angle(angle_for_resistance(17.3)) == pytest.approx(17.3)
    assert angle_for_resistance(10.0, deg_per_ohm=3.0) == 30.0


def test_rate_limiter_moves_at_most_rate_times_period_per_cycle() -> None:
    lim = AngleRateLimiter(rate_deg_s=600.0, period_s=0.01, lo_deg=0.0, hi_deg=100.0)
    assert lim.max_step_deg == pytest.approx(6.0)
    assert lim.limit(100.0) == 100.0  # nothing known yet: the target goes out as it is
    out = [lim.limit(0.0) for _ in range(20)]
    assert out[0] == pytest.approx(94.0)
    assert np.all(np.abs(np.diff([100.0, *out])) <= 6.0 + 1e-12)
    assert out[-1] == 0.0


def test_rate_limiter_steps_from_its_last_command_and_seeds_only_when_it_has_none() -> None:
    lim = AngleRateLimiter(rate_deg_s=100.0, period_s=0.01, lo_deg=0.0, hi_deg=100.0)
    assert lim.limit(50.0, seed_deg=20.0) == pytest.approx(21.0)  # first: from the seed
    # a measured angle a period behind (30 after a command of 21... or 20) does not pull it
    assert lim.limit(50.0, seed_deg=20.0) == pytest.approx(22.0)
    assert lim.limit(50.0, seed_deg=30.0) == pytest.approx(23.0)
    assert lim.limit(50.0) == pytest.approx(24.0)
    assert lim.limit(-20.0, seed_deg=0.5) == pytest.approx(23.0)  # one step down
    lim.reset()  # after a failed write: the measured angle seeds again
    assert lim.last_deg is None
    assert lim.limit(-20.0, seed_deg=0.5) == 0.0  # clamped to the range
    lim.reset()
    assert lim.limit(150.0, seed_deg=120.0) == 100.0  # a bad seed is clamped first


def test_rate_limiter_rejects_bad_settings() -> None:
    with pytest.raises(ValueError):
        AngleRateLimiter(0.0, 0.01, 0.0, 100.0)
    with pytest.raises(ValueError):
        AngleRateLimiter(100.0, 0.01, 10.0, 10.0)
