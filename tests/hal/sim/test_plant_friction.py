"""Friction models of both plants (``hal.sim.params.FrictionParams``): Coulomb, Dahl, LuGre.

References are analytic, not taken from the kernels: a Dahl bristle driven over a stroke 2 A
back and forth settles to the loop z(x) = zs + (-z* - zs) e^(-x / zs) with z* = zs tanh(A / zs),
so its work per cycle is 4 f0 (A - zs tanh(A / zs)), i.e. (1 - (x_ps / A) tanh(A / x_ps)) of
Coulomb's 4 f0 A (0.95 / 0.90 / 0.75 at x_ps 1 / 2 / 5 mm and A = 20 mm, the issue's Fig. 7
figures; about (A / x_ps)^2 / 3 for a stroke well inside the pre-sliding range).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.params import ConfigError, build
from hal.sim.params import FrictionParams, IntegratedParams, SimplifiedParams, SimSeatParams
from hal.sim.plant import (
    _bristle_solve,
    bristle_after,
    equivalent_damping,
    imposed_deflection,
    lambert_w0_exp,
)

DAHL_2MM = FrictionParams(model="dahl", presliding_m=0.002)


def _seat(plant: str, friction: FrictionParams, **kw: float) -> SimSeatParams:
    base = SimSeatParams(plant=plant)
    section = dataclasses.replace(getattr(base, plant), friction=friction, **kw)
    return dataclasses.replace(base, **{plant: section})


def _floor(seconds: float, seed: int = 7) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random floor (band-limited noise, about 1.1 m/s^2 RMS) at 1 kHz, independent of the
    excitation module: samples 0 .. n."""
    rng = np.random.default_rng(seed)
    n = round(seconds * 1000)
    spec = rng.normal(size=n // 2 + 1) + 1j * rng.normal(size=n // 2 + 1)
    f = np.fft.rfftfreq(n + 1, 1e-3)[: n // 2 + 1]
    spec *= (f > 0.5) & (f < 12.0)
    acc = np.fft.irfft(spec, n + 1)
    acc *= 1.1 / acc.std()
    vel = np.cumsum(acc) * 1e-3
    vel -= vel.mean()
    pos = np.cumsum(vel) * 1e-3
    return pos - pos.mean(), vel, acc


def _weighted_rms(x: np.ndarray) -> float:
    from regenctl.studies.evaluation.iso2631 import a_w

    return a_w(x, 1000.0)


def _run(plant: str, friction: FrictionParams, re_ohm: float, seconds: float = 20.0):
    from hal.sim.plant import Plant

    zv, vv, av = _floor(seconds)
    p = Plant(_seat(plant, friction), zv_acc0=float(av[0]))
    p.set_resistance(re_ohm)
    return p.run(zv[1:], vv[1:], av[1:])


def _dahl_loop_share(amplitude_m: float, x_ps: float) -> float:
    u = amplitude_m / x_ps
    return 1.0 - math.tanh(u) / u


# --- reductions ----------------------------------------------------------------------------------
@pytest.mark.parametrize("plant", ["integrated", "simplified"])
@pytest.mark.parametrize("re_ohm", [0.0, 50.0])
def test_dahl_with_vanishing_presliding_is_coulomb(plant: str, re_ohm: float) -> None:
    coulomb = _run(plant, FrictionParams(), re_ohm)
    dahl = _run(plant, FrictionParams(model="dahl", presliding_m=1e-8), re_ohm)
    a_c = _weighted_rms(coulomb["zs_acc"][2000:])
    a_d = _weighted_rms(dahl["zs_acc"][2000:])
    assert a_d == pytest.approx(a_c, rel=5e-4)
    assert np.mean(coulomb["h_dot"] == 0.0) > 0.05  # the Coulomb seat does stick here
    assert np.abs(dahl["h"] - coulomb["h"]).max() < 2e-5


@pytest.mark.parametrize("plant", ["integrated", "simplified"])
def test_lugre_without_its_extra_terms_is_dahl_exactly(plant: str) -> None:
    dahl = _run(plant, DAHL_2MM, 20.0, 5.0)
    lugre = _run(plant, dataclasses.replace(DAHL_2MM, model="lugre"), 20.0, 5.0)
    for name in ("h", "h_dot", "zs_acc", "friction_force"):
        np.testing.assert_array_equal(lugre[name], dahl[name])


def test_coulomb_is_the_default_and_dahl_changes_the_seat() -> None:
    assert SimSeatParams().integrated.friction.model == "coulomb"
    coulomb = _run("integrated", FrictionParams(), 50.0, 5.0)
    dahl = _run("integrated", DAHL_2MM, 50.0, 5.0)
    assert np.mean(coulomb["h_dot"] == 0.0) > 0.05
    assert np.mean(dahl["h_dot"] == 0.0) < 0.01  # pre-sliding: the seat never locks
    assert np.abs(dahl["friction_force"]).max() <= 60.0 * (1 + 1e-9)


# --- the Fig. 7 loops ----------------------------------------------------------------------------
@pytest.mark.parametrize("x_ps", [0.001, 0.002, 0.005])
@pytest.mark.parametrize("re_ohm", [0.0, 50.0])
def test_fig7_friction_loop_is_the_analytic_dahl_share(x_ps: float, re_ohm: float) -> None:
    a, f = 0.02, 2.0
    p = IntegratedParams(friction=FrictionParams(model="dahl", presliding_m=x_ps))
    r = imposed_deflection(p, re_ohm, a, f, cycles=3)
    c_fric = equivalent_damping(r["t"], r["h"], r["friction_force"], f, a)
    c_coulomb = 4 * p.f0_n / (math.pi * a * 2 * math.pi * f)
    assert c_fric / c_coulomb == pytest.approx(_dahl_loop_share(a, x_ps), rel=2e-3)
    # the total loop is the frictionless one plus that friction part
    r0 = imposed_deflection(dataclasses.replace(p, f0_n=0.0), re_ohm, a, f, cycles=3)
    c_total = equivalent_damping(r["t"], r["h"], r["force"], f, a)
    c_none = equivalent_damping(r0["t"], r0["h"], r0["force"], f, a)
    assert c_total - c_none == pytest.approx(c_fric, rel=1e-6)


@pytest.mark.parametrize("amplitude_m", [0.0005, 0.001, 0.002, 0.005, 0.02])
def test_small_strokes_show_the_presliding_and_20mm_barely_does(amplitude_m: float) -> None:
    # inside the pre-sliding range the bristle forgets its start slowly (by e^(-2 A / x_ps) per
    # half cycle): 6 cycles, the first 4 skipped
    p = IntegratedParams(friction=DAHL_2MM)
    r = imposed_deflection(p, 50.0, amplitude_m, 2.0, cycles=6)
    c_fric = equivalent_damping(r["t"], r["h"], r["friction_force"], 2.0, amplitude_m, 4)
    share = c_fric / (4 * p.f0_n / (math.pi * amplitude_m * 4 * math.pi))
    assert share == pytest.approx(_dahl_loop_share(amplitude_m, 0.002), rel=5e-3, abs=1e-4)


def test_lugre_viscous_term_adds_its_damping_and_bristle_damping_acts_in_presliding() -> None:
    a, f = 0.0005, 2.0  # inside the pre-sliding range of 2 mm: dz/dt is about h'
    base = IntegratedParams(friction=dataclasses.replace(DAHL_2MM, model="lugre"))

    def c_fric(fr: FrictionParams, amp: float) -> float:
        r = imposed_deflection(dataclasses.replace(base, friction=fr), 50.0, amp, f, cycles=3)
        return equivalent_damping(r["t"], r["h"], r["friction_force"], f, amp)

    plain = c_fric(base.friction, a)
    viscous = c_fric(dataclasses.replace(base.friction, viscous_nspm=300.0), a)
    assert viscous - plain == pytest.approx(300.0, rel=1e-3)
    bristle = c_fric(dataclasses.replace(base.friction, bristle_damping_nspm=300.0), a)
    # dz/dt = h' (1 - sgn(h') z / x_ps): at 0.5 mm of 2 mm, sigma1 acts at about 85 % strength
    assert 0.75 * 300.0 < bristle - plain < 300.0
    # in gross sliding the bristle rate dies out: little of sigma1 is left at 20 mm
    big = c_fric(dataclasses.replace(base.friction, bristle_damping_nspm=300.0), 0.02)
    assert big - c_fric(base.friction, 0.02) < 0.2 * 300.0


def test_stribeck_break_away_is_fs_and_gross_sliding_is_f0() -> None:
    fr = FrictionParams(
        model="lugre", presliding_m=1e-4, static_n=90.0, stribeck_mps=0.005, viscous_nspm=0.0
    )
    p = IntegratedParams(friction=fr)
    slow = imposed_deflection(p, 50.0, 0.01, 0.02, cycles=1, dt_s=1e-3)  # peak rate 1.3 mm/s
    fast = imposed_deflection(p, 50.0, 0.02, 4.0, cycles=2, dt_s=1e-5)  # peak rate 0.5 m/s
    assert np.abs(slow["friction_force"]).max() == pytest.approx(90.0, rel=0.03)
    mid = (np.abs(fast["h_dot"]) > 0.3) & (fast["t"] > 0.125)  # after the first reversal
    np.testing.assert_allclose(np.abs(fast["friction_force"][mid]), 60.0, rtol=1e-3)


# --- numerics ------------------------------------------------------------------------------------
def test_lambert_w_matches_scipy_over_the_range_the_kernels_use() -> None:
    from scipy.special import lambertw

    for ln_x in np.concatenate([np.linspace(-700, 5, 400), np.geomspace(5, 1e7, 200)]):
        w = lambert_w0_exp(float(ln_x))
        ref = float(np.real(lambertw(math.exp(ln_x)))) if ln_x < 700 else None
        if ref is None:
            assert w + math.log(w) == pytest.approx(ln_x, rel=1e-14)
        else:
            assert w == pytest.approx(ref, rel=1e-13, abs=1e-300)


@settings(max_examples=300, deadline=None)
@given(
    mom=st.floats(-50.0, 50.0),
    z_frac=st.floats(-1.2, 1.0),
    log_zs=st.floats(math.log(1e-9), math.log(0.05)),
    sig1=st.sampled_from([0.0, 10.0, 3000.0]),
    c_extra=st.floats(0.0, 1000.0),
)
def test_bristle_solve_satisfies_its_momentum_balance(
    mom: float, z_frac: float, log_zs: float, sig1: float, c_extra: float
) -> None:
    dt, f0 = 1e-3, 60.0
    zs = math.exp(log_zs)
    z0 = z_frac * zs  # z0 beyond zs: a Stribeck curve just fell
    sig0 = f0 / zs
    a = 80.5 + dt * c_extra
    pz = dt * sig0 + sig1
    v = _bristle_solve(mom, a, z0, zs, pz, sig1, dt)
    z1 = bristle_after(z0, dt * v, zs)
    resid = a * v + pz * z1 - sig1 * z0 - mom
    assert math.isfinite(v)
    assert abs(resid) <= 1e-9 * (abs(mom) + pz * zs + sig1 * abs(z0) + 1e-12)
    # the root is on the side the balance at v = 0 says
    r0 = (pz - sig1) * z0
    assert v == 0.0 or math.copysign(1.0, v) == math.copysign(1.0, mom - r0)
    assert abs(z1) <= max(zs, abs(z0)) * (1 + 1e-12)


@pytest.mark.parametrize("x_ps", [1e-6, 1e-4, 0.002])
def test_stiff_bristles_do_not_chatter_at_the_1khz_step(run_plant, x_ps: float) -> None:
    # 0.85 m/s^2 peak, just above the break-away level f0 / m = 0.75 m/s^2
    params = _seat("integrated", FrictionParams(model="dahl", presliding_m=x_ps))
    f = 1.0
    out, _ = run_plant(params, 50.0, 10.0, 0.85 / (2 * math.pi * f) ** 2, f)
    fr = out["friction_force"]
    assert np.abs(fr).max() <= 60.0 * (1 + 1e-9)
    # the friction force reverses twice per cycle of the floor, never step by step
    big = np.abs(fr) > 30.0
    signs = np.sign(fr[big])
    assert int(np.sum(signs[1:] != signs[:-1])) <= 2 * 10 + 1
    assert np.all(np.isfinite(out["h"]))


def test_long_dahl_run_is_stable_and_its_bristle_stays_bounded(run_plant) -> None:
    params = _seat("integrated", DAHL_2MM)
    out, _ = run_plant(params, 0.0, 300.0, 0.03, 3.0)
    assert np.all(np.isfinite(out["h"]))
    assert np.abs(out["friction_force"]).max() <= 60.0 * (1 + 1e-9)
    h = out["h"]
    n = len(h) // 10
    assert np.abs(h[-n:]).max() == pytest.approx(np.abs(h[-2 * n : -n]).max(), rel=0.05)


# --- parameters ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"model": "stiction"}, "friction model"),
        ({"presliding_m": 0.0}, "presliding_m"),
        ({"presliding_m": math.nan}, "presliding_m"),
        ({"presliding_m": 0.5}, "presliding_m"),
        ({"bristle_damping_nspm": -1.0}, "bristle_damping_nspm"),
        ({"viscous_nspm": math.inf}, "viscous_nspm"),
        ({"static_n": -5.0}, "static_n"),
        ({"stribeck_mps": 0.0}, "stribeck_mps"),
    ],
)
def test_friction_params_reject_impossible_values(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        FrictionParams(**kw)


def test_stribeck_peak_below_the_coulomb_level_is_rejected() -> None:
    fr = FrictionParams(model="lugre", static_n=40.0)
    with pytest.raises(ValueError, match=r"static_n 40 N is below integrated\.f0_n 60 N"):
        IntegratedParams(friction=fr)
    with pytest.raises(ValueError, match=r"simplified\.f0_n"):
        SimplifiedParams(friction=fr)


def test_too_steep_a_stribeck_curve_for_the_step_is_rejected() -> None:
    fr = FrictionParams(model="lugre", static_n=200.0, stribeck_mps=1e-4)
    with pytest.raises(ValueError, match=r"too steep for the 0\.001 s step"):
        _seat("integrated", fr)
    _seat("integrated", dataclasses.replace(fr, stribeck_mps=0.01))  # 12 kN s/m: fine


def test_friction_from_a_config_mapping_and_its_errors() -> None:
    data = {"integrated": {"friction": {"model": "dahl", "presliding_m": 0.002}}}
    sim = build(SimSeatParams, data, "hal.sim")
    assert sim.integrated.friction == DAHL_2MM
    with pytest.raises(ConfigError, match=r"hal\.sim\.integrated\.friction\.model: expected one"):
        build(SimSeatParams, {"integrated": {"friction": {"model": "dhal"}}}, "hal.sim")
    with pytest.raises(ConfigError, match=r"friction\.presliding_m"):
        build(SimSeatParams, {"simplified": {"friction": {"presliding_m": -1}}}, "hal.sim")


def test_describe_names_the_model() -> None:
    assert FrictionParams().describe(60.0) == "Coulomb 60 N"
    assert DAHL_2MM.describe(60.0) == "Dahl 60 N, x_ps 2 mm"
    assert FrictionParams().describe(0.0) == "no friction"
    text = FrictionParams(model="lugre", bristle_damping_nspm=500, static_n=80).describe(60.0)
    assert text == "LuGre 60 N, x_ps 2 mm, sigma1 500 N s/m, sigma2 0 N s/m, fs 80 N at vs 0.01 m/s"
