"""H-infinity synthesis of Eq. 20 and its independent check (regenctl.studies.design.hinf)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from regenctl.runtime.config import load_config
from regenctl.runtime.control.model import SeatModel
from regenctl.studies.design import hinf

ROOT = Path(__file__).resolve().parents[4]
SIM_YAML = ROOT / "config" / "sim.yaml"
PAPER_K = (4600.0, -600.0)


def test_default_config_design_is_stabilising_and_its_gamma_is_confirmed() -> None:
    model = load_config(SIM_YAML).control.model
    d = hinf.synthesize(model, alpha=10.0, gain_bound=5000.0)
    assert d.check.stable
    assert all(p.real < 0 for p in d.check.poles)
    assert d.gain_norm <= 5000.0 * (1 + 1e-6)
    # the certificate holds: the independent norm is at most the solver's gamma ...
    assert d.check.hinf_norm <= d.gamma * (1 + hinf.GAMMA_RTOL)
    # ... and not far below it (the gain-bound LMI is conservative, but only a little here)
    assert d.check.hinf_norm > 0.95 * d.gamma
    assert d.agrees
    # the frequency sweep and the Hamiltonian bisection agree
    assert d.check.sweep_peak == pytest.approx(d.check.hinf_norm, rel=1e-4)


def test_paper_gain_is_linearly_unstable_with_a_slow_pole_near_plus_0_13() -> None:
    c = hinf.check_gains(SeatModel(), 10.0, PAPER_K)
    assert not c.stable
    assert math.isinf(c.hinf_norm)
    unstable = [p for p in c.poles if p.real > 0]
    assert len(unstable) == 1
    assert unstable[0].real == pytest.approx(0.1339, abs=1e-3)
    text = c.unstable_warning(SeatModel())
    assert "+0.1339" in text
    assert "would cancel the spring" in text
    assert "dissipat" in text and "passive" in text


def test_stable_gain_has_no_warning() -> None:
    c = hinf.check_gains(SeatModel(), 10.0, (1000.0, -300.0))
    assert c.stable
    assert c.unstable_warning(SeatModel()) == ""


def _second_order(zeta: float, wn: float) -> hinf.ClosedLoop:
    a = np.array([[0.0, 1.0], [-(wn**2), -2 * zeta * wn]])
    return hinf.ClosedLoop(a, np.array([[0.0], [wn**2]]), np.array([[1.0, 0.0]]), np.zeros((1, 1)))


@pytest.mark.parametrize("zeta", [0.05, 0.2, 0.5])
def test_hamiltonian_norm_matches_the_resonance_peak(zeta: float) -> None:
    # wn^2 / (s^2 + 2 zeta wn s + wn^2) peaks at 1 / (2 zeta sqrt(1 - zeta^2))
    cl = _second_order(zeta, 7.5)
    exact = 1.0 / (2 * zeta * math.sqrt(1 - zeta**2))
    assert hinf.hinf_norm(cl) == pytest.approx(exact, rel=1e-7)


def test_hamiltonian_norm_with_feedthrough_above_the_dynamics() -> None:
    # G = 1 / (s + 1) + 3: |G| is largest at w = 0 (4), D alone gives 3
    cl = hinf.ClosedLoop(
        np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[3.0]])
    )
    assert hinf.hinf_norm(cl) == pytest.approx(4.0, rel=1e-7)


def test_gamma_cannot_go_below_the_feedthrough_floor() -> None:
    floor = hinf.gamma_floor(SeatModel(), 10.0)
    assert floor == pytest.approx(1.702, abs=1e-3)
    with pytest.raises(hinf.DesignError, match="not reachable"):
        hinf.synthesize(SeatModel(), 10.0, gamma=1.5)


def test_pure_gamma_minimisation_drives_the_gain_huge() -> None:
    d = hinf.synthesize(SeatModel(), 10.0)
    assert d.ill_conditioned
    assert d.gain_norm > 1e6
    bounded = hinf.synthesize(SeatModel(), 10.0, gain_bound=5000.0)
    assert not bounded.ill_conditioned
    assert bounded.gamma > d.gamma  # the bound costs attenuation


def test_fixed_gamma_is_certified_with_a_small_gain() -> None:
    d = hinf.synthesize(SeatModel(), 10.0, gamma=8.0)
    assert d.gamma == 8.0
    assert d.check.stable
    assert d.check.hinf_norm <= 8.0 * (1 + hinf.GAMMA_RTOL)
    # a looser gamma needs less gain
    looser = hinf.synthesize(SeatModel(), 10.0, gamma=12.0)
    assert looser.gain_norm < d.gain_norm


def test_too_tight_a_gain_bound_with_fixed_gamma_is_infeasible() -> None:
    with pytest.raises(hinf.DesignError, match="infeasible"):
        hinf.synthesize(SeatModel(), 10.0, gamma=4.0, gain_bound=100.0)


def test_a_gamma_below_the_independent_norm_is_a_disagreement() -> None:
    d = hinf.synthesize(SeatModel(), 10.0, gain_bound=5000.0)
    tampered = dataclasses.replace(d, gamma=0.9 * d.check.hinf_norm)
    assert not tampered.agrees


def test_bad_alpha_is_rejected() -> None:
    with pytest.raises(hinf.DesignError):
        hinf.synthesize(SeatModel(), 0.0)
