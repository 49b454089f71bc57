"""The planners' cost of resistance trajectories, condensed to the seat's two states.

The ``plan`` law (:class:`~regenctl.runtime.control.lq.PlannedLQLaw`) and the ``preview`` law
(:class:`~regenctl.runtime.control.preview.PreviewPlanLaw`) both choose, every cycle, the
cheapest of a family of resistance trajectories the rheostat can follow. A trajectory's cost is
the LQ design's (:class:`~regenctl.runtime.control.lq.LQDesign`): over ``n`` periods j the stage
cost x_j'Qd x_j + 2 x_j'Nd u_j + Rd u_j^2 of the discrete model x+ = Phi x + Gamma (u + f_r) +
G_w zv' (Eq. 13 with the Wk filter), with the device's true force u_j = F(R_j, h_j, h'_j) of
Eq. 24 (right side: it can only dissipate) and the planner's Coulomb friction f_r, then the LQ
value x_n'P x_n at the end (plus 2 x_n's with a known floor beyond it, the preview term).

**Condensed.** The model is block lower triangular: the seat's states (h, zs') do not depend on
the Wk filter's six. So only the seat is stepped through the periods, for every trajectory at
once:

    h_(j+1)  = a_j h_j + b_j zs'_j + c_j + Gamma_h f_r,j      (a_j = Phi_hh - Gamma_h dk(R_j),
    zs'_(j+1) = d_j h_j + e_j zs'_j + f_j + Gamma_z f_r,j       b_j = Phi_hz - Gamma_h dc(R_j), ...)

(u_j = dc(R_j) (zv'_j - zs'_j) - dk(R_j) h_j, Eq. 24 with dk, dc of Eq. 11, 12), and the filter's
states, with them every stage cost and the value at the end, are linear in each trajectory's
v = [h_1, zs'_1, ..., h_n, zs'_n, u_0..u_(n-1), f_r,0..f_r,(n-1)], the state now, the filter's
state now and the floor velocities. The cost is therefore one quadratic form v'Mv + 2 v'l
(+ a constant the same for every trajectory), M built once for the design and ``n``, l once a
cycle. The tests check it against the full eight-state simulation.

**Compiled.** The arithmetic is a few thousand multiplications a cycle (144 trajectories of 8
periods for the preview law), but stepping all trajectories at once in numpy takes ``n``
rounds of array operations, and every numpy call costs 1-2.5 us on small arrays here, whatever
their size: the numpy form (:func:`costs_numpy`) takes about 240 us a cycle for the preview law,
380 us with friction (``benchmarks/bench_laws.py kernel``), against the 0.3 ms p99 a law may
take. So the same arithmetic, one trajectory at a time, is compiled (``_planner.c``, built by
``pip install``; plain C, no JIT, so it loads under the service's MemoryDenyWriteExecute=yes) and
runs where it is built. :func:`costs_numpy` stays the reference: the tests check the kernel
against it, and it against the full eight-state simulation; it runs where the kernel is not
built (a source tree on PYTHONPATH), and ``regenctl check-config`` says which one a law uses.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from regenctl.runtime.control.model import SeatModel

#: The planner's Coulomb friction is smoothed over 1 / SMOOTH_PER_MPS = 5 mm/s of h'.
SMOOTH_PER_MPS = 200.0
#: The longest plan, periods (the compiled kernel's limit: 4 x 64 values a trajectory).
MAX_PERIODS = 64

try:  # the compiled kernel (built by `pip install`: laws.base.PLANNER_KERNEL); numpy where not
    from regenctl.runtime.control import _planner as _kernel

    _KERNEL_ERROR = ""
except ImportError as exc:  # pragma: no cover - depends on the build
    _kernel = None
    _KERNEL_ERROR = str(exc)


class CondensedPlan:
    """The planners' cost over ``n`` periods as one quadratic form (module docstring).

    Args:
        design: the LQ design (:class:`~regenctl.runtime.control.lq.LQDesign`).
        n: the periods planned (1 to :data:`MAX_PERIODS`).
        kernel: None (the compiled kernel where it is built, numpy otherwise), True (the
            compiled kernel, RuntimeError where it is not built) or False (numpy).
    """

    __slots__ = (
        "_coef",
        "_coef_cache",
        "_inputs",
        "_kernel",
        "_lin_map",
        "_lin_map_nofr",
        "_m",
        "_m_nofr",
        "n",
    )

    def __init__(self, design: Any, n: int, kernel: bool | None = None) -> None:
        if not (isinstance(n, int) and 1 <= n <= MAX_PERIODS):
            raise ValueError(f"n must be an integer in [1, {MAX_PERIODS}], got {n!r}")
        d = design
        phi, gam, gw = d.phi, d.gam, d.gam_w
        nx = len(gam)
        nf = nx - 2
        nv = 4 * (n + 1)  # [h, zs', u, fr] per period j = 0..n (the last u and fr unused)
        nt = nv + nf + n  # then the filter's state now and the floor velocities
        e = np.zeros((nx, nt))  # x_j = e t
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
        # v's order: the seat's states after each period (h, zs' interleaved, as the recurrence
        # writes them), the device's forces, the friction's; the state now is a constant
        order = [i for j in range(1, n + 1) for i in (4 * j, 4 * j + 1)]
        order += [4 * j + 2 for j in range(n)] + [4 * j + 3 for j in range(n)]
        r = np.asarray(order)
        mm = g[np.ix_(r, r)]
        mm = 0.5 * (mm + mm.T)  # v'Mv unchanged; both forms then compute the same matrix
        # l = L [h_0, zs'_0, filter state now, floor velocities, preview term s]: the state
        # now's cross terms with v, the filter's and the floor's, and x_n's 2 x_n's
        lin_map = np.hstack((g[np.ix_(r, [0, 1])], g[r, nv:], e[:, r].T))
        self.n = n
        self._m = np.ascontiguousarray(mm)
        self._m_nofr = np.ascontiguousarray(mm[: 3 * n, : 3 * n])
        self._lin_map = np.ascontiguousarray(lin_map)
        self._lin_map_nofr = np.ascontiguousarray(lin_map[: 3 * n])
        self._inputs = np.zeros(lin_map.shape[1])
        self._kernel = _kernel if kernel is None else (_kernel if kernel else None)
        if kernel and _kernel is None:
            raise RuntimeError(f"the compiled planner kernel is not built ({_KERNEL_ERROR})")
        self._coef_cache: tuple[SeatModel, np.ndarray] | None = None
        # the seat block of the model, as columns for the (2, P) steps
        self._coef = (
            phi[:2, 0].reshape(2, 1).copy(),  # Phi_hh, Phi_zh
            phi[:2, 1].reshape(2, 1).copy(),  # Phi_hz, Phi_zz
            gam[:2].reshape(2, 1).copy(),  # Gamma_h, Gamma_z
            gw[:2].reshape(2, 1).copy(),  # G_w,h, G_w,z
        )

    @property
    def kernel(self) -> str:
        """Which implementation :meth:`costs` runs: ``compiled`` or ``numpy``."""
        return "compiled" if self._kernel is not None else "numpy"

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
        """Each trajectory's cost (up to a constant the same for all).

        Args:
            model: the seat model (dk, dc of Eq. 11, 12).
            x1_m, x2_mps: the state now, h (m) and zs' (m/s).
            filter_state: the Wk filter's state now (6,).
            rtraj: the resistances, Ohm, a trajectory a row, column j the resistance over
                period j (``n`` columns).
            wv: the floor velocity over each period, m/s (``n``).
            friction_n: the planner's Coulomb friction, N (smoothed over 5 mm/s of h').
            s_end: the value's preview term at the end (8,), or None.
        """
        n = self.n
        if rtraj.ndim != 2 or rtraj.shape[1] != n or wv.shape != (n,):
            raise ValueError(
                f"{n} periods planned: rtraj must be (P, {n}) and wv ({n},), got "
                f"{rtraj.shape} and {wv.shape}"
            )
        inputs = self._inputs
        inputs[0] = x1_m
        inputs[1] = x2_mps
        nf = len(filter_state)
        inputs[2 : 2 + nf] = filter_state
        inputs[2 + nf : 2 + nf + n] = wv
        inputs[2 + nf + n :] = 0.0 if s_end is None else s_end
        fr_on = friction_n > 0.0
        if fr_on:
            lin, mat = self._lin_map @ inputs, self._m
        else:
            lin, mat = self._lin_map_nofr @ inputs, self._m_nofr
        kernel = self._kernel
        if kernel is None:
            return costs_numpy(self, model, x1_m, x2_mps, rtraj, wv, friction_n, mat, lin)
        out = np.empty(len(rtraj))
        kernel.costs(
            np.ascontiguousarray(rtraj, dtype=float),
            np.ascontiguousarray(wv, dtype=float),
            self._model_coef(model),
            mat,
            lin,
            float(friction_n),
            float(x1_m),
            float(x2_mps),
            out,
        )
        return out

    def _model_coef(self, model: SeatModel) -> np.ndarray:
        """The kernel's 14 coefficients for ``model`` (cached for the last model seen)."""
        cached = self._coef_cache
        if cached is not None and cached[0] is model:
            return cached[1]
        p_h, p_z, g2, gw2 = self._coef
        m = model
        seat = (p_h[0, 0], p_z[0, 0], p_h[1, 0], p_z[1, 0], g2[0, 0], g2[1, 0], gw2[0, 0])
        coef = np.array((m.ak, m.bk, m.ck, m.ac, m.bc, m.cc, *seat, gw2[1, 0]), dtype=float)
        self._coef_cache = (model, coef)
        return coef


def costs_numpy(
    plan: CondensedPlan,
    model: SeatModel,
    x1_m: float,
    x2_mps: float,
    rtraj: np.ndarray,
    wv: np.ndarray,
    friction_n: float,
    mat: np.ndarray,
    lin: np.ndarray,
) -> np.ndarray:
    """v'Mv + 2 v'l of each trajectory, all trajectories stepped at once (the reference of
    the compiled kernel, and its fallback; module docstring)."""
    n = plan.n
    rt = np.ascontiguousarray(rtraj.T)  # (n, P)
    n_p = rt.shape[1]
    m = model
    dk = m.ak / (m.bk + rt) + m.ck  # Eq. 11, 12, (n, P)
    dc = m.ac / (m.bc + rt) + m.cc
    p_h, p_z, g2, gw2 = plan._coef
    wcol = wv.reshape(n, 1)
    dcw = dc * wcol  # the floor's share of the device's force
    # the step's coefficients for every period and trajectory, (n, 2, P)
    a = p_h - g2 * dk[:, None, :]
    b = p_z - g2 * dc[:, None, :]
    c = g2 * dcw[:, None, :]
    c += gw2 * wcol[:, :, None]
    fr_on = friction_n > 0.0
    v = np.empty(((4 if fr_on else 3) * n, n_p))
    x = v[: 2 * n].reshape(n, 2, n_p)  # x[j] = (h, zs') after period j, a view into v
    np.multiply(a[0], x1_m, out=x[0])
    x[0] += b[0] * x2_mps
    x[0] += c[0]
    if fr_on:
        fr = v[3 * n :]
        fr[0] = -friction_n * np.tanh((x2_mps - wv[0]) * SMOOTH_PER_MPS)
        x[0] += g2 * fr[0]
        for j in range(1, n):
            xj, h, z = x[j], x[j - 1, 0], x[j - 1, 1]
            f = fr[j]
            np.subtract(z, wv[j], out=f)
            f *= SMOOTH_PER_MPS
            np.tanh(f, out=f)
            f *= -friction_n
            np.multiply(a[j], h, out=xj)
            xj += b[j] * z
            xj += c[j]
            xj += g2 * f
    else:
        for j in range(1, n):
            xj = x[j]
            np.multiply(a[j], x[j - 1, 0], out=xj)
            xj += b[j] * x[j - 1, 1]
            xj += c[j]
    u = v[2 * n : 3 * n]  # u_j = dc (zv' - zs') - dk h  (Eq. 24)
    u[0] = dcw[0] - dc[0] * x2_mps - dk[0] * x1_m
    if n > 1:
        np.multiply(dc[1:], x[:-1, 1], out=u[1:])
        np.subtract(dcw[1:], u[1:], out=u[1:])
        u[1:] -= dk[1:] * x[:-1, 0]
    q = mat @ v
    q += 2.0 * lin[:, None]
    q *= v
    return q.sum(axis=0)


class TrajectoryFamily:
    """The resistance trajectories a planner chooses among, over ``n`` periods.

    From the resistance now R0 the rheostat moves at its full rate (``step_ohm`` a period)
    towards a target and holds it there: one trajectory for each of ``targets`` and one that
    holds R0. With ``switch`` = (rows, k, to), switching trajectories follow: trajectory
    ``rows[i]`` for ``k[i]`` periods, then at full rate towards ``to[i]`` and held there (the
    preview law's: :mod:`regenctl.runtime.control.preview`).

    Args:
        targets: the targets, Ohm.
        n: the periods (1 to :data:`MAX_PERIODS`).
        switch: the switching trajectories (row indices into the targets, switch periods in
            [1, n), second targets in Ohm), or None.
        kernel: as :class:`CondensedPlan`'s.
    """

    __slots__ = ("_kernel", "_switch", "_targets", "n", "rows")

    def __init__(
        self,
        targets: np.ndarray,
        n: int,
        switch: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        kernel: bool | None = None,
    ) -> None:
        if not (isinstance(n, int) and 1 <= n <= MAX_PERIODS):
            raise ValueError(f"n must be an integer in [1, {MAX_PERIODS}], got {n!r}")
        tg = np.append(np.asarray(targets, dtype=float), 0.0)  # the last: R0, set each call
        if switch is None:
            sw = (np.zeros(0), np.zeros(0), np.zeros(0))
        else:
            sw = tuple(np.ascontiguousarray(a, dtype=float) for a in switch)
            rows, ks = sw[0], sw[1]
            if not (len(rows) == len(ks) == len(sw[2])):
                raise ValueError("switch: rows, k and to must be of one length")
            if len(rows) and not (
                np.all(rows == np.round(rows))
                and rows.min() >= 0
                and rows.max() < len(tg)
                and np.all(ks == np.round(ks))
                and ks.min() >= 1
                and ks.max() < n
            ):
                raise ValueError(f"switch: rows must index the targets and k be in [1, {n})")
        self.n = n
        self.rows = len(tg) + len(sw[0])
        self._targets = tg
        self._switch = sw
        self._kernel = _kernel if kernel is None else (_kernel if kernel else None)
        if kernel and _kernel is None:
            raise RuntimeError(f"the compiled planner kernel is not built ({_KERNEL_ERROR})")

    def __call__(self, r0_ohm: float, step_ohm: float) -> np.ndarray:
        """The trajectories from ``r0_ohm`` (Ohm) at ``step_ohm`` (Ohm a period, >= 0), Ohm,
        a trajectory a row: the targets', the one holding R0, then the switching ones."""
        tg = self._targets
        tg[-1] = r0_ohm
        if self._kernel is None:
            return trajectories_numpy(r0_ohm, step_ohm, tg, self.n, self._switch)
        out = np.empty((self.rows, self.n))
        rows, ks, to = self._switch
        self._kernel.trajectories(float(r0_ohm), float(step_ohm), tg, rows, ks, to, out)
        return out


def trajectories_numpy(
    r0_ohm: float,
    step_ohm: float,
    targets: np.ndarray,
    n: int,
    switch: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> np.ndarray:
    """:class:`TrajectoryFamily`'s trajectories in numpy (the reference of the compiled
    kernel, and its fallback)."""
    if not step_ohm >= 0.0:
        raise ValueError(f"step_ohm must be >= 0, got {step_ohm}")
    reach = step_ohm * np.arange(1.0, n + 1.0)  # the furthest move after j + 1 periods
    first = r0_ohm + np.clip((targets - r0_ohm)[:, None], -reach, reach)
    rows, ks, to = switch
    if not len(rows):
        return first
    r = rows.astype(int)
    k = ks.astype(int)
    j = np.arange(n)[None, :]
    since = np.maximum(j - k[:, None] + 1, 0) * step_ohm  # the move after the switch
    r1 = first[r, k - 1][:, None]  # where each is at the switch
    then = r1 + np.clip(to[:, None] - r1, -since, since)
    return np.concatenate((first, np.where(j < k[:, None], first[r], then)))
