"""Clipped-optimal LQ with an ISO 2631-1 Wk-shaped cost, and its energy-aware variant.

The laws ``lq`` and ``plan`` are declared (parameters, config section ``control.lq``, forms,
tuning boxes) in :mod:`regenctl.runtime.control.laws.lq`; this module is their implementation,
imported when one is built (numpy, scipy).

What the paper's H-infinity design (Eq. 15-20) leaves out and this law takes in:

- **the seat is judged through Wk.** The cost is the Wk-weighted seat acceleration a_w, not the
  raw zs'' of Eq. 16: the seat model (Eq. 13, with Fd = 0) is augmented with a state-space
  realisation of Wk (ISO 2631-1 Annex A: band-limiting high-pass at 0.4 Hz, a-v transition,
  upward step; the 100 Hz low-pass lies above the 50 Hz Nyquist frequency of the 100 Hz cycle
  and is left out). Because that Wk falls off as 1/f at high frequency, s Wk(s) is proper and
  the filter can be driven by the seat velocity x2 = zs', a state the estimator gives:
  a_w = Wk(s) s zs'.
- **the device can only dissipate.** The law computes the unconstrained optimum u* = -K x and
  the mapping (Eq. 21-24, ``closest`` rule) clips it to the nearest force the generator can
  give in [r_min, r_max]: clipped-optimal control.
- the stroke: a weight ``q_defl`` on h^2 keeps the seat off its end stops.

Cost (continuous time): J = integral of a_w^2 + q_defl h^2 + (rho / m^2) u^2, i.e. rho weighs
the control force as an acceleration of the seat mass. The model, its Wk filter and the cost are
discretised exactly at the control period (zero-order hold on u; the cost by Van Loan's method,
cross term included) and the gain K comes from the discrete algebraic Riccati equation
(``scipy.linalg.solve_discrete_are``). All of that runs once, at construction; each cycle is a
few dozen float multiplications.

The floor velocity zv' is the disturbance (white, as in Eq. 15's w); the law runs the Wk filter
itself from the x2 it is given each cycle (zero-order hold, the same discretisation as the
design), so it needs no more than ``force(x1, x2, h_dot)``.

Energy-aware variant (``energy`` = lambda in [0, 1]): u = (1 - lambda) u* + lambda F(R_h, h, h'),
a blend of the comfort-optimal force towards the force at the harvesting resistance R_h
(``harvest_ohm``, default Ri = 5 Ohm: a matched load, U_load^2 / Re is largest for Re = Ri at a
given back-EMF). lambda = 0 is the comfort law, lambda = 1 the fixed resistance R_h; the
mapping meets F(R_h) exactly, so in between the command slides towards R_h.

**The rheostat is slow**: the clipped law asks for forces the rate-limited rheostat reaches only
later. :class:`PlannedLQLaw` (``plan``) uses the same design to choose among the resistance
trajectories the rheostat can follow, and can carry the Coulomb friction in its prediction
(``friction_n``). ``lead_s`` (``lq`` only) is a cheaper, weaker remedy: the gain of the
closed-loop model's state ``lead_s`` ahead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from regenctl.runtime.control.laws.base import Law
from regenctl.runtime.control.laws.lq import LQParams
from regenctl.runtime.control.model import SeatModel
from regenctl.runtime.control.planner import CondensedPlan, TrajectoryFamily


def wk_velocity_filter() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State-space (A, B, C, D) of s Wk(s): seat velocity (m/s) in, a_w (m/s^2) out.

    Wk of ISO 2631-1 Annex A without its 100 Hz low-pass: Hh (0.4 Hz high-pass) Ht (a-v
    transition) Hs (upward step). Six states; strictly stable (all poles in the left half-plane).
    """
    import scipy.signal

    from regenctl.runtime.control.weighting import get_weighting

    w = get_weighting("Wk")
    w1 = 2 * math.pi * w.f1
    w3, w4 = 2 * math.pi * w.f3, 2 * math.pi * w.f4
    w5, w6 = 2 * math.pi * w.f5, 2 * math.pi * w.f6  # type: ignore[operator]
    # Three proper biquads in series (a cascade keeps the states well scaled; one high-order
    # companion form has gains of 1e11): s Ht (the s turns velocity into acceleration), Hh, Hs.
    sections = (
        ([w.k * w4**2 / w3, w4**2, 0.0], [1.0, w4 / w.q4, w4**2]),
        ([1.0, 0.0, 0.0], [1.0, w1 / w.q1, w1**2]),
        ([1.0, w5 / w.q5, w5**2], [1.0, w6 / w.q6, w6**2]),  # Annex A's (w5/w6)^2 cancels
    )
    a = np.zeros((0, 0))
    b = np.zeros((0, 1))
    c = np.zeros((1, 0))
    d = np.ones((1, 1))
    for num, den in sections:
        sa, sb, sc, sd = scipy.signal.tf2ss(num, den)
        n0, ns = a.shape[0], sa.shape[0]
        # series: the section's input is the cascade's output y = c x + d v
        na = np.zeros((n0 + ns, n0 + ns))
        na[:n0, :n0] = a
        na[n0:, :n0] = sb @ c
        na[n0:, n0:] = sa
        nb = np.vstack([b, sb @ d])
        nc = np.hstack([sd @ c, sc])
        d = sd @ d
        a, b, c = na, nb, nc
    return a, b, c, d


def _van_loan(
    a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of x' = A x + B u with the running cost
    x'Qx + u'Ru: returns (Phi, Gamma, Qd, Rd, Nd) for sum x'Qd x + 2 x'Nd u + u'Rd u."""
    import scipy.linalg

    n, m = b.shape
    abar = np.zeros((n + m, n + m))
    abar[:n, :n] = a
    abar[:n, n:] = b
    qbar = np.zeros((n + m, n + m))
    qbar[:n, :n] = q
    qbar[n:, n:] = r
    big = np.zeros((2 * (n + m), 2 * (n + m)))
    big[: n + m, : n + m] = -abar.T
    big[: n + m, n + m :] = qbar
    big[n + m :, n + m :] = abar
    f = scipy.linalg.expm(big * dt)
    phibar = f[n + m :, n + m :]
    wbar = phibar.T @ f[: n + m, n + m :]
    wbar = 0.5 * (wbar + wbar.T)
    return phibar[:n, :n], phibar[:n, n:], wbar[:n, :n], wbar[n:, n:], wbar[:n, n:]


@dataclass(frozen=True)
class LQDesign:
    """The gains of the Wk-shaped LQ law for one seat model, control period and weights.

    Attributes:
        gain: K over the state [h, zs', xw_1..xw_6] (N/m, N s/m, N per filter unit);
            u* = -K x.
        filter_a: the Wk filter's discrete state matrix (6 x 6), zero-order hold at the period.
        filter_b: its input vector (6,) for the seat velocity zs'.
        closed_loop_poles: eigenvalues of Phi - Gamma K (discrete, |z| < 1 when stabilising).
    """

    gain: tuple[float, ...]
    filter_a: tuple[tuple[float, ...], ...]
    filter_b: tuple[float, ...]
    closed_loop_poles: tuple[complex, ...]
    #: The discrete model and cost the planner (:class:`PlannedLQLaw`) predicts with:
    #: x+ = phi x + gam u + gam_w zv', stage cost x'qd x + 2 x'nd u + rd u^2, terminal x'P x.
    phi: np.ndarray = field(default=None, repr=False, compare=False)  # type: ignore[assignment]
    gam: np.ndarray = field(default=None, repr=False, compare=False)  # type: ignore[assignment]
    gam_w: np.ndarray = field(default=None, repr=False, compare=False)  # type: ignore[assignment]
    qd: np.ndarray = field(default=None, repr=False, compare=False)  # type: ignore[assignment]
    nd: np.ndarray = field(default=None, repr=False, compare=False)  # type: ignore[assignment]
    rd: float = field(default=0.0, repr=False, compare=False)
    p: np.ndarray = field(default=None, repr=False, compare=False)  # type: ignore[assignment]

    @classmethod
    def solve(cls, model: SeatModel, period_s: float, params: LQParams) -> LQDesign:
        """Solve the discrete Riccati equation for ``model`` (Eq. 13, Table 2 k0, c0, m)."""
        import scipy.linalg

        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        aw, bw, cw, dw = wk_velocity_filter()
        nw = aw.shape[0]
        n = 2 + nw
        m, k0, c0 = model.mass_kg, model.k0, model.c0
        a = np.zeros((n, n))
        a[0, 1] = 1.0  # h' = zs' - zv' (zv' a disturbance)
        a[1, 0] = -k0 / m  # m zs'' = -k0 h - c0 (zs' - zv') + u   (Eq. 13)
        a[1, 1] = -c0 / m
        a[2:, 1] = bw[:, 0]  # xw' = Aw xw + Bw zs'
        a[2:, 2:] = aw
        b = np.zeros((n, 1))
        b[1, 0] = 1.0 / m
        cz = np.zeros((2, n))
        cz[0, 1] = dw[0, 0]  # a_w = Cw xw + Dw zs'
        cz[0, 2:] = cw[0]
        cz[1, 0] = math.sqrt(params.q_defl)
        q = cz.T @ cz
        r = np.array([[params.rho / m**2]])
        phi, gam, qd, rd, nd = _van_loan(a, b, q, r, period_s)
        p = scipy.linalg.solve_discrete_are(phi, gam, qd, rd, s=nd)
        k = np.linalg.solve(rd + gam.T @ p @ gam, gam.T @ p @ phi + nd.T)
        poles = np.linalg.eigvals(phi - gam @ k)
        if params.lead_s > 0.0:
            # anticipation for the slow rheostat: the force the law will want lead_s ahead on
            # the closed-loop model, x(t + lead) = expm((A - B K) lead) x(t)
            k = k @ scipy.linalg.expm((a - b @ k) * params.lead_s)
        fz = np.zeros((nw + 1, nw + 1))  # the filter alone, zero-order hold on zs'
        fz[:nw, :nw] = aw
        fz[:nw, nw] = bw[:, 0]
        fe = scipy.linalg.expm(fz * period_s)
        fphi, fgam = fe[:nw, :nw], fe[:nw, nw]
        ez = np.zeros((n + 1, n + 1))  # the floor velocity's column, zero-order hold
        ez[:n, :n] = a
        ez[0, n] = -1.0
        ez[1, n] = c0 / m
        gam_w = scipy.linalg.expm(ez * period_s)[:n, n]
        if not np.all(np.isfinite(k)):
            raise ValueError("LQ design failed: non-finite gain")
        return cls(
            gain=tuple(float(x) for x in k[0]),
            filter_a=tuple(tuple(float(x) for x in row) for row in fphi),
            filter_b=tuple(float(x) for x in fgam),
            closed_loop_poles=tuple(complex(z) for z in poles),
            phi=phi,
            gam=gam[:, 0].copy(),
            gam_w=gam_w,
            qd=qd,
            nd=nd[:, 0].copy(),
            rd=float(rd[0, 0]),
            p=p,
        )


class LQLaw(Law):
    """Clipped-optimal LQ on the Wk-shaped cost (module docstring), optionally energy-aware.

    The parameters are fixed at construction (the law's spec names them); the Wk filter state
    is the law's only mutable part: it advances once per :meth:`force` call (once per cycle)
    from the seat velocity given, and :meth:`reset` clears it. A law instance serves one
    controller.

    Args:
        params: the weights and the energy blend.
        model: the controller's seat model (Table 2; k0, c0, m and the F(R) of Eq. 24).
        period_s: the control period the law is called at, s.
    """

    __slots__ = ("_f", "_fa", "_fb", "_k", "design", "model", "params", "period_s")

    def __init__(
        self,
        params: LQParams | None = None,
        model: SeatModel | None = None,
        period_s: float = 0.01,
    ) -> None:
        p = params or LQParams()
        m = model or SeatModel()
        design = LQDesign.solve(m, float(period_s), p)
        object.__setattr__(self, "params", p)
        object.__setattr__(self, "model", m)
        object.__setattr__(self, "period_s", float(period_s))
        object.__setattr__(self, "design", design)
        object.__setattr__(self, "_k", design.gain)
        object.__setattr__(self, "_fa", design.filter_a)
        object.__setattr__(self, "_fb", design.filter_b)
        object.__setattr__(self, "_f", [0.0] * len(design.filter_b))

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable (reset() clears its filter)")

    def reset(self) -> None:
        """Clear the Wk filter state (after an estimator reset or before a new run)."""
        f = self._f
        for i in range(len(f)):
            f[i] = 0.0

    @property
    def filter_state(self) -> tuple[float, ...]:
        """The Wk filter's present state (for tests and telemetry)."""
        return tuple(self._f)

    def comfort_force(self, x1_m: float, x2_mps: float) -> float:
        """u* = -K x for the present filter state, N (does not advance the filter)."""
        k = self._k
        u = -k[0] * x1_m - k[1] * x2_mps
        f = self._f
        for i in range(len(f)):
            u -= k[2 + i] * f[i]
        return u

    def force(self, x1_m: float, x2_mps: float, h_dot_mps: float) -> float:
        """The force for this cycle (N), then one filter step on x2 = zs' (zero-order hold)."""
        u = self.comfort_force(x1_m, x2_mps)
        lam = self.params.energy
        if lam > 0.0:
            m = self.model
            r = self.params.harvest_ohm
            f_h = -m.dk(r) * x1_m - m.dc(r) * h_dot_mps  # F(R_h), Eq. 24 right side
            u = (1.0 - lam) * u + lam * f_h
        f = self._f
        fa = self._fa
        fb = self._fb
        n = len(f)
        new = [fb[i] * x2_mps for i in range(n)]
        for i in range(n):
            row = fa[i]
            acc = new[i]
            for j in range(n):
                acc += row[j] * f[j]
            new[i] = acc
        f[:] = new
        return u

    def spec(self) -> str:
        p = self.params
        return (
            f"lq:q={p.q_defl!r},rho={p.rho!r},energy={p.energy!r},harvest={p.harvest_ohm!r},"
            f"lead={p.lead_s!r},horizon={p.horizon!r},friction={p.friction_n!r},tau={p.floor_tau_s!r}"
        )

    def __eq__(self, other: object) -> bool:
        return (
            type(other) is type(self)
            and other.spec() == self.spec()  # type: ignore[attr-defined]
            and other.model == self.model  # type: ignore[attr-defined]
            and other.period_s == self.period_s  # type: ignore[attr-defined]
        )

    def __hash__(self) -> int:
        return hash((type(self).__name__, self.spec(), self.period_s))


class PlannedLQLaw(LQLaw):
    """Plans the rheostat's resistance under its rate limit over a short horizon.

    The clipped LQ law asks for a force the slow rheostat reaches only later; this law instead
    chooses, each cycle, among resistance *trajectories* the rheostat can actually follow: from
    the present resistance R0, move at the full rate (``step_ohm`` per period) towards a target
    T and hold it there, for every T on a grid of ``targets`` values over [r_min, r_max] (and
    T = R0). Each trajectory is simulated ``horizon`` periods ahead on the LQ design's discrete
    model (Eq. 13 with the Wk filter) with the device's true force F(R_j, h_j, h'_j) (Eq. 24
    right side: it can only dissipate), the floor velocity held at its present estimate
    zv' = zs' - h'; the cost is the LQ stage cost (a_w^2 + q h^2 + rho (u/m)^2) summed over the
    horizon plus the LQ value x'Px at its end. The first step of the cheapest trajectory is
    the command. The trajectories and their costs are
    :mod:`regenctl.runtime.control.planner`'s (compiled; about 50 us a cycle here).

    Needs the rheostat's present resistance and its step per period: the controller calls
    :meth:`resistance` (not :meth:`force`) for a law with ``plans_resistance`` set. The energy
    blend does not apply to the planner (its cost is comfort only).
    """

    __slots__ = (
        "_cplan",
        "_decay",
        "_family",
        "_fv",
        "_horizon",
        "_r_hi",
        "_r_lo",
        "_targets",
    )

    plans_resistance = True

    def __init__(
        self,
        params: LQParams | None = None,
        model: SeatModel | None = None,
        period_s: float = 0.01,
        targets: int = 11,
    ) -> None:
        super().__init__(params, model, period_s)
        horizon = self.params.horizon
        if not 2 <= targets <= 101:
            raise ValueError(f"targets must be in [2, 101], got {targets}")
        m = self.model
        object.__setattr__(self, "_horizon", int(horizon))
        object.__setattr__(self, "_targets", np.linspace(m.r_min, m.r_max, int(targets)))
        object.__setattr__(self, "_r_lo", m.r_min)
        object.__setattr__(self, "_r_hi", m.r_max)
        tau = self.params.floor_tau_s
        decay = math.exp(-self.period_s / tau) if tau > 0.0 else 1.0
        object.__setattr__(self, "_decay", decay ** np.arange(self._horizon))
        object.__setattr__(self, "_cplan", CondensedPlan(self.design, self._horizon))
        object.__setattr__(self, "_fv", np.zeros(len(self._f)))  # the filter state, as numpy
        object.__setattr__(self, "_family", TrajectoryFamily(self._targets, self._horizon))

    def resistance(
        self,
        x1_m: float,
        x2_mps: float,
        h_dot_mps: float,
        re_now_ohm: float | None,
        step_ohm: float,
    ) -> float:
        """The resistance to command this cycle, Ohm, then one Wk filter step.

        Args:
            x1_m, x2_mps, h_dot_mps: the estimated h (m), zs' (m/s), h' (m/s).
            re_now_ohm: the rheostat's present resistance, Ohm (None: unknown).
            step_ohm: the most the rheostat moves in one period, Ohm.
        """
        m = self.model
        if re_now_ohm is None:  # no position known: the rheostat can go anywhere this cycle
            re_now_ohm = min(max(self._comfort_re(x1_m, x2_mps, h_dot_mps), m.r_min), m.r_max)
        w = x2_mps - h_dot_mps  # floor velocity, held over the horizon
        tau = self.params.floor_tau_s
        n_h = self._horizon
        wv = w * self._decay[:n_h] if tau > 0.0 else np.full(n_h, w)  # floor velocity, each step
        r0 = min(max(re_now_ohm, self._r_lo), self._r_hi)
        best = self._cheapest(self._cplan, x1_m, x2_mps, self._family(r0, step_ohm), wv)
        self.force(x1_m, x2_mps, h_dot_mps)  # advances the Wk filter (the force is unused)
        return best

    def _cheapest(
        self,
        plan: CondensedPlan,
        x1_m: float,
        x2_mps: float,
        rtraj: np.ndarray,
        wv: np.ndarray,
        s_end: np.ndarray | None = None,
    ) -> float:
        """The first resistance of the cheapest of the trajectories ``rtraj`` (Ohm, one a row,
        column j the resistance over period j), for the floor velocity ``wv[j]`` (m/s) over
        period j: the LQ cost over the periods plus the value x'Px at their end (plus 2 x's_end
        with a known floor beyond them: :mod:`regenctl.runtime.control.preview`), condensed to
        the seat's states (:class:`~regenctl.runtime.control.planner.CondensedPlan`)."""
        fv = self._fv
        fv[:] = self._f
        cost = plan.costs(self.model, x1_m, x2_mps, fv, rtraj, wv, self.params.friction_n, s_end)
        return float(rtraj[int(cost.argmin()), 0])

    def _comfort_re(self, x1_m: float, x2_mps: float, h_dot_mps: float) -> float:
        from regenctl.runtime.control.mapping import map_force

        u = self.comfort_force(x1_m, x2_mps)
        return map_force(u, x1_m, h_dot_mps, self.model).re_ohm

    def spec(self) -> str:
        return "plan" + super().spec()[2:]
