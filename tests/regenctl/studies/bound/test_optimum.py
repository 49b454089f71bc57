"""The comfort bound: its Wk adjoint, its gradient, and what the optimum must satisfy."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hal.sim.excitation import parse_scenario
from hal.sim.params import FrictionParams, SimSeatParams
from regenctl.studies.bound.optimum import (
    BoundError,
    BoundParams,
    BoundProblem,
    WkOperator,
    captured_pct,
    compute_bound,
    sim_for,
)
from regenctl.studies.evaluation.compare import STANDARD_RANDOM_SCENARIO, STANDARD_SEED
from regenctl.studies.evaluation.iso2631 import a_w, weight

EXC = parse_scenario(STANDARD_RANDOM_SCENARIO)


#: Friction models beside Coulomb's: Dahl, and LuGre with every term (a Stribeck peak too).
DAHL = FrictionParams(model="dahl", presliding_m=0.002)
LUGRE = FrictionParams(
    model="lugre",
    presliding_m=0.001,
    bristle_damping_nspm=800.0,
    viscous_nspm=30.0,
    static_n=80.0,
    stribeck_mps=0.01,
)


def _sim(
    plant: str,
    friction: bool = True,
    rate_deg_s: float = 600.0,
    model: FrictionParams | None = None,
) -> SimSeatParams:
    sim = sim_for(
        SimSeatParams(plant=plant, seed=STANDARD_SEED),
        no_friction=not friction,
        rate_limit_deg_s=rate_deg_s,
    )
    if model is None:
        return sim
    section = dataclasses.replace(getattr(sim, plant), friction=model)
    return dataclasses.replace(sim, **{plant: section})


def _walk(
    prob: BoundProblem, seed: int, step_ohm: float, start: float = 20.0, hi: float = 49.5
) -> np.ndarray:
    """A random command sequence moving by up to ``step_ohm`` per period, in [0.5, hi] Ohm."""
    rng = np.random.default_rng(seed)
    c = start + np.cumsum(rng.uniform(-step_ohm, step_ohm, prob.n_periods))
    return np.clip(c, prob.r_min + 0.5, hi)


def test_wk_operator_is_the_evaluation_weighting_and_its_adjoint_is_exact() -> None:
    rng = np.random.default_rng(0)
    n, fs = 3000, 1000.0
    op = WkOperator(n, fs)
    x = rng.normal(size=n)
    g = rng.normal(size=n)
    # with the mean removed first, it is iso2631.weight (the figure the evaluation reports)
    np.testing.assert_allclose(op.apply(x - x.mean()), weight(x, fs), rtol=0, atol=1e-12)
    lhs = float(np.dot(op.apply(x), g))
    rhs = float(np.dot(x, op.adjoint(g)))
    assert lhs == pytest.approx(rhs, rel=1e-10)


def test_wk_operator_passes_a_sine_with_the_wk_gain() -> None:
    fs, n = 1000.0, 40000
    t = np.arange(n) / fs
    op = WkOperator(n, fs)
    for f, gain in ((1.0, 0.482), (6.3, 1.054)):  # ISO 2631-1 Table A.2
        y = op.apply(np.sin(2 * np.pi * f * t))
        amp = np.sqrt(2.0) * np.sqrt(np.mean(y[n // 2 :] ** 2))
        assert amp == pytest.approx(gain, rel=0.01)


@pytest.mark.parametrize(
    ("plant", "friction", "rate", "model", "fmodel"),
    [
        ("simplified", False, 600.0, "motor", None),
        ("simplified", True, 600.0, "motor", None),
        ("integrated", True, 600.0, "motor", None),
        ("integrated", False, 1e5, "motor", None),
        ("integrated", True, 600.0, "ramp", None),
        ("simplified", True, 600.0, "motor", DAHL),
        ("integrated", True, 600.0, "motor", DAHL),
        ("simplified", True, 600.0, "motor", LUGRE),
        ("integrated", True, 1500.0, "motor", LUGRE),
    ],
)
def test_gradient_matches_central_finite_differences(
    plant: str, friction: bool, rate: float, model: str, fmodel: FrictionParams | None
) -> None:
    # a strong road (scale 3) so the stops and friction are both exercised
    exc = parse_scenario(STANDARD_RANDOM_SCENARIO.replace("scale=1.01", "scale=3"))
    prob = BoundProblem(
        _sim(plant, friction, rate, fmodel),
        exc,
        2.0,
        0.5,
        params=BoundParams(rheostat_model=model),
    )
    c = _walk(prob, 1, 2.5)
    j, g = prob.aw2_and_gradient(c)
    assert j == pytest.approx(prob.model_aw2(c), rel=1e-12)
    assert np.max(np.abs(prob._h)) > 0.06  # into a stop
    # the bristle solve (a Lambert W per step) leaves rounding noise of about 1e-7 in the
    # 1e-5 Ohm difference quotient: a larger step there (the derivative agrees to 1e-6 at 1e-3)
    eps = 1e-5 if fmodel is None else 1e-4
    for k in (3, 60, 120, 200, 240):
        cp, cm = c.copy(), c.copy()
        cp[k] += eps
        cm[k] -= eps
        fd = (prob.model_aw2(cp) - prob.model_aw2(cm)) / (2 * eps)
        assert g[k] == pytest.approx(fd, rel=1e-4, abs=1e-6 * np.max(np.abs(g)))


def test_rate_penalty_gradient_matches_finite_differences() -> None:
    prob = BoundProblem(_sim("simplified", False), EXC, 1.0, 0.0)
    c = _walk(prob, 2, 6.0)
    pen, g = prob.rate_penalty(c)
    assert pen > 0
    eps = 1e-6
    for k in (0, 10, 50, 99):
        cp, cm = c.copy(), c.copy()
        cp[k] += eps
        cm[k] -= eps
        fd = (prob.rate_penalty(cp)[0] - prob.rate_penalty(cm)[0]) / (2 * eps)
        assert g[k] == pytest.approx(fd, rel=1e-5, abs=1e-9)


@pytest.mark.parametrize("plant", ["simplified", "integrated"])
@pytest.mark.parametrize("fmodel", ["none", "dahl", "lugre"])
def test_model_is_the_true_plant_off_the_stops_but_for_coulomb_friction(
    plant: str, fmodel: str
) -> None:
    # the Dahl and LuGre updates are the plant's own, unsmoothed: the model is the plant
    sim = _sim(plant, False) if fmodel == "none" else _sim(plant, model=DAHL)
    if fmodel == "lugre":
        sim = _sim(plant, model=LUGRE)
    prob = BoundProblem(sim, EXC, 4.0, 1.0)
    c = _walk(prob, 3, 4.0, start=8.0, hi=20.0)  # steps beyond the motor's reach too
    w = prob.replay(c)
    assert np.max(np.abs(w["h"])) < 0.055  # 5 mm off the stops: softplus e^-25 of w
    assert np.sqrt(prob.model_aw2(c)) == pytest.approx(a_w(w["zs_acc"], prob.fs_hz), rel=1e-9)
    # the motor the model runs is the simulated seat's
    np.testing.assert_allclose(prob._re[prob.w0 : prob.w1], w["re_ohm"], atol=1e-12)


def test_bound_beats_best_fixed_and_two_starts_agree() -> None:
    res = compute_bound(
        _sim("simplified", False, 1e5), EXC, 3.0, 1.0, params=BoundParams(maxiter=120)
    )
    assert res.bound_aw <= res.best_fixed_aw
    assert res.gain_pct < -15.0  # the issue measured -27 % over 65 s
    assert res.friction == "no friction" and res.to_dict()["friction"] == "no friction"
    assert len(res.starts) == 2
    assert res.starts_spread_pct < 1.0
    for s in res.starts:
        assert s.model_aw == pytest.approx(s.true_aw, rel=1e-6)


def test_bound_respects_range_and_rate_limit() -> None:
    sim = _sim("simplified", False, 600.0)
    res = compute_bound(sim, EXC, 3.0, 1.0, params=BoundParams(maxiter=80))
    assert res.bound_aw < res.best_fixed_aw
    prob = BoundProblem(sim, EXC, 3.0, 1.0)
    rate = sim.rheostat.rate_limit_deg_s / sim.rheostat.deg_per_ohm  # Ohm/s
    for s in res.starts:
        assert np.all(s.commands_ohm >= sim.rheostat.r_min_ohm)
        assert np.all(s.commands_ohm <= sim.rheostat.r_max_ohm)
        assert s.max_rate_excess_ohm < 1.0  # the penalty keeps commands near reach (3 Ohm)
        re = prob.replay(s.commands_ohm)["re_ohm"]  # what the true rheostat did
        assert np.max(np.abs(np.diff(re))) <= rate * sim.dt_s * (1 + 1e-9)
        assert re.min() >= sim.rheostat.r_min_ohm and re.max() <= sim.rheostat.r_max_ohm
        assert prob.true_aw(s.commands_ohm) == pytest.approx(s.true_aw, rel=1e-12)


def test_bound_with_friction_is_never_worse_than_best_fixed() -> None:
    res = compute_bound(_sim("integrated", True), EXC, 2.0, 0.5, params=BoundParams(maxiter=20))
    assert res.bound_aw <= res.best_fixed_aw
    if res.bound_aw == res.best_fixed_aw:
        assert "best fixed" in res.bound_from


def test_unknown_start_is_rejected() -> None:
    with pytest.raises(BoundError, match="unknown start"):
        compute_bound(_sim("simplified", False), EXC, 1.0, 0.0, starts=("nowhere",))


@pytest.mark.parametrize(
    ("duration", "settle", "period", "match"),
    [
        (0.001, 5.0, 0.01, r"duration 0\.001 s is shorter than one control period \(0\.01 s\)"),
        (0.0, 5.0, 0.01, "duration must be a positive number"),
        (math.nan, 5.0, 0.01, "duration must be a positive number"),
        (math.inf, 5.0, 0.01, "duration must be a positive number"),
        (60.0, -1.0, 0.01, "settling time must be 0 s or more"),
        (60.0, math.nan, 0.01, "settling time"),
        (1e5, 5.0, 0.01, r"longer than 600 s \(BoundParams\.max_record_s"),
        (60.0, 5.0, 0.0105, "not a whole number of 0.001 s plant steps"),
        (60.0, 5.0, 0.0, "control period must be a positive number"),
    ],
)
def test_records_the_bound_cannot_handle_are_refused_in_one_line(
    duration: float, settle: float, period: float, match: str
) -> None:
    with pytest.raises(BoundError, match=match):
        BoundProblem(_sim("simplified", False), EXC, duration, settle, period)
    with pytest.raises(BoundError, match=match):
        compute_bound(_sim("simplified", False), EXC, duration, settle, period)


def test_bound_command_refuses_a_too_short_duration_with_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from regenctl.cli import main

    # the command line checks --duration itself; the library refuses it too (above)
    assert main(["bound", "--plant", "simplified", "--duration", "0.001", "--maxiter", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "0.001 s is shorter than one control period (0.01 s)" in err[0]
    assert main(["evaluate", "--duration", "0.001", "--bound", "--controllers", "fixed:0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "0.001 s is shorter than one control period" in err[0]
    # a record too long for the bound, which the command line lets through: before any run
    argv = ["evaluate", "--duration", "3600", "--bound", "--controllers", "fixed:0"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --bound: the record of 5 s settling")


def test_captured_share_of_the_bound() -> None:
    assert captured_pct(0.45, 0.5, 0.4) == pytest.approx(50.0)
    assert captured_pct(0.5, 0.5, 0.4) == 0.0
    assert captured_pct(0.55, 0.5, 0.4) == pytest.approx(-50.0)
    assert np.isnan(captured_pct(0.45, 0.5, 0.5))


def test_sim_for_replaces_friction_rate_and_plant() -> None:
    lugre = _sim("simplified", model=LUGRE)
    sim = sim_for(lugre, plant="simplified", no_friction=True, rate_limit_deg_s=123.0)
    assert sim.plant == "simplified"
    assert sim.simplified.f0_n == 0.0
    assert sim.simplified.friction == FrictionParams()  # no LuGre viscous term left either
    assert sim.integrated.f0_n == SimSeatParams().integrated.f0_n
    assert sim.rheostat.rate_limit_deg_s == 123.0
    assert dataclasses.replace(sim, plant="integrated").integrated.f0_n > 0


def test_evaluate_with_the_bound_adds_its_row_and_the_captured_shares(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from regenctl.runtime import app
    from regenctl.runtime.config import load_config
    from regenctl.studies.bound import optimum as bound_module

    # fewer iterations than the default 2000 (the record is 3 s)
    monkeypatch.setattr(bound_module, "BoundParams", lambda: BoundParams(maxiter=30))

    cfg = app.with_overrides(load_config(None), plant="simplified", seed=STANDARD_SEED)
    cfg = dataclasses.replace(
        cfg, hal=cfg.hal.with_section("sim", sim_for(cfg.hal.sim, no_friction=True))
    )
    result = bound_module.evaluate_with_bound(cfg, EXC, ["fixed:0", "fixed:5"], 1.5, settle_s=0.5)
    assert list(result.runs) == ["fixed:0", "fixed:5", "bound"]
    extra = result.to_dict()["bound"]
    # no best-fixed run in the comparison: the bound's own search is the reference
    bf = extra["best_fixed_aw"]
    assert extra["best_fixed_fw_rms"] == bf
    bound = result.runs["bound"].metrics["fw_rms"]
    assert bound == pytest.approx(extra["bound_aw"], rel=1e-12)
    assert bound < bf
    assert result.labels()["bound"] == "bound"
    text = result.text()
    assert "bound: FW-RMS" in text
    for c in ("fixed:0", "fixed:5"):
        share = captured_pct(result.runs[c].metrics["fw_rms"], bf, bound)
        assert extra["captures_pct"][c] == pytest.approx(share)
        assert f"  {c}: captures {share:.0f} % of the achievable" in text
