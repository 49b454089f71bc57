"""The simplified plant (Eq. 11-14, Table 2): stiffness, damping, free decay, friction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.sim.params import EndStopParams, SimplifiedParams, SimSeatParams
from hal.sim.plant import Plant, simplified_damping, simplified_stiffness

M = 80.0


def wn_zeta(re_ohm: float, p: SimplifiedParams | None = None) -> tuple[float, float]:
    p = p or SimplifiedParams()
    k, c = simplified_stiffness(p, re_ohm), simplified_damping(p, re_ohm)
    wn = math.sqrt(k / p.mass_kg)
    return wn, c / (2.0 * p.mass_kg * wn)


def test_table2_stiffness_and_damping_at_the_rheostat_ends() -> None:
    # Computed from the fitted Table 2 numbers (exact): k(0) = 5931.8, c(0) = 825.57,
    # k(50) = k0 - 31.3, c(50) = c0 - 5.2 (the fits are not exactly k0, c0 at 50 Ohm).
    p = SimplifiedParams()
    assert simplified_stiffness(p, 0.0) == pytest.approx(4500 + 3592 / 2.345 - 99.94, rel=1e-14)
    assert simplified_damping(p, 0.0) == pytest.approx(136.16 + 4065 / 5.292 - 78.73, rel=1e-14)
    assert simplified_stiffness(p, 0.0) == pytest.approx(5931.83, abs=0.01)
    assert simplified_damping(p, 0.0) == pytest.approx(825.57, abs=0.01)
    assert simplified_stiffness(p, 50.0) - 4500 == pytest.approx(-31.32, abs=0.01)
    assert simplified_damping(p, 50.0) - 136.16 == pytest.approx(-5.21, abs=0.01)


def test_natural_frequency_and_damping_ratio_against_the_paper() -> None:
    wn50, z50 = wn_zeta(50.0)
    wn0, z0 = wn_zeta(0.0)
    # exact values of the fitted model
    assert wn50 == pytest.approx(7.4739, abs=1e-4)
    assert z50 == pytest.approx(0.10951, abs=1e-5)
    assert wn0 == pytest.approx(8.6109, abs=1e-4)
    assert z0 == pytest.approx(0.59921, abs=1e-5)
    # the paper's rounded figures (7.5 / 8.5 rad/s, 0.113 / 0.583) are within 4%: the paper
    # seems to quote k0, c0 at 50 Ohm and a slightly different fit at 0 Ohm
    assert wn50 == pytest.approx(7.5, rel=0.04)
    assert wn0 == pytest.approx(8.5, rel=0.04)
    assert z50 == pytest.approx(0.113, rel=0.04)
    assert z0 == pytest.approx(0.583, rel=0.04)


def test_stiffness_and_damping_fall_as_resistance_rises() -> None:
    p = SimplifiedParams()
    re = np.linspace(0.0, 50.0, 101)
    k = np.array([simplified_stiffness(p, r) for r in re])
    c = np.array([simplified_damping(p, r) for r in re])
    assert np.all(np.diff(k) < 0)
    assert np.all(np.diff(c) < 0)


def measured_free_decay(re_ohm: float, dt_s: float = 1e-3) -> tuple[float, float]:
    """Release from 20 mm with a still floor and no friction; return measured (wn, zeta)."""
    params = SimSeatParams(
        plant="simplified",
        dt_s=dt_s,
        simplified=SimplifiedParams(f0_n=0.0, end_stops=EndStopParams(lo_m=-0.2, hi_m=0.2)),
    )
    plant = Plant(params, h_m=0.02)
    plant.set_resistance(re_ohm)
    n = round(3.0 / dt_s)
    zero = np.zeros(n)
    out = plant.run(zero, zero, zero)
    t = np.concatenate(([0.0], out["t"]))
    h = np.concatenate(([0.02], out["h"]))
    # zero crossings (linear interpolation) are pi / wd apart
    idx = np.nonzero(np.sign(h[:-1]) * np.sign(h[1:]) < 0)[0]
    tz = t[idx] - h[idx] * (t[idx + 1] - t[idx]) / (h[idx + 1] - h[idx])
    wd = math.pi / float(np.mean(np.diff(tz[:4])))
    # successive extrema shrink by exp(-sigma pi / wd)
    ext = [float(np.max(np.abs(h[idx[k] + 1 : idx[k + 1] + 1]))) for k in range(2)]
    sigma = math.log(ext[0] / ext[1]) * wd / math.pi
    wn = math.hypot(wd, sigma)
    return wn, sigma / wn


@pytest.mark.parametrize("re_ohm", [0.0, 50.0])
def test_free_decay_matches_natural_frequency_and_damping_ratio(re_ohm: float) -> None:
    wn, zeta = measured_free_decay(re_ohm)
    wn_model, zeta_model = wn_zeta(re_ohm)
    assert wn == pytest.approx(wn_model, rel=0.01)
    assert zeta == pytest.approx(zeta_model, rel=0.02)


def test_friction_holds_the_seat_under_small_floor_acceleration(run_plant) -> None:
    params = SimSeatParams(plant="simplified")
    a_peak = 0.5  # m/s^2, under f0 / m = 0.75
    f = 1.5
    out, _ = run_plant(params, 50.0, 10.0, a_peak / (2 * math.pi * f) ** 2, f)
    assert np.all(out["h_dot"] == 0.0)
    assert np.all(out["h"] == 0.0)
    np.testing.assert_array_equal(out["zs_acc"], out["zv_acc"])


def test_friction_releases_above_its_threshold(run_plant) -> None:
    params = SimSeatParams(plant="simplified")
    f = 1.5
    out, _ = run_plant(params, 50.0, 10.0, 1.5 / (2 * math.pi * f) ** 2, f)
    assert np.ptp(out["h"]) > 5e-3


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"mass_kg": 0.0}, "mass_kg"),
        ({"mass_kg": math.nan}, "mass_kg"),
        ({"bk_ohm": 0.0}, "bk_ohm"),
        ({"bc_ohm": -1.0}, "bc_ohm"),
        ({"f0_n": -1.0}, "f0_n"),
        ({"ak": math.inf}, "ak"),
        ({"ak": -20000.0}, "stiffness k"),  # k(0) = 4500 - 8529 - 100 < 0
        ({"ck_npm": -5000.0}, "stiffness k"),  # k(inf) = k0 + ck < 0
        ({"cc_nspm": -200.0}, "damping c"),  # c(inf) = c0 + cc < 0
        ({"ac": -5000.0}, "damping c"),  # c(0) < 0
    ],
)
def test_simplified_params_reject_impossible_values(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SimplifiedParams(**kw)


def test_simplified_params_accept_table2() -> None:
    p = SimplifiedParams()
    assert simplified_damping(p, 1e9) > 0.0
    assert simplified_stiffness(p, 1e9) > 0.0
