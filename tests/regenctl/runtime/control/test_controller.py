"""The controller core per cycle: estimator -> law -> mapping -> angle -> rate limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.base import ALL_OK, Health, Sample, VirtualClock
from regenctl.runtime.control.controller import Command, Controller
from regenctl.runtime.control.estimator import EstimatorParams
from regenctl.runtime.control.laws import FixedResistanceLaw, HInfinityLaw, Law, SkyhookLaw
from regenctl.runtime.control.mapping import Branch, force_at_resistance, map_force
from regenctl.runtime.control.model import SeatModel

T = 0.01
RATE = 600.0  # deg/s: 6 degrees (3 Ohm) per cycle
MODEL = SeatModel()


def make(law=None, **kw) -> Controller:
    return Controller(
        law or HInfinityLaw(), MODEL, EstimatorParams(), T, RATE, **{"fail_safe_ohm": 5.0, **kw}
    )


def sample(k: int, h=0.0, seat=0.0, base=0.0, angle=50.0, health=ALL_OK) -> Sample:
    return Sample(k * T, h, seat, base, 0.0, 0.0, angle, health)


def bad(channel: int, state: Health = Health.STALE) -> tuple[Health, ...]:
    return tuple(state if i == channel else Health.OK for i in range(6))


def sine_samples(n: int, angle_of=lambda k: None):
    """Relative sine motion at 1.5 Hz, 10 mm, floor at rest; rheostat angle as given."""
    w = 2 * math.pi * 1.5
    for k in range(n):
        t = k * T
        angle = angle_of(k)
        health = ALL_OK if angle is not None else bad(5, Health.MISSING)
        yield sample(
            k,
            0.01 * math.sin(w * t),
            -0.01 * w * w * math.sin(w * t),
            0.0,
            angle if angle is not None else math.nan,
            health,
        )


def test_command_is_consistent_with_estimate_law_and_mapping() -> None:
    c = make()
    for s in sine_samples(200):
        cmd = c.step(s)
    est = c.estimator
    assert isinstance(cmd, Command)
    assert (cmd.x1_m, cmd.h_dot_mps, cmd.x2_mps) == (est.h_m, est.h_dot_mps, est.zs_dot_mps)
    assert cmd.u_n == pytest.approx(4600.0 * cmd.x1_m - 600.0 * cmd.x2_mps)
    ref = map_force(cmd.u_n, cmd.x1_m, cmd.h_dot_mps, MODEL, re_hint=cmd.re_cmd_ohm)
    assert cmd.re_cmd_ohm == pytest.approx(ref.re_ohm)
    assert cmd.branch == int(ref.branch) and type(cmd.branch) is int
    assert cmd.u_lim2_n == pytest.approx(ref.u_lim2)
    assert cmd.re_at_angle_ohm == pytest.approx(cmd.angle_cmd_deg / 2.0)
    assert cmd.u_dev_n == pytest.approx(
        force_at_resistance(cmd.re_at_angle_ohm, cmd.x1_m, cmd.h_dot_mps, MODEL)
    )


def test_every_command_reports_the_model_forces_of_force_at_resistance() -> None:
    # u_lim2 = F(r_min) and u_dev = F(re_at_angle) for every branch, whether or not the rate
    # limit held the angle back (the controller reuses the mapping's forces when it can).
    c = make()
    measured = [10.0 + 17.0 * (k % 5) for k in range(400)]
    samples = list(sine_samples(400, angle_of=lambda k: measured[k]))
    branches = set()
    limited = unlimited = 0
    for k, s in enumerate(samples):
        if k == 150:
            c.swap_law(FixedResistanceLaw(33.0))
        if k == 250:
            c.swap_law(SkyhookLaw())
        cmd = c.fail_safe(s) if k % 37 == 0 else c.step(s)
        if not c.estimator.initialised:
            continue
        branches.add(cmd.branch)
        h, hd = cmd.x1_m, cmd.h_dot_mps
        assert cmd.u_lim2_n == force_at_resistance(MODEL.r_min, h, hd, MODEL)
        assert cmd.u_dev_n == force_at_resistance(cmd.re_at_angle_ohm, h, hd, MODEL)
        if cmd.re_at_angle_ohm == cmd.re_cmd_ohm:
            unlimited += 1
        else:
            limited += 1
    assert limited > 20 and unlimited > 20
    assert {Branch.SOLVED, Branch.SOFT_LIMIT, Branch.FIXED, Branch.FAIL_SAFE} <= branches


def test_default_fail_safe_resistance_is_the_configured_default() -> None:
    from regenctl.runtime.config import ControlConfig

    c = Controller(HInfinityLaw(), MODEL, EstimatorParams(), T, RATE)
    assert c.fail_safe_ohm == ControlConfig().fail_safe_ohm == 5.0
    # The figures in the docstring: c(5) = 452 N s/m, k(5) = 4889 N/m, damping ratio 0.36.
    zeta = MODEL.damping(5.0) / (2.0 * math.sqrt(MODEL.stiffness(5.0) * MODEL.mass_kg))
    assert MODEL.damping(5.0) == pytest.approx(452.4, abs=0.1)
    assert MODEL.stiffness(5.0) == pytest.approx(4889.1, abs=0.1)
    assert zeta == pytest.approx(0.36, abs=0.005)


def test_commanded_angle_moves_at_most_one_rate_step_from_the_last_command() -> None:
    """A measured angle that lags or jitters (here 10..28 deg, unrelated to the commands) seeds
    the first command only; after that each command is within one rate step (600 deg/s * 10
    ms) of the one before, so a lagging measurement cannot slow the rheostat down."""
    c = make()
    measured = [10.0 + 3.0 * (k % 7) for k in range(300)]
    prev = None
    for k, s in enumerate(sine_samples(300, angle_of=lambda k: measured[k])):
        cmd = c.step(s)
        ref = measured[k] if prev is None else prev
        assert abs(cmd.angle_cmd_deg - ref) <= 6.0 + 1e-9
        assert 0.0 <= cmd.angle_cmd_deg <= 100.0
        prev = cmd.angle_cmd_deg


def test_after_a_resync_the_measured_angle_seeds_the_next_command() -> None:
    c = make(FixedResistanceLaw(50.0))
    samples = list(sine_samples(3, angle_of=lambda k: 30.0))
    first = c.step(samples[0]).angle_cmd_deg
    assert first == pytest.approx(36.0)  # 30 + one 6 deg step towards 100
    assert c.step(samples[1]).angle_cmd_deg == pytest.approx(42.0)  # from the last command
    c.resync_rheostat()
    assert c.step(samples[2]).angle_cmd_deg == pytest.approx(36.0)  # from the measured 30


def test_without_a_measured_angle_the_last_command_seeds_the_rate_limit() -> None:
    c = make(FixedResistanceLaw(0.0))
    angles = [c.step(sample(k, angle=math.nan, health=bad(5))).angle_cmd_deg for k in range(20)]
    # no reference at all: the first command goes out as it is, then stays
    assert angles == [0.0] * 20
    c2 = make(FixedResistanceLaw(50.0))
    c2.step(sample(0, angle=0.0))  # measured 0 deg: first command 6 deg
    out = [c2.step(sample(k, angle=math.nan, health=bad(5))).angle_cmd_deg for k in range(1, 20)]
    assert out[:5] == pytest.approx([12.0, 18.0, 24.0, 30.0, 36.0])
    assert out[-1] == 100.0


def test_a_healthy_looking_angle_outside_the_travel_does_not_seed_the_rate_limit() -> None:
    c = make(FixedResistanceLaw(50.0))
    c.step(sample(0, angle=0.0))  # measured 0 deg: first command 6 deg
    out = [c.step(sample(k, angle=1e9)).angle_cmd_deg for k in range(1, 4)]
    # 1e9 deg is a sensor fault, not a position: the last command seeds the limit instead
    assert out == pytest.approx([12.0, 18.0, 24.0])


def test_fixed_law_bypasses_mapping_and_ignores_sensor_health() -> None:
    c = make(FixedResistanceLaw(12.0))
    cmd = c.step(sample(0, h=0.01, angle=24.0))
    assert cmd.branch == Branch.FIXED and cmd.re_cmd_ohm == 12.0 and math.isnan(cmd.u_n)
    all_bad = tuple(Health.INVALID for _ in range(6))
    cmd = c.step(sample(1, h=math.nan, seat=math.nan, base=math.nan, health=all_bad))
    assert cmd.branch == Branch.FIXED and cmd.re_cmd_ohm == 12.0
    assert make(FixedResistanceLaw(80.0)).step(sample(0)).re_cmd_ohm == 50.0  # clamped


@pytest.mark.parametrize("channel", [0, 1, 2])
def test_unhealthy_needed_channel_gives_fail_safe_then_control_resumes(channel: int) -> None:
    c = make()
    samples = list(sine_samples(300, angle_of=lambda k: 30.0))
    for s in samples[:200]:
        last = c.step(s)
        assert last.branch != Branch.FAIL_SAFE
    s = samples[200]
    faulty = Sample(
        s.t_s, s.deflection_m, s.seat_acc_mps2, s.base_acc_mps2, 0.0, 0.0, 30.0, bad(channel)
    )
    cmd = c.step(faulty)
    assert cmd.branch == Branch.FAIL_SAFE
    assert cmd.re_cmd_ohm == 5.0 and math.isnan(cmd.u_n)
    # one 6 deg step from the last command toward the fail-safe 10 deg (5 Ohm)
    prev = last.angle_cmd_deg
    assert cmd.angle_cmd_deg == pytest.approx(prev + min(6.0, max(-6.0, 10.0 - prev)))
    assert c.step(samples[201]).branch != Branch.FAIL_SAFE


def test_unhealthy_rheostat_angle_alone_does_not_stop_control() -> None:
    c = make()
    for s in sine_samples(100):  # angle MISSING throughout
        cmd = c.step(s)
    assert cmd.branch != Branch.FAIL_SAFE


def test_fail_safe_without_a_sample_coasts_the_estimator() -> None:
    c = make()
    for s in sine_samples(100, angle_of=lambda k: 40.0):
        c.step(s)
    h_before = c.estimator.h_m
    cmd = c.fail_safe(None)
    assert cmd.branch == Branch.FAIL_SAFE and cmd.re_cmd_ohm == 5.0
    assert math.isfinite(cmd.x1_m) and cmd.x1_m != h_before  # predicted one period ahead
    assert not c.estimator.valid
    nxt = list(sine_samples(102, angle_of=lambda k: 40.0))[101]
    prev = cmd.angle_cmd_deg
    cmd = c.fail_safe(nxt)
    # one 6 deg step from the last command toward the fail-safe 10 deg
    assert cmd.angle_cmd_deg == pytest.approx(prev + min(6.0, max(-6.0, 10.0 - prev)))


def test_fail_safe_with_a_sample_keeps_the_estimate_up_to_date() -> None:
    ref, c = make(), make()
    samples = list(sine_samples(150, angle_of=lambda k: 50.0))
    for s in samples[:100]:
        ref.step(s)
        c.step(s)
    for s in samples[100:]:
        ref.step(s)
        c.fail_safe(s)
    assert c.estimator.h_dot_mps == pytest.approx(ref.estimator.h_dot_mps)
    assert c.step(samples[-1]).branch != Branch.FAIL_SAFE


class NanLaw(Law):
    """A broken law (e.g. a bad gain file) whose force is NaN."""

    __slots__ = ()

    def force(self, x1_m: float, x2_mps: float, h_dot_mps: float) -> float:
        return math.nan

    def spec(self) -> str:
        return "nan"


def test_non_finite_force_gives_fail_safe() -> None:
    c = make(NanLaw())
    for s in sine_samples(20):
        cmd = c.step(s)
        assert cmd.branch == Branch.FAIL_SAFE and cmd.re_cmd_ohm == 5.0
    assert c.estimator.valid  # the estimate itself is fine and kept


def test_swap_law_is_in_effect_at_once_with_a_clean_state() -> None:
    """No mailbox in the controller: the loop calls it between two cycles (ControlLoop.apply)."""
    c = make()
    samples = list(sine_samples(60))
    for s in samples[:50]:
        c.step(s)
    c.swap_law(FixedResistanceLaw(20.0))
    assert isinstance(c.law, FixedResistanceLaw)
    assert c.step(samples[50]).branch == Branch.FIXED


def test_apply_live_is_all_or_nothing() -> None:
    c = make()
    with pytest.raises(ValueError, match="rate limit"):
        c.apply_live(law=SkyhookLaw(900.0), fail_safe_ohm=7.0, rate_limit_deg_s=0.0)
    assert isinstance(c.law, HInfinityLaw) and c.fail_safe_ohm == 5.0
    c.apply_live(law=SkyhookLaw(900.0), fail_safe_ohm=7.0, rate_limit_deg_s=100.0)
    assert c.law == SkyhookLaw(900.0) and c.fail_safe_ohm == 7.0
    assert c.limiter.max_step_deg == pytest.approx(100.0 * c.period_s)


def test_set_gains_replaces_the_hinf_gains_and_refuses_other_laws() -> None:
    c = make()
    c.set_gains(3000.0, -900.0)
    c.step(sample(0, h=0.01))
    assert c.law == HInfinityLaw((3000.0, -900.0))
    fixed = make(FixedResistanceLaw(10.0))
    with pytest.raises(ValueError, match="H-infinity"):
        fixed.set_gains(1.0, 2.0)


def test_reset_forgets_state() -> None:
    c = make()
    for s in sine_samples(50, angle_of=lambda k: 60.0):
        c.step(s)
    c.reset()
    assert not c.estimator.initialised and c.limiter.last_deg is None


def test_rejects_fail_safe_outside_the_range() -> None:
    with pytest.raises(ValueError, match="fail_safe_ohm"):
        make(fail_safe_ohm=60.0)
    with pytest.raises(ValueError, match="deg_per_ohm"):
        make(deg_per_ohm=0.0)


def test_before_the_first_healthy_deflection_force_laws_fail_safe() -> None:
    c = make()
    cmd = c.step(sample(0, h=math.nan, health=bad(0, Health.INVALID)))
    assert cmd.branch == Branch.FAIL_SAFE
    assert math.isnan(cmd.u_lim2_n) and math.isnan(cmd.u_dev_n)


# --- closed loop on the simulated seat ----------------------------------------------------------
def _closed_loop_rms_acc(law, duration_s: float = 25.0) -> tuple[float, set[int]]:
    from hal.sim.excitation import ExcitationParams, SineParams, make_excitation
    from hal.sim.params import SimSeatParams
    from hal.sim.seat import SimulatedSeat

    p = SimSeatParams()
    exc = ExcitationParams(kind="sine", sine=SineParams(freq_hz=1.2, amplitude_m=0.02))
    clock = VirtualClock()
    seat = SimulatedSeat(p, make_excitation(exc, p.dt_s, 0), clock)
    seat.open()
    c = Controller(law, MODEL, EstimatorParams(), T, p.rheostat.rate_limit_deg_s, fail_safe_ohm=5.0)
    start = clock.now()
    acc, branches = [], set()
    for k in range(int(duration_s / T)):
        clock.sleep_until(start + k * T)
        cmd = c.step(seat.read())
        seat.command_angle(cmd.angle_cmd_deg)
        if k * T > 10.0:
            acc.append(seat.truth.zs_acc)
            branches.add(cmd.branch)
    seat.close()
    return float(np.sqrt(np.mean(np.square(acc)))), branches


def test_hinf_controller_beats_the_soft_seat_at_resonance_on_the_simulated_seat() -> None:
    soft, _ = _closed_loop_rms_acc(FixedResistanceLaw(50.0))
    hinf, branches = _closed_loop_rms_acc(HInfinityLaw())
    assert hinf < 0.8 * soft  # about 0.87 against 1.32 m/s^2
    assert int(Branch.FAIL_SAFE) not in branches
    assert {int(Branch.SOFT_LIMIT), int(Branch.HARD_LIMIT), int(Branch.SOLVED)} <= branches


def test_a_law_that_observes_the_sample_sees_every_one_before_its_force() -> None:
    """The seam for a law that reads more than the estimate (a preview channel, issue 16)."""

    class Observer(HInfinityLaw):
        __slots__ = ("seen",)
        observes_sample = True

        def __init__(self) -> None:
            super().__init__()
            object.__setattr__(self, "seen", [])

        def observe(self, sample) -> None:
            self.seen.append(("observe", sample.t_s))

        def force(self, x1_m, x2_mps, h_dot_mps):
            self.seen.append(("force", None))
            return super().force(x1_m, x2_mps, h_dot_mps)

    law = Observer()
    c = make(law)
    samples = list(sine_samples(20))
    for k, s in enumerate(samples):
        c.fail_safe(s) if k == 10 else c.step(s)
    observed = [t for what, t in law.seen if what == "observe"]
    assert observed == [s.t_s for s in samples]  # every sample, the fail-safe cycle's too
    first_force = next(i for i, (what, _t) in enumerate(law.seen) if what == "force")
    assert law.seen[first_force - 1][0] == "observe"
    assert not HInfinityLaw().observes_sample
