"""The preview law: the floor ahead it keeps, its plan over it, and its fallback to ``plan``."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hal.base import CHANNEL_INDEX, Health, Preview, Sample
from regenctl.runtime.control import laws
from regenctl.runtime.control.laws import parse_controller
from regenctl.runtime.control.laws.lq import LQParams
from regenctl.runtime.control.laws.preview import PreviewLawParams
from regenctl.runtime.control.lq import PlannedLQLaw
from regenctl.runtime.control.preview import FloorAhead, PreviewPlanLaw

OK = tuple(Health.OK for _ in CHANNEL_INDEX)
T = 0.01


def floor(t: float) -> float:
    """A floor velocity to preview, m/s."""
    return 0.08 * math.sin(2 * math.pi * 2.3 * t) + 0.03 * math.sin(2 * math.pi * 7.1 * t)


def sample(t: float, preview: Preview | None, h: float = 0.0) -> Sample:
    return Sample(t, h, 0.0, 0.0, 0.0, 0.0, 50.0, OK, preview)


def the_plan_of(law: PreviewPlanLaw) -> PlannedLQLaw:
    """The plan law the preview law falls back to (same design, horizon and tau)."""
    p = law.preview_params
    return PlannedLQLaw(
        LQParams(
            q_defl=p.q_defl,
            rho=p.rho,
            horizon=p.horizon,
            friction_n=p.friction_n,
            floor_tau_s=p.floor_tau_s,
        ),
        law.model,
        law.period_s,
    )


# --- the floor ahead ------------------------------------------------------------------------
def test_the_floor_ahead_is_the_previews_by_the_time_they_are_for() -> None:
    ahead = FloorAhead(T)
    for k in range(30):
        t = k * T
        assert ahead.add(t, Preview(floor(t + 0.2), 0.2))
    now = 29 * T
    v, v_now, known = ahead.ahead(now, 40)
    assert known == 20  # 0.2 s of values, one a period
    mid = now + (np.arange(20) + 0.5) * T
    lin = np.interp(mid, [k * T + 0.2 for k in range(30)], [floor(k * T + 0.2) for k in range(30)])
    np.testing.assert_allclose(v, lin)
    assert v_now == pytest.approx(floor(now), abs=1e-12)  # the value received 0.2 s ago
    assert len(ahead) <= 22  # the past is forgotten


@pytest.mark.parametrize(
    "bad",
    [
        Preview(0.1, 0.2, Health.STALE),
        Preview(0.1, 0.2, Health.INVALID),
        Preview(math.nan, 0.2),
        Preview(math.inf, 0.2),
        Preview(0.1, math.nan),
        Preview(0.1, -0.01),
        Preview(0.1, 2.5),
        None,
    ],
)
def test_a_preview_that_is_not_ok_or_not_a_number_is_not_kept(bad) -> None:
    ahead = FloorAhead(T)
    assert not ahead.add(0.0, bad)
    assert ahead.ahead(0.0, 10) is None


def test_a_newer_value_for_an_earlier_time_replaces_what_was_kept_from_there() -> None:
    ahead = FloorAhead(T)
    for k in range(10):
        ahead.add(k * T, Preview(1.0, 0.3))
    ahead.add(10 * T, Preview(-1.0, 0.1))  # the lead shrank: the road ahead was re-measured
    v, _, known = ahead.ahead(10 * T, 40)
    assert known == 10
    assert v[-1] == pytest.approx(-1.0)


def test_the_clock_going_back_forgets_everything() -> None:
    ahead = FloorAhead(T)
    for k in range(10):
        ahead.add(5.0 + k * T, Preview(1.0, 0.1))
    ahead.add(0.0, None)
    assert len(ahead) == 0


def test_memory_is_bounded_whatever_the_rate_of_samples() -> None:
    ahead = FloorAhead(T, max_lead_s=0.5)
    for k in range(100_000):
        ahead.add(k * 1e-6, Preview(0.0, 0.5 - k * 1e-6 / 2))  # many, all still ahead
    assert len(ahead) <= 4 * (50 + 2)


# --- the law ----------------------------------------------------------------------------------
def test_the_law_is_in_the_registry_with_its_own_section_and_forms() -> None:
    assert "preview" in laws.names()
    law = parse_controller("preview:q=500,rho=0.01,ahead=5,preview=0.2")
    assert isinstance(law, PreviewPlanLaw) and law.observes_sample and law.plans_resistance
    p = law.preview_params
    assert (p.q_defl, p.rho, p.ahead_periods, p.preview_s) == (500.0, 0.01, 5, 0.2)
    assert parse_controller(law.spec()) == law
    assert laws.kind("preview").prefix == "control.preview"


@pytest.mark.parametrize(
    ("form", "match"),
    [
        ("preview:ahead=0", "ahead_periods"),
        ("preview:ahead=2.5", "whole number"),
        ("preview:preview=3", "preview_s"),
        ("preview:preview=0", "preview_s"),
        ("preview:rho=0", "rho"),
        ("preview:q=-1", "q_defl"),
        ("preview:lead=0.1", "expected key=value"),
    ],
)
def test_a_bad_form_is_one_clear_error(form: str, match: str) -> None:
    from regenctl.runtime.control.model import SeatModel

    with pytest.raises(ValueError, match=match) as err:
        laws.from_spec(form, SeatModel(), T)
    assert "\n" not in str(err.value)


def test_bad_config_values_name_the_file_and_key(tmp_path) -> None:
    from regenctl.runtime.config import ConfigError, load_config

    for text, key in (
        ("control:\n  preview: {preview_s: 5}\n", "control.preview.preview_s"),
        ("control:\n  preview: {ahead_periods: 1.5}\n", "control.preview.ahead_periods"),
        ("control:\n  preview: {lead_s: 0.1}\n", "control.preview.lead_s"),
        ("hal:\n  sim:\n    preview: {lead_s: -1}\n", "hal.sim.preview.lead_s"),
        ("hal:\n  sim:\n    faults: {preview: {mode: stuck}}\n", "hal.sim.faults.preview.mode"),
    ):
        path = tmp_path / "bad.yaml"
        path.write_text(text)
        with pytest.raises(ConfigError) as err:
            load_config(path)
        assert str(err.value).startswith(f"{path}: {key}: "), str(err.value)
        assert "\n" not in str(err.value)


def test_without_a_preview_it_is_the_plan_law_cycle_for_cycle() -> None:
    law = PreviewPlanLaw(PreviewLawParams(horizon=9, floor_tau_s=0.15))
    plan = the_plan_of(law)
    rng = np.random.default_rng(3)
    for k in range(300):
        x1, x2, hd = rng.normal(0, 0.02), rng.normal(0, 0.2), rng.normal(0, 0.2)
        r0 = float(rng.uniform(0, 50))
        stale = Preview(floor(k * T), 0.1, Health.STALE) if k % 2 else None
        law.observe(sample(k * T, stale))
        assert law.resistance(x1, x2, hd, r0, 7.5) == plan.resistance(x1, x2, hd, r0, 7.5)
    assert law.filter_state == plan.filter_state


def test_a_preview_changes_the_plan_and_after_a_lead_of_staleness_it_is_plan_again() -> None:
    law = PreviewPlanLaw(PreviewLawParams(preview_s=0.2))
    plan = the_plan_of(law)
    rng = np.random.default_rng(5)
    differ = same_after = 0
    for k in range(400):
        t = k * T
        healthy = k < 200
        pv = Preview(floor(t + 0.2), 0.2, Health.OK if healthy else Health.STALE)
        law.observe(sample(t, pv))
        x1, x2, hd = rng.normal(0, 0.02), rng.normal(0, 0.2), rng.normal(0, 0.2)
        r0 = float(rng.uniform(0, 50))
        a = law.resistance(x1, x2, hd, r0, 7.5)
        b = plan.resistance(x1, x2, hd, r0, 7.5)
        assert 0.0 <= a <= 50.0 and abs(a - r0) <= 7.5 + 1e-9
        if 30 <= k < 200:
            differ += a != b
        if k >= 200 + 21:  # the values received before the fault are all in the past
            same_after += a == b
    assert differ > 50
    assert same_after == 400 - 221


@pytest.mark.parametrize("lead", [0.03, 0.07])
def test_a_preview_shorter_than_the_planned_periods_is_not_used(lead: float) -> None:
    law = PreviewPlanLaw(PreviewLawParams(ahead_periods=8))
    plan = the_plan_of(law)
    rng = np.random.default_rng(9)
    for k in range(100):
        law.observe(sample(k * T, Preview(floor(k * T + lead), lead)))
        x1, x2, hd = rng.normal(0, 0.02), rng.normal(0, 0.2), rng.normal(0, 0.2)
        r0 = float(rng.uniform(0, 50))
        assert law.resistance(x1, x2, hd, r0, 7.5) == plan.resistance(x1, x2, hd, r0, 7.5)


def test_reset_forgets_the_floor_ahead() -> None:
    law = PreviewPlanLaw()
    plan = the_plan_of(law)
    for k in range(50):
        law.observe(sample(k * T, Preview(0.1, 0.3)))
    law.reset()
    law.observe(sample(0.5, None))
    assert law.resistance(0.01, 0.1, 0.05, 20.0, 7.5) == plan.resistance(0.01, 0.1, 0.05, 20.0, 7.5)


def test_the_controller_hands_it_every_sample_also_on_fail_safe_cycles() -> None:
    from regenctl.runtime.control.controller import Controller
    from regenctl.runtime.control.estimator import EstimatorParams
    from regenctl.runtime.control.model import SeatModel

    law = PreviewPlanLaw()
    c = Controller(law, SeatModel(), EstimatorParams(), T, 1500.0)
    bad = tuple(Health.STALE for _ in CHANNEL_INDEX)
    for k in range(30):
        s = sample(k * T, Preview(floor(k * T + 0.3), 0.3))
        if k < 20:
            c.fail_safe(dataclasses.replace(s, health=bad))
        else:
            c.step(s)
    assert len(law._floor) >= 29  # the values of the fail-safe cycles were kept too


def test_a_preview_law_on_a_simulated_seat_without_preview_is_warned(tmp_path) -> None:
    from regenctl.runtime.config import load_config

    path = tmp_path / "w.yaml"
    path.write_text("control:\n  law: preview\n")
    assert any("hal.sim.preview.enabled is false" in w for w in load_config(path).warnings())
    path.write_text("control:\n  law: preview\nhal:\n  sim:\n    preview: {enabled: true}\n")
    assert load_config(path).warnings() == []


def test_the_switching_trajectories_follow_the_rheostat() -> None:
    law = PreviewPlanLaw()
    r = law._trajectories_ahead(20.0, 7.5)
    assert r.shape == (12 + 2 * 11 * 6, 8)
    steps = np.diff(np.concatenate((np.full((len(r), 1), 20.0), r), axis=1), axis=1)
    assert np.all(np.abs(steps) <= 7.5 + 1e-9)
    assert np.all((r >= 0.0) & (r <= 50.0))
    assert len({tuple(row) for row in np.round(r, 9)}) > 80  # mostly different plans


def test_the_values_preview_term_is_the_lq_value_with_a_known_floor() -> None:
    """s of x'Px + 2 x's is the linear term of the exact cost-to-go with the floor w_0..w_M-1
    known (the optimal unconstrained inputs over M periods, then the LQ value x_M'P x_M)."""
    law = PreviewPlanLaw(PreviewLawParams(preview_s=0.2))
    d = law.design
    a, b, g, q, nd, r, p = d.phi, d.gam, d.gam_w, d.qd, d.nd, d.rd, d.p
    n, m = len(b), 20
    w = np.random.default_rng(1).normal(0.0, 0.1, m)

    def value(x0: np.ndarray) -> float:
        xs, su = [x0], [np.zeros((n, m))]  # x_k = xs[k] + su[k] @ u
        for k in range(m):
            nxt = a @ su[-1]
            nxt[:, k] += b
            xs.append(a @ xs[-1] + g * w[k])
            su.append(nxt)
        h, f, c = np.zeros((m, m)), np.zeros(m), 0.0
        for k in range(m + 1):
            wq = p if k == m else q
            h += su[k].T @ wq @ su[k]
            f += su[k].T @ wq @ xs[k]
            c += xs[k] @ wq @ xs[k]
            if k < m:
                e = np.eye(m)[k]
                h += np.outer(su[k].T @ nd, e) + np.outer(e, su[k].T @ nd) + r * np.outer(e, e)
                f += e * (nd @ xs[k])
        return c - f @ np.linalg.solve(h, f)

    eye = np.eye(n)
    s_true = np.array([(value(eye[i]) - value(-eye[i])) / 4.0 for i in range(n)])
    np.testing.assert_allclose(law._sv[:, :m] @ w, s_true, rtol=1e-6, atol=1e-9 * abs(s_true).max())
