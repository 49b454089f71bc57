"""The rheostat motor inside the plant kernel: rate limit, travel, the resistance the plant sees,
the stuck-motor fault and the command interface."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.base import HalIOError, VirtualClock
from hal.sim.params import FaultsParams, RheostatParams, RheostatStuckParams, SimSeatParams
from hal.sim.plant import Plant, lever_rad_per_m
from hal.sim.seat import SimulatedSeat

commands = st.lists(
    st.tuples(st.floats(-30.0, 130.0, allow_nan=False), st.integers(1, 120)),
    min_size=1,
    max_size=25,
)


def run_commands(params: SimSeatParams, seq, floor=None) -> dict[str, np.ndarray]:
    """Run the plant through ``seq`` of (command deg, steps to hold); concatenate outputs."""
    plant = Plant(params)
    parts = []
    k = 0
    for angle, hold in seq:
        plant.command(angle)
        if floor is None:
            z = np.zeros(hold)
            parts.append(plant.run(z, z, z))
        else:
            zv, vv, av = floor.samples(k + 1, hold)
            parts.append(plant.run(zv, vv, av))
        k += hold
    return {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}


@settings(max_examples=60, deadline=None)
@given(
    seq=commands,
    rate=st.sampled_from([50.0, 600.0, 5000.0]),
    plant=st.sampled_from(["integrated", "simplified"]),
)
def test_rheostat_never_exceeds_its_rate_limit(seq, rate: float, plant: str) -> None:
    rh = RheostatParams(rate_limit_deg_s=rate)
    params = SimSeatParams(plant=plant, rheostat=rh)
    out = run_commands(params, seq)
    angle = np.concatenate(([rh.initial_angle_deg], out["angle_deg"]))
    assert np.all(np.abs(np.diff(angle)) <= rate * params.dt_s * (1 + 1e-12))
    assert np.all((angle >= 0.0) & (angle <= rh.angle_max_deg))
    # the resistance is the one of the angle reached, never of the command
    np.testing.assert_array_equal(out["re_ohm"], np.clip(out["angle_deg"] / 2.0, 0.0, 50.0))
    # a command held long enough is reached exactly
    last_angle, last_hold = seq[-1]
    target = min(max(last_angle, 0.0), 100.0)
    start = angle[-1 - last_hold]
    if abs(target - start) <= rate * params.dt_s * (last_hold - 1):
        assert angle[-1] == pytest.approx(target, abs=1e-9)


def test_full_travel_takes_the_rate_limited_time() -> None:
    params = SimSeatParams()  # the default rate (1500 deg/s: 100 deg in 1/15 s)
    rate = params.rheostat.rate_limit_deg_s
    out = run_commands(params, [(0.0, 400)])
    reached = int(np.argmax(out["angle_deg"] == 0.0)) + 1
    assert reached == math.ceil(100.0 / (rate * params.dt_s))


def test_plant_current_follows_the_reached_resistance(sine_floor) -> None:
    # Recompute the exact circuit update of every step from the recorded outputs with the
    # recorded (reached) Re: it matches to rounding. With the commanded Re it would not.
    params = SimSeatParams(rheostat=RheostatParams(rate_limit_deg_s=200.0))
    floor = sine_floor(params.dt_s, 0.03, 2.0)
    seq = [(100.0, 300), (0.0, 400), (60.0, 300), (10.0, 300)]
    out = run_commands(params, seq, floor)
    ip = params.integrated
    h = np.concatenate(([0.0], out["h"]))
    v = np.concatenate(([0.0], out["h_dot"]))
    i = np.concatenate(([0.0], out["i"]))
    dt = params.dt_s
    pred = np.empty(len(out["i"]))
    for k in range(len(pred)):
        r = ip.ri_ohm + out["re_ohm"][k]
        a = dt * r / ip.inductance_h
        e = math.exp(-a)
        g = lever_rad_per_m(ip, h[k])
        w0, w1 = g * v[k], g * v[k + 1]
        kr = ip.ke_vspr / r
        tau_wd = (w1 - w0) / a
        pred[k] = kr * (w1 - tau_wd) + (i[k] - kr * (w0 - tau_wd)) * e
    assert np.abs(out["i"]).max() > 0.5
    np.testing.assert_allclose(out["i"], pred, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out["load_voltage"], np.abs(out["i"]) * out["re_ohm"])
    np.testing.assert_allclose(out["power"], out["i"] ** 2 * out["re_ohm"])
    # the ramps really were rate limited (so reached and commanded Re differed)
    assert np.any((out["re_ohm"] > 0.0) & (out["re_ohm"] < 50.0))


def test_stuck_rheostat_does_not_move(sine_floor) -> None:
    stuck = RheostatStuckParams(enabled=True, start_s=0.5, duration_s=1.0)
    params = SimSeatParams(faults=FaultsParams(rheostat_stuck=stuck))
    clock = VirtualClock()
    seat = SimulatedSeat(params, sine_floor(params.dt_s), clock, record_truth=True)
    seat.open()
    clock.advance(0.4)
    seat.command_angle(80.0)  # reached at 0.4 + 20 / 600 s
    clock.advance(0.2)
    seat.command_angle(0.0)  # 0.6 s: stuck since 0.5 s
    clock.advance(1.5)
    seat.read()
    rec = seat.truth_record()
    t, angle = rec["t"], rec["angle_deg"]
    assert angle[np.searchsorted(t, 0.45)] == 80.0
    during = (t >= 0.5 + 1e-9) & (t < 1.5)
    assert np.all(angle[during] == 80.0)
    assert angle[-1] == 0.0
    assert angle[np.searchsorted(t, 1.5 + 0.05)] < 80.0


def test_seat_clamps_commands_to_the_travel_and_rejects_nan(sine_floor) -> None:
    params = SimSeatParams()
    seat = SimulatedSeat(params, sine_floor(params.dt_s), VirtualClock())
    seat.open()
    seat.command_angle(150.0)
    assert seat.commanded_angle_deg == 100.0
    seat.command_angle(-5.0)
    assert seat.commanded_angle_deg == 0.0
    with pytest.raises(HalIOError):
        seat.command_angle(math.nan)
    assert seat.commanded_angle_deg == 0.0


def test_initial_angle_sets_the_starting_resistance() -> None:
    params = SimSeatParams(rheostat=dataclasses.replace(RheostatParams(), initial_angle_deg=20.0))
    z = np.zeros(5)
    out = Plant(params).run(z, z, z)
    assert np.all(out["re_ohm"] == 10.0)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"r_min_ohm": 50.0}, "r_min_ohm < r_max_ohm"),
        ({"r_min_ohm": -1.0}, "r_min_ohm"),
        ({"r_max_ohm": math.inf}, "r_max_ohm"),
        ({"deg_per_ohm": 3.0}, "never be reached"),  # 50 Ohm at 150 deg > 100 deg of travel
        ({"angle_max_deg": 80.0, "initial_angle_deg": 0.0}, "never be reached"),
        ({"deg_per_ohm": 0.0}, "deg_per_ohm"),
        ({"initial_angle_deg": 120.0}, "initial_angle_deg"),
        ({"initial_angle_deg": -1.0}, "initial_angle_deg"),
        ({"rate_limit_deg_s": 0.0}, "rate_limit_deg_s"),
        ({"rate_limit_deg_s": math.nan}, "rate_limit_deg_s"),
    ],
)
def test_rheostat_params_reject_inconsistent_values(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RheostatParams(**kw)


def test_rheostat_travel_beyond_r_max_is_allowed() -> None:
    # extra travel is a dead band at r_max: 120 deg of travel for 0..50 Ohm at 2 deg/Ohm
    rh = RheostatParams(angle_max_deg=120.0)
    params = SimSeatParams(rheostat=rh)
    plant = Plant(params)
    plant.command(120.0)
    z = np.zeros(100)
    out = plant.run(z, z, z)
    assert out["angle_deg"][-1] == 120.0
    assert out["re_ohm"][-1] == 50.0
