"""ISO 2631-1 weightings and ride metrics against tabulated and analytic values."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from regenctl.studies.evaluation import iso2631
from regenctl.studies.evaluation.iso2631 import (
    CrestFactorWarning,
    a_w,
    crest_factor,
    mtvv,
    ride_metrics,
    rms,
    running_rms,
    seat_ratio,
    vdv,
    vdv_ratio,
    weight,
    weighting_gain,
    weighting_response,
)

SETTLE_S = 12.0  # the Wk/Wd slowest mode (0.4 Hz high-pass) decays as exp(-1.78 t)
STEADY_S = 40.0  # every test frequency below has an integer number of periods in 40 s

# ISO 2631-1:1997 Table A.2, factors x 1000 at the nominal one-third-octave frequencies. The
# Annex A formula reproduces them to the last digit except Wk(16 Hz): 768.7 against 768.
TABLE_A2_WK = {
    0.1: 31.2,
    0.2: 121,
    0.5: 418,
    0.8: 477,
    1.0: 482,
    1.6: 494,
    2.0: 531,
    2.5: 631,
    3.15: 804,
    4.0: 967,
    5.0: 1039,
    6.3: 1054,
    8.0: 1036,
    10.0: 988,
    12.5: 902,
    16.0: 768,
    20.0: 636,
    31.5: 405,
    40.0: 314,
    63.0: 186,
    80.0: 132,
    100.0: 88.7,
}
TABLE_A2_WD = {0.5: 853, 1.0: 1011, 2.0: 890, 4.0: 512, 8.0: 253, 16.0: 125, 31.5: 63.2}


def _steady_sine_response(
    f_hz: float, fs_hz: float, name: str = "Wk", method: str = "fft"
) -> tuple[float, float]:
    """Amplitude and phase (rad) of the weighted unit sine over the steady part."""
    t = np.arange(round((SETTLE_S + STEADY_S) * fs_hz)) / fs_hz
    y = weight(np.sin(2 * np.pi * f_hz * t), fs_hz, name, method)  # type: ignore[arg-type]
    steady = t >= SETTLE_S
    ts, ys = t[steady], y[steady]
    s, c = np.sin(2 * np.pi * f_hz * ts), np.cos(2 * np.pi * f_hz * ts)
    coef = np.linalg.lstsq(np.column_stack([s, c]), ys, rcond=None)[0]
    return math.hypot(*coef), math.atan2(coef[1], coef[0])


@pytest.mark.parametrize(("f_hz", "table"), TABLE_A2_WK.items())
def test_wk_gain_matches_table_a2(f_hz: float, table: float) -> None:
    assert weighting_gain("Wk", f_hz) * 1000 == pytest.approx(table, abs=0.8, rel=6e-4)


@pytest.mark.parametrize(("f_hz", "table"), TABLE_A2_WD.items())
def test_wd_gain_matches_table_a2(f_hz: float, table: float) -> None:
    assert weighting_gain("Wd", f_hz) * 1000 == pytest.approx(table, abs=0.6, rel=6e-4)


def test_wk_peaks_near_one_between_5_and_8_hz() -> None:
    f = np.logspace(-1, 2, 2000)
    g = weighting_gain("Wk", f)
    assert 5.0 < f[np.argmax(g)] < 8.0
    assert 1.0 < g.max() < 1.06


def test_weighting_gain_is_zero_at_dc_and_accepts_arrays() -> None:
    assert weighting_gain("Wk", 0.0) == 0.0
    out = weighting_gain("wd", np.array([0.0, 1.0]))
    assert isinstance(out, np.ndarray) and out.shape == (2,)


def test_unknown_weighting_name_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown frequency weighting"):
        weighting_gain("Wz", 1.0)


@pytest.mark.parametrize("f_hz", [0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 8.0, 12.5, 20.0, 40.0, 63.0, 80.0])
def test_fft_weighting_matches_analog_gain_and_phase_at_1khz(f_hz: float) -> None:
    amp, phase = _steady_sine_response(f_hz, 1000.0)
    h = weighting_response("Wk", f_hz)
    assert amp == pytest.approx(abs(h), rel=5e-3)
    assert phase == pytest.approx(np.angle(h), abs=5e-3)


@pytest.mark.parametrize("f_hz", [0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 40.0, 45.0])
@pytest.mark.parametrize("name", ["Wk", "Wd"])
def test_fft_weighting_is_exact_to_45hz_at_100hz_telemetry(name: str, f_hz: float) -> None:
    amp, phase = _steady_sine_response(f_hz, 100.0, name)
    h = weighting_response(name, f_hz)
    assert amp == pytest.approx(abs(h), rel=5e-4)
    assert phase == pytest.approx(np.angle(h), abs=1e-3)


@pytest.mark.parametrize(
    ("fs_hz", "f_hz", "bound"),
    [
        (1000.0, 5.0, 1e-4),
        (1000.0, 20.0, 1e-3),
        (1000.0, 45.0, 5e-3),
        (1000.0, 80.0, 1.5e-2),
        (5000.0, 80.0, 1e-3),
    ],
)
def test_iir_weighting_error_stays_within_documented_bound(
    fs_hz: float, f_hz: float, bound: float
) -> None:
    amp, _ = _steady_sine_response(f_hz, fs_hz, method="iir")
    assert abs(amp / weighting_gain("Wk", f_hz) - 1.0) < bound


def test_iir_weighting_refuses_rates_below_400hz() -> None:
    with pytest.raises(ValueError, match="use method='fft'"):
        weight(np.zeros(100), 100.0, method="iir")


def test_iir_and_fft_agree_on_broadband_a_w() -> None:
    rng = np.random.default_rng(1)
    x = rng.standard_normal(60_000)
    fft_aw = a_w(x, 1000.0)
    iir_aw = a_w(x, 1000.0, method="iir")
    assert iir_aw == pytest.approx(fft_aw, rel=5e-3)


def test_weighting_ignores_a_constant_offset() -> None:
    t = np.arange(20_000) / 1000.0
    x = np.sin(2 * np.pi * 3.0 * t)
    np.testing.assert_allclose(weight(x + 9.81, 1000.0), weight(x, 1000.0), atol=1e-9)


def test_weight_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="one-dimensional"):
        weight(np.zeros((3, 3)), 100.0)
    with pytest.raises(ValueError, match="NaN"):
        weight(np.array([0.0, np.nan, 1.0]), 100.0)
    with pytest.raises(ValueError, match="sampling rate"):
        weight(np.zeros(10), 0.0)
    with pytest.raises(ValueError, match="unknown weighting method"):
        weight(np.zeros(10), 100.0, method="bilinear")  # type: ignore[arg-type]


def _weighted_sine(f_hz: float, amplitude: float, fs_hz: float, duration_s: float) -> np.ndarray:
    """Steady weighted sine (settling part cut off), integer number of periods."""
    t = np.arange(round((SETTLE_S + duration_s) * fs_hz)) / fs_hz
    y = weight(amplitude * np.sin(2 * np.pi * f_hz * t), fs_hz)
    return y[t >= SETTLE_S]


def test_a_w_of_a_sine_is_gain_times_rms() -> None:
    fs, f, amp = 500.0, 4.0, 1.3
    t = np.arange(round(60 * fs)) / fs
    x = amp * np.sin(2 * np.pi * f * t)
    # 60 s record: the start-up transient costs well under 0.5 % of the mean square.
    assert a_w(x, fs) == pytest.approx(weighting_gain("Wk", f) * amp / math.sqrt(2), rel=5e-3)


def test_vdv_of_a_sine_is_fourth_root_of_three_halves_times_a_w_t_quarter() -> None:
    fs, duration = 500.0, 40.0
    y = _weighted_sine(2.0, 1.0, fs, duration)
    ratio = vdv(y, fs) / (rms(y) * duration**0.25)
    assert ratio == pytest.approx(1.5**0.25, rel=1e-3)
    assert ratio == pytest.approx(1.1067, abs=1e-4)


def test_vdv_of_gaussian_noise_is_fourth_root_of_three_times_a_w_t_quarter() -> None:
    fs, duration = 500.0, 400.0
    y = np.random.default_rng(7).standard_normal(round(fs * duration))
    assert vdv(y, fs) / (rms(y) * duration**0.25) == pytest.approx(3**0.25, rel=0.01)


def test_vdv_grows_with_exposure_as_fourth_root_of_duration() -> None:
    fs = 500.0
    short, long = _weighted_sine(2.0, 1.0, fs, 10.0), _weighted_sine(2.0, 1.0, fs, 160.0)
    assert vdv(long, fs) / vdv(short, fs) == pytest.approx(16**0.25, rel=1e-3)


def test_mtvv_of_a_stationary_sine_equals_a_w() -> None:
    fs = 500.0
    y = _weighted_sine(5.0, 0.8, fs, 20.0)
    assert mtvv(y, fs) == pytest.approx(rms(y), rel=1e-3)


def test_mtvv_catches_a_short_burst_that_rms_dilutes() -> None:
    fs = 500.0
    t = np.arange(round(60 * fs)) / fs
    burst = np.where((t > 30) & (t < 31), 3.0 * np.sin(2 * np.pi * 5 * t), 0.0)
    y = 0.1 * np.sin(2 * np.pi * 5 * t) + burst
    assert mtvv(y, fs) > 5 * rms(y)
    assert mtvv(y, fs) == pytest.approx(3.1 / math.sqrt(2), rel=0.01)


def test_running_rms_starts_at_rest_and_never_exceeds_steady_value() -> None:
    fs = 200.0
    y = np.sin(2 * np.pi * 5 * np.arange(2000) / fs)
    r = running_rms(y, fs)
    assert r.shape == y.shape
    assert r[0] < 0.1
    assert r[: int(fs)].max() <= r[int(fs) :].max() + 1e-12
    assert r[-1] == pytest.approx(1 / math.sqrt(2), rel=1e-6)


def test_crest_factor_of_a_sine_is_sqrt_two() -> None:
    y = _weighted_sine(3.0, 1.0, 1000.0, 10.0)
    assert crest_factor(y) == pytest.approx(math.sqrt(2), rel=1e-3)


def test_crest_factor_above_nine_warns() -> None:
    y = np.zeros(10_000)
    y[5000] = 1.0
    with pytest.warns(CrestFactorWarning):
        value = crest_factor(y)
    assert value > iso2631.CREST_FACTOR_LIMIT
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        crest_factor(y, warn=False)


def test_ratios_of_a_scaled_copy_are_the_scale() -> None:
    rng = np.random.default_rng(3)
    floor = rng.standard_normal(20_000)
    assert seat_ratio(0.4 * floor, floor, 200.0) == pytest.approx(0.4, rel=1e-12)
    assert vdv_ratio(0.4 * floor, floor, 200.0) == pytest.approx(0.4, rel=1e-12)


def test_ride_metrics_reports_every_table3_figure() -> None:
    fs = 200.0
    rng = np.random.default_rng(5)
    floor = rng.standard_normal(round(120 * fs))
    seat = 0.5 * floor
    m = ride_metrics(seat, floor, fs)
    assert m["rms"] == pytest.approx(rms(seat))
    assert m["fw_rms"] == pytest.approx(a_w(seat, fs))
    assert m["floor_fw_rms"] == pytest.approx(a_w(floor, fs))
    assert m["seat"] == pytest.approx(0.5)
    assert m["vdv_ratio"] == pytest.approx(0.5)
    assert m["vdv"] == pytest.approx(0.5 * m["floor_vdv"])
    assert m["fw_rms"] <= m["mtvv"] < 2 * m["fw_rms"]
    assert m["crest"] < iso2631.CREST_FACTOR_LIMIT and m["crest_over_limit"] is False
    assert m["duration_s"] == pytest.approx(120.0)


def test_ride_metrics_refuses_records_of_different_length() -> None:
    with pytest.raises(ValueError, match="differ in length"):
        ride_metrics(np.zeros(100), np.zeros(99), 100.0)


@pytest.mark.parametrize("fs_hz", [100.0, 1000.0])
def test_weighted_white_noise_carries_the_weighting_up_to_nyquist_and_nothing_above(
    fs_hz: float,
) -> None:
    # One-sided PSD of unit white noise is 2 / fs on 0..fs/2: a_w^2 = (2/fs) * int |W|^2 df.
    x = np.random.default_rng(4).standard_normal(round(300 * fs_hz))
    f = np.linspace(0.0, fs_hz / 2, 200_001)
    g2 = weighting_gain("Wk", f) ** 2
    expected = math.sqrt(2 / fs_hz * float(np.sum((g2[1:] + g2[:-1]) / 2 * np.diff(f))))
    assert a_w(x, fs_hz) == pytest.approx(expected, rel=0.02)


def test_weighting_error_reports_fft_exact_near_nyquist_and_iir_low_at_80hz() -> None:
    fft_err = iso2631.weighting_error("Wk", 100.0, np.array([10.0, 49.0]), duration_s=20.0)
    assert np.all(np.abs(fft_err) < 1e-4)
    iir_err = iso2631.weighting_error("Wk", 1000.0, np.array([80.0]), "iir", duration_s=20.0)
    assert -0.02 < iir_err[0] < -0.005
