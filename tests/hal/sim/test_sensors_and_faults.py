"""Sensor model (noise, bias, quantisation, delay, range) and fault injection."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hal.base import CHANNELS, Health, VirtualClock
from hal.sim.params import (
    ChannelFaultParams,
    ChannelSensorParams,
    FaultsParams,
    SimSeatParams,
)
from hal.sim.plant import COL
from hal.sim.seat import SimulatedSeat
from hal.sim.sensors import CHANNEL_COLUMNS

FIELDS = (
    "deflection_m",
    "seat_acc_mps2",
    "base_acc_mps2",
    "current_a",
    "voltage_v",
    "rheostat_angle_deg",
)


def with_sensor(params: SimSeatParams, channel: str, **kw) -> SimSeatParams:
    sensors = dataclasses.replace(params.sensors, **{channel: ChannelSensorParams(**kw)})
    return dataclasses.replace(params, sensors=sensors)


def with_fault(params: SimSeatParams, channel: str, **kw) -> SimSeatParams:
    faults = dataclasses.replace(params.faults, **{channel: ChannelFaultParams(**kw)})
    return dataclasses.replace(params, faults=faults)


def read_many(params: SimSeatParams, floor, n: int, period_s: float = 0.01, record: bool = False):
    clock = VirtualClock()
    seat = SimulatedSeat(params, floor, clock, record_truth=record)
    seat.open()
    samples = []
    for _ in range(n):
        clock.advance(period_s)
        samples.append(seat.read())
    return samples, seat


def column(samples, channel: str) -> np.ndarray:
    return np.array([getattr(s, FIELDS[CHANNELS.index(channel)]) for s in samples])


def health(samples, channel: str) -> list[Health]:
    return [s.channel_health(channel) for s in samples]


def test_channel_columns_follow_hal_channels() -> None:
    assert len(CHANNEL_COLUMNS) == len(CHANNELS)
    assert all(name in COL for name in CHANNEL_COLUMNS)


def test_noise_and_bias_statistics(exact_params, sine_floor) -> None:
    params = with_sensor(exact_params(), "deflection", noise_std=1e-3, bias=2e-3)
    samples, _ = read_many(params, sine_floor(params.dt_s), 5000)
    x = column(samples, "deflection")
    assert abs(x.mean() - 2e-3) < 4 * 1e-3 / math.sqrt(len(x))
    assert x.std() == pytest.approx(1e-3, rel=0.05)
    # successive reads are independent
    assert abs(np.corrcoef(x[:-1], x[1:])[0, 1]) < 0.06


def test_quantisation_puts_readings_on_the_grid(exact_params, sine_floor) -> None:
    q = 0.05
    params = with_sensor(exact_params(), "seat_acc", noise_std=0.3, quantum=q)
    samples, _ = read_many(params, sine_floor(params.dt_s, 0.01, 1.3), 500)
    x = column(samples, "seat_acc") / q
    np.testing.assert_allclose(x, np.round(x), atol=1e-9)
    assert len(np.unique(np.round(x))) > 10


def test_delay_reads_the_plant_whole_steps_back(exact_params, sine_floor) -> None:
    params = with_sensor(exact_params(), "seat_acc", delay_s=5e-3)
    params = with_sensor(params, "deflection", delay_s=37e-3)
    samples, seat = read_many(params, sine_floor(params.dt_s, 0.02, 2.0), 200, record=True)
    rec = seat.truth_record()
    rows = np.array([round((s.t_s - seat.t_open_s) / params.dt_s) for s in samples])
    np.testing.assert_array_equal(column(samples, "seat_acc"), rec["zs_acc"][rows - 5])
    np.testing.assert_array_equal(column(samples, "deflection"), rec["h"][np.maximum(rows - 37, 0)])
    np.testing.assert_array_equal(column(samples, "base_acc"), rec["zv_acc"][rows])
    assert np.ptp(column(samples, "deflection")) > 1e-3


def test_delay_works_the_same_from_the_ring_buffer(exact_params, sine_floor) -> None:
    params = with_sensor(exact_params(), "deflection", delay_s=0.2)
    ring, _ = read_many(params, sine_floor(params.dt_s, 0.02, 2.0), 300)
    full, _ = read_many(params, sine_floor(params.dt_s, 0.02, 2.0), 300, record=True)
    np.testing.assert_array_equal(column(ring, "deflection"), column(full, "deflection"))


def test_same_seed_same_run_and_another_seed_another_run(sine_floor) -> None:
    params = SimSeatParams(seed=7)
    a, _ = read_many(params, sine_floor(params.dt_s, 0.02, 2.0), 300)
    b, _ = read_many(params, sine_floor(params.dt_s, 0.02, 2.0), 300)
    c, _ = read_many(dataclasses.replace(params, seed=8), sine_floor(params.dt_s, 0.02, 2.0), 300)
    assert a == b
    assert column(a, "seat_acc").tolist() != column(c, "seat_acc").tolist()


def test_reading_outside_the_range_saturates_and_reports_out_of_range(
    exact_params, sine_floor
) -> None:
    params = with_sensor(exact_params(), "base_acc", range_lo=-0.5, range_hi=0.5)
    f = 2.0
    samples, _ = read_many(params, sine_floor(params.dt_s, 1.0 / (2 * math.pi * f) ** 2, f), 200)
    x = column(samples, "base_acc")
    hl = np.array(health(samples, "base_acc"))
    outside = hl == Health.OUT_OF_RANGE
    assert 0.2 < outside.mean() < 0.8
    assert np.all(np.abs(x[outside]) == 0.5)
    assert np.all(np.abs(x[~outside]) <= 0.5)
    assert np.all(hl[~outside] == Health.OK)


def test_faults_are_off_by_default(sine_floor) -> None:
    faults = FaultsParams()
    assert all(getattr(faults, ch).mode == "none" for ch in CHANNELS)
    assert not faults.rheostat_stuck.enabled
    params = SimSeatParams()
    samples, _ = read_many(params, sine_floor(params.dt_s, 0.01, 1.5, fade_s=1.0), 1000)
    assert all(s.healthy for s in samples)


def fault_run(exact_params, sine_floor, channel: str, **kw):
    params = with_fault(exact_params(), channel, start_s=0.5, duration_s=0.5, **kw)
    samples, _ = read_many(params, sine_floor(params.dt_s, 0.02, 2.0), 150)
    t = np.array([s.t_s for s in samples])
    inside = (t >= 0.5 - 1e-9) & (t < 1.0 - 1e-9)
    return samples, t, inside


def test_freeze_holds_the_last_value_and_reports_stale(exact_params, sine_floor) -> None:
    samples, _, inside = fault_run(exact_params, sine_floor, "deflection", mode="freeze")
    x = column(samples, "deflection")
    hl = np.array(health(samples, "deflection"))
    first = int(np.argmax(inside))
    assert np.all(x[inside] == x[first - 1])
    assert np.all(hl[inside] == Health.STALE)
    assert np.all(hl[~inside] == Health.OK)
    assert len(np.unique(x[~inside][-20:])) > 10  # moving again after the fault
    # the other channels are untouched
    assert all(s.channel_health("seat_acc") == Health.OK for s in samples)


def test_full_dropout_repeats_the_last_value_and_reports_stale(exact_params, sine_floor) -> None:
    samples, _, inside = fault_run(exact_params, sine_floor, "current", mode="dropout")
    x = column(samples, "current")
    hl = np.array(health(samples, "current"))
    first = int(np.argmax(inside))
    assert np.all(x[inside] == x[first - 1])
    assert np.all(hl[inside] == Health.STALE)
    assert np.all(hl[~inside] == Health.OK)


def test_partial_dropout_loses_the_given_fraction(exact_params, sine_floor) -> None:
    params = with_fault(exact_params(), "voltage", mode="dropout", dropout_rate=0.3)
    samples, _ = read_many(params, sine_floor(params.dt_s, 0.02, 2.0), 3000)
    hl = np.array(health(samples, "voltage"))
    x = column(samples, "voltage")
    lost = hl == Health.STALE
    assert lost.mean() == pytest.approx(0.3, abs=4 * math.sqrt(0.3 * 0.7 / len(hl)))
    idx = np.nonzero(lost)[0]
    idx = idx[idx > 0]
    np.testing.assert_array_equal(x[idx], x[idx - 1])  # a lost read repeats the last one


def test_nan_fault_gives_nan_and_invalid(exact_params, sine_floor) -> None:
    samples, _, inside = fault_run(exact_params, sine_floor, "seat_acc", mode="nan")
    x = column(samples, "seat_acc")
    hl = np.array(health(samples, "seat_acc"))
    assert np.all(np.isnan(x[inside]))
    assert np.all(hl[inside] == Health.INVALID)
    assert np.all(np.isfinite(x[~inside]))
    assert np.all(hl[~inside] == Health.OK)


def test_out_of_range_fault_gives_a_value_beyond_the_range(exact_params, sine_floor) -> None:
    params = with_sensor(exact_params(), "rheostat_angle", range_lo=-5.0, range_hi=105.0)
    params = with_fault(params, "rheostat_angle", mode="out_of_range", start_s=0.5, duration_s=0.5)
    samples, _ = read_many(params, sine_floor(params.dt_s), 150)
    t = np.array([s.t_s for s in samples])
    inside = (t >= 0.5 - 1e-9) & (t < 1.0 - 1e-9)
    x = column(samples, "rheostat_angle")
    hl = np.array(health(samples, "rheostat_angle"))
    assert np.all(x[inside] > 105.0)
    assert np.all(hl[inside] == Health.OUT_OF_RANGE)
    assert np.all(hl[~inside] == Health.OK)


def test_fault_lasting_forever_by_default(exact_params, sine_floor) -> None:
    params = with_fault(exact_params(), "base_acc", mode="nan", start_s=0.2)
    samples, _ = read_many(params, sine_floor(params.dt_s, 0.02, 2.0), 500)
    t = np.array([s.t_s for s in samples])
    hl = np.array(health(samples, "base_acc"))
    assert np.all(hl[t >= 0.2 + 1e-9] == Health.INVALID)
    assert np.all(hl[t < 0.2 - 1e-9] == Health.OK)


def test_default_sensors_are_small_but_on(sine_floor) -> None:
    params = SimSeatParams()
    samples, seat = read_many(params, sine_floor(params.dt_s), 500, record=True)
    # a still floor and a stuck seat: only noise (and quantisation) remain
    acc = column(samples, "seat_acc")
    assert 0.005 < acc.std() < 0.03
    assert np.abs(column(samples, "deflection")).max() < 1e-4
    assert seat.truth.h == 0.0


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"noise_std": -0.1}, "noise_std"),
        ({"quantum": -1e-3}, "quantum"),
        ({"delay_s": -1e-3}, "delay_s"),
        ({"delay_s": math.nan}, "delay_s"),
        ({"bias": math.inf}, "bias"),
        ({"range_lo": 1.0, "range_hi": -1.0}, "range_lo"),
    ],
)
def test_sensor_params_reject_impossible_values(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ChannelSensorParams(**kw)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"mode": "freeze", "start_s": -1.0}, "start_s"),
        ({"mode": "freeze", "duration_s": -1.0}, "duration_s"),
        ({"mode": "dropout", "dropout_rate": 1.5}, "dropout_rate"),
        ({"mode": "dropout", "dropout_rate": math.nan}, "dropout_rate"),
        ({"mode": "melt"}, "fault mode"),
    ],
)
def test_fault_params_reject_impossible_values(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ChannelFaultParams(**kw)
