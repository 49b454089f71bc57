"""The loop's detectors as objects (regenctl.runtime.loop.detectors), each against the inline
code it replaced in ControlLoop.run (kept here as the reference), on random cycles."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from hal.base import ALL_OK, CHANNELS, Health, Sample
from regenctl.runtime.loop import FrozenSensor, OverrunStorm, RheostatTracking

NAN = math.nan
# few distinct values, so repeats (frozen channels) are common; NaN and -0.0 among them
VALUES = st.sampled_from([0.0, -0.0, 1.0, 2.5, NAN, math.inf])
HEALTH = st.sampled_from([Health.OK, Health.OK, Health.OK, Health.STALE])


@st.composite
def samples(draw):
    vals = draw(st.lists(VALUES, min_size=6, max_size=6))
    health = tuple(draw(st.lists(HEALTH, min_size=6, max_size=6)))
    return Sample(0.0, *vals, health)


def _frozen_reference(seq, stuck, reset_at=None):
    prev_vals = [NAN] * len(CHANNELS)
    same = [0] * len(CHANNELS)
    out = []
    for n, sample in enumerate(seq):
        if n == reset_at:
            same = [0] * len(CHANNELS)
        frozen = 0
        vals = (
            sample.deflection_m,
            sample.seat_acc_mps2,
            sample.base_acc_mps2,
            sample.current_a,
            sample.voltage_v,
            sample.rheostat_angle_deg,
        )
        for i in range(len(vals)):
            v = vals[i]
            if v == prev_vals[i] and not sample.health[i]:
                same[i] += 1
                if same[i] >= stuck:
                    frozen |= 1 << i
            else:
                same[i] = 0
                prev_vals[i] = v
        out.append(frozen)
    return out


@settings(max_examples=150, deadline=None)
@given(
    seq=st.lists(samples(), min_size=1, max_size=40),
    stuck=st.integers(1, 5),
    reset_at=st.none() | st.integers(0, 40),
)
def test_frozen_sensor_flags_what_the_inline_code_flagged(seq, stuck, reset_at):
    det = FrozenSensor(stuck)
    got = []
    for n, s in enumerate(seq):
        if n == reset_at:
            det.reset()
        got.append(det.update(s))
    assert got == _frozen_reference(seq, stuck, reset_at)


def test_frozen_sensor_off_and_on():
    s = Sample(0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 20.0, ALL_OK)
    off = FrozenSensor(0)
    assert [off.update(s) for _ in range(10)] == [0] * 10
    on = FrozenSensor(3)
    assert [on.update(s) for _ in range(5)] == [0, 0, 0, 0b111111, 0b111111]


def _tracking_reference(steps, tol, cycles):
    last_cmd = prev_cmd = NAN
    meas = NAN  # the healthy angle of the check before (NaN after an unhealthy one)
    track_bad = 0
    out = []
    for kind, angle, healthy in steps:
        if kind == "check":
            bad = False
            if tol and healthy and last_cmd == last_cmd:
                lo = hi = last_cmd
                if prev_cmd == prev_cmd and track_bad < cycles:
                    lo, hi = min(lo, prev_cmd), max(hi, prev_cmd)
                below, above = angle < lo - tol, angle > hi + tol
                towards = meas == meas and (
                    (below and angle - meas > tol) or (above and meas - angle > tol)
                )
                if (below or above) and not towards:
                    track_bad += 1
                    bad = track_bad >= cycles
                else:
                    track_bad = 0
            else:
                track_bad = 0
            meas = angle if healthy else NAN
            out.append(bad)
        elif kind == "cmd":
            prev_cmd, last_cmd = last_cmd, angle
        elif kind == "fail":
            prev_cmd = last_cmd = NAN
        else:  # no sample
            track_bad = 0
    return out


STEPS = st.tuples(
    st.sampled_from(["check", "check", "cmd", "cmd", "fail", "none"]),
    st.sampled_from([0.0, 10.0, 12.0, 14.0, 20.0, 40.0, 100.0]),
    st.booleans(),
)


@settings(max_examples=200, deadline=None)
@given(
    steps=st.lists(STEPS, max_size=60),
    tol=st.sampled_from([0.0, 3.0]),
    cycles=st.integers(1, 4),
)
def test_rheostat_tracking_flags_what_the_inline_code_flagged(steps, tol, cycles):
    det = RheostatTracking(tol, cycles)
    got = []
    for kind, angle, healthy in steps:
        if kind == "check":
            got.append(det.update(angle, healthy))
        elif kind == "cmd":
            det.commanded(angle)
        elif kind == "fail":
            det.write_failed()
        else:
            det.reset()
    assert got == _tracking_reference(steps, tol, cycles)


@settings(max_examples=150, deadline=None)
@given(
    overruns=st.lists(st.booleans(), max_size=120),
    window=st.integers(0, 12),
    limit=st.integers(1, 6),
)
def test_overrun_storm_counts_the_last_window_of_cycles(overruns, window, limit):
    det = OverrunStorm(window, limit)
    for n, o in enumerate(overruns):
        active = det.update(o)
        recent = overruns[max(0, n + 1 - window) : n + 1] if window else []
        assert det.count == (sum(recent) if window else 0)
        assert active == det.active == (bool(window) and sum(recent) >= limit)
    det.reset()
    assert det.count == 0 and not det.active


def test_a_motor_turning_at_its_rate_limit_behind_a_ramp_is_following():
    """The bench's case: commands rate-limited to the motor's 15 deg a cycle, the measured angle
    two and a half commands behind (the command reached the motor late): outside the last two
    commands for the whole ramp, but turning 15 deg a cycle towards them."""
    det = RheostatTracking(3.0, 5)
    cmds = [3.39 + 15.0 * k for k in range(7)]
    flagged = []
    for c in cmds:
        det.commanded(c)
        flagged.append(det.update(max(3.39, c - 37.5), True))
    assert not any(flagged)
    # the same ramp with the motor turning late, then stopping at 40 deg (k = 5): still from
    # k = 6, five cycles counted (6-10), a fault from k = 10 on
    det = RheostatTracking(3.0, 5)
    flagged = []
    for k in range(12):
        det.commanded(3.39 + 15.0 * k)
        flagged.append(det.update(min(3.39 + 15.0 * k - 37.5, 40.0) if k > 2 else 3.39, True))
    assert flagged == [False] * 10 + [True] * 2


def test_a_motor_turning_slower_than_the_tolerance_a_cycle_is_not_following():
    det = RheostatTracking(3.0, 5)
    det.commanded(90.0)
    flagged = [det.update(10.0 + 2.0 * k, True) for k in range(6)]  # 200 deg/s towards 90
    assert flagged == [False] * 4 + [True] * 2
    det = RheostatTracking(3.0, 5)
    det.commanded(90.0)
    flagged = [det.update(50.0 - 10.0 * k, True) for k in range(6)]  # fast, the wrong way
    assert flagged == [False] * 4 + [True] * 2
