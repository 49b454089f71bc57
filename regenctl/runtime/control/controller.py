"""One control cycle: estimator -> law -> force mapping (Eq. 21-24) -> angle -> rate limit.

:class:`Controller` is plain Python on floats (a few microseconds per cycle) and holds all the
state of the controller core: the estimator, the active law and the rheostat rate limiter. The
loop calls :meth:`Controller.step` with each healthy-or-not sample, :meth:`Controller.fail_safe`
when the HAL raised, sends ``Command.angle_cmd_deg`` to the rheostat and records the command.

What an unhealthy sample does (:meth:`Controller.step` never raises on sensor trouble):

- the estimator always takes the sample and copes with the missing channels itself (it coasts,
  see :mod:`regenctl.runtime.control.estimator`);
- a force law (H-infinity, skyhook) needs the deflection and both accelerations; while the
  estimator is not :attr:`~regenctl.runtime.control.estimator.StateEstimator.valid` (a needed
  channel missing for longer than ``EstimatorParams.max_coast_s``, 0 by default: from the first bad
  sample), or the law's force is not finite, the command is the fail-safe resistance with
  branch ``FAIL_SAFE``; control resumes by itself on the first cycle the estimate is valid again;
- a fixed-resistance law needs no sensor and keeps commanding its resistance;
- the measured rheostat angle, when healthy and finite, seeds the rate limiter (the command moves
  at most one rate-limit step from where the rheostat actually is); otherwise the last command
  does.

Live changes have one path, :meth:`Controller.apply_live` (law, fail-safe resistance, end-stop
protection, rheostat rate limit; :meth:`Controller.swap_law` and :meth:`Controller.set_gains` are
short forms of it). It applies the change at once, all together or not at all, and keeps no
mailbox of its own: it is called in the thread that runs the controller, between two cycles. A
change from another thread (hot reload) goes to the loop's one mailbox,
:meth:`regenctl.runtime.loop.ControlLoop.apply`, which calls this at the cycle boundary.

End-stop protection (:class:`EndStopParams`, off unless enabled): while the seat moves toward an
end of the stroke with enough energy to reach that end's zone (the last ``zone_m``), a fixed or
force law's resistance is replaced by ``r_min`` (the hardest the seat can be, Eq. 11-12) so the
seat stiffens before it hits the stop. The reach is the undamped swing amplitude
A = sqrt(h^2 + (h'/w)^2), w = sqrt(k0 / m) (Eq. 11 at its softest): it acts early enough for the
rheostat's travel (50 to 0 Ohm takes 170 ms at 600 deg/s), and a motion whose swing stays clear
of the zones, the middle of the stroke, is never touched. The fail-safe is kept as it is (no
trustworthy estimate then).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from hal.base import CHANNEL_INDEX, Health, Sample
from hal.params import param
from regenctl.runtime.control.estimator import EstimatorParams, StateEstimator
from regenctl.runtime.control.laws import HInfinityLaw, Law
from regenctl.runtime.control.mapping import (
    MAPPING_RULES,
    AngleRateLimiter,
    Branch,
    force_at_resistance,
    map_force,
)
from regenctl.runtime.control.model import SeatModel

_NAN = math.nan
_ANGLE = CHANNEL_INDEX["rheostat_angle"]
# Module constants: an enum member lookup on its class costs ~70 ns, every cycle.
_OK = Health.OK
_FIXED = int(Branch.FIXED)
_FAIL_SAFE = int(Branch.FAIL_SAFE)
_PLANNED = int(Branch.PLANNED)
_HARD_LIMIT = int(Branch.HARD_LIMIT)


@dataclass(frozen=True)
class EndStopParams:
    """End-stop protection: go hard near the stroke ends when moving toward them (live)."""

    enabled: bool = param(False, live=True, doc="stiffen the seat near the stroke ends")
    lo_m: float = param(
        -0.06, unit="m", lo=-0.5, hi=0.0, live=True, doc="lower end of the stroke, h (m)"
    )
    hi_m: float = param(
        0.06, unit="m", lo=0.0, hi=0.5, live=True, doc="upper end of the stroke, h (m)"
    )
    zone_m: float = param(
        0.004,
        unit="m",
        lo=0.0,
        hi=0.25,
        live=True,
        doc="the last part of the stroke at each end a swing must not reach at the law's Re",
    )

    def __post_init__(self) -> None:
        if not self.lo_m + self.zone_m < self.hi_m - self.zone_m:
            raise ValueError(
                f"end-stop zones overlap: lo_m {self.lo_m:g} + zone_m {self.zone_m:g} must be "
                f"below hi_m {self.hi_m:g} - zone_m"
            )


class Command(NamedTuple):
    """What one cycle decided (a slotted, immutable record; also a plain tuple for telemetry).

    Attributes:
        x1_m: estimated deflection x1 = h = zs - zv, m.
        h_dot_mps: estimated deflection rate h', m/s.
        x2_mps: estimated seat absolute velocity x2 = zs', m/s.
        u_n: force demanded by the law (Eq. 18), N; NaN when no force was demanded (FIXED,
            FAIL_SAFE).
        u_lim2_n: force available at r_min (Eq. 22), N; NaN before the estimator is seeded.
        branch: the :class:`~regenctl.runtime.control.mapping.Branch` taken, as an int.
        re_cmd_ohm: resistance wanted this cycle, Ohm.
        angle_cmd_deg: angle sent to the rheostat after rate limiting, degrees.
        re_at_angle_ohm: resistance at ``angle_cmd_deg``, Ohm.
        u_dev_n: model force at ``re_at_angle_ohm`` (Eq. 24 right side), N; NaN before the
            estimator is seeded.
    """

    x1_m: float
    h_dot_mps: float
    x2_mps: float
    u_n: float
    u_lim2_n: float
    branch: int
    re_cmd_ohm: float
    angle_cmd_deg: float
    re_at_angle_ohm: float
    u_dev_n: float


class Controller:
    """The controller core for one seat.

    Args:
        law: the initial control law.
        model: the simplified seat model (Table 2) and resistance range.
        estimator_params: tunables of the state estimator.
        period_s: control period, s (0.01 at 100 Hz).
        rheostat_rate_limit_deg_s: fastest rheostat rotation, deg/s.
        deg_per_ohm: rheostat angle per Ohm (2 on the paper's 0-100 deg, 0-50 Ohm rheostat).
        fail_safe_ohm: resistance commanded on a fault, Ohm, within [r_min, r_max]. The default
            5 Ohm is the daemon's configured default (``regenctl.runtime.config``
            ``ControlConfig.fail_safe_ohm``, the source of truth): with Table 2, c(5) = 452
            N s/m and k(5) = 4889 N/m, a damping ratio of 0.36 at 80 kg (0.60 at 0 Ohm, 0.11 at
            50 Ohm).
        mapping_rule: force-to-resistance rule of
            :func:`~regenctl.runtime.control.mapping.map_force`, ``closest`` (default) or ``paper``
            (Eq. 23 as written).

    A law with ``plans_resistance`` (:class:`~regenctl.runtime.control.lq.PlannedLQLaw`) chooses the
    resistance itself from the state, the rheostat's present position and its step per
    cycle (branch ``PLANNED``); the mapping is then skipped.
    """

    def __init__(
        self,
        law: Law,
        model: SeatModel,
        estimator_params: EstimatorParams,
        period_s: float,
        rheostat_rate_limit_deg_s: float,
        deg_per_ohm: float = 2.0,
        fail_safe_ohm: float = 5.0,
        end_stop: EndStopParams | None = None,
        mapping_rule: str = "closest",
    ) -> None:
        if mapping_rule not in MAPPING_RULES:
            raise ValueError(f"mapping_rule must be one of {MAPPING_RULES}, got {mapping_rule!r}")
        self.mapping_rule = mapping_rule
        if not deg_per_ohm > 0.0:
            raise ValueError(f"deg_per_ohm must be > 0, got {deg_per_ohm}")
        if not model.r_min <= fail_safe_ohm <= model.r_max:
            raise ValueError(
                f"fail_safe_ohm {fail_safe_ohm} outside [{model.r_min}, {model.r_max}] Ohm"
            )
        self.model = model
        self.period_s = float(period_s)
        self.deg_per_ohm = float(deg_per_ohm)
        self.fail_safe_ohm = float(fail_safe_ohm)
        self.estimator = StateEstimator(estimator_params, period_s)
        self.limiter = AngleRateLimiter(
            rheostat_rate_limit_deg_s,
            period_s,
            model.r_min * deg_per_ohm,
            model.r_max * deg_per_ohm,
        )
        self._law = law
        self.end_stop = end_stop or EndStopParams()
        self._reach2_lo = self._reach2_hi = self._reach2_min = self._inv_omega = 0.0
        self._set_end_stop(self.end_stop)
        #: Cycles in which end-stop protection replaced the law's resistance.
        self.end_stop_cycles = 0

    @property
    def law(self) -> Law:
        """The law in use."""
        return self._law

    def apply_live(
        self,
        law: Law | None = None,
        fail_safe_ohm: float | None = None,
        end_stop: EndStopParams | None = None,
        rate_limit_deg_s: float | None = None,
    ) -> None:
        """The one path for a live change: in effect at once, every part together.

        Any argument left None is kept. A swapped-in law starts from a clean state (its
        :meth:`~regenctl.runtime.control.laws.Law.reset`). Call it between two cycles, in the
        thread that runs the controller (the loop does, for a
        :class:`~regenctl.runtime.loop.LiveChange`); it is not a mailbox.

        Raises:
            ValueError: a fail-safe resistance outside [r_min, r_max] or a rate limit that is
                not positive; nothing is changed.
        """
        m = self.model
        if fail_safe_ohm is not None and not m.r_min <= fail_safe_ohm <= m.r_max:
            raise ValueError(f"fail_safe_ohm {fail_safe_ohm} outside [{m.r_min}, {m.r_max}] Ohm")
        if rate_limit_deg_s is not None and not rate_limit_deg_s > 0.0:
            raise ValueError(f"rate limit must be > 0 deg/s, got {rate_limit_deg_s}")
        if law is not None:
            law.reset()
            self._law = law
        if fail_safe_ohm is not None:
            self.fail_safe_ohm = float(fail_safe_ohm)
        if end_stop is not None:
            self._set_end_stop(end_stop)
        if rate_limit_deg_s is not None:
            self.limiter.max_step_deg = rate_limit_deg_s * self.period_s

    def swap_law(self, law: Law) -> None:
        """Use ``law`` from now on (:meth:`apply_live`)."""
        self.apply_live(law=law)

    def set_gains(self, k1: float, k2: float) -> None:
        """New H-infinity gains K = [k1, k2] from now on (:meth:`apply_live`).

        Raises:
            ValueError: when the law in use is not an :class:`HInfinityLaw`.
        """
        if not isinstance(self._law, HInfinityLaw):
            raise ValueError(f"set_gains needs an H-infinity law, the law is {self._law!r}")
        self.swap_law(HInfinityLaw((k1, k2)))

    def resync_rheostat(self) -> None:
        """Forget the rate limiter's position: the next command steps from the measured angle
        (after a failed write the motor may be anywhere between the last two commands)."""
        self.limiter.reset()

    def reset(self) -> None:
        """Forget the estimator state, the rate limiter's position and the law's state."""
        self.estimator.reset()
        self.limiter.reset()
        self._law.reset()

    def _set_end_stop(self, p: EndStopParams) -> None:
        self.end_stop = p
        m = self.model
        self._inv_omega = math.sqrt(m.mass_kg / m.k0) if m.k0 > 0 else 0.0
        if p.enabled:
            lo, hi = -(p.lo_m + p.zone_m), p.hi_m - p.zone_m  # distances from h = 0
            self._reach2_lo, self._reach2_hi = lo * lo, hi * hi
        else:
            self._reach2_lo = self._reach2_hi = math.inf
        self._reach2_min = min(self._reach2_lo, self._reach2_hi)

    def _guard(self, re: float, branch: int) -> tuple[float, int]:
        """End-stop protection: r_min (branch HARD_LIMIT) while the seat moves toward an end
        with a swing amplitude that reaches that end's zone."""
        est = self.estimator
        h = est.h_m
        v = est.h_dot_mps * self._inv_omega
        a2 = h * h + v * v  # squared swing amplitude, m^2 (NaN fails every test below)
        if not a2 >= self._reach2_min or not est.initialised:
            return re, branch
        if (v > 0.0 and a2 >= self._reach2_hi) or (v < 0.0 and a2 >= self._reach2_lo):
            self.end_stop_cycles += 1
            return self.model.r_min, _HARD_LIMIT
        return re, branch

    def _seed(self, sample: Sample | None) -> float | None:
        """The measured angle, when it is healthy, finite and inside the rheostat's travel
        (a reading outside it is a sensor fault, not a position to start rate limiting from)."""
        if sample is None or sample.health[_ANGLE] != _OK:
            return None
        angle = sample.rheostat_angle_deg
        lim = self.limiter
        slack = lim.max_step_deg
        if not (math.isfinite(angle) and lim.lo_deg - slack <= angle <= lim.hi_deg + slack):
            return None
        return angle

    def _finish(
        self,
        re: float,
        branch: int,
        u: float,
        seed: float | None,
        u_lim2: float = _NAN,
        force_at_re: float = _NAN,
    ) -> Command:
        """The command for resistance ``re``: rate-limited angle and the model forces.

        ``u_lim2`` and ``force_at_re`` are the mapping's F(r_min) and F(re) for the present
        estimate, when it ran (they are not computed again); NaN otherwise.
        """
        est = self.estimator
        h = est.h_m
        hd = est.h_dot_mps
        dpo = self.deg_per_ohm
        angle = self.limiter.limit(re * dpo, seed)
        re_at = angle / dpo
        if est.initialised:
            m = self.model
            if u_lim2 != u_lim2:  # NaN: the mapping did not run
                u_lim2 = force_at_resistance(m.r_min, h, hd, m)
            if re_at == re and force_at_re == force_at_re:
                u_dev = force_at_re
            else:
                u_dev = force_at_resistance(re_at, h, hd, m)
        else:
            u_lim2 = u_dev = _NAN
        return Command(h, hd, est.zs_dot_mps, u, u_lim2, int(branch), re, angle, re_at, u_dev)

    def step(self, sample: Sample) -> Command:
        """Run one cycle on ``sample`` and return the command (see the module docstring)."""
        est = self.estimator
        est.update_sample(sample)
        seed = self._seed(sample)
        law = self._law
        if law.observes_sample:
            law.observe(sample)
        fixed = law.fixed_re_ohm
        m = self.model
        if fixed is not None:
            re = min(max(fixed, m.r_min), m.r_max)
            re, branch = self._guard(re, _FIXED)
            return self._finish(re, branch, _NAN, seed)
        if not est.valid:
            return self._finish(self.fail_safe_ohm, _FAIL_SAFE, _NAN, seed)
        h = est.h_m
        hd = est.h_dot_mps
        if law.plans_resistance:
            return self._planned(law, h, hd, seed)
        u = law.force(h, est.zs_dot_mps, hd)
        if not (math.isfinite(u) and math.isfinite(h) and math.isfinite(hd)):
            if not (math.isfinite(h) and math.isfinite(hd) and math.isfinite(est.zs_dot_mps)):
                est.reset()
            return self._finish(self.fail_safe_ohm, _FAIL_SAFE, _NAN, seed)
        hint = seed / self.deg_per_ohm if seed is not None else None
        if hint is None and self.limiter.last_deg is not None:
            hint = self.limiter.last_deg / self.deg_per_ohm
        res = map_force(u, h, hd, m, hint, self.mapping_rule)
        re, branch = self._guard(res.re_ohm, res.branch)
        if branch is not res.branch:  # protection took over: F(re) of the mapping is not it
            return self._finish(re, branch, u, seed, res.u_lim2)
        return self._finish(re, branch, u, seed, res.u_lim2, res.force_at_re)

    def _planned(self, law: Law, h: float, hd: float, seed: float | None) -> Command:
        """The cycle of a planning law: it names the resistance from the state, the present
        resistance and the rheostat's step. The present resistance is where the rate limiter
        steps from: the last command, else the measured angle (the first cycle, after a resync)."""
        zs_dot = self.estimator.zs_dot_mps
        if not (math.isfinite(h) and math.isfinite(hd) and math.isfinite(zs_dot)):
            self.estimator.reset()
            return self._finish(self.fail_safe_ohm, _FAIL_SAFE, _NAN, seed)
        dpo = self.deg_per_ohm
        last = self.limiter.last_deg
        now = last / dpo if last is not None else (seed / dpo if seed is not None else None)
        re = law.resistance(h, zs_dot, hd, now, self.limiter.max_step_deg / dpo)  # type: ignore[attr-defined]
        if not math.isfinite(re):
            return self._finish(self.fail_safe_ohm, _FAIL_SAFE, _NAN, seed)
        m = self.model
        re, branch = self._guard(min(max(re, m.r_min), m.r_max), _PLANNED)
        return self._finish(re, branch, _NAN, seed)

    def fail_safe(self, sample: Sample | None = None) -> Command:
        """Command the fail-safe resistance (rate-limited), keeping the estimator consistent.

        With a sample, the estimator takes it as :meth:`step` would; without one (the read
        failed), it coasts one period.
        """
        if sample is None:
            self.estimator.coast()
        else:
            self.estimator.update_sample(sample)
            if self._law.observes_sample:
                self._law.observe(sample)
        return self._finish(self.fail_safe_ohm, _FAIL_SAFE, _NAN, self._seed(sample))
