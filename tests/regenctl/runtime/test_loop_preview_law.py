"""The preview law in the loop on the simulated seat when its preview channel fails mid-run
(``hal.sim.faults.preview``): the law falls back by itself to the plan law (command for
command), the loop counts the channel's fault (``aux_channel``) and never fails safe for it,
and the run's comfort is no worse than the plan law's without any preview."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from hal.sim.excitation import parse_scenario
from hal.sim.params import ChannelFaultParams, PreviewParams
from regenctl.runtime import app
from regenctl.runtime.config import Config
from regenctl.runtime.control.laws.lq import LQParams
from regenctl.runtime.control.laws.preview import PreviewLawParams
from regenctl.runtime.control.lq import PlannedLQLaw
from regenctl.runtime.control.preview import PreviewPlanLaw
from regenctl.studies.evaluation.compare import STANDARD_RANDOM_SCENARIO
from regenctl.studies.evaluation.runs import iso_metrics

LEAD_S = 0.2
PERIOD_S = 0.01


class Shadowed(PreviewPlanLaw):
    """The preview law, asking its fallback plan law (same design, horizon and tau) the same
    question every cycle: (time, the preview law's command, the plan law's, fell back)."""

    def __init__(self, params: PreviewLawParams, model: Any, period_s: float) -> None:
        super().__init__(params, model, period_s)
        plan = PlannedLQLaw(
            LQParams(
                q_defl=params.q_defl,
                rho=params.rho,
                horizon=params.horizon,
                friction_n=params.friction_n,
                floor_tau_s=params.floor_tau_s,
            ),
            model,
            period_s,
        )
        object.__setattr__(self, "shadow", plan)
        object.__setattr__(self, "calls", [])

    def resistance(self, x1_m, x2_mps, h_dot_mps, re_now_ohm, step_ohm):  # type: ignore[override]
        got = self._floor.ahead(self._now, self._n_pv, self._pv_params.smooth)
        fell_back = got is None or got[2] < self._ahead  # covers fewer than the planned periods
        a = super().resistance(x1_m, x2_mps, h_dot_mps, re_now_ohm, step_ohm)
        b = self.shadow.resistance(x1_m, x2_mps, h_dot_mps, re_now_ohm, step_ohm)
        self.calls.append((self._now, a, b, fell_back))
        return a


def seat(preview: bool, fault: str = "none", start_s: float = 0.0) -> Config:
    """The simplified frictionless seat (the law's defaults are tuned for it), standard road
    seed 2; with the preview channel at LEAD_S failing with ``fault`` from ``start_s``."""
    cfg = app.with_overrides(Config(), plant="simplified", seed=2)
    sim = cfg.hal.sim
    sim = dataclasses.replace(sim, simplified=dataclasses.replace(sim.simplified, f0_n=0.0))
    if preview:
        faults = dataclasses.replace(
            sim.faults, preview=ChannelFaultParams(mode=fault, start_s=start_s)
        )
        sim = dataclasses.replace(
            sim, preview=PreviewParams(enabled=True, lead_s=LEAD_S), faults=faults
        )
    return dataclasses.replace(cfg, hal=cfg.hal.with_section("sim", sim))


def run(cfg: Config, duration_s: float, law: Any = None, spec: str | None = None, mp=None):
    if law is not None:
        mp.setattr(app, "build_law", lambda cfg, spec=None: law)
    exc = parse_scenario(STANDARD_RANDOM_SCENARIO)
    res = app.simulate(cfg, duration_s=duration_s, excitation=exc, controller_spec=spec)
    if law is not None:
        mp.undo()
    truth = res.truth
    keep = truth["t"] >= 1.0  # after the first second (the estimator's settling)
    fw = iso_metrics({k: v[keep] for k, v in truth.items()})["fw_rms_seat_acc"]
    return res, fw


def check_fallback(law: Shadowed, start_s: float) -> None:
    calls = law.calls
    assert len(calls) >= 0.99 * calls[-1][0] / PERIOD_S
    before = [(a, b) for t, a, b, _ in calls if 0.5 <= t < start_s]
    assert sum(a != b for a, b in before) > 0.3 * len(before)  # the preview was used
    # the values received before the fault still cover the next lead seconds; after them
    # the law is the plan law, command for command
    for t, a, b, fell_back in calls:
        if t >= start_s + LEAD_S + 2 * PERIOD_S:
            assert fell_back, t
        if fell_back:
            assert a == b, t
    assert law.filter_state == law.shadow.filter_state


def test_a_preview_gone_nan_mid_run_falls_back_to_plan_and_costs_no_comfort(monkeypatch) -> None:
    start_s, dur = 2.0, 4.0
    cfg = seat(True, "nan", start_s)
    law = Shadowed(PreviewLawParams(), cfg.control.model, cfg.period_s)
    res, fw_preview = run(cfg, dur, law=law, mp=monkeypatch)
    check_fallback(law, start_s)
    cycles_faulty = round((dur - start_s) / PERIOD_S)
    assert res.loop.faults.get("aux_channel", 0) == pytest.approx(cycles_faulty, abs=2)
    assert res.loop.fail_safe_cycles == 0
    p = law.preview_params
    plan = f"plan:q={p.q_defl},rho={p.rho},horizon={p.horizon},tau={p.floor_tau_s}"
    res_plan, fw_plan = run(seat(False), dur, spec=plan)
    assert res_plan.loop.fail_safe_cycles == 0
    # 0.4025 against 0.4137 m/s^2 (seed 2, over 1-4 s): the second with a preview won, the
    # two without lost nothing (the 60 s figures: benchmarks/bench_preview.py stale)
    assert fw_preview < fw_plan


def test_a_frozen_preview_is_stale_and_falls_back_the_same_way(monkeypatch) -> None:
    start_s = 1.5
    cfg = seat(True, "freeze", start_s)
    law = Shadowed(PreviewLawParams(), cfg.control.model, cfg.period_s)
    res, _ = run(cfg, 3.0, law=law, mp=monkeypatch)
    check_fallback(law, start_s)
    assert res.loop.faults.get("aux_channel", 0) == pytest.approx(150, abs=2)
    assert res.loop.fail_safe_cycles == 0
    assert np.isfinite([a for _, a, _, _ in law.calls]).all()
