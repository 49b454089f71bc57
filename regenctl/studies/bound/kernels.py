"""Numba kernels of the comfort bound: the plants of :mod:`hal.sim.plant`, made differentiable
where they are not, and their hand-written adjoint (reverse-mode gradient).

Each plant's step is written once, as a forward function (:func:`_fwd_simplified`,
:func:`_fwd_integrated`) that returns the step's outputs and what its reverse needs; the
forward kernel (:func:`forward`) runs it over the record, and the adjoint kernel
(:func:`adjoint`) calls the same function on the stored step-start states before running that
step's reverse (:func:`_rev_simplified`, :func:`_rev_integrated`). The physics inside comes from
:mod:`hal.sim.plant` itself: the integrated plant's lever, circuit and generator force
(``_electromech_consts``, ``_circuit_terms``, ``_electromech_step``, ``_current_after``), Eq.
11-12 (``simplified_k``, ``simplified_c``), and the Dahl / LuGre bristle update
(``_bristle_solve``, ``bristle_after``, ``_bristle_level``), with the same parameter vector
(:func:`hal.sim.plant.pack_params`), the same semi-implicit update and the same step-mean seat
acceleration ``zs_acc``. What differs, to give a usable gradient:

* Coulomb friction (Eq. 8, Eq. 14): the implicit stick-slip update becomes a smooth force
  ``f0 tanh(p / (M v_eps))`` of the step's free momentum ``p = M v + dt F`` (a velocity-like
  predictor), applied like the kernel's slip branch; ``v_eps`` in m/s. Below ``v_eps`` it acts as
  a steep viscous damper ``f0 / v_eps``, which is how sticking looks to a gradient.
* Dahl and LuGre friction are the plant's own update, unsmoothed: the step's velocity solves a
  scalar equation with one root (:func:`hal.sim.plant._bristle_solve`), differentiated by the
  implicit-function theorem (exact wherever the velocity is not exactly zero, where its
  derivative has a kink).
* The bump stops: the penetration ``max(0, h - hi)`` becomes ``w softplus((h - hi) / w)`` and the
  damping term is switched on by the logistic ``sigmoid((h - hi) / w)`` (``w`` in m; likewise at
  the lower stop). The stops' "never pulls" clip is left out.
* The integrated plant's rectifier drop ``Vd`` (0 by default, as in the paper) is not modelled
  (:class:`regenctl.studies.bound.optimum.BoundProblem` zeroes it in the model's parameter
  vector); the defensive clamp of H to 0.95 L0 is in the forward step but not in its
  derivative (it is reached only far beyond an end stop).

The rheostat motor is modelled exactly as :func:`hal.sim.plant._rheostat_step`: each 1 ms step the
angle moves toward the command by at most ``rate dt`` and stays in the travel; Re is the angle
over deg/Ohm clipped to [r_min, r_max]. Its derivative is taken piecewise (1 or 0), exact
wherever the motor is not exactly at a kink. The adjoint's cost is about twice the forward pass.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hal.sim.plant import (
    P_AC,
    P_AK,
    P_ANGLE_MAX,
    P_BC,
    P_BK,
    P_DEG_PER_OHM,
    P_DT,
    P_H0,
    P_KS,
    P_KT,
    P_L0,
    P_MASS,
    P_R_MAX,
    P_R_MIN,
    P_RATE,
    P_RG,
    P_STOP_C,
    P_STOP_HI,
    P_STOP_K,
    P_STOP_LO,
    _bristle_level,
    _bristle_solve,
    _circuit_terms,
    _current_after,
    _electromech_consts,
    _electromech_step,
    _friction_consts,
    _lever_of,
    bristle_after,
    simplified_c,
    simplified_k,
)


@njit(cache=True, inline="always")
def _softplus(z: float) -> float:
    """log(1 + e^z) without overflow."""
    if z > 30.0:
        return z
    if z < -30.0:
        return math.exp(z)
    return math.log1p(math.exp(z))


@njit(cache=True, inline="always")
def _sigmoid(z: float) -> float:
    if z >= 0.0:
        return 1.0 / (1.0 + math.exp(-z))
    ez = math.exp(z)
    return ez / (1.0 + ez)


@njit(cache=True)
def smooth_stop(p: np.ndarray, h: float, v: float, w: float) -> tuple[float, float, float]:
    """Smoothed bump-stop force resisting the deflection (N) and its partial derivatives with
    respect to h (N/m) and h' (N s/m); ``w`` the smoothing width, m."""
    ks = p[P_STOP_K]
    cs = p[P_STOP_C]
    # upper stop: ks w softplus(z) + cs v sigmoid(z), z = (h - hi) / w
    z = (h - p[P_STOP_HI]) / w
    sg = _sigmoid(z)
    f = ks * w * _softplus(z) + cs * v * sg
    dfh = ks * sg + cs * v * sg * (1.0 - sg) / w
    dfv = cs * sg
    # lower stop: -ks w softplus(z) + cs v sigmoid(z), z = (lo - h) / w
    z = (p[P_STOP_LO] - h) / w
    sg = _sigmoid(z)
    f += -ks * w * _softplus(z) + cs * v * sg
    dfh += ks * sg - cs * v * sg * (1.0 - sg) / w
    dfv += cs * sg
    return f, dfh, dfv


@njit(cache=True)
def _motor(p: np.ndarray, angle: float, cmd: float) -> tuple[float, int]:
    """One step of the rheostat motor (:func:`hal.sim.plant._rheostat_step`): the new angle
    (deg) and how it was reached: 1 = at the command, 2 = slewing at the rate limit, 0 = held
    by the end of the travel."""
    d = cmd - angle
    dmax = p[P_RATE] * p[P_DT]
    kind = 1
    if d > dmax:
        d = dmax
        kind = 2
    elif d < -dmax:
        d = -dmax
        kind = 2
    angle += d
    if angle < 0.0:
        angle = 0.0
        kind = 0
    elif angle > p[P_ANGLE_MAX]:
        angle = p[P_ANGLE_MAX]
        kind = 0
    return angle, kind


@njit(cache=True)
def _re_of(p: np.ndarray, angle: float) -> tuple[float, float]:
    """Re (Ohm) at ``angle`` and dRe/dangle (Ohm/deg; 0 where clipped to the range)."""
    re = angle / p[P_DEG_PER_OHM]
    if re < p[P_R_MIN]:
        return p[P_R_MIN], 0.0
    if re > p[P_R_MAX]:
        return p[P_R_MAX], 0.0
    return re, 1.0 / p[P_DEG_PER_OHM]


# --- friction: forward and reverse ---------------------------------------------------------------
@njit(cache=True)
def _friction_fwd(
    fc: tuple,
    mom: float,
    den: float,
    mass_q: float,
    dt: float,
    z0: float,
    v0: float,
    v_eps: float,
) -> tuple[float, float, float, float, float]:
    """The step's new rate h' (m/s) and bristle deflection z (m) from its free momentum ``mom``
    (kg m/s), ``den`` = M + dt c_impl (kg), the bristle deflection ``z0`` and rate ``v0`` at the
    step start; ``mass_q`` is the mass of the Coulomb smoothing's momentum scale. Returns
    (v, z, t0, t1, t2), the last three what :func:`_friction_rev` needs: (tanh, 0, 0) for
    Coulomb friction, (zs, a, pz) for a bristle."""
    model, f0 = fc[0], fc[1]
    if model == 0:
        th = math.tanh(mom / (mass_q * v_eps)) if f0 > 0.0 else 0.0
        return (mom - dt * f0 * th) / den, 0.0, th, 0.0, 0.0
    sig1 = fc[3]
    a = den + dt * fc[4]
    if f0 <= 0.0:
        return mom / a, 0.0, 0.0, a, 0.0
    zs = _bristle_level(fc, v0) / fc[2]
    pz = dt * fc[2] + sig1
    v = _bristle_solve(mom, a, z0, zs, pz, sig1, dt)
    return v, bristle_after(z0, dt * v, zs), zs, a, pz


@njit(cache=True)
def _friction_rev(
    fc: tuple,
    mom: float,
    den: float,
    mass_q: float,
    dt: float,
    z0: float,
    v0: float,
    v_eps: float,
    vn: float,
    t0: float,
    t1: float,
    t2: float,
    vn_b: float,
    zn_b: float,
) -> tuple[float, float, float, float, float]:
    """Reverse of :func:`_friction_fwd`: the adjoints (mom_b, den_b, mass_q_b, z0_b, v0_b) from
    those of its outputs, ``vn_b`` and ``zn_b``."""
    model, f0 = fc[0], fc[1]
    if model == 0:
        # vn = (mom - dt f0 th) / den, th = tanh(mom / (mass_q v_eps))
        num_b = vn_b / den
        den_b = -vn_b * vn / den
        mom_b = num_b
        mass_b = 0.0
        if f0 > 0.0:
            q = mom / (mass_q * v_eps)
            q_b = -dt * num_b * f0 * (1.0 - t0 * t0)
            mom_b += q_b / (mass_q * v_eps)
            mass_b = -q_b * q / mass_q
        return mom_b, den_b, mass_b, 0.0, 0.0
    a = t1
    if f0 <= 0.0:
        # vn = mom / a, a = den + dt sigma2
        return vn_b / a, -vn_b * vn / a, 0.0, 0.0, 0.0
    zs, pz, sig1 = t0, t2, fc[3]
    # z1 = s zs + (z0 - s zs) E, E = exp(-dt |vn| / zs); the root of
    # R = a vn + pz z1(vn) - sig1 z0 - mom = 0 (implicit-function theorem)
    s = 1.0 if vn >= 0.0 else -1.0
    e = math.exp(-dt * abs(vn) / zs)
    dz_dv = dt * e * (zs - s * z0) / zs
    dz_dz0 = e
    dz_dzs = s * (1.0 - e) + (z0 - s * zs) * e * dt * abs(vn) / (zs * zs)
    vt = vn_b + zn_b * dz_dv
    lam = vt / (a + pz * dz_dv)
    mom_b = lam
    a_b = -lam * vn
    z0_b = zn_b * dz_dz0 - lam * (pz * dz_dz0 - sig1)
    zs_b = zn_b * dz_dzs - lam * pz * dz_dzs
    v0_b = 0.0
    f0_, fs, vs = fc[1], fc[5], fc[6]
    if fs > f0_:
        # zs = g(v0) / sigma0, g = f0 + (fs - f0) exp(-(v0 / vs)^2)
        q = v0 / vs
        v0_b = zs_b * (fs - f0_) * math.exp(-q * q) * (-2.0 * q / vs) / fc[2]
    return mom_b, a_b, 0.0, z0_b, v0_b


# --- the simplified plant ------------------------------------------------------------------------
@njit(cache=True)
def _fwd_simplified(
    p: np.ndarray,
    fc: tuple,
    h: float,
    v: float,
    z: float,
    re: float,
    a0: float,
    a1: float,
    v_eps: float,
    w: float,
) -> tuple:
    """Simplified plant (Eq. 11-14), one step: ((h, h', z, zs'') at its end, tape for
    :func:`_rev_simplified`)."""
    dt = p[P_DT]
    m = p[P_MASS]
    stiff = simplified_k(p, re)
    damp = simplified_c(p, re)
    fst, dfh, dfv = smooth_stop(p, h, v, w)
    ffree = -m * 0.5 * (a0 + a1) - stiff * h - fst
    mom = m * v + dt * ffree
    den = m + dt * damp
    vn, zn, t0, t1, t2 = _friction_fwd(fc, mom, den, m, dt, z, v, v_eps)
    out = (h + dt * vn, vn, zn, (vn - v) / dt + a1)
    return out, (stiff, dfh, dfv, mom, den, vn, t0, t1, t2)


@njit(cache=True)
def _rev_simplified(
    p: np.ndarray,
    fc: tuple,
    h: float,
    v: float,
    z: float,
    re: float,
    a0: float,
    a1: float,
    v_eps: float,
    w: float,
    hn_b: float,
    vn_b: float,
    zn_b: float,
    acc_b: float,
) -> tuple[float, float, float, float]:
    """Reverse of :func:`_fwd_simplified` (which it runs for its tape): (h_b, v_b, z_b, re_b)
    from the adjoints of the step's outputs."""
    dt = p[P_DT]
    m = p[P_MASS]
    _, tape = _fwd_simplified(p, fc, h, v, z, re, a0, a1, v_eps, w)
    stiff, dfh, dfv, mom, den, vn, t0, t1, t2 = tape
    vt = vn_b + dt * hn_b + acc_b / dt
    h_b = hn_b
    v_b = -acc_b / dt
    mom_b, den_b, _, z_b, v0_b = _friction_rev(
        fc, mom, den, m, dt, z, v, v_eps, vn, t0, t1, t2, vt, zn_b
    )
    damp_b = dt * den_b
    v_b += m * mom_b + v0_b
    ffree_b = dt * mom_b
    stiff_b = -h * ffree_b
    h_b += -stiff * ffree_b
    fst_b = -ffree_b
    h_b += fst_b * dfh
    v_b += fst_b * dfv
    # stiff = k0 + ak / (bk + re) + ck, damp = c0 + ac / (bc + re) + cc (Eq. 11-12)
    bk = p[P_BK] + re
    bc = p[P_BC] + re
    re_b = -stiff_b * p[P_AK] / (bk * bk) - damp_b * p[P_AC] / (bc * bc)
    return h_b, v_b, z_b, re_b


# --- the integrated plant ------------------------------------------------------------------------
@njit(cache=True)
def _fwd_integrated(
    p: np.ndarray,
    c: tuple,
    fc: tuple,
    h: float,
    v: float,
    i: float,
    z: float,
    re: float,
    a0: float,
    a1: float,
    v_eps: float,
    w: float,
) -> tuple:
    """Integrated plant (Eq. 1-10), one step: ((h, h', i, z, zs'') at its end, tape for
    :func:`_rev_integrated`); ``c`` from :func:`hal.sim.plant._electromech_consts`."""
    dt = p[P_DT]
    m = p[P_MASS]
    ct = _circuit_terms(c, re)
    g, jm_g2, f_known, c_gen, _ = _electromech_step(c, ct, h, v, i)
    mass_eff = m + jm_g2
    fst, dfh, dfv = smooth_stop(p, h, v, w)
    ffree = -m * 0.5 * (a0 + a1) - fst - f_known
    mom = mass_eff * v + dt * ffree
    den = mass_eff + dt * c_gen
    vn, zn, t0, t1, t2 = _friction_fwd(fc, mom, den, mass_eff, dt, z, v, v_eps)
    i_new = _current_after(ct, i, g * v, g * vn, 0.0)
    out = (h + dt * vn, vn, i_new, zn, (vn - v) / dt + a1)
    return out, (ct, g, mass_eff, dfh, dfv, mom, den, vn, t0, t1, t2)


@njit(cache=True)
def _rev_integrated(
    p: np.ndarray,
    c: tuple,
    fc: tuple,
    h: float,
    v: float,
    i: float,
    z: float,
    re: float,
    a0: float,
    a1: float,
    v_eps: float,
    w: float,
    hn_b: float,
    vn_b: float,
    in_b: float,
    zn_b: float,
    acc_b: float,
) -> tuple[float, float, float, float, float]:
    """Reverse of :func:`_fwd_integrated` (which it runs for its tape): (h_b, v_b, i_b, z_b,
    re_b)."""
    dt = p[P_DT]
    kt = p[P_KT]
    jm = c[5]
    _, tape = _fwd_integrated(p, c, fc, h, v, i, z, re, a0, a1, v_eps, w)
    ct, g, mass_eff, dfh, dfv, mom, den, vn, t0, t1, t2 = tape
    r_tot, a, e, phi, kr, c0, c1 = ct
    tdt = (1.0 - phi) / a
    _, gp = _lever_of(p[P_L0], p[P_H0], p[P_RG], h)
    big_h = p[P_H0] + h
    s2 = p[P_L0] * p[P_L0] - big_h * big_h
    w0 = g * v
    w1 = g * vn
    twd = (w1 - w0) / a
    # --- reverse ---
    vt = vn_b + dt * hn_b + acc_b / dt
    h_b = hn_b
    v_b = -acc_b / dt
    # i_new = kr (w1 - twd) + (i - kr (w0 - twd)) e
    i_b = in_b * e
    kr_b = in_b * ((w1 - twd) - (w0 - twd) * e)
    w1_b = in_b * kr
    w0_b = -in_b * kr * e
    twd_b = -in_b * kr * (1.0 - e)
    e_b = in_b * (i - kr * (w0 - twd))
    # twd = (w1 - w0) / a
    w1_b += twd_b / a
    w0_b -= twd_b / a
    a_b = -twd_b * twd / a
    # w1 = g vn, w0 = g v
    g_b = w1_b * vn + w0_b * v
    vt += w1_b * g
    v_b += w0_b * g
    # vn, z1 from (mom, den = mass_eff + dt cgen), the Coulomb scale mass_eff
    mom_b, den_b, mass_b, z_b, v0_b = _friction_rev(
        fc, mom, den, mass_eff, dt, z, v, v_eps, vn, t0, t1, t2, vt, zn_b
    )
    v_b += v0_b
    mass_b += den_b
    cgen_b = dt * den_b
    # mom = mass_eff v + dt ffree
    mass_b += mom_b * v
    v_b += mom_b * mass_eff
    ffree_b = dt * mom_b
    # ffree = -m amid - fst - fknown
    fst_b = -ffree_b
    fknown_b = -ffree_b
    h_b += fst_b * dfh
    v_b += fst_b * dfv
    # mass_eff = m + jm g^2 ; cgen = kt c1 g^2
    g_b += mass_b * 2.0 * jm * g
    c1_b = cgen_b * kt * g * g
    g_b += cgen_b * 2.0 * kt * c1 * g
    # fknown = ks h + jm g gp v^2 + fgen0
    h_b += fknown_b * p[P_KS]
    g_b += fknown_b * jm * gp * v * v
    gp_b = fknown_b * jm * g * v * v
    v_b += fknown_b * 2.0 * jm * g * gp * v
    fgen0_b = fknown_b
    # fgen0 = kt (g phi i + c0 g^2 v)
    g_b += fgen0_b * kt * (phi * i + 2.0 * c0 * g * v)
    phi_b = fgen0_b * kt * g * i
    i_b += fgen0_b * kt * g * phi
    c0_b = fgen0_b * kt * g * g * v
    v_b += fgen0_b * kt * c0 * g * g
    # c0 = kr (0.5 + tdt - phi) ; c1 = kr (0.5 - tdt)
    kr_b += c0_b * (0.5 + tdt - phi) + c1_b * (0.5 - tdt)
    tdt_b = c0_b * kr - c1_b * kr
    phi_b -= c0_b * kr
    # tdt = (1 - phi) / a
    phi_b -= tdt_b / a
    a_b -= tdt_b * tdt / a
    # phi = (1 - e) / a
    e_b -= phi_b / a
    a_b -= phi_b * phi / a
    # e = exp(-a)
    a_b -= e_b * e
    # kr = ke / R ; a = dt R / L
    r_b = -kr_b * kr / r_tot + a_b * dt / c[4]
    # g = 2 rg / sqrt(s2), gp = g H / s2, H = h0 + h: dg/dH = gp
    g_b += gp_b * big_h / s2
    bh_b = gp_b * g * (s2 + 2.0 * big_h * big_h) / (s2 * s2) + g_b * gp
    h_b += bh_b
    return h_b, v_b, i_b, z_b, r_b


# --- the record ----------------------------------------------------------------------------------
@njit(cache=True)
def forward(
    integrated: bool,
    p: np.ndarray,
    av: np.ndarray,
    cmd_deg: np.ndarray,
    steps_per_period: int,
    angle0: float,
    ramp: bool,
    v_eps: float,
    w_stop: float,
    h_s: np.ndarray,
    v_s: np.ndarray,
    i_s: np.ndarray,
    z_s: np.ndarray,
    ang_s: np.ndarray,
    re_s: np.ndarray,
    acc: np.ndarray,
) -> None:
    """Run the plant from rest over ``len(acc)`` steps.

    Args:
        integrated: the integrated plant (else the simplified one).
        p: parameter vector of :func:`hal.sim.plant.pack_params` (friction model included).
        av: floor acceleration (m/s^2), sample j at plant time j dt; step s uses av[s], av[s+1].
        cmd_deg: rheostat command per control period (deg), held for ``steps_per_period``
            steps each (step s uses ``cmd_deg[s // steps_per_period]``).
        angle0: rheostat angle at plant time 0, deg.
        ramp: the rheostat as a first-order hold (the angle goes linearly from the previous
            period's command to this one's over the period) instead of the motor.
        v_eps, w_stop: Coulomb friction and stop smoothing (m/s, m).
        h_s, v_s, i_s, z_s: filled with the state at the start of each step (m, m/s, A, m).
        ang_s, re_s: filled with each step's rheostat angle (deg) and Re (Ohm).
        acc: filled with each step's seat acceleration zs'' (m/s^2), as the plant's ``zs_acc``.
    """
    n = acc.shape[0]
    c = _electromech_consts(p)
    fc = _friction_consts(p)
    h = 0.0
    v = 0.0
    i = 0.0
    z = 0.0
    angle = angle0
    for s in range(n):
        k = s // steps_per_period
        if ramp:
            prev = cmd_deg[k - 1] if k > 0 else angle0
            alpha = (s - k * steps_per_period + 1) / steps_per_period
            angle = prev + alpha * (cmd_deg[k] - prev)
        else:
            angle, _ = _motor(p, angle, cmd_deg[k])
        re, _ = _re_of(p, angle)
        h_s[s] = h
        v_s[s] = v
        i_s[s] = i
        z_s[s] = z
        ang_s[s] = angle
        re_s[s] = re
        if integrated:
            out, _ = _fwd_integrated(p, c, fc, h, v, i, z, re, av[s], av[s + 1], v_eps, w_stop)
            h, v, i, z, a = out
        else:
            out, _ = _fwd_simplified(p, fc, h, v, z, re, av[s], av[s + 1], v_eps, w_stop)
            h, v, z, a = out
        acc[s] = a


@njit(cache=True)
def adjoint(
    integrated: bool,
    p: np.ndarray,
    av: np.ndarray,
    cmd_deg: np.ndarray,
    steps_per_period: int,
    angle0: float,
    ramp: bool,
    v_eps: float,
    w_stop: float,
    h_s: np.ndarray,
    v_s: np.ndarray,
    i_s: np.ndarray,
    z_s: np.ndarray,
    ang_s: np.ndarray,
    re_s: np.ndarray,
    acc_b: np.ndarray,
    cmd_b: np.ndarray,
) -> None:
    """Gradient of a scalar J(acc) with respect to the commands, given dJ/dacc.

    Arguments as :func:`forward` (the states it filled), plus ``acc_b`` (dJ/dzs'' per step)
    and ``cmd_b`` (filled with dJ/dcmd per control period, per deg).
    """
    n = acc_b.shape[0]
    c = _electromech_consts(p)
    fc = _friction_consts(p)
    cmd_b[:] = 0.0
    hb = 0.0
    vb = 0.0
    ib = 0.0
    zb = 0.0
    ang_b = 0.0  # adjoint of the angle after the step's motor update
    for s in range(n - 1, -1, -1):
        if integrated:
            hb, vb, ib, zb, re_b = _rev_integrated(
                p,
                c,
                fc,
                h_s[s],
                v_s[s],
                i_s[s],
                z_s[s],
                re_s[s],
                av[s],
                av[s + 1],
                v_eps,
                w_stop,
                hb,
                vb,
                ib,
                zb,
                acc_b[s],
            )
        else:
            hb, vb, zb, re_b = _rev_simplified(
                p,
                fc,
                h_s[s],
                v_s[s],
                z_s[s],
                re_s[s],
                av[s],
                av[s + 1],
                v_eps,
                w_stop,
                hb,
                vb,
                zb,
                acc_b[s],
            )
        _, dre = _re_of(p, ang_s[s])
        ang_b += re_b * dre
        k = s // steps_per_period
        if ramp:
            alpha = (s - k * steps_per_period + 1) / steps_per_period
            cmd_b[k] += alpha * ang_b
            if k > 0:
                cmd_b[k - 1] += (1.0 - alpha) * ang_b
            ang_b = 0.0
            continue
        prev = ang_s[s - 1] if s > 0 else angle0
        _, kind = _motor(p, prev, cmd_deg[k])
        if kind == 1:
            cmd_b[k] += ang_b
            ang_b = 0.0
        elif kind == 0:
            ang_b = 0.0
        # kind 2 (slewing): d angle / d previous angle = 1, ang_b passes on unchanged
