"""From a desired force to an external resistance and a rheostat angle (Eq. 21-24).

The generator can only dissipate: its force at resistance R is the right side of Eq. 24,

    F(R) = -(ak / (bk + R) + ck) h - (ac / (bc + R) + cc) h'

with h = zs - zv the deflection (m) and h' its rate (m/s). Two rules (``rule=``, the config's
``control.mapping``):

- ``closest`` (the default): the R in [r_min, r_max] whose force is closest to u, which is what
  Eq. 23 aims at. Eq. 24 is solved whenever a root lies in range (branch ``SOLVED``); otherwise
  the closest force among the two ends and the stationary point (below) is taken: branch
  ``HARD_LIMIT`` when that is r_min, ``SOFT_LIMIT`` when it is r_max, ``NEAREST`` inside. Its
  excess (below) is 0 on every branch.
- ``paper``: Eq. 23 literally, kept selectable; its two shortcuts skip Eq. 24 where they apply.

The paper's rule (Eq. 23), with u_lim2 = F(r_min) (Eq. 22 when r_min = 0):

- ``SOFT_LIMIT``: u_lim2 * u < 0 (the wanted force pushes the wrong way) -> Re = r_max;
- ``HARD_LIMIT``: u_lim2 * u > 0 and |u| > |u_lim2| (more force than available) -> Re = r_min;
- otherwise Re = Red, the solution of F(Red) = u (Eq. 24).

Eq. 24 is solved in closed form: with e = u + ck h + cc h', p = -ak h, q = -ac h',
F(R) = u multiplied by (bk + R)(bc + R) > 0 gives

    e R^2 + (e (bk + bc) - p - q) R + (e bk bc - p bc - q bk) = 0,

normalised and solved with the cancellation-free form of the quadratic formula (no
``np.roots``: this runs every cycle). Roots in [r_min, r_max] are exact (branch ``SOLVED``; of
two, the one nearest ``re_hint``, else the larger: two roots in the Red case need other
parameters than Table 2's). Where h and h' have opposite signs F is not monotonic in R and there
may be no root in range; then the R in [r_min, r_max] whose force is closest to u is taken among
the two ends and the stationary point of F (branch ``NEAREST``). That is the true minimiser of
|F - u|, because F has at most one stationary point for R > -min(bk, bc).

How close each branch's force is to u. The excess of a branch is its force error |F(Re) - u|
minus the smallest error any R in [r_min, r_max] gives; ``test_mapping.py`` pins each line:

- ``SOLVED``: F(Re) = u (to rounding), excess 0;
- ``NEAREST``: excess 0 (the true minimiser, above);
- ``DEGENERATE``: excess 0 (every R gives F = 0);
- ``HARD_LIMIT`` (the paper's rule, kept): excess = min(|u|, M) - |u_lim2| exactly, M the
  largest |F| of u_lim2's sign in range. When h h' >= 0 F is monotonic, M = |u_lim2| and the
  excess is 0. When h h' < 0 F may peak inside the range beyond u_lim2: with Table 2 that
  happens only for dk(0) / dc(0) = 2.08 < -h' / h < ak bc^2 / (ac bk^2) = 4.50 1/s, and the
  excess is then at most 0.099 (dk(r_min) |h| + dc(r_min) |h'|). No bound relative to |u|
  holds: where M >= |u| the best error is 0 (u is met exactly inside) and the rule's is not;
- ``SOFT_LIMIT`` (the paper's rule, kept): excess <= max(|F(r_max)|, |F(r_max) - F_u|), F_u
  the force in range farthest to u's side (the smallest u_lim2-signed force). When h h' >= 0,
  F_u = F(r_max) and the bound is |F(r_max)|: the fitted curves give F(r_max) = 31.3 h +
  5.2 h' (not the idealised u_lim1 = 0 of Eq. 21), so a small u of that sign could be met
  exactly at some R < r_max. When h h' < 0 F may have an interior extremum of u's sign (e.g.
  F(0) = -4.0 N, +0.9 N inside, F(r_max) = +0.24 N); with Table 2 the bound is then at most
  0.092 (dk(r_min) |h| + dc(r_min) |h'|).

Edge cases: h = h' = 0 makes the force zero for every R: branch ``DEGENERATE``, Re = r_max (the
softest state, Eq. 21's u_lim1 = 0). u = 0 with a non-zero state falls in the Red case (u_lim2 u
= 0) and is solved like any other force: with Table 2 the fitted force vanishes between 33.6 and
46.3 Ohm (where dk and dc cross zero), so u = 0 does not give r_max. Non-finite inputs raise
``ValueError``; the controller checks its inputs first and goes to its fail-safe resistance
instead.
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import NamedTuple

from regenctl.runtime.control.model import SeatModel

_DEFAULT_MODEL = SeatModel()


class Branch(IntEnum):
    """Which path chose the resistance (recorded in every command)."""

    SOLVED = 0  # Eq. 24 solved exactly inside [r_min, r_max]
    NEAREST = 1  # no exact root in range: closest force in [r_min, r_max]
    SOFT_LIMIT = 2  # Eq. 23, u_lim2 * u < 0 -> r_max
    HARD_LIMIT = 3  # Eq. 23, u_lim2 * u > 0 and |u| > |u_lim2| -> r_min
    DEGENERATE = 4  # h = h' = 0: force is zero for every R -> r_max
    FIXED = 5  # the law asked for a resistance directly (no force mapping)
    FAIL_SAFE = 6  # fault or missing data: configured fail-safe resistance
    PLANNED = (
        7  # a planning law chose the resistance itself (regenctl.runtime.control.lq, no mapping)
    )


#: The force-to-resistance rules of :func:`map_force` (``control.mapping``).
MAPPING_RULES: tuple[str, ...] = ("closest", "paper")


# Members as module constants: looking one up on the enum class costs ~70 ns, once per cycle.
_SOLVED = Branch.SOLVED
_NEAREST = Branch.NEAREST
_SOFT_LIMIT = Branch.SOFT_LIMIT
_HARD_LIMIT = Branch.HARD_LIMIT
_DEGENERATE = Branch.DEGENERATE


class MappingResult(NamedTuple):
    """Result of :func:`map_force`.

    Attributes:
        re_ohm: chosen external resistance, Ohm, in [r_min, r_max].
        branch: the :class:`Branch` taken.
        u_lim2: the force at r_min (Eq. 22), N.
        force_at_re: the device force F(re_ohm) (Eq. 24 right side), N.
    """

    re_ohm: float
    branch: Branch
    u_lim2: float
    force_at_re: float


def force_at_resistance(re_ohm: float, h: float, h_dot: float, model: SeatModel) -> float:
    """Device force F(Re) = -dk(Re) h - dc(Re) h', N (right side of Eq. 24).

    The one implementation of the generator's force in the controller (the mapping and the
    controller's commands use it; dk and dc are :meth:`SeatModel.dk` and :meth:`SeatModel.dc`).
    Works elementwise on numpy arrays too.

    Args:
        re_ohm: external resistance, Ohm.
        h: deflection zs - zv, m.
        h_dot: deflection rate, m/s.
        model: the seat model (Table 2).
    """
    return -model.dk(re_ohm) * h - model.dc(re_ohm) * h_dot


def map_force(
    u: float,
    h: float,
    h_dot: float,
    model: SeatModel,
    re_hint: float | None = None,
    rule: str = "closest",
) -> MappingResult:
    """Resistance for the desired force ``u`` (Eq. 22-24), with the branch taken.

    Args:
        u: desired force on the seat, N (Eq. 18).
        h: deflection zs - zv, m.
        h_dot: deflection rate, m/s.
        model: the seat model (Table 2 and the resistance range).
        re_hint: where two exact roots exist, take the one nearest this resistance (Ohm), e.g.
            the rheostat's present position; without it the larger root.
        rule: ``closest`` (default: the resistance whose force is closest to u) or ``paper``
            (Eq. 23 as written).

    Raises:
        ValueError: when u, h or h_dot is NaN or infinite, or on an unknown rule.
    """
    if not (math.isfinite(u) and math.isfinite(h) and math.isfinite(h_dot)):
        raise ValueError(f"map_force: non-finite input u={u}, h={h}, h_dot={h_dot}")
    r_lo = model.r_min
    r_hi = model.r_max
    if h == 0.0 and h_dot == 0.0:
        return MappingResult(r_hi, _DEGENERATE, 0.0, 0.0)
    u_lim2 = force_at_resistance(r_lo, h, h_dot, model)
    paper = rule == "paper"
    if paper:
        prod = u_lim2 * u
        if prod < 0.0:
            return MappingResult(
                r_hi, _SOFT_LIMIT, u_lim2, force_at_resistance(r_hi, h, h_dot, model)
            )
        if prod > 0.0 and abs(u) > abs(u_lim2):
            return MappingResult(r_lo, _HARD_LIMIT, u_lim2, u_lim2)
    elif rule != "closest":
        raise ValueError(f"map_force: rule must be one of {MAPPING_RULES}, got {rule!r}")

    # Eq. 24 as a quadratic a2 R^2 + a1 R + a0 = 0.
    ak = model.ak
    bk = model.bk
    ac = model.ac
    bc = model.bc
    p = -ak * h
    q = -ac * h_dot
    e = u + model.ck * h + model.cc * h_dot
    a2 = e
    a1 = e * (bk + bc) - p - q
    a0 = e * bk * bc - p * bc - q * bk
    scale = max(abs(a2), abs(a1), abs(a0))
    if scale > 0.0:  # normalised so that a1 * a1 can neither underflow nor overflow
        a2 /= scale
        a1 /= scale
        a0 /= scale
    tol = 1e-9 * (1.0 + r_hi)
    best = -1.0
    n_roots = 0
    if a2 != 0.0:
        disc = a1 * a1 - 4.0 * a2 * a0
        if disc >= 0.0:
            qq = -0.5 * (a1 + math.copysign(math.sqrt(disc), a1))
            r1 = qq / a2
            r2 = a0 / qq if qq != 0.0 else r1
            if r_lo - tol <= r1 <= r_hi + tol:
                best = min(max(r1, r_lo), r_hi)
                n_roots = 1
            if r_lo - tol <= r2 <= r_hi + tol:
                r2 = min(max(r2, r_lo), r_hi)
                if n_roots == 0:
                    best = r2
                    n_roots = 1
                else:
                    n_roots = 2
                    if re_hint is None:
                        best = max(best, r2)
                    elif abs(r2 - re_hint) < abs(best - re_hint):
                        best = r2
    elif a1 != 0.0:
        r1 = -a0 / a1
        if r_lo - tol <= r1 <= r_hi + tol:
            best = min(max(r1, r_lo), r_hi)
            n_roots = 1
    if n_roots:
        return MappingResult(best, _SOLVED, u_lim2, force_at_resistance(best, h, h_dot, model))

    # No exact root in range: the closest force among the ends and the stationary point.
    best = r_lo
    f_best = u_lim2
    f_hi = force_at_resistance(r_hi, h, h_dot, model)
    if abs(f_hi - u) < abs(f_best - u):
        best = r_hi
        f_best = f_hi
    if p * q < 0.0:
        s = math.sqrt(-q / p)
        if s != 1.0:
            r_st = (bc - s * bk) / (s - 1.0)
            if r_lo < r_st < r_hi:
                f_st = force_at_resistance(r_st, h, h_dot, model)
                if abs(f_st - u) < abs(f_best - u):
                    best = r_st
                    f_best = f_st
    if not paper:  # the closest force sits at an end: the device saturates there
        if best == r_lo:
            return MappingResult(best, _HARD_LIMIT, u_lim2, f_best)
        if best == r_hi:
            return MappingResult(best, _SOFT_LIMIT, u_lim2, f_best)
    return MappingResult(best, _NEAREST, u_lim2, f_best)


def resistance_for_force(
    u: float,
    deflection: float,
    deflection_rate: float,
    params: SeatModel | None = None,
    rule: str = "closest",
) -> float:
    """External resistance (Ohm) that gives the force ``u`` (N), per Eq. 21-24: by default the
    one in range whose force is closest to u; ``rule="paper"`` applies Eq. 23 as written.

    Args:
        u: desired force on the seat, N.
        deflection: h = zs - zv, m.
        deflection_rate: h', m/s.
        params: the seat model; Table 2 with a 0-50 Ohm range by default.

    Returns:
        Re in [params.r_min, params.r_max]; see :func:`map_force` for the branches.

    Raises:
        ValueError: on a non-finite input.
    """
    return map_force(u, deflection, deflection_rate, params or _DEFAULT_MODEL, rule=rule).re_ohm


def angle_for_resistance(re_ohm: float, deg_per_ohm: float = 2.0) -> float:
    """Rheostat angle for a resistance: 2 degrees per Ohm on the paper's rheostat (0-100 deg)."""
    return re_ohm * deg_per_ohm


def resistance_for_angle(angle_deg: float, deg_per_ohm: float = 2.0) -> float:
    """Resistance (Ohm) at a rheostat angle (degrees); inverse of :func:`angle_for_resistance`."""
    return angle_deg / deg_per_ohm


class AngleRateLimiter:
    """Limits how far the commanded rheostat angle moves per cycle.

    The rheostat motor turns at most ``rate_deg_s``; at a cycle period ``period_s`` a command
    may move at most ``rate_deg_s * period_s`` degrees from the previous position. The previous
    position is the last command; the ``seed`` given to :meth:`limit` (the measured angle, when
    healthy) is used only when there is none (the first cycle, or after :meth:`reset`, which
    the loop calls through the controller after a failed write). Stepping from the measured
    angle every cycle would halve the rate wherever the measurement lags its command by a
    period (a serial reply or a CAN status frame taken before the motor moved): the bench ran
    its 1500 deg/s rheostat at 750 deg/s that way. Without either (first cycle, no
    measurement) the target is sent as it is: the motor's own rate limit then governs. Outputs
    are clamped to [lo_deg, hi_deg].
    """

    __slots__ = ("hi_deg", "last_deg", "lo_deg", "max_step_deg")

    def __init__(self, rate_deg_s: float, period_s: float, lo_deg: float, hi_deg: float) -> None:
        if not (rate_deg_s > 0.0 and period_s > 0.0):
            raise ValueError(
                f"rate limit and period must be > 0, got {rate_deg_s} deg/s, {period_s} s"
            )
        if not lo_deg < hi_deg:
            raise ValueError(f"need lo_deg < hi_deg, got {lo_deg}, {hi_deg}")
        self.max_step_deg = rate_deg_s * period_s
        self.lo_deg = lo_deg
        self.hi_deg = hi_deg
        self.last_deg: float | None = None

    def limit(self, target_deg: float, seed_deg: float | None = None) -> float:
        """The angle to send this cycle, degrees, moving towards ``target_deg``."""
        target = min(max(target_deg, self.lo_deg), self.hi_deg)
        prev = self.last_deg if self.last_deg is not None else seed_deg
        if prev is None:
            out = target
        else:
            prev = min(max(prev, self.lo_deg), self.hi_deg)
            step = self.max_step_deg
            out = min(max(target, prev - step), prev + step)
        self.last_deg = out
        return out

    def reset(self) -> None:
        """Forget the previous position."""
        self.last_deg = None
