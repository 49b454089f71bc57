"""The integrated plant (Eq. 1-10, Table 1): Fig. 7 damping, stiff circuit, stability, end
stops, stick-slip friction, parameter checks.

The Fig. 7 figures come from :func:`imposed_deflection`, which steps the plant's own step
physics (shared with :func:`advance_integrated`) along a prescribed deflection; the free-running
kernel is cross-checked on its own by a regression of its suspension force on h'."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from hal.sim.params import EndStopParams, IntegratedParams, SimSeatParams
from hal.sim.plant import (
    Plant,
    equivalent_damping,
    generator_damping,
    imposed_deflection,
    lever_rad_per_m,
)

A_TEST = 0.02  # Fig. 7: 20 mm
F_TEST = 2.0  # Fig. 7: 2 Hz
W_TEST = 2 * math.pi * F_TEST
RESISTANCES = (0.0, 3.0, 5.0, 10.0, 50.0)


def fig7_damping(p: IntegratedParams, re_ohm: float) -> float:
    r = imposed_deflection(p, re_ohm, A_TEST, F_TEST, cycles=4)
    return equivalent_damping(r["t"], r["h"], r["force"], F_TEST, A_TEST)


def test_lever_and_generator_damping_match_the_hand_figures() -> None:
    p = IntegratedParams()
    assert lever_rad_per_m(p) == pytest.approx(139.4, abs=0.1)
    assert generator_damping(p, 0.0) == pytest.approx(3935 / 5, rel=0.002)
    assert generator_damping(p, 50.0) == pytest.approx(3935 / 55, rel=0.002)
    assert p.jm_kgm2 * lever_rad_per_m(p) ** 2 == pytest.approx(0.5, abs=0.01)


def test_damping_falls_as_resistance_rises() -> None:
    p = IntegratedParams()
    c = [fig7_damping(p, r) for r in RESISTANCES]
    assert all(a > b for a, b in itertools.pairwise(c))


@pytest.mark.parametrize("re_ohm", RESISTANCES)
def test_generator_part_of_the_damping_is_3935_over_5_plus_re(re_ohm: float) -> None:
    p = IntegratedParams()
    c_total = fig7_damping(p, re_ohm)
    c_friction = 4 * p.f0_n / (math.pi * A_TEST * W_TEST)  # 304 N s/m at 20 mm, 2 Hz
    # the lever grows slightly with |H| (H = h0 + h is not centred): 0.1-0.2% above
    assert c_total - c_friction == pytest.approx(3935 / (5 + re_ohm), rel=0.005)
    c_no_friction = fig7_damping(dataclasses.replace(p, f0_n=0.0), re_ohm)
    assert c_no_friction == pytest.approx(c_total - c_friction, rel=1e-3)


def test_fig7_damping_follows_the_plant_generator_constants() -> None:
    # the imposed-motion test runs the plant's generator physics: halving kT halves its part
    p = IntegratedParams(f0_n=0.0)
    half = dataclasses.replace(p, kt_nmpa=p.kt_nmpa / 2)
    assert fig7_damping(half, 5.0) == pytest.approx(fig7_damping(p, 5.0) / 2, rel=2e-3)


def regressed_damping(
    run_plant, re_ohm: float, amplitude_m: float = 0.015, freq_hz: float = 2.0
) -> float:
    """Damping of the free-running plant (no friction): least squares of the step-mean
    resisting force on [h at the step start, mean h' over the step, 1] in the steady state of a
    sine floor. The inertia part is in phase with h, the rotor's v^2 term at 2 f: neither leaks
    into the h' coefficient.

    The resisting force is m (h'' + zv'') - as the step had it: the step-mean h'' and the mean
    of the floor accelerations at the step's two ends (``susp_force`` = m zs_acc takes the
    floor at the step end, an O(dt) floor-jerk term that would bias c)."""
    params = SimSeatParams(integrated=IntegratedParams(f0_n=0.0))
    out, _ = run_plant(params, re_ohm, 6.0, amplitude_m, freq_hz, fade_s=1.0)
    n0 = round(2.0 / params.dt_s)
    h, v, av = out["h"], out["h_dot"], out["zv_acc"]
    a_rel = (out["zs_acc"] - av)[n0:]
    av_mean = 0.5 * (av[n0 - 1 : -1] + av[n0:])
    m = params.integrated.mass_kg
    resisting = -(m * (a_rel + av_mean) + out["endstop_force"][n0:])
    x = np.column_stack([h[n0 - 1 : -1], 0.5 * (v[n0 - 1 : -1] + v[n0:]), np.ones(len(resisting))])
    coef, *_ = np.linalg.lstsq(x, resisting, rcond=None)
    assert np.abs(h).max() < params.integrated.end_stops.hi_m  # no end-stop contact
    return float(coef[1])


@pytest.mark.parametrize("re_ohm", [0.0, 5.0, 50.0])
def test_free_running_plant_damping_is_3935_over_5_plus_re(run_plant, re_ohm: float) -> None:
    assert regressed_damping(run_plant, re_ohm) == pytest.approx(3935 / (5 + re_ohm), rel=0.005)


def test_imposed_force_carries_the_rig_bias_and_no_net_work_from_it() -> None:
    p = IntegratedParams()
    plain = imposed_deflection(p, 5.0, A_TEST, F_TEST)
    biased = imposed_deflection(p, 5.0, A_TEST, F_TEST, with_bias=True)
    np.testing.assert_allclose(biased["force"] - plain["force"], p.test_bias_force_n)
    c_plain = equivalent_damping(plain["t"], plain["h"], plain["force"], F_TEST, A_TEST)
    c_biased = equivalent_damping(biased["t"], biased["h"], biased["force"], F_TEST, A_TEST)
    assert c_biased == pytest.approx(c_plain, rel=1e-6)


def test_load_voltage_grows_with_resistance() -> None:
    # Fig. 10: the measured voltage magnitude increases with the external resistance
    p = IntegratedParams()
    peaks = [np.abs(imposed_deflection(p, r)["voltage"]).max() for r in (3.0, 5.0, 10.0, 50.0)]
    assert all(a < b for a, b in itertools.pairwise(peaks))


@pytest.mark.parametrize("re_ohm", [0.0, 50.0])
def test_long_run_is_stable(run_plant, re_ohm: float) -> None:
    # 3 Hz, 30 mm floor for 10 minutes of plant time, started abruptly
    out, _plant = run_plant(SimSeatParams(), re_ohm, 600.0, 0.03, 3.0)
    for name in ("h", "h_dot", "i", "zs_acc"):
        assert np.all(np.isfinite(out[name])), name
    assert np.abs(out["h"]).max() < 0.075
    assert np.abs(out["i"]).max() < 20.0
    # bounded and not drifting: the last minute looks like the one before it
    h = out["h"]
    n = len(h) // 10
    assert np.abs(h[-n:]).max() == pytest.approx(np.abs(h[-2 * n : -n]).max(), rel=0.05)


@pytest.mark.parametrize("re_ohm", [0.0, 5.0, 50.0])
def test_current_at_1khz_matches_a_20khz_reference(run_plant, re_ohm: float) -> None:
    coarse, _ = run_plant(SimSeatParams(dt_s=1e-3), re_ohm, 3.0, 0.02, 3.0, fade_s=1.0)
    fine, _ = run_plant(SimSeatParams(dt_s=5e-5), re_ohm, 3.0, 0.02, 3.0, fade_s=1.0)
    i_ref = fine["i"][19::20]
    assert len(i_ref) == len(coarse["i"])
    # friction's stick-slip switches cost a little; the circuit itself is exact (see below)
    assert np.abs(coarse["i"] - i_ref).max() < 0.005 * np.abs(i_ref).max()


def test_circuit_update_is_exact_without_friction(run_plant) -> None:
    params = SimSeatParams(dt_s=1e-3, integrated=IntegratedParams(f0_n=0.0))
    coarse, _ = run_plant(params, 50.0, 3.0, 0.02, 3.0, fade_s=1.0)
    fine, _ = run_plant(dataclasses.replace(params, dt_s=5e-5), 50.0, 3.0, 0.02, 3.0, fade_s=1.0)
    i_ref = fine["i"][19::20]
    assert np.abs(coarse["i"] - i_ref).max() < 2e-4 * np.abs(i_ref).max()


def test_end_stops_hold_a_large_excitation(run_plant) -> None:
    params = SimSeatParams()
    stops = params.integrated.end_stops
    # 2 Hz, 80 mm floor started abruptly at 50 Ohm: the seat hammers both stops
    out, plant = run_plant(params, 50.0, 20.0, 0.08, 2.0)
    h = out["h"]
    assert h.max() < stops.hi_m + 0.010
    assert h.min() > stops.lo_m - 0.010
    assert np.all(np.abs(params.integrated.h0_m + h) < params.integrated.l0_m)
    # every entry into a stop is counted once
    region = np.where(h > stops.hi_m, 1, np.where(h < stops.lo_m, -1, 0))
    prev = np.concatenate(([0], region[:-1]))
    entries = int(np.sum((region != 0) & (region != prev)))
    assert entries > 10
    assert plant.end_stop_hits == entries
    assert np.all(out["endstop_force"][region == 0] == 0.0)


def test_end_stop_penetration_stays_at_a_few_mm_in_the_3hz_30mm_test(run_plant) -> None:
    params = SimSeatParams()
    stops = params.integrated.end_stops
    out, plant = run_plant(params, 50.0, 20.0, 0.03, 3.0)
    assert plant.end_stop_hits > 0
    assert out["h"].max() - stops.hi_m < 0.008
    assert stops.lo_m - out["h"].min() < 0.008


def test_no_end_stop_hit_with_a_gentle_start(run_plant) -> None:
    # the same 3 Hz, 30 mm floor faded in over 2 s stays on the non-impacting branch
    out, plant = run_plant(SimSeatParams(), 50.0, 20.0, 0.03, 3.0, fade_s=2.0)
    assert plant.end_stop_hits == 0
    assert np.abs(out["h"]).max() < 0.04


def test_friction_sticks_under_small_floor_acceleration(run_plant) -> None:
    f = 1.0
    out, _ = run_plant(SimSeatParams(), 50.0, 10.0, 0.45 / (2 * math.pi * f) ** 2, f)
    assert np.all(out["h_dot"] == 0.0)
    assert np.all(out["h"] == 0.0)
    assert np.all(out["i"] == 0.0)
    np.testing.assert_array_equal(out["zs_acc"], out["zv_acc"])
    assert np.abs(out["friction_force"]).max() <= SimSeatParams().integrated.f0_n


def test_friction_does_not_chatter_just_above_its_threshold(run_plant) -> None:
    # 0.85 m/s^2 peak (threshold f0 / m = 0.75): stick, slip, stick, twice per cycle
    f = 1.0
    out, _ = run_plant(SimSeatParams(), 50.0, 10.0, 0.85 / (2 * math.pi * f) ** 2, f)
    hd = out["h_dot"]
    moving = hd != 0.0
    assert 0.05 < moving.mean() < 0.95
    stick_entries = int(np.sum(moving[:-1] & ~moving[1:]))
    assert 10 <= stick_entries <= 2 * 10 + 1
    signs = np.sign(hd[moving])
    assert int(np.sum(signs[1:] != signs[:-1])) <= 2 * 10 + 1
    # h is held exactly while stuck
    stuck = ~moving[1:] & ~moving[:-1]
    assert np.all(np.diff(out["h"])[stuck] == 0.0)


def test_rotor_inertia_adds_apparent_mass(run_plant) -> None:
    # Without friction and at 50 Ohm, the free oscillation is slower than sqrt(ks / m)
    # by the ~0.5 kg the rotor adds (Jm g^2).
    ip = IntegratedParams(f0_n=0.0)
    params = SimSeatParams(integrated=ip)
    out, _ = run_plant(params, 50.0, 4.0, 0.0, 1.0, h_m=0.01)
    t, h = out["t"], out["h"]
    idx = np.nonzero(np.sign(h[:-1]) * np.sign(h[1:]) < 0)[0]
    tz = t[idx] - h[idx] * (t[idx + 1] - t[idx]) / (h[idx + 1] - h[idx])
    wd = math.pi / float(np.mean(np.diff(tz)))
    c = generator_damping(ip, 50.0)
    m_app = ip.mass_kg + ip.jm_kgm2 * lever_rad_per_m(ip) ** 2
    wn = math.sqrt(ip.ks_npm / m_app)
    zeta = c / (2 * m_app * wn)
    assert wd == pytest.approx(wn * math.sqrt(1 - zeta**2), rel=5e-4)
    wd_no_rotor = math.sqrt(ip.ks_npm / ip.mass_kg) * math.sqrt(1 - zeta**2)
    assert wd < wd_no_rotor * (1 - 0.002)


def test_rectifier_drop_blocks_small_emf_and_lowers_the_current(run_plant) -> None:
    # released at 10 mm/s (EMF ~0.6 V): a 2 V rectifier drop keeps the current near zero
    ip = IntegratedParams(f0_n=0.0)
    plain = Plant(SimSeatParams(integrated=ip), h_dot_mps=0.01)
    drop = Plant(
        SimSeatParams(integrated=dataclasses.replace(ip, diode_drop_v=2.0)), h_dot_mps=0.01
    )
    z = np.zeros(20)
    for plant in (plain, drop):
        plant.set_resistance(0.0)
    i_plain, i_drop = plain.run(z, z, z)["i"], drop.run(z, z, z)["i"]
    assert np.abs(i_plain).max() > 0.05
    assert np.abs(i_drop).max() < 0.01 * np.abs(i_plain).max()
    # at speed the drop takes ~Vd / R off the current
    base, _ = run_plant(SimSeatParams(integrated=ip), 5.0, 3.0, 0.02, 3.0, fade_s=1.0)
    lossy, _ = run_plant(
        SimSeatParams(integrated=dataclasses.replace(ip, diode_drop_v=2.0)),
        5.0,
        3.0,
        0.02,
        3.0,
        fade_s=1.0,
    )
    assert np.abs(base["i"]).max() - np.abs(lossy["i"]).max() == pytest.approx(0.2, abs=0.05)


def test_lever_is_guarded_when_the_state_leaves_the_geometry() -> None:
    # a state far outside the stroke (H = 0.36 m > L0 = 0.287 m) never takes sqrt of a
    # negative number: the lever is clamped, and the bump stop throws the seat back
    plant = Plant(SimSeatParams(integrated=IntegratedParams(f0_n=0.0)), h_m=0.35)
    z = np.zeros(2000)
    out = plant.run(z, z, z)
    for name in ("h", "h_dot", "omega", "i"):
        assert np.all(np.isfinite(out[name])), name
    assert plant.end_stop_hits >= 1


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"l0_m": 0.05, "h0_m": 0.06}, "reaches [|]H[|]"),
        ({"end_stops": EndStopParams(lo_m=-0.5, hi_m=0.5)}, "reaches [|]H[|]"),
        ({"h0_m": 0.2}, "reaches [|]H[|]"),
        ({"mass_kg": 0.0}, "mass_kg"),
        ({"ri_ohm": -1.0}, "ri_ohm"),
        ({"inductance_h": 0.0}, "inductance_h"),
        ({"ke_vspr": math.nan}, "ke_vspr"),
        ({"kt_nmpa": 0.0}, "kt_nmpa"),
        ({"f0_n": -1.0}, "f0_n"),
        ({"jm_kgm2": -1e-5}, "jm_kgm2"),
    ],
)
def test_integrated_params_reject_impossible_values(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        IntegratedParams(**kw)


def test_integrated_params_accept_the_wide_stroke_of_the_fig15_config() -> None:
    # config/wide-stroke.yaml: +-0.2 m, |H| up to 0.21 m = 0.73 L0
    IntegratedParams(end_stops=EndStopParams(lo_m=-0.2, hi_m=0.2))


@pytest.mark.parametrize(("lo", "hi"), [(0.0, 0.06), (-0.06, 0.0), (0.01, 0.06), (-0.06, math.nan)])
def test_end_stops_must_straddle_the_equilibrium(lo: float, hi: float) -> None:
    with pytest.raises(ValueError, match="lo_m < 0 < hi_m"):
        EndStopParams(lo_m=lo, hi_m=hi)
