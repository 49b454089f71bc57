"""Transmissibility estimators against a base-excited linear oscillator with known |H(f)|."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from regenctl.studies.evaluation.transmissibility import (
    dwell_sweep,
    dwell_transmissibility,
    h1_transmissibility,
    sine_component,
)

FN_HZ, ZETA = 2.0, 0.2
WN = 2 * np.pi * FN_HZ
# Absolute-acceleration transmissibility of a mass on a spring-damper over a moving base.
SYSTEM = ([2 * ZETA * WN, WN**2], [1.0, 2 * ZETA * WN, WN**2])
SETTLE_S = 8.0  # exp(-zeta wn 8 s) ~ 2e-9


def analytic_h(f_hz: np.ndarray | float) -> np.ndarray:
    s = 2j * np.pi * np.asarray(f_hz, dtype=float)
    return (2 * ZETA * WN * s + WN**2) / (s**2 + 2 * ZETA * WN * s + WN**2)


def simulate(floor: np.ndarray, fs_hz: float) -> np.ndarray:
    t = np.arange(floor.size) / fs_hz
    _, seat, _ = scipy.signal.lsim(SYSTEM, floor, t)
    return seat


@pytest.fixture(scope="module")
def random_run() -> tuple[np.ndarray, np.ndarray, float]:
    fs = 500.0
    rng = np.random.default_rng(11)
    sos = scipy.signal.butter(4, 20.0, fs=fs, output="sos")
    floor = scipy.signal.sosfilt(sos, rng.standard_normal(round(400 * fs)))
    seat = simulate(floor, fs)
    seat_measured = seat + 0.05 * np.std(seat) * rng.standard_normal(seat.size)
    return floor, seat_measured, fs


def test_h1_estimate_matches_analytic_transmissibility(random_run) -> None:
    floor, seat, fs = random_run
    grid = np.linspace(0.5, 10.0, 40)
    est = h1_transmissibility(floor, seat, fs, resolution_hz=0.1, freq_hz=grid)
    h = analytic_h(grid)
    np.testing.assert_allclose(est.magnitude, np.abs(h), rtol=0.03)
    np.testing.assert_allclose(est.phase_rad, np.unwrap(np.angle(h)), atol=0.05)


def test_h1_coherence_is_high_where_the_seat_responds_and_falls_where_noise_dominates(
    random_run,
) -> None:
    floor, seat, fs = random_run
    est = h1_transmissibility(floor, seat, fs, resolution_hz=0.1)
    assert est.coherence is not None
    near_resonance = (est.freq_hz > 1.0) & (est.freq_hz < 3.0)
    above_excitation = (est.freq_hz > 40.0) & (est.freq_hz < 60.0)
    assert est.coherence[near_resonance].min() > 0.95
    assert est.coherence[above_excitation].mean() < 0.5


def test_h1_peak_sits_near_the_resonance(random_run) -> None:
    floor, seat, fs = random_run
    est = h1_transmissibility(floor, seat, fs, resolution_hz=0.05)
    band = (est.freq_hz > 0.5) & (est.freq_hz < 10)
    f_peak = est.freq_hz[band][np.argmax(est.magnitude[band])]
    assert f_peak == pytest.approx(FN_HZ * np.sqrt(1 - 2 * ZETA**2), abs=0.15)


def test_h1_refuses_a_record_shorter_than_one_segment() -> None:
    with pytest.raises(ValueError, match="shorter than one"):
        h1_transmissibility(np.zeros(500), np.zeros(500), 100.0, resolution_hz=0.1)


def test_h1_refuses_a_grid_beyond_nyquist(random_run) -> None:
    floor, seat, fs = random_run
    with pytest.raises(ValueError, match="frequency grid"):
        h1_transmissibility(floor, seat, fs, freq_hz=np.array([1.0, fs]))


def _dwell(f_hz: float, fs_hz: float, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(round(duration_s * fs_hz)) / fs_hz
    floor = 0.03 * (2 * np.pi * f_hz) ** 2 * np.sin(2 * np.pi * f_hz * t)  # 30 mm amplitude
    return floor, simulate(floor, fs_hz)


@pytest.mark.parametrize("f_hz", [0.5, 1.0, 1.5, 1.8, 2.0, 2.5, 3.0, 5.0, 8.0])
def test_dwell_ratio_matches_analytic_transmissibility(f_hz: float) -> None:
    fs = 1000.0
    floor, seat = _dwell(f_hz, fs, SETTLE_S + 12.0)
    h = dwell_transmissibility(floor, seat, fs, f_hz, SETTLE_S)
    expected = analytic_h(f_hz)
    assert abs(h) == pytest.approx(abs(expected), rel=2e-3)
    assert np.angle(h) == pytest.approx(np.angle(expected), abs=5e-3)


def test_dwell_without_settling_time_is_spoiled_by_the_transient() -> None:
    fs, f = 1000.0, 1.5
    floor, seat = _dwell(f, fs, 4.0)
    biased = abs(dwell_transmissibility(floor, seat, fs, f, settle_s=0.0))
    assert abs(biased / abs(analytic_h(f)) - 1) > 0.01


def test_dwell_ignores_harmonics_and_offset_of_a_nonlinear_response() -> None:
    fs, f = 500.0, 2.5
    t = np.arange(round(13.3 * fs)) / fs  # not an integer number of periods
    floor = np.sin(2 * np.pi * f * t)
    seat = (
        0.8 * np.sin(2 * np.pi * f * t + 0.3)
        + 0.4 * np.sin(2 * np.pi * 3 * f * t)
        + 0.2 * np.sin(2 * np.pi * 2 * f * t)
        + 0.5
    )
    h = dwell_transmissibility(floor, seat, fs, f, settle_s=1.0)
    assert abs(h) == pytest.approx(0.8, rel=1e-9)
    assert np.angle(h) == pytest.approx(0.3, abs=1e-9)


def test_sine_component_gives_amplitude_and_phase_of_a_cosine() -> None:
    fs = 200.0
    t = np.arange(2000) / fs
    a = sine_component(2.5 * np.cos(2 * np.pi * 3 * t - 0.7), fs, 3.0)
    assert abs(a) == pytest.approx(2.5) and np.angle(a) == pytest.approx(-0.7)


def test_sine_component_needs_a_full_period_after_settling() -> None:
    with pytest.raises(ValueError, match="no full period"):
        sine_component(np.zeros(150), 100.0, 1.0, settle_s=1.0)


def test_dwell_sweep_sorts_dwells_and_finds_isolation_above_sqrt2_fn() -> None:
    fs = 500.0
    freqs = [4.0, 1.0, 2.0, 3.0, 2.5, 1.5]
    dwells = [(f, *_dwell(f, fs, SETTLE_S + 6.0)) for f in freqs]
    curve = dwell_sweep(dwells, fs, SETTLE_S)
    assert list(curve.freq_hz) == sorted(freqs)
    assert curve.coherence is None
    np.testing.assert_allclose(curve.magnitude, np.abs(analytic_h(curve.freq_hz)), rtol=5e-3)
    above_one = curve.freq_hz[curve.magnitude > 1]
    assert above_one.max() < np.sqrt(2) * FN_HZ < curve.freq_hz[curve.magnitude < 1].min()
