"""The preview law: the rate-limited rheostat planned over the floor motion the vehicle reports
ahead (:class:`hal.base.Preview`, issue 16).

What a causal law lacks against the clairvoyant bound (``regenctl bound``) is the road to come:
the ``plan`` law (:class:`~regenctl.runtime.control.lq.PlannedLQLaw`) holds the floor velocity
it sees now, decaying, over its horizon. With a preview channel the floor velocity is known up
to ``lead`` seconds ahead, and this law uses it in the two places where the physics says it
counts:

1. **Over the planned periods** (``ahead``): every resistance trajectory the rheostat can follow
   is simulated on the LQ design's model (Eq. 13 with the Wk filter, the device's true force
   F(R, h, h') of Eq. 24) with the previewed floor velocity of each period, not a held one.
2. **At their end, in the value**: the LQ value of a state x with a known floor velocity w_i
   in the periods i = 0, 1, ... after it is x'Px + 2 x's (+ terms without x), with
   s = sum_i (A_cl')^(i+1) P G_w w_i (the closed-loop transition A_cl = Phi - Gamma K, G_w
   the floor velocity's column): the linear term of the discrete LQ value with a known
   disturbance, from the recursion s_i = A_cl' (P G_w w_i + s_(i+1)), as in optimal preview
   control (a test checks it against the exact cost-to-go). So the preview beyond the planned
   periods, up to ``preview`` seconds, still weighs each trajectory's end state.

The planned periods are short (about 70 ms): the family "move at full rate towards a target and
hold it" describes what the rheostat will do only over a few periods, and the value's preview
term carries the rest.

The preview comes one value per sample: the floor velocity ``lead_s`` after the sample's time
stamp. :class:`FloorAhead` keeps the values of the samples received (one every period at
100 Hz: the last ``lead_s`` seconds of them are the floor from now to ``lead_s`` ahead) and
gives the velocity of each period ahead, by linear interpolation at the period's middle. A value
is taken only from a preview whose health is OK, with a finite value and a lead in [0, 2] s; a
newer value for an earlier time replaces what was kept from there on (a lead that shrank).

The estimator's frame: the law's state (h, zs', h') is the estimator's, whose seat velocity
zs' = zv' + h' carries the floor velocity estimate's drift-control error (a few cm/s, slowly
varying, ``regenctl.runtime.control.estimator``). The previewed floor velocities are shifted by
that estimate's difference from the preview of now (low-passed over ``OFFSET_TAU_S``), so the
relative velocity the planner starts from is the estimator's h'.

**Falling back.** Where the preview does not cover the planned periods (``ahead``, 80 ms by
default: no preview channel, a lead shorter than that, or stale: no healthy value received for
the last lead - ahead seconds), the law is the ``plan`` law with its own ``horizon`` and ``tau``
(the same design: q, rho, friction), cycle for cycle the same command. A preview shorter than
the planned periods is not used: planning over 8 periods with a 5-period preview held after it
measured worse than the plan law without preview (docs/preview.md). A preview that went stale
a moment ago still covers the next lead seconds with the values received before (the floor
ahead does not change because the sensor stopped), and the planner uses them while they cover
the planned periods. A fault of the channel is counted by the loop like any other channel's
(``aux_channel``, the ``health`` column's preview bit).
"""

from __future__ import annotations

import bisect
import math
from typing import Any

import numpy as np

from hal.base import Health
from regenctl.runtime.control.laws.lq import LQParams
from regenctl.runtime.control.laws.preview import MAX_PREVIEW_S, PreviewLawParams
from regenctl.runtime.control.lq import PlannedLQLaw
from regenctl.runtime.control.model import SeatModel
from regenctl.runtime.control.planner import CondensedPlan, TrajectoryFamily

_OK = Health.OK
#: Time constant of the low-pass on the estimator's floor-velocity offset from the preview, s.
OFFSET_TAU_S = 0.5
#: Periods after which a trajectory of the preview plan may turn towards a second target.
SWITCH_PERIODS: tuple[int, ...] = (2, 4)
#: Number of second targets (evenly over [r_min, r_max]).
SECOND_TARGETS = 6


class FloorAhead:
    """The floor velocities the previews reported, by the time they are for.

    Args:
        period_s: the control period, s (the grid of :meth:`ahead`).
        max_lead_s: the longest lead accepted, s; values further ahead are ignored.
    """

    __slots__ = ("_cap", "_max_lead", "_now", "_offsets", "_period", "_t", "_v", "_windows")

    def __init__(self, period_s: float, max_lead_s: float = MAX_PREVIEW_S) -> None:
        self._period = float(period_s)
        self._max_lead = float(max_lead_s)
        # a sample a period, a lead of at most max_lead: this many points; four times that
        # bounds the memory whatever a backend's rate
        self._cap = 4 * (math.ceil(self._max_lead / self._period) + 2)
        self._t: list[float] = []
        self._v: list[float] = []
        self._now = -math.inf
        self._offsets = (np.arange(self._cap) + 0.5) * self._period
        self._windows: dict[int, np.ndarray] = {}

    def reset(self) -> None:
        """Forget every value."""
        self._t.clear()
        self._v.clear()
        self._now = -math.inf

    def __len__(self) -> int:
        return len(self._t)

    def add(self, now_s: float, preview: Any) -> bool:
        """Take a sample's preview (a :class:`hal.base.Preview` or None) at its time ``now_s``;
        True when its value was kept. Forgets the values for times before the last period."""
        t, v = self._t, self._v
        if not now_s >= self._now:  # the clock went back (a new run): what was kept is void
            t.clear()
            v.clear()
        self._now = now_s
        kept = False
        if preview is not None and preview.health == _OK:
            lead = preview.lead_s
            value = preview.floor_vel_mps
            if 0.0 <= lead <= self._max_lead and math.isfinite(value):
                at = now_s + lead
                while t and t[-1] >= at:  # a newer value for an earlier time wins
                    t.pop()
                    v.pop()
                t.append(at)
                v.append(float(value))
                kept = True
        old = bisect.bisect_left(t, now_s - self._period)
        if len(t) - old > self._cap:
            old = len(t) - self._cap
        if old:
            del t[:old]
            del v[:old]
        return kept

    def ahead(self, now_s: float, n: int, smooth: int = 1) -> tuple[np.ndarray, float, int] | None:
        """The floor velocity of the next ``n`` periods from ``now_s`` (at their middles, m/s),
        the velocity at ``now_s`` and how many of the periods the values reach; None when they
        reach none (no value beyond the middle of the first period). ``smooth`` > 1 averages
        each value with its neighbours first (that many values, centred; the ends repeated)."""
        t = self._t
        period = self._period
        if not t or t[-1] < now_s + 0.5 * period:
            return None
        v = self._v
        if smooth > 1 and len(v) > 1:  # a moving average, the ends repeated
            window = self._windows.get(smooth)
            if window is None:
                window = self._windows[smooth] = np.full(smooth, 1.0 / smooth)
            padded = [v[0]] * ((smooth - 1) // 2) + v + [v[-1]] * (smooth // 2)
            vs = np.convolve(padded, window, mode="valid")
        else:
            vs = np.array(v)
        known = min(n, int((t[-1] - now_s) / period + 0.5))
        mid = self._mids(known)
        mid += now_s
        v_now = math.nan
        if t[0] <= now_s:  # np.interp's arithmetic, at one point (t rises strictly)
            i = bisect.bisect_right(t, now_s) - 1
            slope = (vs[i + 1] - vs[i]) / (t[i + 1] - t[i])
            v_now = float(slope * (now_s - t[i]) + vs[i])
        return np.interp(mid, t, vs), v_now, known

    def _mids(self, k: int) -> np.ndarray:
        """The middles of the next ``k`` periods from 0, s (a new array)."""
        offs = self._offsets
        if len(offs) < k:
            offs = (np.arange(k) + 0.5) * self._period
            self._offsets = offs
        return offs[:k].copy()


class PreviewPlanLaw(PlannedLQLaw):
    """The plan law over the floor ahead (module docstring).

    Args:
        params: the preview law's parameters (``control.preview``).
        model: the controller's seat model (Table 2).
        period_s: the control period, s.
        targets: resistance targets of the trajectory family (as the plan law's).
    """

    __slots__ = (
        "_ahead",
        "_condensed",
        "_family_ahead",
        "_floor",
        "_n_pv",
        "_now",
        "_off",
        "_off_gain",
        "_pv_params",
        "_sv",
    )

    observes_sample = True

    def __init__(
        self,
        params: PreviewLawParams | None = None,
        model: SeatModel | None = None,
        period_s: float = 0.01,
        targets: int = 11,
    ) -> None:
        pp = params or PreviewLawParams()
        lq = LQParams(
            q_defl=pp.q_defl,
            rho=pp.rho,
            horizon=pp.horizon,
            friction_n=pp.friction_n,
            floor_tau_s=pp.floor_tau_s,
        )
        object.__setattr__(self, "_pv_params", pp)
        object.__setattr__(self, "_ahead", int(pp.ahead_periods))
        super().__init__(lq, model, period_s, targets)
        n_pv = max(1, round(pp.preview_s / self.period_s))
        object.__setattr__(self, "_n_pv", n_pv)
        d = self.design
        gam, p = d.gam, d.p
        k = (gam @ p @ d.phi + d.nd) / (d.rd + gam @ p @ gam)  # the LQ gain (without lead)
        acl_t = (d.phi - np.outer(gam, k)).T
        rows = np.empty((n_pv, len(gam)))
        v = p @ d.gam_w
        for i in range(n_pv):  # s = sum_i (A_cl')^(i+1) P G_w w_i, row i of the sum
            v = acl_t @ v
            rows[i] = v
        object.__setattr__(self, "_sv", np.ascontiguousarray(rows.T))
        object.__setattr__(self, "_floor", FloorAhead(self.period_s))
        switch = self._switching(len(self._targets), self._ahead)
        family = TrajectoryFamily(self._targets, self._ahead, switch)
        object.__setattr__(self, "_family_ahead", family)
        object.__setattr__(self, "_condensed", CondensedPlan(d, self._ahead))
        object.__setattr__(self, "_now", 0.0)
        object.__setattr__(self, "_off", [math.nan])
        object.__setattr__(self, "_off_gain", 1.0 - math.exp(-self.period_s / OFFSET_TAU_S))

    @property
    def preview_params(self) -> PreviewLawParams:
        """The law's own parameters (``control.preview``)."""
        return self._pv_params

    def reset(self) -> None:
        """Clear the Wk filter and forget the floor ahead."""
        super().reset()
        self._floor.reset()
        self._off[0] = math.nan

    def observe(self, sample: Any) -> None:
        """Keep the sample's preview (:class:`FloorAhead`) and its time stamp."""
        object.__setattr__(self, "_now", sample.t_s)
        self._floor.add(sample.t_s, sample.preview)

    def resistance(
        self,
        x1_m: float,
        x2_mps: float,
        h_dot_mps: float,
        re_now_ohm: float | None,
        step_ohm: float,
    ) -> float:
        """The resistance to command this cycle, Ohm (the plan law's where no preview is known),
        then one Wk filter step."""
        got = self.floor_ahead(x2_mps - h_dot_mps)
        if got is None:
            return super().resistance(x1_m, x2_mps, h_dot_mps, re_now_ohm, step_ohm)
        wv_all, known = got
        m = self.model
        if re_now_ohm is None:
            re_now_ohm = min(max(self._comfort_re(x1_m, x2_mps, h_dot_mps), m.r_min), m.r_max)
        n_h = self._ahead
        wv = wv_all[:n_h]
        s_end = self._sv[:, : known - n_h] @ wv_all[n_h:] if known > n_h else None
        r0 = min(max(re_now_ohm, self._r_lo), self._r_hi)
        rtraj = self._family_ahead(r0, step_ohm)
        best = self._cheapest(self._condensed, x1_m, x2_mps, rtraj, wv, s_end)
        self.force(x1_m, x2_mps, h_dot_mps)  # advances the Wk filter (the force is unused)
        return best

    def floor_ahead(self, w_now_mps: float) -> tuple[np.ndarray, int] | None:
        """The floor velocity the law plans with, m/s, one a period from now (the preview's,
        smoothed, shifted by the estimator's offset from it), and how many periods it covers;
        None where it does not cover the planned periods (``ahead``): the law is then the plan
        law. ``w_now_mps`` is the estimator's floor velocity now (zs' - h'); its offset from
        the preview of now is low-passed here (call once a cycle)."""
        got = self._floor.ahead(self._now, self._n_pv, self._pv_params.smooth)
        if got is None:
            return None
        wv_all, v_now, known = got
        off = self._off
        if v_now == v_now:  # the preview reaches back to now: the estimator's offset from it
            e = w_now_mps - v_now
            o = off[0]
            off[0] = e if o != o else o + self._off_gain * (e - o)
        if known < self._ahead:
            return None
        if off[0] == off[0]:
            wv_all = wv_all + off[0]
        return wv_all, known

    def _switching(self, n_first: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The preview plan's switching trajectories over ``n`` periods, as
        :class:`~regenctl.runtime.control.planner.TrajectoryFamily` takes them: for each switch
        period k of :data:`SWITCH_PERIODS` below ``n``, each first target (a row of the plan
        law's family), each second target (:data:`SECOND_TARGETS`, evenly over [r_min, r_max]).
        Over a known floor the choice between going soft now and hard in 30 ms (or the reverse)
        is what the preview buys, and one target held over the planned periods cannot express
        it."""
        ks = [k for k in SWITCH_PERIODS if k < n]
        if not ks:
            return None
        m = self.model
        second = np.linspace(m.r_min, m.r_max, SECOND_TARGETS)
        k, first, t2 = (
            a.ravel() for a in np.meshgrid(ks, np.arange(n_first), second, indexing="ij")
        )
        return first.astype(float), k.astype(float), t2

    def _trajectories_ahead(self, r0_ohm: float, step_ohm: float) -> np.ndarray:
        """The trajectories of the preview plan from ``r0_ohm`` (Ohm) at ``step_ohm`` (Ohm a
        period), a trajectory a row: the plan law's (towards a target, then held) and the
        switching ones (:meth:`_switching`), over the planned periods (``ahead``)."""
        return self._family_ahead(r0_ohm, step_ohm)

    def spec(self) -> str:
        p = self._pv_params
        return (
            f"preview:q={p.q_defl!r},rho={p.rho!r},ahead={p.ahead_periods!r},"
            f"preview={p.preview_s!r},smooth={p.smooth!r},horizon={p.horizon!r},"
            f"tau={p.floor_tau_s!r},friction={p.friction_n!r}"
        )
