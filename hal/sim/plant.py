"""Plant kernels: the seat, its generator circuit and the rheostat motor, compiled with numba.

Two plants share one kernel signature and one output layout:

* :func:`advance_integrated`: the electromechanical model of Eq. 1-10 (Table 1).
* :func:`advance_simplified`: the mass-spring-damper of Eq. 11-14 (Table 2).

Each call advances ``n`` internal steps of ``dt`` against a block of floor motion, turning the
rheostat motor toward its command at its rate limit inside the loop, so the plant sees the
resistance actually reached. Results go into a preallocated ``out`` array, one row per step, in
the column order of :data:`OUT_COLUMNS`; rows are addressed ``(row0 + k) % out.shape[0]`` so the
same array serves as a ring buffer (sensor delays) or as a full record.

Integration (both plants) is in relative coordinates h = zs - zv, h' = zs' - zv', driven by the
floor acceleration zv''; zs and zs' are reported as h + zv, h' + zv'. The floor sample ``j`` of a
block is the floor at plant time ``j * dt``; step ``k`` (from ``k dt`` to ``(k+1) dt``) is driven
by the mean of the floor accelerations at its two ends (second order in the forcing) and
reports the floor sample at its end. ``zs_acc`` is the step-mean h'' plus the floor sample
zv'' at the step end (so a seat locked by friction reads exactly the floor) and ``susp_force``
is m * zs_acc: it differs from the step-mean force that acted, m (h'' + mean zv''), by
m (zv''_end - mean zv'') = O(dt) (a floor-jerk term; with a 1 ms step it biases a regression
of the force on h' at 3 Hz by about 15 N s/m). The velocity update is semi-implicit: viscous
terms (generator, Eq. 12 damping) are implicit in the new velocity, and so is the friction
(:class:`hal.sim.params.FrictionParams`, selected per plant): Coulomb friction is an implicit
stick-slip update (if the friction impulse f0 dt can stop the relative motion, h' is exactly 0;
otherwise it slides with f0 opposing); the Dahl and LuGre bristle state z is updated exactly
for the step's displacement and its force taken at the step end, the velocity solving the
resulting scalar equation in closed form (:func:`_bristle_solve`, a Lambert W), so stiff
bristles neither chatter nor go unstable. Position follows with the new velocity (symplectic
Euler). The bump stops are explicit (their frequency is far below 2 / dt).

Integrated plant, per step with the lever g = 2 rg / sqrt(L0^2 - H^2), H = h0 + h (Eq. 1, 3),
written once in :func:`_circuit_terms`, :func:`_electromech_step` and :func:`_current_after`,
which both the free-running :func:`advance_integrated` and the imposed-motion
:func:`imposed_deflection` (the paper's Fig. 7 test) step with:

* Circuit (Eq. 4-5): L di/dt = ke omega - (Ri + Re) i is solved exactly over the step for
  omega = g h' varying linearly from its old to its new value (tau = L / (Ri + Re), the pole
  500..5500 1/s needs no sub-stepping): i(t) = i_p(t) + (i0 - i_p(0)) e^(-t/tau) with
  i_p = ke (omega - tau omega') / R. The force uses the exact step-average current, which is
  linear in the new velocity and enters the velocity update implicitly.
* Force on the relative coordinate (Eq. 6-8, Jm omega' = Jm (g h'' + g' h'^2)):
  (m + Jm g^2) h'' = -m zv'' - g kT i_avg - Jm g g' h'^2 - f_r - ks h - F_stop, f_r the
  friction (f0 sgn(h') for Coulomb's, Eq. 8).
  Gravity is balanced by the spring preload; h is measured from that equilibrium.
* An optional rectifier drop Vd turns i_inf into a dead zone (ke omega - Vd sat(ke omega / Vd))
  / R, the saturated part taken at the start of the step (bounded, so explicit is stable).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hal.sim.params import (
    FRICTION_MODELS,
    H_CLAMP_FRACTION,
    EndStopParams,
    FrictionParams,
    IntegratedParams,
    RheostatParams,
    SimplifiedParams,
    SimSeatParams,
)

#: Output columns of the kernels, in order.
OUT_COLUMNS: tuple[str, ...] = (
    "t",  # plant time at the end of the step, s
    "zs",  # seat absolute displacement, m
    "zs_dot",  # seat absolute velocity, m/s
    "zs_acc",  # seat absolute acceleration: step-mean h'' + zv'' at the step end, m/s^2
    "zv",  # floor displacement, m
    "zv_dot",  # floor velocity, m/s
    "zv_acc",  # floor acceleration, m/s^2
    "h",  # deflection zs - zv, m
    "h_dot",  # deflection rate, m/s
    "omega",  # generator shaft speed, rad/s (Eq. 3)
    "i",  # signed generator current, A (Eq. 5)
    "load_current",  # rectified current through Re, A
    "load_voltage",  # voltage across Re, V (Eq. 10)
    "power",  # power dissipated in Re, W
    "re_ohm",  # external resistance reached by the rheostat, Ohm
    "angle_deg",  # rheostat angle reached, deg
    "endstop_force",  # bump-stop force on the relative coordinate (resisting), N
    "susp_force",  # suspension force on the seat mass, m * zs_acc, N (Eq. 8, -F_t)
    "friction_force",  # friction on the relative coordinate (resisting), N
)
COL: dict[str, int] = {name: j for j, name in enumerate(OUT_COLUMNS)}
N_OUT = len(OUT_COLUMNS)

# --- state vector -------------------------------------------------------------------------
S_H = 0  # deflection, m
S_V = 1  # deflection rate, m/s
S_I = 2  # generator current, A
S_ANGLE = 3  # rheostat angle reached, deg
S_CMD = 4  # rheostat angle commanded, deg
S_STEPS = 5  # steps done
S_HITS = 6  # end-stop entries
S_REGION = 7  # -1 in the lower stop, +1 in the upper stop, 0 free
S_AV_PREV = 8  # floor acceleration at the start of the next step, m/s^2
S_Z = 9  # Dahl / LuGre bristle deflection z, m (0 for Coulomb friction)
N_STATE = 10

# --- parameter vector ---------------------------------------------------------------------
P_DT = 0
P_MASS = 1
P_F0 = 2
P_STOP_LO = 3
P_STOP_HI = 4
P_STOP_K = 5
P_STOP_C = 6
P_R_MIN = 7
P_R_MAX = 8
P_DEG_PER_OHM = 9
P_ANGLE_MAX = 10
P_RATE = 11
P_STUCK_START = 12
P_STUCK_END = 13
P_RI = 14
P_KE = 15
P_KT = 16
P_L = 17
P_JM = 18
P_RG = 19
P_L0 = 20
P_H0 = 21
P_KS = 22
P_VD = 23
P_K0 = 24
P_C0 = 25
P_AK = 26
P_BK = 27
P_CK = 28
P_AC = 29
P_BC = 30
P_CC = 31
P_FR_MODEL = 32  # index of the friction model in FRICTION_MODELS
P_FR_SIGMA0 = 33  # bristle stiffness sigma0 = f0 / x_ps, N/m
P_FR_SIGMA1 = 34  # LuGre bristle damping, N s/m
P_FR_SIGMA2 = 35  # LuGre viscous friction, N s/m
P_FR_FS = 36  # LuGre Stribeck static force (f0 when there is no Stribeck peak), N
P_FR_VS = 37  # LuGre Stribeck velocity, m/s
N_PARAM = 38


def pack_params(seat: SimSeatParams) -> np.ndarray:
    """The float64 parameter vector the kernels read, built from a :class:`SimSeatParams`.

    Mass, friction and end stops come from the section of the selected plant; the electrical
    constants always come from the integrated section (the simplified plant uses them only to
    report a quasi-static current, see :func:`advance_simplified`).
    """
    ip, sp, rh = seat.integrated, seat.simplified, seat.rheostat
    main = ip if seat.plant == "integrated" else sp
    stops: EndStopParams = main.end_stops
    stuck = seat.faults.rheostat_stuck
    p = np.zeros(N_PARAM)
    p[P_DT] = seat.dt_s
    p[P_MASS] = main.mass_kg
    p[P_STOP_LO] = stops.lo_m
    p[P_STOP_HI] = stops.hi_m
    p[P_STOP_K] = stops.stiffness_npm
    p[P_STOP_C] = stops.damping_nspm
    p[P_R_MIN] = rh.r_min_ohm
    p[P_R_MAX] = rh.r_max_ohm
    p[P_DEG_PER_OHM] = rh.deg_per_ohm
    p[P_ANGLE_MAX] = rh.angle_max_deg
    p[P_RATE] = rh.rate_limit_deg_s
    p[P_STUCK_START] = stuck.start_s if stuck.enabled else math.inf
    p[P_STUCK_END] = stuck.start_s + stuck.duration_s if stuck.enabled else math.inf
    p[P_RI] = ip.ri_ohm
    p[P_KE] = ip.ke_vspr
    p[P_KT] = ip.kt_nmpa
    p[P_L] = ip.inductance_h
    p[P_JM] = ip.jm_kgm2
    p[P_RG] = ip.rg
    p[P_L0] = ip.l0_m
    p[P_H0] = ip.h0_m
    p[P_KS] = ip.ks_npm
    p[P_VD] = ip.diode_drop_v
    p[P_K0] = sp.k0_npm
    p[P_C0] = sp.c0_nspm
    p[P_AK] = sp.ak
    p[P_BK] = sp.bk_ohm
    p[P_CK] = sp.ck_npm
    p[P_AC] = sp.ac
    p[P_BC] = sp.bc_ohm
    p[P_CC] = sp.cc_nspm
    _pack_friction(p, main.friction, main.f0_n)
    return p


def _pack_friction(p: np.ndarray, fr: FrictionParams, f0_n: float) -> None:
    """The friction part of the parameter vector (``P_F0`` and ``P_FR_*``)."""
    p[P_F0] = f0_n
    p[P_FR_MODEL] = FRICTION_MODELS.index(fr.model)
    p[P_FR_SIGMA0] = f0_n / fr.presliding_m
    p[P_FR_SIGMA1] = fr.bristle_damping_nspm if fr.model == "lugre" else 0.0
    p[P_FR_SIGMA2] = fr.viscous_nspm if fr.model == "lugre" else 0.0
    p[P_FR_FS] = fr.static_n if fr.stribeck else f0_n
    p[P_FR_VS] = fr.stribeck_mps


def new_state(
    seat: SimSeatParams, h_m: float = 0.0, h_dot_mps: float = 0.0, zv_acc0: float = 0.0
) -> np.ndarray:
    """A fresh state vector: deflection ``h_m`` (default the static equilibrium) and rate
    ``h_dot_mps``, rheostat at its initial angle, no current; ``zv_acc0`` is the floor
    acceleration at plant time 0, m/s^2."""
    st = np.zeros(N_STATE)
    st[S_AV_PREV] = zv_acc0
    st[S_H] = h_m
    st[S_V] = h_dot_mps
    angle = min(max(seat.rheostat.initial_angle_deg, 0.0), seat.rheostat.angle_max_deg)
    st[S_ANGLE] = angle
    st[S_CMD] = angle
    return st


def resistance_of_angle(angle_deg: float, rheostat: RheostatParams) -> float:
    """Re reached at ``angle_deg``: clip(angle / deg_per_ohm, r_min, r_max), Ohm."""
    return min(max(angle_deg / rheostat.deg_per_ohm, rheostat.r_min_ohm), rheostat.r_max_ohm)


def initial_row(
    seat: SimSeatParams, state: np.ndarray, zv: float, zv_dot: float, zv_acc: float
) -> np.ndarray:
    """The output row describing ``state`` at plant time 0 (before any step)."""
    row = np.zeros(N_OUT)
    h, v = state[S_H], state[S_V]
    row[COL["zs"]] = h + zv
    row[COL["zs_dot"]] = v + zv_dot
    row[COL["zs_acc"]] = zv_acc
    row[COL["zv"]] = zv
    row[COL["zv_dot"]] = zv_dot
    row[COL["zv_acc"]] = zv_acc
    row[COL["h"]] = h
    row[COL["h_dot"]] = v
    row[COL["re_ohm"]] = resistance_of_angle(state[S_ANGLE], seat.rheostat)
    row[COL["angle_deg"]] = state[S_ANGLE]
    return row


# --- kernels ------------------------------------------------------------------------------
@njit(cache=True)
def _rheostat_step(state: np.ndarray, p: np.ndarray, t: float) -> float:
    """Turn the rheostat toward its command at the rate limit; return the Re reached, Ohm."""
    angle = state[S_ANGLE]
    if not (p[P_STUCK_START] <= t < p[P_STUCK_END]):
        d = state[S_CMD] - angle
        dmax = p[P_RATE] * p[P_DT]
        if d > dmax:
            d = dmax
        elif d < -dmax:
            d = -dmax
        angle += d
        if angle < 0.0:
            angle = 0.0
        elif angle > p[P_ANGLE_MAX]:
            angle = p[P_ANGLE_MAX]
        state[S_ANGLE] = angle
    re = angle / p[P_DEG_PER_OHM]
    if re < p[P_R_MIN]:
        re = p[P_R_MIN]
    elif re > p[P_R_MAX]:
        re = p[P_R_MAX]
    return re


@njit(cache=True, inline="always")
def _lever_of(l0: float, h0: float, rg: float, h: float) -> tuple[float, float]:
    """Lever g = 2 rg / sqrt(L0^2 - H^2) (rad/m, Eq. 1 and 3) and dg/dh (rad/m^2), H = h0 + h
    clamped to H_CLAMP_FRACTION * L0."""
    big_h = h0 + h
    lim = H_CLAMP_FRACTION * l0
    if big_h > lim:
        big_h = lim
    elif big_h < -lim:
        big_h = -lim
    s = math.sqrt(l0 * l0 - big_h * big_h)
    g = 2.0 * rg / s
    return g, g * big_h / (s * s)


@njit(cache=True)
def _lever(p: np.ndarray, h: float) -> tuple[float, float]:
    """:func:`_lever_of` with the geometry of the parameter vector ``p``."""
    return _lever_of(p[P_L0], p[P_H0], p[P_RG], h)


@njit(cache=True)
def _stop_force(p: np.ndarray, h: float, v: float) -> float:
    """Bump-stop force resisting the deflection (positive pushes h down), N; never pulls."""
    if h > p[P_STOP_HI]:
        f = p[P_STOP_K] * (h - p[P_STOP_HI]) + p[P_STOP_C] * v
        return f if f > 0.0 else 0.0
    if h < p[P_STOP_LO]:
        f = p[P_STOP_K] * (h - p[P_STOP_LO]) + p[P_STOP_C] * v
        return f if f < 0.0 else 0.0
    return 0.0


@njit(cache=True)
def _slip_friction(direction: float, f0: float) -> float:
    """Coulomb friction f0 sgn(direction) resisting a motion in ``direction`` (Eq. 8), N."""
    if direction > 0.0:
        return f0
    if direction < 0.0:
        return -f0
    return 0.0


@njit(cache=True, inline="always")
def _stick_slip(mom_free: float, dt: float, f0: float, a_impl: float) -> tuple[float, float]:
    """Implicit Coulomb friction: new velocity and the friction force that acted.

    ``mom_free`` is M v + dt F (momentum after the step without friction and without the
    implicit viscous term), ``a_impl`` = M + dt c_impl (kg). Sticks (v = 0 exactly) when f0 dt
    can absorb it.
    """
    if abs(mom_free) <= f0 * dt:
        return 0.0, mom_free / dt
    fr = _slip_friction(mom_free, f0)
    return (mom_free - dt * fr) / a_impl, fr


@njit(cache=True)
def lambert_w0_exp(ln_x: float) -> float:
    """The principal Lambert W of X = e^ln_x (w e^w = X, X >= 0), without forming X where it
    would overflow: Halley's iteration on w e^w = X for X < e, Newton's on w + ln w = ln_x
    above (both from within a few percent; 2 to 5 iterations to rounding)."""
    if ln_x < 1.0:
        x = math.exp(ln_x)
        if x < 1e-9:
            return x * (1.0 - x)  # series; the next term (1.5 x^3) is below rounding
        w = math.log1p(x)
        for _ in range(20):
            ew = math.exp(w)
            f = w * ew - x
            wp1 = w + 1.0
            dw = f / (ew * wp1 - 0.5 * (w + 2.0) * f / wp1)
            w -= dw
            if abs(dw) <= 4e-16 * w:
                break
        return w
    w = ln_x - math.log(ln_x)
    if w < 1.0:
        w = 1.0
    for _ in range(20):
        dw = (w + math.log(w) - ln_x) * w / (w + 1.0)
        w -= dw
        if abs(dw) <= 4e-16 * w:
            break
    return w


@njit(cache=True, inline="always")
def bristle_after(z0: float, dx: float, zs: float) -> float:
    """Bristle deflection after a displacement ``dx`` (m) from ``z0`` (m): the exact solution
    of dz/dx = sgn(dx) - z / zs (Dahl, LuGre at constant zs = g / sigma0, m)."""
    if dx > 0.0:
        return zs + (z0 - zs) * math.exp(-dx / zs)
    if dx < 0.0:
        return -zs + (z0 + zs) * math.exp(dx / zs)
    return z0


@njit(cache=True)
def _bristle_solve(
    mom: float, a: float, z0: float, zs: float, pz: float, s1: float, dt: float
) -> float:
    """The step's velocity v (m/s) with bristle friction implicit: the root of

        a v + pz z1(v) - s1 z0 = mom,   z1(v) = bristle_after(z0, v dt, zs),

    i.e. the momentum balance with the friction impulse dt (sigma0 z1 + sigma1 (z1 - z0) / dt)
    at the step end (pz = dt sigma0 + sigma1, s1 = sigma1; ``a`` = M + dt (c_impl + sigma2)).
    The left side rises with v, so the root is unique; its sign is that of mom - (pz - s1) z0.
    On the branch v > 0 (the other is its mirror) it is a v - b e^(-k v) = c with b =
    pz (zs - z0), k = dt / zs: v = c / a + W(b k / a e^(-k c / a)) / k (Lambert W, closed
    form). Where z0 lies beyond zs (a Stribeck curve fell, b < 0) the left side is convex and
    Newton's iteration from c / a, where it is positive, falls monotonically to the root.
    """
    r0 = (pz - s1) * z0
    if mom > r0:
        s = 1.0
    elif mom < r0:
        s = -1.0
    else:
        return 0.0
    y0 = s * z0
    k = dt / zs
    c = s * mom + s1 * y0 - pz * zs
    b = pz * (zs - y0)
    if b > 0.0:
        v = c / a + lambert_w0_exp(math.log(b * k / a) - k * c / a) / k
    else:
        v = c / a
        if b < 0.0:
            for _ in range(50):
                e = math.exp(-k * v)
                dv = (a * v - b * e - c) / (a + b * k * e)
                v -= dv
                if abs(dv) <= 1e-15 * abs(v):
                    break
    if v < 0.0:
        v = 0.0
    return s * v


@njit(cache=True, inline="always")
def _friction_consts(
    p: np.ndarray,
) -> tuple[int, float, float, float, float, float, float]:
    """The friction's constants, read once per kernel call: (model code, f0, sigma0, sigma1,
    sigma2, fs, vs); see :func:`_pack_friction`."""
    return (
        int(p[P_FR_MODEL]),
        p[P_F0],
        p[P_FR_SIGMA0],
        p[P_FR_SIGMA1],
        p[P_FR_SIGMA2],
        p[P_FR_FS],
        p[P_FR_VS],
    )


@njit(cache=True, inline="always")
def _bristle_level(fc: tuple, v0: float) -> float:
    """The bristle's saturation force g (N): f0, or LuGre's Stribeck curve at the rate v0."""
    f0, fs, vs = fc[1], fc[5], fc[6]
    if fs > f0:
        q = v0 / vs
        return f0 + (fs - f0) * math.exp(-q * q)
    return f0


@njit(cache=True, inline="always")
def _friction_step(
    fc: tuple, mom: float, a_impl: float, dt: float, z0: float, v0: float
) -> tuple[float, float, float]:
    """One step of the friction implicit in the velocity update, for every model.

    ``mom`` = M v0 + dt F is the step's free momentum (kg m/s), ``a_impl`` = M + dt c_impl (kg),
    ``z0`` the bristle deflection and ``v0`` the rate at the step start; ``fc`` from
    :func:`_friction_consts`. Returns (new rate h', friction force over the step resisting h'
    (N), new bristle deflection), with a_impl h' = mom - dt f_r.
    """
    model, f0 = fc[0], fc[1]
    if model == 0:
        v, fr = _stick_slip(mom, dt, f0, a_impl)
        return v, fr, 0.0
    sig1, sig2 = fc[3], fc[4]
    a = a_impl + dt * sig2
    if f0 <= 0.0:
        v = mom / a
        return v, sig2 * v, 0.0
    sig0 = fc[2]
    zs = _bristle_level(fc, v0) / sig0
    pz = dt * sig0 + sig1
    v = _bristle_solve(mom, a, z0, zs, pz, sig1, dt)
    z1 = bristle_after(z0, dt * v, zs)
    return v, (pz * z1 - sig1 * z0) / dt + sig2 * v, z1


@njit(cache=True, inline="always")
def _imposed_friction(
    fc: tuple, z0: float, dh: float, v0: float, v1: float, dt: float
) -> tuple[float, float]:
    """The friction force (N, resisting h') over a step whose displacement ``dh`` (m) is
    imposed, rate ``v0`` at its start and ``v1`` at its end (m/s); and the new bristle
    deflection. The force the free-running kernels apply for that motion (same step-end
    force, same bristle update)."""
    model, f0 = fc[0], fc[1]
    if model == 0:
        return _slip_friction(dh, f0), 0.0
    sig1, sig2 = fc[3], fc[4]
    if f0 <= 0.0:
        return sig2 * v1, 0.0
    sig0 = fc[2]
    zs = _bristle_level(fc, v0) / sig0
    z1 = bristle_after(z0, dh, zs)
    return sig0 * z1 + sig1 * (z1 - z0) / dt + sig2 * v1, z1


@njit(cache=True)
def _electromech_consts(
    p: np.ndarray,
) -> tuple[float, float, float, float, float, float, float, float, float, float, float]:
    """The integrated plant's constants, read once per kernel call (values, not array loads,
    inside the step loop): (dt, Ri, ke, kT, L, Jm, ks, Vd, rg, L0, h0)."""
    return (
        p[P_DT],
        p[P_RI],
        p[P_KE],
        p[P_KT],
        p[P_L],
        p[P_JM],
        p[P_KS],
        p[P_VD],
        p[P_RG],
        p[P_L0],
        p[P_H0],
    )


@njit(cache=True, inline="always")
def _circuit_terms(c: tuple, re: float) -> tuple[float, float, float, float, float, float, float]:
    """Step constants of the generator circuit (Eq. 5) at load ``re`` (Ohm), ``c`` from
    :func:`_electromech_consts`: (R = Ri + Re, a = dt / tau, e^-a, phi = (1 - e^-a) / a,
    kr = ke / R, c0, c1), with the step-average current for a shaft speed going linearly from
    w0 to w1 being i_avg = phi i0 + c0 w0 + c1 w1 (exact). They change only with Re."""
    r_tot = c[1] + re
    a = c[0] * r_tot / c[4]
    e = math.exp(-a)
    phi = -math.expm1(-a) / a
    kr = c[2] / r_tot
    tdt = (1.0 - phi) / a  # (tau / dt) (1 - phi)
    return r_tot, a, e, phi, kr, kr * (0.5 + tdt - phi), kr * (0.5 - tdt)


@njit(cache=True, inline="always")
def _electromech_step(
    c: tuple, ct: tuple, h: float, v: float, i: float
) -> tuple[float, float, float, float, float]:
    """The integrated plant's physics over one step (Eq. 1-8), from the step-start deflection
    ``h`` (m), rate ``v`` (m/s) and current ``i`` (A); ``c`` from :func:`_electromech_consts`,
    ``ct`` from :func:`_circuit_terms` at the load of the step.

    The one place the lever, the rotor, the spring and the generator force are written: the
    free-running kernel :func:`advance_integrated` and the imposed-motion kernel behind
    :func:`imposed_deflection` both step with it. With ``v1`` the rate at the step end, the mean
    force over the step resisting the deflection (the paper's -F_t of Eq. 8, friction aside) is

        f_known + c_gen v1 + jm_g2 (v1 - v) / dt

    i.e. spring ks h, rotor centripetal Jm g g' v^2 and the generator force g kT i_avg from the
    exact step-average current (its part linear in v1 is the implicit damping ``c_gen``, N s/m),
    plus the rotor inertia Jm g^2 h'' (``jm_g2``, kg).

    Returns (g, jm_g2, f_known, c_gen, vd_r): the lever g (rad/m) and the rectifier dead-zone
    current Vd sat(ke omega / Vd) / R taken at the step start (A, for :func:`_current_after`).
    """
    g, gp = _lever_of(c[9], c[10], c[8], h)
    r_tot, _, _, phi, _, c0, c1 = ct
    vd = c[7]
    vd_r = 0.0
    if vd > 0.0:
        x = c[2] * g * v / vd
        if x > 1.0:
            x = 1.0
        elif x < -1.0:
            x = -1.0
        vd_r = vd * x / r_tot
    gk = g * c[3]
    jm = c[5]
    f_gen0 = gk * (phi * i + c0 * g * v - (1.0 - phi) * vd_r)
    f_known = c[6] * h + jm * g * gp * v * v + f_gen0
    return g, jm * g * g, f_known, gk * c1 * g, vd_r


@njit(cache=True, inline="always")
def _current_after(ct: tuple, i: float, w0: float, w1: float, vd_r: float) -> float:
    """Generator current at the step end (Eq. 5 solved exactly), A, for a shaft speed going
    linearly from ``w0`` to ``w1`` (rad/s); ``ct`` from :func:`_circuit_terms`, ``vd_r`` from
    :func:`_electromech_step`.

    i(t) = i_p(t) + (i0 - i_p(0)) e^(-t / tau), i_p = ke (omega - tau omega') / R - vd_r.
    """
    _, a, e, _, kr, _, _ = ct
    tau_wd = (w1 - w0) / a  # tau * d(omega)/dt
    return kr * (w1 - tau_wd) + (i - kr * (w0 - tau_wd)) * e - (1.0 - e) * vd_r


@njit(cache=True)
def _write_row(
    out: np.ndarray,
    r: int,
    t: float,
    h: float,
    v: float,
    a_rel: float,
    zv: float,
    vv: float,
    av: float,
    omega: float,
    i: float,
    re: float,
    angle: float,
    fstop: float,
    mass: float,
    fr: float,
) -> None:
    """Write one step's outputs (``OUT_COLUMNS``) to row ``r``; ``a_rel`` is the step-mean
    relative acceleration, ``av`` the floor acceleration at the step end."""
    zs_acc = a_rel + av
    out[r, 0] = t
    out[r, 1] = h + zv
    out[r, 2] = v + vv
    out[r, 3] = zs_acc
    out[r, 4] = zv
    out[r, 5] = vv
    out[r, 6] = av
    out[r, 7] = h
    out[r, 8] = v
    out[r, 9] = omega
    out[r, 10] = i
    out[r, 11] = abs(i)
    out[r, 12] = abs(i) * re
    out[r, 13] = i * i * re
    out[r, 14] = re
    out[r, 15] = angle
    out[r, 16] = fstop
    out[r, 17] = mass * zs_acc
    out[r, 18] = fr


@njit(cache=True)
def _count_stop(state: np.ndarray, p: np.ndarray, h: float) -> None:
    region = 0.0
    if h > p[P_STOP_HI]:
        region = 1.0
    elif h < p[P_STOP_LO]:
        region = -1.0
    if region != 0.0 and region != state[S_REGION]:
        state[S_HITS] += 1.0
    state[S_REGION] = region


@njit(cache=True)
def advance_integrated(
    n: int,
    state: np.ndarray,
    p: np.ndarray,
    zv: np.ndarray,
    vv: np.ndarray,
    av: np.ndarray,
    ex_pos: int,
    out: np.ndarray,
    row0: int,
) -> int:
    """Advance the integrated plant (Eq. 1-10) by ``n`` steps; return ``n``.

    Args:
        n: steps to take.
        state: state vector (``S_*`` layout), updated in place; ``state[S_CMD]`` is the
            rheostat command, deg.
        p: parameter vector from :func:`pack_params`.
        zv, vv, av: floor displacement (m), velocity (m/s), acceleration (m/s^2); step ``k``
            uses index ``ex_pos + k``.
        ex_pos: first floor index to use.
        out: output rows (``OUT_COLUMNS``); step ``k`` writes row ``(row0 + k) % len(out)``.
        row0: row of the first step.
    """
    dt = p[P_DT]
    m = p[P_MASS]
    rows = out.shape[0]
    h = state[S_H]
    v = state[S_V]
    i = state[S_I]
    steps = state[S_STEPS]
    z = state[S_Z]
    c = _electromech_consts(p)
    fc = _friction_consts(p)
    re_ct = 0.0
    ct = _circuit_terms(c, re_ct)
    for k in range(n):
        j = ex_pos + k
        re = _rheostat_step(state, p, steps * dt)
        if re != re_ct:
            re_ct = re
            ct = _circuit_terms(c, re)
        g, jm_g2, f_known, c_gen, vd_r = _electromech_step(c, ct, h, v, i)
        mass_eff = m + jm_g2
        fstop = _stop_force(p, h, v)
        av_mid = 0.5 * (state[S_AV_PREV] + av[j])
        f_free = -m * av_mid - fstop - f_known
        v_new, fr, z = _friction_step(
            fc, mass_eff * v + dt * f_free, mass_eff + dt * c_gen, dt, z, v
        )
        omega = g * v_new
        i = _current_after(ct, i, g * v, omega, vd_r)
        a_rel = (v_new - v) / dt
        h = h + dt * v_new
        v = v_new
        steps += 1.0
        state[S_H] = h
        state[S_V] = v
        state[S_I] = i
        state[S_STEPS] = steps
        state[S_AV_PREV] = av[j]
        state[S_Z] = z
        _count_stop(state, p, h)
        _write_row(
            out,
            (row0 + k) % rows,
            steps * dt,
            h,
            v,
            a_rel,
            zv[j],
            vv[j],
            av[j],
            omega,
            i,
            re,
            state[S_ANGLE],
            fstop,
            m,
            fr,
        )
    return n


@njit(cache=True)
def simplified_k(p: np.ndarray, re: float) -> float:
    """Stiffness k(Re) = k0 + ak / (bk + Re) + ck, N/m (Eq. 11)."""
    return p[P_K0] + p[P_AK] / (p[P_BK] + re) + p[P_CK]


@njit(cache=True)
def simplified_c(p: np.ndarray, re: float) -> float:
    """Damping c(Re) = c0 + ac / (bc + Re) + cc, N s/m (Eq. 12)."""
    return p[P_C0] + p[P_AC] / (p[P_BC] + re) + p[P_CC]


@njit(cache=True)
def advance_simplified(
    n: int,
    state: np.ndarray,
    p: np.ndarray,
    zv: np.ndarray,
    vv: np.ndarray,
    av: np.ndarray,
    ex_pos: int,
    out: np.ndarray,
    row0: int,
) -> int:
    """Advance the simplified plant by ``n`` steps; return ``n``. Arguments as
    :func:`advance_integrated`.

    m zs'' = -k(Re) (zs - zv) - c(Re) (zs' - zv') - Fd - F_stop (Eq. 11-13), with Fd the
    friction of the selected model (Eq. 14, model error left out). The model has no circuit; the
    current, voltage and power columns report the quasi-static generator current
    ke g h' / (Ri + Re) of the integrated model's constants, for harvesting estimates only.
    """
    dt = p[P_DT]
    m = p[P_MASS]
    rows = out.shape[0]
    h = state[S_H]
    v = state[S_V]
    z = state[S_Z]
    steps = state[S_STEPS]
    fc = _friction_consts(p)
    for k in range(n):
        j = ex_pos + k
        re = _rheostat_step(state, p, steps * dt)
        stiff = simplified_k(p, re)
        damp = simplified_c(p, re)
        fstop = _stop_force(p, h, v)
        av_mid = 0.5 * (state[S_AV_PREV] + av[j])
        f_free = -m * av_mid - stiff * h - fstop
        v_new, fr, z = _friction_step(fc, m * v + dt * f_free, m + dt * damp, dt, z, v)
        a_rel = (v_new - v) / dt
        h = h + dt * v_new
        v = v_new
        g, _ = _lever(p, h)
        omega = g * v
        i = p[P_KE] * omega / (p[P_RI] + re)
        steps += 1.0
        state[S_H] = h
        state[S_V] = v
        state[S_I] = i
        state[S_STEPS] = steps
        state[S_AV_PREV] = av[j]
        state[S_Z] = z
        _count_stop(state, p, h)
        _write_row(
            out,
            (row0 + k) % rows,
            steps * dt,
            h,
            v,
            a_rel,
            zv[j],
            vv[j],
            av[j],
            omega,
            i,
            re,
            state[S_ANGLE],
            fstop,
            m,
            fr,
        )
    return n


def kernel_for(plant: str):
    """The advance kernel of a plant name ("integrated" or "simplified")."""
    return advance_integrated if plant == "integrated" else advance_simplified


# --- offline driver -----------------------------------------------------------------------
class Plant:
    """Runs a plant kernel over given floor arrays (offline studies and tests).

    Args:
        params: the seat parameters (``plant`` selects the model).
        h_m, h_dot_mps: initial deflection and rate (default: at rest at equilibrium).
        zv_acc0: floor acceleration at plant time 0 (the first :meth:`run` sample is the floor
            at the end of the first step).
    """

    def __init__(
        self, params: SimSeatParams, h_m: float = 0.0, h_dot_mps: float = 0.0, zv_acc0: float = 0.0
    ) -> None:
        self.params = params
        self.dt_s = params.dt_s
        self._p = pack_params(params)
        self._kernel = kernel_for(params.plant)
        self.state = new_state(params, h_m, h_dot_mps, zv_acc0)

    def command(self, angle_deg: float) -> None:
        """Set the rheostat command, deg (clamped to the rheostat's travel)."""
        self.state[S_CMD] = min(max(float(angle_deg), 0.0), self.params.rheostat.angle_max_deg)

    def set_resistance(self, re_ohm: float) -> None:
        """Put the rheostat at ``re_ohm`` at once (angle and command), for fixed-Re studies."""
        angle = re_ohm * self.params.rheostat.deg_per_ohm
        self.command(angle)
        self.state[S_ANGLE] = self.state[S_CMD]

    @property
    def steps(self) -> int:
        """Steps taken so far."""
        return int(self.state[S_STEPS])

    @property
    def end_stop_hits(self) -> int:
        """Entries into an end stop so far."""
        return int(self.state[S_HITS])

    def run(self, zv: np.ndarray, zv_dot: np.ndarray, zv_acc: np.ndarray) -> dict[str, np.ndarray]:
        """Advance one step per floor sample; return the outputs as columns (``OUT_COLUMNS``)."""
        zv = np.ascontiguousarray(zv, dtype=np.float64)
        zv_dot = np.ascontiguousarray(zv_dot, dtype=np.float64)
        zv_acc = np.ascontiguousarray(zv_acc, dtype=np.float64)
        n = len(zv)
        out = np.empty((n, N_OUT))
        self._kernel(n, self.state, self._p, zv, zv_dot, zv_acc, 0, out, 0)
        return {name: out[:, j].copy() for j, name in enumerate(OUT_COLUMNS)}


# --- electromechanical helpers --------------------------------------------------------------
def lever_rad_per_m(p: IntegratedParams, h_m: float = 0.0) -> float:
    """Lever 2 rg / sqrt(L0^2 - H^2) from deflection rate to shaft speed, rad/m (Eq. 1, 3)."""
    big_h = p.h0_m + h_m
    return 2.0 * p.rg / math.sqrt(p.l0_m**2 - big_h**2)


def generator_damping(p: IntegratedParams, re_ohm: float, h_m: float = 0.0) -> float:
    """Steady-state generator damping g^2 kT ke / (Ri + Re), N s/m (about 3935 / (5 + Re))."""
    g = lever_rad_per_m(p, h_m)
    return g * g * p.kt_nmpa * p.ke_vspr / (p.ri_ohm + re_ohm)


def simplified_stiffness(p: SimplifiedParams, re_ohm: float) -> float:
    """k(Re) = k0 + ak / (bk + Re) + ck, N/m (Eq. 11)."""
    return p.k0_npm + p.ak / (p.bk_ohm + re_ohm) + p.ck_npm


def simplified_damping(p: SimplifiedParams, re_ohm: float) -> float:
    """c(Re) = c0 + ac / (bc + Re) + cc, N s/m (Eq. 12)."""
    return p.c0_nspm + p.ac / (p.bc_ohm + re_ohm) + p.cc_nspm


@njit(cache=True)
def _imposed_kernel(
    p: np.ndarray,
    re: float,
    amp: float,
    w: float,
    bias: float,
    n: int,
    skip: int,
    out: np.ndarray,
) -> None:
    """Step the integrated plant's physics (:func:`_electromech_step`, :func:`_current_after`)
    along the imposed deflection h = amp sin(w t) instead of solving for the motion; the first
    ``skip`` steps are run but not written."""
    dt = p[P_DT]
    c = _electromech_consts(p)
    fc = _friction_consts(p)
    ct = _circuit_terms(c, re)
    h = 0.0
    v = amp * w
    i = 0.0
    z = 0.0
    for step in range(n + skip):
        k = step - skip
        t1 = (k + 1) * dt
        h1 = amp * math.sin(w * t1)
        v1 = amp * w * math.cos(w * t1)
        g, jm_g2, f_known, c_gen, vd_r = _electromech_step(c, ct, h, v, i)
        fr, z = _imposed_friction(fc, z, h1 - h, v, v1, dt)
        force = f_known + c_gen * v1 + jm_g2 * (v1 - v) / dt + fr
        i = _current_after(ct, i, g * v, g * v1, vd_r)
        h = h1
        v = v1
        if k < 0:
            continue
        out[k, 0] = t1
        out[k, 1] = h1
        out[k, 2] = v1
        out[k, 3] = g * v1
        out[k, 4] = i
        out[k, 5] = force + bias
        out[k, 6] = i * re
        out[k, 7] = fr


def imposed_deflection(
    p: IntegratedParams,
    re_ohm: float,
    amplitude_m: float = 0.02,
    freq_hz: float = 2.0,
    cycles: int = 4,
    dt_s: float = 1e-5,
    with_bias: bool = False,
    settle_cycles: int = 0,
) -> dict[str, np.ndarray]:
    """The paper's Fig. 7 test: the test machine imposes h(t) = A sin(2 pi f t).

    Each step runs the integrated plant's own step physics (the code :func:`advance_integrated`
    uses) with the deflection prescribed instead of solved for. Returns one row per step, at the
    step end t = dt .. n dt: ``t`` (s), ``h`` (m), ``h_dot`` (m/s), ``omega`` (rad/s),
    ``current`` (A, signed, Eq. 5 solved exactly), ``force`` (N: the mean over the step of the
    resisting force -F_t of Eq. 8, plus the rig bias f_b when ``with_bias``, i.e. Eq. 9),
    ``voltage`` (V, i Re, Eq. 10) and ``friction_force`` (N, the friction part of ``force``, of
    the model ``p.friction`` selects). Starts with no current and relaxed bristles (the Dahl
    and LuGre friction starts from 0, not from -f0), so the first cycle holds the transient;
    ``settle_cycles`` whole cycles are run before t = 0 and not returned (a rig that records
    once the loop repeats: a bristle forgets its start by e^(-4 A / x_ps) per cycle).

    The spring and rotor terms are explicit in the step (as in the plant), which puts an
    apparent damping of about -ks dt / 2 (-0.02 N s/m at the default 10 us) into
    :func:`equivalent_damping`; keep ``dt_s`` small for Fig. 7 figures.
    """
    w = 2.0 * math.pi * freq_hz
    n = round(cycles / (freq_hz * dt_s))
    if n < 2:
        raise ValueError("imposed_deflection: fewer than 2 steps; lower dt_s or raise cycles")
    if settle_cycles < 0:
        raise ValueError("imposed_deflection: settle_cycles must be 0 or more")
    skip = round(settle_cycles / (freq_hz * dt_s))
    packed = pack_params(SimSeatParams(plant="integrated", dt_s=float(dt_s), integrated=p))
    out = np.empty((n, 8))
    bias = p.test_bias_force_n if with_bias else 0.0
    _imposed_kernel(packed, float(re_ohm), float(amplitude_m), w, bias, n, skip, out)
    names = ("t", "h", "h_dot", "omega", "current", "force", "voltage", "friction_force")
    return {name: out[:, j].copy() for j, name in enumerate(names)}


@njit(cache=True)
def _friction_along_kernel(
    fc: tuple, h: np.ndarray, v: np.ndarray, dt: float, z0: float, passes: int, out: np.ndarray
) -> float:
    """:func:`_imposed_friction` along a prescribed motion, ``passes`` times over (each pass
    from the bristle state the last one left); returns the final bristle state."""
    z = z0
    out[0] = 0.0
    for _ in range(passes):
        for k in range(1, h.shape[0]):
            fr, z = _imposed_friction(fc, z, h[k] - h[k - 1], v[k - 1], v[k], dt)
            out[k] = fr
    return z


def friction_along(
    friction: FrictionParams,
    f0_n: float,
    h: np.ndarray,
    h_dot: np.ndarray,
    dt_s: float,
    z0_m: float = 0.0,
    passes: int = 1,
) -> tuple[np.ndarray, float]:
    """The friction force (N, resisting h') of a model along a prescribed deflection ``h`` (m)
    with rate ``h_dot`` (m/s), sampled every ``dt_s``: the force the plant kernels apply over
    each step from sample k - 1 to k (row 0: none yet), starting from the bristle deflection
    ``z0_m``. ``passes`` > 1 runs the path that many times, each from where the last ended (a
    periodic path: the repeating loop) and returns the last. Returns (force, final bristle
    deflection). For identification from records."""
    p = np.zeros(N_PARAM)
    _pack_friction(p, friction, float(f0_n))
    fc = (
        int(p[P_FR_MODEL]),
        p[P_F0],
        p[P_FR_SIGMA0],
        p[P_FR_SIGMA1],
        p[P_FR_SIGMA2],
        p[P_FR_FS],
        p[P_FR_VS],
    )
    h = np.ascontiguousarray(h, dtype=np.float64)
    v = np.ascontiguousarray(h_dot, dtype=np.float64)
    out = np.empty(h.shape[0])
    z = _friction_along_kernel(fc, h, v, float(dt_s), float(z0_m), max(1, int(passes)), out)
    return out, float(z)


def equivalent_damping(
    t: np.ndarray,
    h: np.ndarray,
    force: np.ndarray,
    freq_hz: float,
    amplitude_m: float,
    skip_cycles: int = 1,
) -> float:
    """Equivalent viscous damping: energy dissipated per cycle / (pi A^2 omega), N s/m.

    Rows follow the kernels' convention: equal steps, ``t[k]`` the end of step ``k``, ``h[k]``
    the deflection there (m) and ``force[k]`` the mean resisting force over the step (N), so a
    step's work is ``force[k] * (h[k] - h[k-1])``. The energy is summed over the whole cycles
    after the first ``skip_cycles`` (the transient; at least one), counted from the start of
    the first step. A constant force offset (the rig bias) does no work over whole cycles.
    """
    if skip_cycles < 1:
        raise ValueError("equivalent_damping: skip_cycles must be at least 1")
    dt = float(t[1] - t[0])
    period = 1.0 / freq_hz
    t0 = float(t[0]) - dt + skip_cycles * period
    whole = math.floor((float(t[-1]) - t0) / period + 1e-9)
    if whole < 1:
        raise ValueError("equivalent_damping: no whole cycle after the skipped ones")
    k0 = int(np.searchsorted(t, t0 + 0.5 * dt))
    k1 = int(np.searchsorted(t, t0 + whole * period + 0.5 * dt))
    work = float(np.sum(force[k0:k1] * (h[k0:k1] - h[k0 - 1 : k1 - 1]))) / whole
    w = 2.0 * math.pi * freq_hz
    return work / (math.pi * amplitude_m**2 * w)
