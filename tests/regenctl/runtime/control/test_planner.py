"""The planners' condensed trajectory cost and trajectory family: the compiled kernel against
the numpy form, the numpy form against the full eight-state simulation, and bad inputs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from regenctl.runtime.control import _planner
from regenctl.runtime.control.laws.preview import PreviewLawParams
from regenctl.runtime.control.lq import PlannedLQLaw
from regenctl.runtime.control.planner import (
    MAX_PERIODS,
    CondensedPlan,
    TrajectoryFamily,
    trajectories_numpy,
)
from regenctl.runtime.control.preview import PreviewPlanLaw

LAW = PlannedLQLaw()
DESIGN, MODEL = LAW.design, LAW.model


def full_state_costs(
    x1: float,
    x2: float,
    filter_state: np.ndarray,
    rtraj: np.ndarray,
    wv: np.ndarray,
    friction_n: float,
    s_end: np.ndarray | None,
) -> np.ndarray:
    """The planner's cost the direct way: all eight states (h, zs', the Wk filter's six) of
    every trajectory stepped through the periods on the LQ design's model x+ = Phi x +
    Gamma (u + f_r) + G_w zv', the stage costs x'Qd x + 2 x'Nd u + Rd u^2 summed, then
    x'Px + 2 x's at the end."""
    d, m = DESIGN, MODEL
    n_h = len(wv)
    dk = m.ak / (m.bk + rtraj) + m.ck
    dc = m.ac / (m.bc + rtraj) + m.cc
    x = np.empty((len(rtraj), len(d.gam)))
    x[:, 0], x[:, 1], x[:, 2:] = x1, x2, filter_state
    cost = np.zeros(len(rtraj))
    for j in range(n_h):
        u = dc[:, j] * wv[j] - dk[:, j] * x[:, 0] - dc[:, j] * x[:, 1]
        cost += ((x @ d.qd) * x).sum(axis=1) + 2.0 * (x @ d.nd) * u + d.rd * u * u
        if friction_n > 0.0:
            u = u - friction_n * np.tanh((x[:, 1] - wv[j]) * 200.0)
        x = x @ d.phi.T + u[:, None] * d.gam + wv[j] * d.gam_w
    cost += ((x @ d.p) * x).sum(axis=1)
    if s_end is not None:
        cost += 2.0 * (x @ s_end)
    return cost


def _case(rng: np.random.Generator, n: int, switching: bool) -> tuple:
    r0 = float(rng.uniform(0.0, 50.0))
    targets = np.linspace(0.0, 50.0, 11)
    switch = None
    if switching and n > 2:
        k = rng.integers(1, n, size=20).astype(float)
        switch = (rng.integers(0, 12, size=20).astype(float), k, rng.uniform(0.0, 50.0, 20))
    rtraj = TrajectoryFamily(targets, n, switch, kernel=False)(r0, 7.5)
    return (
        float(rng.normal(0.0, 0.02)),
        float(rng.normal(0.0, 0.2)),
        rng.normal(0.0, 0.1, 6),
        rtraj,
        rng.normal(0.0, 0.05, n),
    )


@pytest.mark.parametrize("kernel", [False, True], ids=["numpy", "compiled"])
@pytest.mark.parametrize("friction", [0.0, 60.0])
@pytest.mark.parametrize("n", [1, 2, 8, 12, 50])
def test_the_condensed_cost_is_the_full_state_cost_up_to_a_constant(
    n: int, friction: float, kernel: bool
) -> None:
    plan = CondensedPlan(DESIGN, n, kernel=kernel)
    rng = np.random.default_rng(n)
    for i in range(4):
        x1, x2, f, rtraj, wv = _case(rng, n, switching=True)
        s_end = rng.normal(0.0, 1.0, 8) if i % 2 else None
        got = plan.costs(MODEL, x1, x2, f, rtraj, wv, friction, s_end)
        want = full_state_costs(x1, x2, f, rtraj, wv, friction, s_end)
        diff = got - want
        assert np.ptp(diff) <= 1e-8 * np.ptp(want)
        assert np.argmin(got) == np.argmin(want)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, MAX_PERIODS),
    seed=st.integers(0, 2**32 - 1),
    friction=st.sampled_from([0.0, 1e-3, 60.0, 5e3]),
    step=st.sampled_from([0.0, 0.5, 7.5, 100.0]),
    scale=st.sampled_from([1e-6, 1.0, 1e3]),
)
def test_the_compiled_kernel_gives_the_numpy_costs(
    n: int, seed: int, friction: float, step: float, scale: float
) -> None:
    """Any horizon, resistance, state and floor: the same costs to rounding (and so the same
    choice wherever the cheapest is not a tie)."""
    rng = np.random.default_rng(seed)
    rtraj = np.abs(rng.normal(20.0, 30.0, (int(rng.integers(1, 150)), n)))
    rtraj[0, 0] = 0.0
    x1, x2 = rng.normal(0.0, 0.02 * scale), rng.normal(0.0, 0.2 * scale)
    f, wv = rng.normal(0.0, 0.1 * scale, 6), rng.normal(0.0, 0.05 * scale, n)
    s_end = rng.normal(0.0, scale, 8) if seed % 2 else None
    a = CondensedPlan(DESIGN, n, kernel=False).costs(MODEL, x1, x2, f, rtraj, wv, friction, s_end)
    b = CondensedPlan(DESIGN, n, kernel=True).costs(MODEL, x1, x2, f, rtraj, wv, friction, s_end)
    assert np.all(np.isfinite(b))
    tol = 1e-9 * max(np.abs(a).max(), 1e-300)
    assert np.abs(a - b).max() <= tol


@settings(max_examples=80, deadline=None)
@given(
    n=st.integers(1, MAX_PERIODS),
    r0=st.floats(0.0, 50.0),
    step=st.floats(0.0, 200.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_compiled_trajectories_are_the_numpy_ones(
    n: int, r0: float, step: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    targets = np.sort(rng.uniform(0.0, 50.0, int(rng.integers(1, 15))))
    switch = None
    if n > 1:
        m = int(rng.integers(0, 40))
        switch = (
            rng.integers(0, len(targets) + 1, m).astype(float),
            rng.integers(1, n, m).astype(float),
            rng.uniform(0.0, 50.0, m),
        )
    a = TrajectoryFamily(targets, n, switch, kernel=False)(r0, step)
    b = TrajectoryFamily(targets, n, switch, kernel=True)(r0, step)
    np.testing.assert_array_equal(a, b)
    # each moves at most one step a period, from R0, and ends inside the targets' span
    steps = np.diff(np.concatenate((np.full((len(a), 1), r0), a), axis=1), axis=1)
    assert np.all(np.abs(steps) <= step * (1 + 1e-12) + 1e-12)
    ends = np.concatenate((targets, [r0], switch[2] if switch else []))
    lo, hi = ends.min(), ends.max()
    assert np.all((a >= lo - 1e-9) & (a <= hi + 1e-9))


def test_the_family_holds_r0_and_heads_for_each_target() -> None:
    fam = TrajectoryFamily(np.array([0.0, 50.0]), 4)
    r = fam(20.0, 7.5)
    np.testing.assert_allclose(r[0], [12.5, 5.0, 0.0, 0.0])
    np.testing.assert_allclose(r[1], [27.5, 35.0, 42.5, 50.0])
    np.testing.assert_allclose(r[2], [20.0] * 4)
    sw = TrajectoryFamily(np.array([0.0]), 4, (np.array([0.0]), np.array([2.0]), np.array([9.0])))
    np.testing.assert_allclose(sw(20.0, 7.5)[2], [12.5, 5.0, 9.0, 9.0])


def test_the_plan_laws_use_the_compiled_kernel_where_it_is_built() -> None:
    assert CondensedPlan(DESIGN, 8).kernel == "compiled"
    law = PreviewPlanLaw(PreviewLawParams())
    assert law._condensed.kernel == "compiled" and LAW._cplan.kernel == "compiled"


@pytest.mark.parametrize(
    "args, error",
    [
        ((), TypeError),
        (("rtraj", np.zeros(8), np.zeros(14), np.zeros((24, 24)), np.zeros(24)), TypeError),
        # float32, ints, a non-contiguous view, a read-only out
        (dict(rtraj=np.zeros((3, 8), np.float32)), TypeError),
        (dict(wv=np.zeros(8, int)), TypeError),
        (dict(rtraj=np.zeros((3, 16))[:, ::2]), TypeError),
        (dict(out=np.zeros(3)[::-1]), TypeError),
        (dict(friction_n="60"), TypeError),
        # sizes that do not match
        (dict(rtraj=np.zeros((3, 7))), ValueError),
        (dict(coef=np.zeros(13)), ValueError),
        (dict(mat=np.zeros((24, 23))), ValueError),
        (dict(lin=np.zeros(32)), ValueError),
        (dict(friction_n=60.0), ValueError),  # with friction, M is 32 x 32
        (dict(wv=np.zeros(0), rtraj=np.zeros((3, 0))), ValueError),
        (dict(wv=np.zeros(65), rtraj=np.zeros((3, 65))), ValueError),
    ],
)
def test_the_cost_kernel_refuses_bad_arguments(args, error) -> None:
    good = dict(
        rtraj=np.zeros((3, 8)),
        wv=np.zeros(8),
        coef=np.ones(14),
        mat=np.zeros((24, 24)),
        lin=np.zeros(24),
        friction_n=0.0,
        x1=0.0,
        x2=0.0,
        out=np.zeros(3),
    )
    if isinstance(args, dict):
        good.update(args)
        args = tuple(good.values())
    with pytest.raises(error):
        _planner.costs(*args)


def test_the_cost_kernel_refuses_a_read_only_out() -> None:
    out = np.zeros(3)
    out.flags.writeable = False
    with pytest.raises(TypeError, match="writable"):
        _planner.costs(
            np.zeros((3, 8)), np.zeros(8), np.ones(14), np.zeros((24, 24)), np.zeros(24), 0.0,
            0.0, 0.0, out,
        )  # fmt: skip


@pytest.mark.parametrize(
    "switch, step, error",
    [
        ((np.array([3.0]), np.array([1.0]), np.array([1.0])), 1.0, "row"),  # no row 3
        ((np.array([-1.0]), np.array([1.0]), np.array([1.0])), 1.0, "row"),
        ((np.array([0.5]), np.array([1.0]), np.array([1.0])), 1.0, "row"),  # not an index
        ((np.array([0.0]), np.array([0.0]), np.array([1.0])), 1.0, "row"),  # k = 0
        ((np.array([0.0]), np.array([4.0]), np.array([1.0])), 1.0, "row"),  # k = n
        ((np.array([0.0]), np.array([1.0, 2.0]), np.array([1.0])), 1.0, "length"),
        ((np.zeros(0), np.zeros(0), np.zeros(0)), -1.0, "step_ohm"),
        ((np.zeros(0), np.zeros(0), np.zeros(0)), float("nan"), "step_ohm"),
    ],
)
def test_the_trajectory_kernel_refuses_bad_switches_and_steps(switch, step, error) -> None:
    targets = np.array([0.0, 10.0])  # with R0: three rows
    rows, ks, to = switch
    out = np.zeros((3 + len(rows), 4))
    with pytest.raises(ValueError, match=error):
        _planner.trajectories(5.0, step, targets, rows, ks, to, out)
    if error == "step_ohm":
        with pytest.raises(ValueError, match=error):
            trajectories_numpy(5.0, step, targets, 4, switch)


def test_a_family_or_plan_with_a_bad_shape_is_refused() -> None:
    with pytest.raises(ValueError, match="n must be"):
        CondensedPlan(DESIGN, 0)
    with pytest.raises(ValueError, match="n must be"):
        TrajectoryFamily(np.zeros(3), MAX_PERIODS + 1)
    with pytest.raises(ValueError, match="switch"):
        TrajectoryFamily(np.zeros(3), 4, (np.array([9.0]), np.array([1.0]), np.array([1.0])))
    with pytest.raises(ValueError, match="rtraj must be"):
        CondensedPlan(DESIGN, 8).costs(
            MODEL, 0.0, 0.0, np.zeros(6), np.zeros((3, 7)), np.zeros(8), 0.0, None
        )


def test_a_planning_law_without_its_compiled_kernel_is_warned(tmp_path, monkeypatch) -> None:
    import importlib.util

    from regenctl.runtime.config import load_config

    path = tmp_path / "c.yaml"
    path.write_text("control:\n  law: plan\n")
    assert not any("compiled" in w for w in load_config(path).warnings())
    real = importlib.util.find_spec

    def missing(name, *args):
        return None if name.endswith("._planner") else real(name, *args)

    monkeypatch.setattr(importlib.util, "find_spec", missing)
    for law in ("plan", "preview"):
        path.write_text(f"control:\n  law: {law}\nhal:\n  sensors: can\n  rheostat: serial\n")
        (warning,) = [w for w in load_config(path).warnings() if "compiled" in w]
        assert f"control.law is {law}" in warning and "numpy" in warning
    path.write_text("control:\n  law: lq\n")
    assert not any("compiled" in w for w in load_config(path).warnings())
