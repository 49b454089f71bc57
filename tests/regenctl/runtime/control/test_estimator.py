"""State estimator: h' and zs' from deflection and two accelerometers, with noise and bias."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from hal.base import ALL_OK, Health, Sample, VirtualClock
from regenctl.runtime.control.estimator import (
    EstimatorParams,
    StateEstimator,
    kalman_gains,
    prior_covariance,
    riccati_residual,
)

T = 0.01


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def multisine(
    t: np.ndarray, freqs: list[float], amps: list[float], phases: list[float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Displacement, velocity and acceleration of a sum of sines (exact derivatives)."""
    x = np.zeros_like(t)
    v = np.zeros_like(t)
    a = np.zeros_like(t)
    for f, amp, ph in zip(freqs, amps, phases, strict=True):
        w = 2 * math.pi * f
        x += amp * np.sin(w * t + ph)
        v += amp * w * np.cos(w * t + ph)
        a -= amp * w * w * np.sin(w * t + ph)
    return x, v, a


def seat_and_floor(duration_s: float, seed: int = 7) -> dict[str, np.ndarray]:
    """A known floor and seat motion: sines at 1-3 Hz plus a small random multisine part."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration_s / T)) * T
    base = [1.0, 1.5, 2.0, 2.5, 3.0]
    rand_f = list(rng.uniform(0.5, 4.0, 10))
    zv, zvd, zva = multisine(
        t,
        base + rand_f,
        [0.010, 0.008, 0.006, 0.004, 0.003, *rng.uniform(0, 0.001, 10)],
        list(rng.uniform(0, 2 * math.pi, 15)),
    )
    zs, zsd, zsa = multisine(
        t,
        base + rand_f,
        [0.015, 0.008, 0.004, 0.002, 0.001, *rng.uniform(0, 0.001, 10)],
        list(rng.uniform(0, 2 * math.pi, 15)),
    )
    return {"t": t, "h": zs - zv, "h_dot": zsd - zvd, "zs_dot": zsd, "zs_acc": zsa, "zv_acc": zva}


def run(est: StateEstimator, t, h, seat_acc, base_acc) -> np.ndarray:
    out = np.empty((len(t), 3))
    for k in range(len(t)):
        est.update(float(t[k]), float(h[k]), float(seat_acc[k]), float(base_acc[k]))
        out[k] = (est.h_dot_mps, est.zs_dot_mps, est.zv_dot_mps)
    return out


def sine_response(est_out: np.ndarray, t: np.ndarray, f: float, complex_true: complex) -> complex:
    """Estimate / truth as a complex ratio, from a least-squares sine fit after 40 s."""
    m = t > 40.0
    w = 2 * math.pi * f
    basis = np.column_stack([np.sin(w * t[m]), np.cos(w * t[m])])
    s, c = np.linalg.lstsq(basis, est_out[m], rcond=None)[0]
    return complex(s, c) / complex_true


# (f, h' gain, h' phase deg, zv' gain, zv' phase deg): the table in the estimator's docstring.
DOCUMENTED = [
    (1.0, 1.0000, -0.01, 1.0019, 4.02),
    (2.0, 0.9997, -0.04, 1.0009, 2.01),
    (3.0, 0.9984, -0.13, 0.9992, 1.34),
]


@pytest.mark.parametrize(("f", "g_h", "ph_h", "g_v", "ph_v"), DOCUMENTED)
def test_gain_and_phase_at_1_2_3_hz_match_the_documented_figures(
    f: float, g_h: float, ph_h: float, g_v: float, ph_v: float
) -> None:
    t = np.arange(int(60.0 / T)) * T
    w = 2 * math.pi * f
    est = StateEstimator(EstimatorParams(), T)
    # Relative motion only: h = A sin(wt), true h' = A w cos(wt).
    amp = 0.01
    out = run(est, t, amp * np.sin(w * t), -amp * w * w * np.sin(w * t), np.zeros_like(t))
    r_h = sine_response(out[:, 0], t, f, complex(0.0, amp * w))
    # Floor motion only (h = 0): zv = B sin(wt), true zv' = B w cos(wt).
    est.reset()
    acc = -0.03 * w * w * np.sin(w * t)
    out = run(est, t, np.zeros_like(t), acc, acc)
    r_v = sine_response(out[:, 2], t, f, complex(0.0, 0.03 * w))
    assert abs(r_h) == pytest.approx(g_h, abs=2e-4)
    assert math.degrees(math.atan2(r_h.imag, r_h.real)) == pytest.approx(ph_h, abs=0.01)
    assert abs(r_v) == pytest.approx(g_v, abs=2e-4)
    assert math.degrees(math.atan2(r_v.imag, r_v.real)) == pytest.approx(ph_v, abs=0.01)


@pytest.mark.parametrize("bias", [(0.0, 0.0), (0.2, -0.15)])
def test_tracks_synthetic_seat_motion_with_noise_and_bias(bias: tuple[float, float]) -> None:
    sig = seat_and_floor(40.0)
    rng = np.random.default_rng(11)
    n = len(sig["t"])
    h_meas = sig["h"] + rng.normal(0.0, 1e-4, n)
    seat_acc = sig["zs_acc"] + bias[0] + rng.normal(0.0, 0.05, n)
    base_acc = sig["zv_acc"] + bias[1] + rng.normal(0.0, 0.05, n)
    est = StateEstimator(EstimatorParams(), T)
    out = run(est, sig["t"], h_meas, seat_acc, base_acc)
    m = sig["t"] > 20.0  # after the start-up transient
    assert rms(out[m, 0] - sig["h_dot"][m]) < 0.03 * rms(sig["h_dot"][m])
    assert rms(out[m, 1] - sig["zs_dot"][m]) < 0.10 * rms(sig["zs_dot"][m])
    assert est.bias_mps2 == pytest.approx(bias[0] - bias[1], abs=0.01)


def test_accelerometer_bias_does_not_make_the_estimate_drift() -> None:
    # A seat at rest with biased accelerometers: a plain integrator would reach 0.3 m/s * 200 s.
    t = np.arange(int(200.0 / T)) * T
    est = StateEstimator(EstimatorParams(), T)
    out = run(est, t, np.full_like(t, 0.004), np.full_like(t, 0.3), np.full_like(t, -0.2))
    late = t > 150.0
    assert np.max(np.abs(out[late, 0])) < 1e-4  # h'
    assert np.max(np.abs(out[late, 1])) < 2e-3  # zs'
    assert est.h_m == pytest.approx(0.004, abs=1e-5)
    assert est.bias_mps2 == pytest.approx(0.5, abs=1e-3)


def test_bias_step_is_absorbed() -> None:
    t = np.arange(int(80.0 / T)) * T
    step = np.where(t > 30.0, 0.25, 0.0)
    est = StateEstimator(EstimatorParams(), T)
    out = run(est, t, np.zeros_like(t), step, np.zeros_like(t))
    assert np.max(np.abs(out[t > 60.0, 1])) < 5e-3
    assert est.bias_mps2 == pytest.approx(0.25, abs=2e-3)


def test_estimate_is_invalid_until_the_first_healthy_deflection() -> None:
    est = StateEstimator(EstimatorParams(), T)
    assert not est.valid
    est.update(0.0, 0.0, 0.0, 0.0, h_ok=False)
    assert not est.valid and not est.initialised
    est.update(0.01, 0.02, 0.0, 0.0)
    assert est.valid and est.h_m == 0.02 and est.h_dot_mps == 0.0


def _sine_run(est: StateEstimator, n: int, h_ok=lambda k: True, acc_ok=lambda k: True):
    f, amp = 1.5, 0.01
    w = 2 * math.pi * f
    res = []
    for k in range(n):
        tk = k * T
        h = amp * math.sin(w * tk)
        a = -amp * w * w * math.sin(w * tk)
        est.update(tk, h, a, 0.0, h_ok(k), acc_ok(k), acc_ok(k))
        res.append((est.h_m - h, est.h_dot_mps - amp * w * math.cos(w * tk), est.valid))
    return np.array(res)


def test_short_deflection_gap_coasts_on_the_accelerations() -> None:
    gap = range(1000, 1010)  # 0.1 s without deflection
    est = StateEstimator(EstimatorParams(), T)
    res = _sine_run(est, 1100, h_ok=lambda k: k not in gap)
    in_gap = res[1000:1010]
    assert np.max(np.abs(in_gap[:, 0])) < 1e-4  # h within 0.1 mm
    assert np.max(np.abs(in_gap[:, 1])) < 1e-3  # h' within 1 mm/s of 94 mm/s
    assert not in_gap[:, 2].any()  # default max_coast_s = 0: invalid from the first bad sample
    assert res[1010:, 2].all()
    lenient = StateEstimator(EstimatorParams(max_coast_s=0.2), T)
    assert _sine_run(lenient, 1100, h_ok=lambda k: k not in gap)[:, 2][1:].all()


def test_long_deflection_gap_holds_then_reseeds() -> None:
    gap = range(1000, 1100)  # 1 s, beyond reseed_after_s = 0.5
    est = StateEstimator(EstimatorParams(), T)
    f, amp = 1.5, 0.01
    w = 2 * math.pi * f
    for k in range(1200):
        tk = k * T
        est.update(tk, amp * math.sin(w * tk), -amp * w * w * math.sin(w * tk), 0.0, k not in gap)
        if k == 1090:
            assert est.h_dot_mps == 0.0  # lost: no more prediction
        if k == 1100:
            assert est.h_m == pytest.approx(amp * math.sin(w * tk))  # re-seeded from h
    assert est.valid
    assert est.h_dot_mps == pytest.approx(amp * w * math.cos(w * 1199 * T), abs=2e-3)


def test_accelerometer_gap_runs_on_deflection_alone_and_recovers() -> None:
    gap = range(1000, 1050)
    est = StateEstimator(EstimatorParams(), T)
    res = _sine_run(est, 1400, acc_ok=lambda k: k not in gap)
    assert np.all(np.isfinite(res[:, :2]))
    assert not res[1000:1050, 2].any()
    assert np.max(np.abs(res[1000:1050, 1])) < 0.05  # degraded but bounded (signal 94 mm/s)
    assert np.max(np.abs(res[1300:, 1])) < 1e-3


@pytest.mark.parametrize("bad", ["h", "seat", "base"])
def test_non_finite_value_counts_as_missing(bad: str) -> None:
    est = StateEstimator(EstimatorParams(), T)
    est.update(0.0, 0.001, 0.0, 0.0)
    vals = {"h": 0.001, "seat": 0.0, "base": 0.0}
    vals[bad] = math.nan
    est.update(T, vals["h"], vals["seat"], vals["base"])
    assert not est.valid
    assert math.isfinite(est.h_m) and math.isfinite(est.h_dot_mps)
    assert math.isfinite(est.zs_dot_mps)


def test_long_time_gap_restarts_from_the_next_sample() -> None:
    est = StateEstimator(EstimatorParams(), T)
    _sine_run(est, 500)
    assert est.zv_dot_mps == pytest.approx(0.0, abs=1e-9)  # floor at rest in _sine_run
    est.update(500 * T + 2.0, 0.0123, 0.0, 0.0)  # 2 s stall
    assert est.h_m == 0.0123 and est.h_dot_mps == 0.0 and est.valid


def test_reset_forgets_everything() -> None:
    est = StateEstimator(EstimatorParams(), T)
    _sine_run(est, 300)
    est.reset()
    assert not est.initialised and not est.valid
    assert (est.h_m, est.h_dot_mps, est.zs_dot_mps, est.bias_mps2) == (0.0, 0.0, 0.0, 0.0)


def test_update_sample_reads_health_from_the_sample() -> None:
    est = StateEstimator(EstimatorParams(), T)
    est.update_sample(Sample(0.0, 0.01, 0.0, 0.0, 0.0, 0.0, 50.0, ALL_OK))
    assert est.valid and est.h_m == 0.01
    stale = (Health.OK, Health.STALE, Health.OK, Health.OK, Health.OK, Health.OK)
    est.update_sample(Sample(T, 0.01, 0.0, 0.0, 0.0, 0.0, 50.0, stale))
    assert not est.valid
    est.update_sample(Sample(2 * T, 0.01, 0.0, 0.0, 0.0, 0.0, 50.0, ALL_OK))
    assert est.valid
    est.coast()  # a failed read
    assert not est.valid


def test_rejects_a_bad_period() -> None:
    with pytest.raises(ValueError):
        StateEstimator(EstimatorParams(), 0.0)


# --- steady-state Kalman gains -------------------------------------------------------------------
def _bounds(name: str) -> tuple[float, float]:
    meta = {f.name: f.metadata for f in dataclasses.fields(EstimatorParams)}[name]
    return meta["lo"], meta["hi"]


# Every corner of the three noise parameters' ranges, at 1 kHz, 100 Hz and 20 Hz; the first
# corner below (1e-2 m, 1e-5 m/s^2) is where a fixed-point iteration of the Riccati equation had
# stopped unconverged.
NOISE_CORNERS = [
    (dn, an, bw, dt)
    for (dn, an, bw), dt in itertools.product(
        itertools.product(
            _bounds("deflection_noise_m")[::-1],
            _bounds("acc_noise_mps2"),
            _bounds("bias_walk_mps2")[::-1],
        ),
        (0.01, 0.001, 0.05),
    )
]


def own_riccati_residual(p: np.ndarray, dn: float, an: float, bw: float, dt: float) -> float:
    """The Riccati equation of the module docstring, written out independently of the module."""
    f = np.array([[1.0, dt, -dt * dt / 2], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
    g = np.array([dt * dt / 2, dt, 0.0])
    q = 2 * an**2 * np.outer(g, g) + np.diag([0.0, 0.0, bw**2 * dt])
    hm = np.array([[1.0, 0.0, 0.0]])
    k = p @ hm.T / (hm @ p @ hm.T + dn**2)
    rhs = f @ (np.eye(3) - k @ hm) @ p @ f.T + q
    d = np.sqrt(np.diag(p))
    return float(np.max(np.abs(rhs - p) / np.outer(d, d)))


@pytest.mark.parametrize(("dn", "an", "bw", "dt"), NOISE_CORNERS)
def test_kalman_gains_solve_the_riccati_equation_at_every_corner_of_the_ranges(
    dn: float, an: float, bw: float, dt: float
) -> None:
    params = EstimatorParams(deflection_noise_m=dn, acc_noise_mps2=an, bias_walk_mps2=bw)
    p = prior_covariance(params, dt)
    assert np.allclose(p, p.T, rtol=1e-9, atol=0.0)
    assert np.all(np.linalg.eigvalsh(0.5 * (p + p.T)) > 0.0)
    assert own_riccati_residual(p, dn, an, bw, dt) < 1e-10
    assert riccati_residual(p, params, dt) < 1e-10
    k = np.array(kalman_gains(params, dt))
    np.testing.assert_allclose(k, p[:, 0] / (p[0, 0] + dn**2), rtol=1e-12)
    assert 0.0 < k[0] < 1.0 and k[1] > 0.0 and k[2] < 0.0
    # The steady-state error dynamics (I - K H) F are stable.
    f = np.array([[1.0, dt, -dt * dt / 2], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
    closed = (np.eye(3) - np.outer(k, [1.0, 0.0, 0.0])) @ f
    assert np.max(np.abs(np.linalg.eigvals(closed))) < 1.0


@pytest.mark.parametrize(("dn", "an", "bw", "dt"), NOISE_CORNERS)
def test_the_doubling_algorithm_gives_scipys_riccati_solution(
    dn: float, an: float, bw: float, dt: float
) -> None:
    """solve_dare (numpy, for the daemon's start-up) against scipy.linalg.solve_discrete_are."""
    from scipy.linalg import solve_discrete_are

    from regenctl.runtime.control.estimator import solve_dare

    f = np.array([[1.0, dt, -dt * dt / 2], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
    g = np.array([dt * dt / 2, dt, 0.0])
    s = np.array([dn, dn / dt, dn / dt**2])  # the module's scaling
    q = (2 * an**2 * np.outer(g, g) + np.diag([0.0, 0.0, bw**2 * dt])) / np.outer(s, s)
    a = (f * s[None, :] / s[:, None]).T
    b, r = np.array([[1.0], [0.0], [0.0]]), np.array([[1.0]])
    ours, theirs = solve_dare(a, b, q, r), solve_discrete_are(a, b, q, r)
    p = ours * np.outer(s, s)
    assert own_riccati_residual(p, dn, an, bw, dt) < 1e-10
    # Both solve the equation to rounding (1e-12 to 1e-15); at the noisiest corner (10 m/s^2
    # against a 1e-7 bias walk) the tiny bias gain is determined only to ~4e-7 by either.
    d = np.sqrt(np.diag(theirs))
    assert np.max(np.abs(ours - theirs) / np.outer(d, d)) < 1e-6
    np.testing.assert_allclose(
        ours[:, 0] / (ours[0, 0] + 1.0), theirs[:, 0] / (theirs[0, 0] + 1.0), rtol=1e-6
    )


def test_the_doubling_algorithm_reports_a_problem_it_cannot_solve() -> None:
    from regenctl.runtime.control.estimator import solve_dare

    a = np.array([[2.0, 0.0], [0.0, 0.5]])  # an unstable mode the input cannot reach
    b = np.array([[0.0], [1.0]])
    with pytest.raises(ValueError, match="did not converge"):
        solve_dare(a, b, np.eye(2), np.eye(1))  # its cost grows without bound


def test_kalman_gains_of_a_slow_filter_are_the_converged_ones() -> None:
    # Regression: 1e-2 m, 1e-5 m/s^2 and 1e-7 m/s^2/sqrt(s) at 100 Hz. A fixed-point iteration
    # stopped on a 1e-13 step and returned k0 = 9.604e-4 (0.14 % off), k1 = 4.614e-5 (0.3 %).
    params = EstimatorParams(deflection_noise_m=1e-2, acc_noise_mps2=1e-5, bias_walk_mps2=1e-7)
    k = kalman_gains(params, 0.01)
    np.testing.assert_allclose(k, (9.590477e-4, 4.601069e-5, -9.995204e-7), rtol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "period", "match"),
    [
        ({"bias_walk_mps2": 0.0}, 0.01, "bias_walk_mps2 must be"),
        ({"deflection_noise_m": 0.0}, 0.01, "deflection_noise_m must be"),
        ({"acc_noise_mps2": math.nan}, 0.01, "acc_noise_mps2 must be"),
        ({}, 0.0, "period_s"),
        ({}, math.inf, "period_s"),
    ],
)
def test_kalman_gains_without_an_accurate_solution_raise(
    kwargs: dict[str, float], period: float, match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        kalman_gains(EstimatorParams(**kwargs), period)


# --- on the simulated seat -----------------------------------------------------------------------
def test_tracks_the_simulated_seat_with_sensor_noise_and_bias() -> None:
    from hal.sim.excitation import ExcitationParams, make_excitation
    from hal.sim.params import SimSeatParams
    from hal.sim.seat import SimulatedSeat

    p = SimSeatParams()
    s = p.sensors
    p = dataclasses.replace(
        p,
        sensors=dataclasses.replace(
            s,
            seat_acc=dataclasses.replace(s.seat_acc, bias=0.2),
            base_acc=dataclasses.replace(s.base_acc, bias=-0.15),
        ),
    )
    assert p.sensors.seat_acc.noise_std > 0 and p.sensors.deflection.noise_std > 0
    clock = VirtualClock()
    seat = SimulatedSeat(p, make_excitation(ExcitationParams(kind="random"), p.dt_s, 3), clock)
    seat.open()
    seat.command_angle(20.0)  # 10 Ohm, fixed
    est = StateEstimator(EstimatorParams(), T)
    start = clock.now()
    rows = []
    for k in range(int(40.0 / T)):
        clock.sleep_until(start + k * T)
        est.update_sample(seat.read())
        truth = seat.truth
        rows.append((k * T, est.h_dot_mps, truth.h_dot, est.zs_dot_mps, truth.zs_dot))
    seat.close()
    r = np.array(rows)
    m = r[:, 0] > 20.0
    assert rms(r[m, 1] - r[m, 2]) < 0.05 * rms(r[m, 2])
    assert rms(r[m, 3] - r[m, 4]) < 0.12 * rms(r[m, 4])
    assert est.bias_mps2 == pytest.approx(0.35, abs=0.02)
