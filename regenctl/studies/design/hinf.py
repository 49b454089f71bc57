"""State-feedback H-infinity design of the seat (Ning et al. 2018, Eq. 15-20).

The plant (Eq. 15-16), X = [zs - zv, zs'] (m, m/s), w = [zv', Fd] (m/s, N), u in N,
Z = [alpha (zs - zv), zs''] (alpha in 1/s^2, so both outputs are in m/s^2):

    X' = A X + B1 w + B2 u,    Z = C1 X + D11 w + D12 u,    u = K X  (Eq. 18)

Eq. 20, in Q = P^-1 > 0 and W = K Q (K = W Q^-1):

    [[ (A Q + B2 W) + (A Q + B2 W)',  B1,          (C1 Q + D12 W)' ],
     [ B1',                           -gamma^2 I,  D11'            ],
     [ C1 Q + D12 W,                  D11,         -I              ]]  < 0

is linear in (Q, W, gamma^2). Feasibility certifies that A + B2 K is Hurwitz and that the
closed-loop H-infinity norm from w to Z is below gamma (the bounded-real lemma; Eq. 17).

Pure gamma minimisation drives K to huge, ill-conditioned values for larger alpha (K ~ 1e8 at
alpha = 10: the optimum is approached by ever higher gain). A usable design needs a bound on the
gain. ``||K|| <= k_max`` is imposed by the sufficient LMI pair

    Q >= eta I,    [[k_max^2 eta, W], [W', Q]] >= 0     (eta > 0 a variable)

since then K Q K' = W Q^-1 W' <= k_max^2 eta and K Q K' >= eta K K'. It is conservative (the
designed K is often well inside the bound), but keeps the problem convex; the norm mixes units
(N/m with N s/m), as a bound on the whole gain vector must.

The solver's gamma is checked independently: the closed-loop H-infinity norm of the realised K
from its state-space matrices, by bisection on the Hamiltonian's imaginary-axis eigenvalues
(Boyd, Balakrishnan, Kabamba 1989), cross-checked by a fine frequency sweep. gamma can never go
below sigma_max(D11) ~ 1.70 on Table 2's model: D11 passes the disturbances straight to the
acceleration output whatever K is.

cvxpy (``pip install 'regenctl[design]'``) is imported inside :func:`synthesize` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from regenctl.runtime.control.model import SeatModel, StateSpace

#: Margin of the strict LMIs (``< 0`` becomes ``<= -LMI_MARGIN I``).
LMI_MARGIN = 1e-8
#: Relative tolerance of the comparison between the solver's gamma and the independent norm.
GAMMA_RTOL = 2e-3
#: Gain norm above which a design is called ill-conditioned, N/m (or N s/m).
HUGE_GAIN = 1e6


class DesignError(ValueError):
    """The LMI has no solution for the settings asked (or the solver failed)."""


@dataclass(frozen=True)
class ClosedLoop:
    """The closed loop of Eq. 15-18 with u = K X: X' = Acl X + B1 w, Z = Ccl X + D11 w."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray

    @property
    def poles(self) -> np.ndarray:
        """Eigenvalues of Acl, 1/s, sorted by real part (largest first)."""
        p = np.linalg.eigvals(self.a)
        return p[np.argsort(-p.real, kind="stable")]

    @property
    def stable(self) -> bool:
        """True when every pole has a negative real part."""
        return bool(np.all(self.poles.real < 0.0))


def closed_loop(ss: StateSpace, gains: np.ndarray | tuple[float, float]) -> ClosedLoop:
    """The closed loop of Eq. 15-16 under u = K X (Eq. 18); ``gains`` = [N/m, N s/m]."""
    k = np.asarray(gains, dtype=float).reshape(1, 2)
    return ClosedLoop(ss.A + ss.B2 @ k, ss.B1, ss.C1 + ss.D12 @ k, ss.D11)


def _sigma_max(a: np.ndarray) -> float:
    return float(np.linalg.svd(a, compute_uv=False)[0]) if a.size else 0.0


def frequency_response_peak(
    cl: ClosedLoop, w_min: float = 1e-3, w_max: float = 1e4, points: int = 20001
) -> tuple[float, float]:
    """Largest singular value of G(jw) = C (jw I - A)^-1 B + D over a log grid, and its
    frequency (rad/s). The D term is the value at infinity; 0 Hz is included."""
    w = np.concatenate([[0.0], np.logspace(math.log10(w_min), math.log10(w_max), points)])
    n = cl.a.shape[0]
    eye = np.eye(n)
    mats = (1j * w)[:, None, None] * eye[None] - cl.a[None]
    g = cl.c[None] @ np.linalg.solve(mats, np.broadcast_to(cl.b, (len(w), *cl.b.shape))) + cl.d
    s = np.linalg.svd(g, compute_uv=False)[:, 0]
    j = int(np.argmax(s))
    peak, where = float(s[j]), float(w[j])
    d_norm = _sigma_max(cl.d)
    if d_norm > peak:
        return d_norm, math.inf
    return peak, where


def _has_imaginary_eig(cl: ClosedLoop, gamma: float) -> bool:
    """True when the Hamiltonian of ``cl`` at ``gamma`` (> sigma_max(D)) has an eigenvalue on
    the imaginary axis, i.e. sigma_max(G(jw)) = gamma at some w: gamma <= ||G||_inf."""
    a, b, c, d = cl.a, cl.b, cl.c, cl.d
    r = gamma**2 * np.eye(b.shape[1]) - d.T @ d
    r_inv = np.linalg.inv(r)
    a_h = a + b @ r_inv @ d.T @ c
    h = np.block(
        [
            [a_h, b @ r_inv @ b.T],
            [-c.T @ (np.eye(c.shape[0]) + d @ r_inv @ d.T) @ c, -a_h.T],
        ]
    )
    eig = np.linalg.eigvals(h)
    scale = max(1.0, float(np.max(np.abs(eig))))
    return bool(np.any(np.abs(eig.real) <= 1e-9 * scale))


def hinf_norm(cl: ClosedLoop, rtol: float = 1e-9) -> float:
    """The closed-loop H-infinity norm from w to Z, by Hamiltonian bisection; inf when the
    loop is unstable. Independent of any LMI solver (numpy eigenvalues only)."""
    if not cl.stable:
        return math.inf
    sweep, _ = frequency_response_peak(cl, points=2001)
    lo = max(_sigma_max(cl.d), sweep)  # both are lower bounds of the norm
    if lo == 0.0:
        return 0.0
    hi = lo * (1.0 + 1e-6)
    while _has_imaginary_eig(cl, hi):
        lo = hi
        hi *= 2.0
        if hi > 1e300:
            return math.inf
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if _has_imaginary_eig(cl, mid):
            lo = mid
        else:
            hi = mid
    return hi


@dataclass(frozen=True)
class GainCheck:
    """A gain K analysed on the linear closed loop of the simplified model (Eq. 15-18)."""

    gains: tuple[float, float]
    alpha: float
    poles: tuple[complex, ...]
    stable: bool
    hinf_norm: float  # independent (Hamiltonian bisection), inf when unstable
    sweep_peak: float  # fine frequency sweep (the L-infinity peak, finite even when unstable)
    sweep_peak_rad_s: float

    def unstable_warning(self, model: SeatModel) -> str:
        """Why an unstable linear loop is not an unstable seat (empty when it is stable)."""
        if self.stable:
            return ""
        k1, k2 = self.gains
        bad = [p for p in self.poles if p.real >= 0.0]
        poles = ", ".join(_fmt_pole(p) for p in bad)
        lines = [
            f"the linear closed loop with K = [{k1:g}, {k2:g}] is unstable: pole(s) {poles} 1/s",
        ]
        if k1 > model.k0:
            lines += [
                f"  K1 = {k1:g} N/m exceeds k0 = {model.k0:g} N/m: as a linear force, u = K X "
                "would cancel the spring",
                f"  (net stiffness {model.k0 - k1:g} N/m) and let the seat drift away.",
            ]
        lo, hi = model.r_min, model.r_max
        k_band = sorted((model.stiffness(lo), model.stiffness(hi)))
        c_band = sorted((model.damping(lo), model.damping(hi)))
        lines += [
            "  The device cannot push: the rheostat only dissipates. Eq. 21-24 clip u to the "
            "passive band",
            f"  between u_lim1 = 0 ({hi:g} Ohm) and u_lim2 ({lo:g} Ohm); the force realised is "
            "-dk(Re) h - dc(Re) h'",
            f"  with Re in [{lo:g}, {hi:g}] Ohm, so the realised closed loop is the passive seat "
            "with variable damping",
            f"  (k(Re) {k_band[0]:.0f}..{k_band[1]:.0f} N/m, c(Re) {c_band[0]:.0f}.."
            f"{c_band[1]:.0f} N s/m). On the device (Eq. 1-10) its stored energy",
            "  (m h'^2 + ks h^2 + L i^2 + Jm omega^2) / 2 can only fall while the floor is still, "
            "because",
            "  every Re >= 0 dissipates i^2 (Ri + Re): no resistance sequence can destabilise it. "
            "The",
            "  unstable linear design only asks for forces the device cannot give.",
        ]
        return "\n".join(lines)


def _fmt_pole(p: complex) -> str:
    if abs(p.imag) < 1e-12 * max(1.0, abs(p.real)):
        return f"{p.real:+.4g}"
    return f"{p.real:+.4g}{p.imag:+.4g}j"


def check_gains(model: SeatModel, alpha: float, gains: tuple[float, float]) -> GainCheck:
    """Poles, stability and H-infinity norm of u = K X on the simplified model."""
    cl = closed_loop(model.state_space(alpha), gains)
    peak, where = frequency_response_peak(cl)
    return GainCheck(
        gains=(float(gains[0]), float(gains[1])),
        alpha=float(alpha),
        poles=tuple(complex(p) for p in cl.poles),
        stable=cl.stable,
        hinf_norm=hinf_norm(cl),
        sweep_peak=peak,
        sweep_peak_rad_s=where,
    )


@dataclass(frozen=True)
class Design:
    """The result of :func:`synthesize`.

    ``gamma`` is the solver's (the LMI certificate: ||T_wz||_inf < gamma); ``check`` holds the
    independent analysis of the realised K; ``agrees`` says whether they are consistent.
    """

    gains: tuple[float, float]
    gamma: float
    alpha: float
    mode: str  # "min-gamma" or "fixed-gamma"
    gain_bound: float  # the ||K|| bound imposed (inf: none)
    solver_status: str
    check: GainCheck
    q: np.ndarray = field(repr=False)

    @property
    def gain_norm(self) -> float:
        """||K||, the Euclidean norm of [K1, K2] (mixed units: N/m and N s/m)."""
        return math.hypot(*self.gains)

    @property
    def agrees(self) -> bool:
        """The independent norm does not exceed the solver's gamma (beyond GAMMA_RTOL), and
        the closed loop is stable as the LMI certifies."""
        return self.check.stable and self.check.hinf_norm <= self.gamma * (1.0 + GAMMA_RTOL)

    @property
    def ill_conditioned(self) -> bool:
        """K is huge (pure gamma minimisation's failure mode)."""
        return self.gain_norm > HUGE_GAIN


def gamma_floor(model: SeatModel, alpha: float) -> float:
    """sigma_max(D11): no K brings gamma below it (the direct feed-through of w to zs'')."""
    return _sigma_max(model.state_space(alpha).D11)


def _solve(
    ss: StateSpace, gamma: float | None, gain_bound: float
) -> tuple[str, float, np.ndarray, np.ndarray] | None:
    """One solve of Eq. 20 (+ the gain bound). Returns (status, gamma, K, Q) or None when
    infeasible."""
    import cvxpy as cp

    q = cp.Variable((2, 2), symmetric=True)
    w = cp.Variable((1, 2))
    g2 = cp.Variable(nonneg=True) if gamma is None else gamma**2
    aq = ss.A @ q + ss.B2 @ w
    cq = ss.C1 @ q + ss.D12 @ w
    lmi = cp.bmat(
        [
            [aq + aq.T, ss.B1, cq.T],
            [ss.B1.T, -g2 * np.eye(2), ss.D11.T],
            [cq, ss.D11, -np.eye(2)],
        ]
    )
    cons = [0.5 * (lmi + lmi.T) << -LMI_MARGIN * np.eye(6), q >> LMI_MARGIN * np.eye(2)]
    if math.isfinite(gain_bound):
        eta = cp.Variable(nonneg=True)
        cons += [
            q >> eta * np.eye(2),
            cp.bmat([[gain_bound**2 * eta * np.eye(1), w], [w.T, q]]) >> 0,
            eta >= LMI_MARGIN,
        ]
    objective = cp.Minimize(g2) if gamma is None else cp.Minimize(0)
    prob = cp.Problem(objective, cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        return None
    if prob.status not in ("optimal", "optimal_inaccurate") or q.value is None:
        return None
    qv = 0.5 * (q.value + q.value.T)
    k = (w.value @ np.linalg.inv(qv)).ravel()
    gam = math.sqrt(float(g2.value)) if gamma is None else float(gamma)
    return str(prob.status), gam, k, qv


def synthesize(
    model: SeatModel,
    alpha: float,
    gamma: float | None = None,
    gain_bound: float = math.inf,
) -> Design:
    """Solve Eq. 20 for the simplified model.

    Args:
        model: the controller's seat model (``control.model``; Eq. 15-16 from k0, c0, m).
        alpha: deflection weight of Z (1/s^2, > 0).
        gamma: None minimises gamma (under ``gain_bound``); a number fixes it, and then the K of
            smallest gain bound that still certifies it is found by bisection on the bound
            (within 1 %, capped by ``gain_bound``).
        gain_bound: bound on ||K|| (inf: none). Without one, minimising gamma may return a
            huge, ill-conditioned K (:attr:`Design.ill_conditioned`).

    Raises:
        DesignError: the LMI is infeasible for these settings (gamma below what is reachable,
            or the gain bound too tight), with the reason.
    """
    if not (alpha > 0.0 and math.isfinite(alpha)):
        raise DesignError(f"alpha must be a positive number, got {alpha!r}")
    if not gain_bound > 0.0:
        raise DesignError(f"the gain bound must be > 0, got {gain_bound!r}")
    ss = model.state_space(alpha)
    floor = gamma_floor(model, alpha)
    if gamma is None:
        res = _solve(ss, None, gain_bound)
        if res is None:
            raise DesignError(
                f"no K with ||K|| <= {gain_bound:g} satisfies Eq. 20 (alpha {alpha:g}): "
                "raise the gain bound"
            )
        status, gam, k, qv = res
        mode, bound_used = "min-gamma", gain_bound
    else:
        if not (math.isfinite(gamma) and gamma > floor):
            raise DesignError(
                f"gamma {gamma:g} is not reachable: no K brings it to or below "
                f"sigma_max(D11) = {floor:.4f} (the disturbance's direct path to zs'')"
            )
        res = _solve(ss, gamma, gain_bound)
        if res is None:
            bound_text = f" with ||K|| <= {gain_bound:g}" if math.isfinite(gain_bound) else ""
            raise DesignError(
                f"Eq. 20 is infeasible at gamma {gamma:g}{bound_text} (alpha {alpha:g}): "
                "raise gamma (or the gain bound), or run without --gamma to find the smallest"
            )
        # the least gain bound that still certifies gamma: bisection (geometric) on the bound
        hi = min(gain_bound, max(10.0, 4.0 * math.hypot(*res[2])))
        best = _solve(ss, gamma, hi)
        while best is None and hi < gain_bound:
            hi = min(gain_bound, hi * 4.0)
            best = _solve(ss, gamma, hi)
        if best is None:  # only the unbounded problem is feasible
            best, hi = res, math.inf
        lo = 0.0
        while math.isfinite(hi) and hi - lo > 0.01 * hi:
            mid = 0.5 * (lo + hi) if lo > 0.0 else hi / 2.0
            trial = _solve(ss, gamma, mid)
            if trial is None:
                lo = mid
            else:
                best, hi = trial, mid
        status, gam, k, qv = best
        mode, bound_used = "fixed-gamma", hi
    check = check_gains(model, alpha, (float(k[0]), float(k[1])))
    return Design(
        gains=(float(k[0]), float(k[1])),
        gamma=gam,
        alpha=float(alpha),
        mode=mode,
        gain_bound=float(bound_used),
        solver_status=status,
        check=check,
        q=qv,
    )
