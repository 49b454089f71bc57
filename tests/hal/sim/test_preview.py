"""The simulated seat's preview channel: the floor velocity ahead, its noise, faults and checks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hal.base import Health, Preview, Sample, VirtualClock
from hal.params import ConfigError, build
from hal.sim.params import ChannelFaultParams, PreviewParams, SimSeatParams
from hal.sim.seat import SimulatedSeat


def with_preview(params: SimSeatParams, fault: dict | None = None, **kw) -> SimSeatParams:
    params = dataclasses.replace(params, preview=PreviewParams(enabled=True, **kw))
    if fault:
        faults = dataclasses.replace(params.faults, preview=ChannelFaultParams(**fault))
        params = dataclasses.replace(params, faults=faults)
    return params


def run(params: SimSeatParams, floor, n: int, period_s: float = 0.01):
    clock = VirtualClock()
    seat = SimulatedSeat(params, floor, clock, record_truth=True)
    seat.open()
    samples = []
    for _ in range(n):
        clock.advance(period_s)
        samples.append(seat.read())
    return samples, seat


def floor_velocity_at(seat: SimulatedSeat, floor, t_s: np.ndarray) -> np.ndarray:
    """The floor's true velocity at plant times ``t_s`` (from the excitation, beyond the run)."""
    k = np.round(t_s / seat.params.dt_s).astype(int)
    _, v, _ = floor.samples(0, int(k.max()) + 1)
    return v[k]


def test_off_by_default_the_sample_has_no_preview(sine_floor) -> None:
    params = SimSeatParams()
    assert params.preview.enabled is False
    samples, seat = run(params, sine_floor(params.dt_s, 0.01, 1.5), 5)
    assert all(s.preview is None for s in samples)
    assert seat.preview_lead_s is None


@pytest.mark.parametrize("lead_s", [0.0, 0.001, 0.05, 0.4, 2.0])
def test_the_preview_is_the_floor_velocity_lead_seconds_ahead(
    exact_params, sine_floor, lead_s: float
) -> None:
    params = with_preview(exact_params(), lead_s=lead_s)
    floor = sine_floor(params.dt_s, 0.02, 2.3)
    samples, seat = run(params, floor, 1500)  # 15 s: the buffer is refilled many times
    t = np.array([s.t_s for s in samples])
    got = np.array([s.preview.floor_vel_mps for s in samples])
    want = floor_velocity_at(seat, type(floor)(params.dt_s, 0.02, 2.3), t + lead_s)
    np.testing.assert_array_equal(got, want)
    assert all(s.preview.lead_s == pytest.approx(lead_s) for s in samples)
    assert all(s.preview.health == Health.OK for s in samples)
    assert seat.preview_lead_s == pytest.approx(lead_s)


def test_the_lead_is_rounded_to_plant_steps(exact_params, sine_floor) -> None:
    params = with_preview(exact_params(), lead_s=0.0504)
    samples, _ = run(params, sine_floor(params.dt_s, 0.01, 1.0), 3)
    assert samples[0].preview.lead_s == pytest.approx(0.050, abs=1e-12)


def test_switching_the_preview_on_changes_no_other_channel(sine_floor) -> None:
    base = SimSeatParams(seed=3)  # default (noisy) sensors
    on = with_preview(base, lead_s=0.1, noise_std_mps=0.05)
    a, _ = run(base, sine_floor(base.dt_s, 0.01, 1.5), 300)
    b, _ = run(on, sine_floor(on.dt_s, 0.01, 1.5), 300)
    for sa, sb in zip(a, b, strict=True):
        assert dataclasses.replace(sb, preview=None) == sa


def test_noise_and_bias_have_the_given_statistics(exact_params, sine_floor) -> None:
    params = with_preview(exact_params(), lead_s=0.1, noise_std_mps=0.03, bias_mps=0.01)
    floor = sine_floor(params.dt_s, 0.01, 1.0)
    samples, seat = run(params, floor, 5000)
    t = np.array([s.t_s for s in samples])
    err = np.array([s.preview.floor_vel_mps for s in samples]) - floor_velocity_at(
        seat, type(floor)(params.dt_s, 0.01, 1.0), t + 0.1
    )
    assert err.mean() == pytest.approx(0.01, abs=0.002)
    assert err.std() == pytest.approx(0.03, rel=0.05)
    again, _ = run(params, sine_floor(params.dt_s, 0.01, 1.0), 5000)
    assert [s.preview for s in again] == [s.preview for s in samples]  # same seed, same noise


def test_quantisation_and_range(exact_params, sine_floor) -> None:
    params = with_preview(exact_params(), lead_s=0.02, quantum_mps=0.01, range_mps=0.1)
    samples, _ = run(params, sine_floor(params.dt_s, 0.02, 2.0), 200)  # peak 0.25 m/s
    v = np.array([s.preview.floor_vel_mps for s in samples])
    h = np.array([s.preview.health for s in samples])
    np.testing.assert_allclose(v / 0.01, np.round(v / 0.01), atol=1e-9)
    assert np.all(np.abs(v) <= 0.1 + 1e-12)
    assert np.all(h[np.abs(v) >= 0.1 - 1e-12] == Health.OUT_OF_RANGE)
    assert np.any(h == Health.OK)


@pytest.mark.parametrize(
    ("mode", "health"),
    [
        ("freeze", Health.STALE),
        ("dropout", Health.STALE),
        ("nan", Health.INVALID),
        ("out_of_range", Health.OUT_OF_RANGE),
    ],
)
def test_faults_act_inside_their_window_only(
    exact_params, sine_floor, mode: str, health: Health
) -> None:
    fault = {"mode": mode, "start_s": 0.5, "duration_s": 0.5}
    params = with_preview(exact_params(), fault=fault, lead_s=0.1)
    samples, _ = run(params, sine_floor(params.dt_s, 0.01, 1.5), 200)
    t = np.array([s.t_s for s in samples])
    inside = (t >= 0.5 - 1e-9) & (t < 1.0 - 1e-9)
    hl = np.array([s.preview.health for s in samples])
    v = np.array([s.preview.floor_vel_mps for s in samples])
    assert np.all(hl[inside] == health)
    assert np.all(hl[~inside] == Health.OK)
    first = int(np.argmax(inside))
    if mode in ("freeze", "dropout"):
        assert np.all(v[inside] == v[first - 1])
    elif mode == "nan":
        assert np.all(np.isnan(v[inside]))
    else:
        assert np.all(v[inside] > 2.0)
    # the sensor channels are untouched
    assert all(s.healthy for s in samples)


def test_a_preview_fault_from_the_start_holds_the_true_initial_value(
    exact_params, sine_floor
) -> None:
    params = with_preview(exact_params(), fault={"mode": "freeze"}, lead_s=0.1)
    floor = sine_floor(params.dt_s, 0.01, 1.5)
    samples, _ = run(params, floor, 10)
    _, v, _ = type(floor)(params.dt_s, 0.01, 1.5).samples(100, 1)  # zv'(0 + lead)
    assert all(s.preview.floor_vel_mps == v[0] for s in samples)
    assert all(s.preview.health == Health.STALE for s in samples)


def test_reopening_starts_the_preview_afresh(exact_params, sine_floor) -> None:
    params = with_preview(exact_params(), lead_s=0.3, noise_std_mps=0.01)
    clock = VirtualClock()
    seat = SimulatedSeat(params, sine_floor(params.dt_s, 0.01, 1.5), clock)
    runs = []
    for _ in range(2):
        seat.open()
        start = clock.now()
        got = []
        for k in range(1, 50):
            clock.sleep_until(start + 0.01 * k)
            got.append(seat.read().preview)
        seat.close()
        runs.append(got)
    assert runs[0] == runs[1]


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ({"lead_s": -0.1}, "lead_s"),
        ({"lead_s": 2.5}, "lead_s"),
        ({"lead_s": float("nan")}, "lead_s"),
        ({"noise_std_mps": -1.0}, "noise_std_mps"),
        ({"range_mps": 0.0}, "range_mps"),
        ({"enabled": "yes please"}, "enabled"),
        ({"lead": 0.1}, "lead"),
    ],
)
def test_bad_preview_settings_are_one_clear_error(values: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as err:
        build(PreviewParams, values, "hal.sim.preview")
    assert "\n" not in str(err.value)
    assert "hal.sim.preview" in str(err.value)


def test_the_sample_carries_a_preview_through_replace() -> None:
    s = Sample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, preview=Preview(0.1, 0.2))
    assert dataclasses.replace(s, deflection_m=0.01).preview == Preview(0.1, 0.2, Health.OK)
    assert s.healthy
    assert math.isfinite(s.preview.lead_s)
