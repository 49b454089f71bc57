"""SimulatedSeat: clock following, catch-up, lifecycle, truth, HAL interfaces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.base import HalIOError, RheostatDrive, Sample, SensorSource, VirtualClock
from hal.sim.params import EndStopParams, IntegratedParams, SimplifiedParams, SimSeatParams
from hal.sim.plant import OUT_COLUMNS
from hal.sim.seat import SeatTruth, SimulatedSeat


def make_seat(
    sine_floor,
    params: SimSeatParams | None = None,
    start_s: float = 0.0,
    record: bool = False,
    amplitude_m: float = 0.02,
    freq_hz: float = 2.0,
):
    params = params or SimSeatParams()
    clock = VirtualClock(start_s)
    seat = SimulatedSeat(
        params, sine_floor(params.dt_s, amplitude_m, freq_hz), clock, record_truth=record
    )
    return seat, clock


def test_seat_is_a_sensor_source_and_a_rheostat_drive(sine_floor) -> None:
    seat, _ = make_seat(sine_floor)
    assert isinstance(seat, SensorSource)
    assert isinstance(seat, RheostatDrive)


def test_plant_time_zero_is_the_clock_at_open_and_reads_follow_the_clock(sine_floor) -> None:
    seat, clock = make_seat(sine_floor, start_s=1234.5)
    seat.open()
    assert seat.t_open_s == 1234.5
    for k in range(1, 301):
        clock.advance(0.01)
        s = seat.read()
        assert seat.steps == 10 * k
        assert s.t_s == pytest.approx(1234.5 + 0.01 * k, abs=1e-9)
    assert isinstance(s, Sample)
    assert all(
        type(getattr(s, f)) is float
        for f in (
            "t_s",
            "deflection_m",
            "seat_acc_mps2",
            "base_acc_mps2",
            "current_a",
            "voltage_v",
            "rheostat_angle_deg",
        )
    )


def test_partial_steps_are_carried_to_the_next_read(sine_floor) -> None:
    seat, clock = make_seat(sine_floor)
    seat.open()
    for k in range(1, 200):
        clock.advance(0.0105)
        seat.read()
        assert seat.steps == math.floor(0.0105 * k / 1e-3 + 1e-3)
    before = seat.steps
    seat.read()  # no time passed: no step
    assert seat.steps == before


def test_catch_up_after_a_long_gap_equals_steady_reads(sine_floor) -> None:
    steady, c1 = make_seat(sine_floor, record=True)
    stalled, c2 = make_seat(sine_floor, record=True)
    steady.open()
    stalled.open()
    for _ in range(700):
        c1.advance(0.01)
        steady.read()
    c2.advance(7.0)
    stalled.read()
    assert stalled.steps == steady.steps == 7000
    a, b = steady.truth_record(), stalled.truth_record()
    for name in OUT_COLUMNS:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert steady.truth == stalled.truth


def test_command_takes_effect_from_the_time_it_is_given(sine_floor) -> None:
    seat, clock = make_seat(sine_floor, record=True)
    seat.open()
    clock.advance(0.25)
    seat.command_angle(40.0)
    assert seat.steps == 250  # the command advanced the plant to now first
    clock.advance(0.25)
    seat.read()
    rec = seat.truth_record()
    assert np.all(rec["angle_deg"][:251] == 100.0)
    rate = seat.params.rheostat.rate_limit_deg_s  # the motor's first 1 ms step
    assert rec["angle_deg"][251] == pytest.approx(100.0 - rate * 1e-3)
    assert rec["angle_deg"][-1] == 40.0
    assert seat.read().rheostat_angle_deg == pytest.approx(40.0, abs=0.5)


def test_truth_and_truth_record(sine_floor) -> None:
    seat, clock = make_seat(sine_floor, record=True)
    seat.open()
    clock.advance(100.0)  # beyond the first record chunk
    seat.read()
    rec = seat.truth_record()
    assert set(rec) >= {
        "t",
        "zs",
        "zs_dot",
        "zs_acc",
        "zv",
        "zv_dot",
        "zv_acc",
        "h",
        "h_dot",
        "i",
        "load_current",
        "load_voltage",
        "power",
        "re_ohm",
        "angle_deg",
        "endstop_force",
    }
    assert all(v.dtype == np.float64 and len(v) == 100001 for v in rec.values())
    np.testing.assert_allclose(rec["t"], np.arange(100001) * 1e-3, atol=1e-9)
    np.testing.assert_allclose(rec["h"], rec["zs"] - rec["zv"], atol=1e-12)
    truth = seat.truth
    assert isinstance(truth, SeatTruth)
    assert truth.t == rec["t"][-1]
    assert truth.h == rec["h"][-1]


def test_truth_record_needs_recording(sine_floor) -> None:
    seat, _clock = make_seat(sine_floor)
    seat.open()
    with pytest.raises(RuntimeError):
        seat.truth_record()


def test_lifecycle(sine_floor) -> None:
    seat, clock = make_seat(sine_floor)
    with pytest.raises(HalIOError):
        seat.read()
    seat.open()
    clock.advance(1.0)
    seat.read()
    seat.open()  # already open (sensor source and drive are one object): no restart
    assert seat.steps == 1000
    seat.close()
    seat.close()
    with pytest.raises(HalIOError):
        seat.read()
    seat.open()  # a fresh start at the clock's time
    assert seat.steps == 0
    assert seat.t_open_s == 1.0
    clock.advance(0.5)
    seat.read()
    assert seat.steps == 500


def test_reopen_gives_the_same_run(sine_floor) -> None:
    seat, clock = make_seat(sine_floor)
    runs = []
    for _ in range(2):
        seat.open()
        samples = []
        for _ in range(100):
            clock.advance(0.01)
            samples.append(seat.read())
        runs.append([s.seat_acc_mps2 for s in samples])
        seat.close()
    assert runs[0] == runs[1]


def test_excitation_step_must_match_the_plant_step(sine_floor) -> None:
    with pytest.raises(ValueError, match="step"):
        SimulatedSeat(SimSeatParams(dt_s=1e-3), sine_floor(5e-4), VirtualClock())


@pytest.mark.parametrize("plant", ["integrated", "simplified"])
@pytest.mark.parametrize("dt_s", [1e-3, 2e-4])
def test_both_plants_at_both_steps_run_a_closed_loop(sine_floor, plant: str, dt_s: float) -> None:
    params = SimSeatParams(plant=plant, dt_s=dt_s)
    seat, clock = make_seat(sine_floor, params, amplitude_m=0.03, freq_hz=1.5)
    seat.open()
    for k in range(500):
        clock.advance(0.01)
        s = seat.read()
        seat.command_angle(0.0 if (k // 50) % 2 else 100.0)
    assert seat.steps == round(5.0 / dt_s)
    assert s.healthy
    assert math.isfinite(seat.truth.h)
    assert seat.end_stop_hits == 0


class _EmptyFloor:
    """An excitation that runs dry: it returns empty blocks."""

    dt_s = 1e-3
    duration_s = None

    def next_block(self, n: int):
        z = np.zeros(0)
        return z, z, z

    def reset(self) -> None:
        pass


def test_an_excitation_that_runs_dry_raises_instead_of_hanging() -> None:
    seat = SimulatedSeat(SimSeatParams(), _EmptyFloor(), VirtualClock())
    with pytest.raises(HalIOError, match="block of 0/0/0"):
        seat.open()


@pytest.mark.parametrize("dt_s", [0.0, -1e-3, math.nan, math.inf])
def test_seat_params_reject_a_step_that_is_not_positive(dt_s: float) -> None:
    with pytest.raises(ValueError, match="dt_s"):
        SimSeatParams(dt_s=dt_s)


def test_seat_params_reject_end_stops_too_stiff_for_the_step() -> None:
    # sqrt(5e6 / 1) = 2236 rad/s: the explicit contact would blow up at a 1 ms step
    stiff = IntegratedParams(mass_kg=1.0, end_stops=EndStopParams(stiffness_npm=5e6))
    with pytest.raises(ValueError, match="too stiff"):
        SimSeatParams(integrated=stiff)
    SimSeatParams(integrated=stiff, dt_s=1e-4)  # fine at a 0.1 ms step


def test_simplified_stroke_must_fit_the_integrated_geometry() -> None:
    # the simplified plant reports its current through the integrated model's lever
    wide = SimplifiedParams(end_stops=EndStopParams(lo_m=-0.3, hi_m=0.3))
    with pytest.raises(ValueError, match=r"simplified\.end_stops"):
        SimSeatParams(plant="simplified", simplified=wide)


class _Log:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict]] = []

    def info(self, event: str, **kw) -> None:
        self.events.append((event, kw))


def test_the_kernels_are_warmed_once_per_plant_and_a_slow_load_is_announced(monkeypatch) -> None:
    """The first cycle must not pay numba's load (or a cold compile): the backend warms the
    kernels on a throwaway seat before the real one exists, once per process and plant, and
    says so while a load lasts longer than COMPILE_NOTICE_S."""
    from hal import registry
    from hal.sim import backend as seat_mod

    monkeypatch.setattr(seat_mod, "_WARM", set())
    monkeypatch.setattr(seat_mod, "COMPILE_NOTICE_S", 0.0)  # every load counts as slow
    log = _Log()
    params = SimSeatParams()
    took = seat_mod.warm_kernels(params, log)
    assert took > 0.0 and params.plant in seat_mod._WARM
    names = [e for e, _ in log.events]
    assert names[-1] == "sim_kernels_ready" and log.events[-1][1]["plant"] == "integrated"
    assert seat_mod.warm_kernels(params, log) == 0.0  # once
    assert len(log.events) == len(names)
    calls: list[str] = []
    monkeypatch.setattr(seat_mod, "_WARM", set())
    real = seat_mod.warm_kernels
    monkeypatch.setattr(
        "hal.sim.backend.warm_kernels", lambda p, lg: calls.append(p.plant) or real(p, lg)
    )
    ctx = registry.BuildContext(clock=VirtualClock(), log=None)
    sensors = registry.create("sensors", "sim", params, ctx)
    assert registry.create("rheostat", "sim", params, ctx) is sensors
    assert calls == ["integrated"]  # one seat, one warm-up, before it was built
    sensors.open()
    assert sensors.steps == 0  # the throwaway's steps are not the real seat's
