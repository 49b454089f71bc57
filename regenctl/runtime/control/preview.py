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

    __slots__ = ("_cap", "_max_lead", "_now", "_period", "_t", "_v")

    def __init__(self, period_s: float, max_lead_s: float = MAX_PREVIEW_S) -> None:
        self._period = float(period_s)
        self._max_lead = float(max_lead_s)
        # a sample a period, a lead of at most max_lead: this many points; four times that
        # bounds the memory whatever a backend's rate
        self._cap = 4 * (math.ceil(self._max_lead / self._period) + 2)
        self._t: list[float] = []
        self._v: list[float] = []
        self._now = -math.inf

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
        ts = np.asarray(t)
        vs = np.asarray(self._v)
        if smooth > 1 and len(vs) > 1:
            padded = np.pad(vs, ((smooth - 1) // 2, smooth // 2), mode="edge")
            vs = np.convolve(padded, np.full(smooth, 1.0 / smooth), mode="valid")
        known = min(n, int((t[-1] - now_s) / period + 0.5))
        mid = now_s + (np.arange(known) + 0.5) * period
        v_now = float(np.interp(now_s, ts, vs)) if t[0] <= now_s else math.nan
        return np.interp(mid, ts, vs), v_now, known


class CondensedPlan:
    """The planner's cost over ``n`` periods as one quadratic form of each trajectory's seat
    motion: the same cost as :meth:`~regenctl.runtime.control.lq.PlannedLQLaw._plan` (to
    rounding, up to a constant the same for every trajectory), in about two thirds of its time
    for the preview law's 144 trajectories.

    The LQ design's discrete model is block lower triangular: the seat's two states (h, zs') do
    not depend on the Wk filter's six, so only they are stepped through the periods, for every
    trajectory at once (with the device's force u = F(R_j, h, h') of Eq. 24 and the planner's
    friction term fr, per period); the filter's states, and with them every stage cost and the
    value at the end (with its preview term s), are linear in the trajectory's
    v = [h_j, zs'_j, u_j, fr_j] (j = 0..n), the filter's state now and the floor velocities.
    The quadratic form (M, K, E) is built once, for the design and ``n``.

    Args:
        design: the LQ design (:class:`~regenctl.runtime.control.lq.LQDesign`).
        n: the periods planned.
    """

    __slots__ = ("_b", "_e_end", "_gw2", "_k", "_m", "n")

    def __init__(self, design: Any, n: int) -> None:
        d = design
        phi, gam, gw = d.phi, d.gam, d.gam_w
        nx = len(gam)
        nf = nx - 2
        nv = 4 * (n + 1)  # [h, zs', u, fr] per period, the last period's u and fr unused
        nt = nv + nf + n  # then the filter's state now and the floor velocities
        e = np.zeros((nx, nt))  # x_j = e [v; c]
        e[0, 0] = e[1, 1] = 1.0
        e[2:, nv : nv + nf] = np.eye(nf)
        g = np.zeros((nt, nt))
        for j in range(n):
            eu = np.zeros(nt)
            eu[4 * j + 2] = 1.0
            ne = e.T @ d.nd
            g += e.T @ d.qd @ e + np.outer(ne, eu) + np.outer(eu, ne) + d.rd * np.outer(eu, eu)
            nxt = np.zeros((nx, nt))
            nxt[0, 4 * (j + 1)] = nxt[1, 4 * (j + 1) + 1] = 1.0
            force = np.zeros(nt)  # the force on the seat: the device's and the friction's
            force[4 * j + 2] = force[4 * j + 3] = 1.0
            floor = np.zeros(nt)
            floor[nv + nf + j] = 1.0
            nxt[2:] = (
                phi[2:, 2:] @ e[2:]
                + np.outer(phi[2:, 0], e[0])
                + np.outer(phi[2:, 1], e[1])
                + np.outer(gam[2:], force)
                + np.outer(gw[2:], floor)
            )
            e = nxt
        g += e.T @ d.p @ e
        b = np.zeros((4, 2))  # [h, zs', u, fr] @ b: the seat's states a period later
        b[:2] = phi[:2, :2].T
        b[2] = b[3] = gam[:2]
        self.n = n
        self._m = np.ascontiguousarray(g[:nv, :nv])
        self._k = np.ascontiguousarray(g[:nv, nv:])
        self._e_end = np.ascontiguousarray(e[:, :nv].T)
        self._b = b
        self._gw2 = gw[:2].copy()

    def costs(
        self,
        model: SeatModel,
        x1_m: float,
        x2_mps: float,
        filter_state: np.ndarray,
        rtraj: np.ndarray,
        wv: np.ndarray,
        friction_n: float,
        s_end: np.ndarray | None,
    ) -> np.ndarray:
        """Each trajectory's cost (up to a common constant): ``rtraj`` (Ohm, one a row, ``n``
        periods), the floor velocity ``wv`` (m/s, each period), the planner's Coulomb
        friction ``friction_n`` (N, smoothed over 5 mm/s) and the value's preview term
        ``s_end`` (or None)."""
        m = model
        n = self.n
        rt = rtraj.T
        dk = m.ak / (m.bk + rt) + m.ck  # (n, P)
        dc = m.ac / (m.bc + rt) + m.cc
        dcw = dc * wv[:, None]
        cw = wv[:, None] * self._gw2
        y = np.zeros((n + 1, len(rtraj), 4))
        y[0, :, 0] = x1_m
        y[0, :, 1] = x2_mps
        b = self._b
        for j in range(n):
            yj = y[j]
            z = yj[:, 1]
            yj[:, 2] = dcw[j] - dk[j] * yj[:, 0] - dc[j] * z
            if friction_n > 0.0:
                yj[:, 3] = -friction_n * np.tanh((z - wv[j]) * 200.0)
            y[j + 1, :, :2] = yj @ b + cw[j]
        v = y.transpose(1, 0, 2).reshape(len(rtraj), -1)
        lin = self._k @ np.concatenate((filter_state, wv))
        if s_end is not None:
            lin += self._e_end @ s_end
        return ((v @ self._m) * v).sum(axis=1) + 2.0 * (v @ lin)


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
        "_floor",
        "_n_pv",
        "_now",
        "_off",
        "_off_gain",
        "_pv_params",
        "_sv",
        "_two",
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
        object.__setattr__(self, "_two", self._switching(len(self._targets), self._ahead))
        object.__setattr__(self, "_condensed", CondensedPlan(d, self._ahead))
        object.__setattr__(self, "_now", 0.0)
        object.__setattr__(self, "_off", [math.nan])
        object.__setattr__(self, "_off_gain", 1.0 - math.exp(-self.period_s / OFFSET_TAU_S))

    @property
    def preview_params(self) -> PreviewLawParams:
        """The law's own parameters (``control.preview``)."""
        return self._pv_params

    def _max_periods(self) -> int:
        return max(self._horizon, self._ahead)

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
        rtraj = self._trajectories_ahead(r0, step_ohm, n_h)
        f = np.asarray(self._f)
        cost = self._condensed.costs(m, x1_m, x2_mps, f, rtraj, wv, self.params.friction_n, s_end)
        best = float(rtraj[int(np.argmin(cost)), 0])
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

    def _switching(self, n_first: int, n: int) -> tuple[np.ndarray, ...] | None:
        """The index arrays of the switching trajectories over ``n`` periods: for each switch
        period k of :data:`SWITCH_PERIODS` below ``n``, each first target, each second target
        (:data:`SECOND_TARGETS`, evenly over [r_min, r_max]): the row of the first target, k,
        the second target, the periods since the switch (0 before it) and before-the-switch."""
        ks = [k for k in SWITCH_PERIODS if k < n]
        if not ks:
            return None
        m = self.model
        second = np.linspace(m.r_min, m.r_max, SECOND_TARGETS)
        k, first, t2 = (
            a.ravel() for a in np.meshgrid(ks, np.arange(n_first), second, indexing="ij")
        )
        j = np.arange(n)[None, :]
        since = np.maximum(j - k[:, None] + 1, 0).astype(float)
        return first, k - 1, t2[:, None], since, j < k[:, None]

    def _trajectories_ahead(self, r0_ohm: float, step_ohm: float, n: int) -> np.ndarray:
        """The plan law's trajectories (towards a target, then held) and the switching ones:
        each target's for k periods of :data:`SWITCH_PERIODS`, then at full rate towards a
        second target and held there; Ohm, a trajectory a row. Over a known floor the choice
        between going soft now and hard in 30 ms (or the reverse) is what the preview buys,
        and one target held over the planned periods cannot express it."""
        first = self._trajectories(r0_ohm, step_ohm, n)
        two = self._two
        if two is None:
            return first
        rows, at, t2, since, before = two
        r1 = first[rows, at][:, None]  # where each is at the switch
        reach = since * step_ohm
        then = r1 + np.minimum(np.maximum(t2 - r1, -reach), reach)
        return np.concatenate((first, np.where(before, first[rows], then)))

    def spec(self) -> str:
        p = self._pv_params
        return (
            f"preview:q={p.q_defl!r},rho={p.rho!r},ahead={p.ahead_periods!r},"
            f"preview={p.preview_s!r},smooth={p.smooth!r},horizon={p.horizon!r},"
            f"tau={p.floor_tau_s!r},friction={p.friction_n!r}"
        )
