"""Numba kernels of the comfort bound: the plants of :mod:`hal.sim.plant`, smoothed, and their
hand-written adjoint (reverse-mode gradient).

The forward kernel (:func:`forward`) repeats, step for step, what :func:`hal.sim.plant.
advance_simplified` and :func:`hal.sim.plant.advance_integrated` do (same parameter vector from
:func:`hal.sim.plant.pack_params`, same semi-implicit update, same step-mean seat acceleration
``zs_acc``), with three differences that make it differentiable:

* Coulomb friction (Eq. 8, Eq. 14): the implicit stick-slip update becomes a smooth force
  ``f0 tanh(p / (M v_eps))`` of the step's free momentum ``p = M v + dt F`` (a velocity-like
  predictor), applied like the kernel's slip branch; ``v_eps`` in m/s. Below ``v_eps`` it acts as
  a steep viscous damper ``f0 / v_eps``, which is how sticking looks to a gradient.
* The bump stops: the penetration ``max(0, h - hi)`` becomes ``w softplus((h - hi) / w)`` and the
  damping term is switched on by the logistic ``sigmoid((h - hi) / w)`` (``w`` in m; likewise at
  the lower stop). The stops' "never pulls" clip is left out.
* The integrated plant's rectifier drop ``Vd`` (0 by default, as in the paper) and the defensive
  clamp of H to 0.95 L0 are not modelled (the clamp is reached only far beyond an end stop).

The rheostat motor is modelled exactly as :func:`hal.sim.plant._rheostat_step`: each 1 ms step the
angle moves toward the command by at most ``rate dt`` and stays in the travel; Re is the angle
over deg/Ohm clipped to [r_min, r_max]. Its derivative is taken piecewise (1 or 0), exact
wherever the motor is not exactly at a kink.

The adjoint (:func:`adjoint`) runs backwards over the stored step-start states, recomputes each
step's intermediate quantities and propagates the adjoints of (h, h', i) and of the step's seat
acceleration through them, line by line in reverse order (reverse-mode differentiation written by
hand), then through the motor to the commands. Its cost is about twice the forward pass.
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
    P_C0,
    P_CC,
    P_CK,
    P_DEG_PER_OHM,
    P_DT,
    P_F0,
    P_H0,
    P_JM,
    P_K0,
    P_KE,
    P_KS,
    P_KT,
    P_L,
    P_L0,
    P_MASS,
    P_R_MAX,
    P_R_MIN,
    P_RATE,
    P_RG,
    P_RI,
    P_STOP_C,
    P_STOP_HI,
    P_STOP_K,
    P_STOP_LO,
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


@njit(cache=True)
def _step_simplified(
    p: np.ndarray, h: float, v: float, re: float, a0: float, a1: float, v_eps: float, w: float
) -> tuple[float, float, float]:
    """Simplified plant (Eq. 11-14), one smoothed step: (h, h', zs'') at its end."""
    dt = p[P_DT]
    m = p[P_MASS]
    f0 = p[P_F0]
    stiff = p[P_K0] + p[P_AK] / (p[P_BK] + re) + p[P_CK]
    damp = p[P_C0] + p[P_AC] / (p[P_BC] + re) + p[P_CC]
    fst, _, _ = smooth_stop(p, h, v, w)
    ffree = -m * 0.5 * (a0 + a1) - stiff * h - fst
    mom = m * v + dt * ffree
    fr = f0 * math.tanh(mom / (m * v_eps)) if f0 > 0.0 else 0.0
    vn = (mom - dt * fr) / (m + dt * damp)
    return h + dt * vn, vn, (vn - v) / dt + a1


@njit(cache=True)
def _adj_simplified(
    p: np.ndarray,
    h: float,
    v: float,
    re: float,
    a0: float,
    a1: float,
    v_eps: float,
    w: float,
    hn_b: float,
    vn_b: float,
    acc_b: float,
) -> tuple[float, float, float]:
    """Adjoint of :func:`_step_simplified`: (h_b, v_b, re_b) from the adjoints of its outputs."""
    dt = p[P_DT]
    m = p[P_MASS]
    f0 = p[P_F0]
    bk = p[P_BK] + re
    bc = p[P_BC] + re
    stiff = p[P_K0] + p[P_AK] / bk + p[P_CK]
    damp = p[P_C0] + p[P_AC] / bc + p[P_CC]
    fst, dfh, dfv = smooth_stop(p, h, v, w)
    ffree = -m * 0.5 * (a0 + a1) - stiff * h - fst
    mom = m * v + dt * ffree
    th = math.tanh(mom / (m * v_eps)) if f0 > 0.0 else 0.0
    fr = f0 * th
    den = m + dt * damp
    vn = (mom - dt * fr) / den
    # reverse
    vt = vn_b + dt * hn_b + acc_b / dt
    h_b = hn_b
    v_b = -acc_b / dt
    num_b = vt / den
    den_b = -vt * vn / den
    mom_b = num_b
    fr_b = -dt * num_b
    if f0 > 0.0:
        mom_b += fr_b * f0 * (1.0 - th * th) / (m * v_eps)
    damp_b = dt * den_b
    v_b += m * mom_b
    ffree_b = dt * mom_b
    stiff_b = -h * ffree_b
    h_b += -stiff * ffree_b
    fst_b = -ffree_b
    h_b += fst_b * dfh
    v_b += fst_b * dfv
    re_b = -stiff_b * p[P_AK] / (bk * bk) - damp_b * p[P_AC] / (bc * bc)
    return h_b, v_b, re_b


@njit(cache=True)
def _step_integrated(
    p: np.ndarray,
    h: float,
    v: float,
    i: float,
    re: float,
    a0: float,
    a1: float,
    v_eps: float,
    w: float,
) -> tuple[float, float, float, float]:
    """Integrated plant (Eq. 1-10), one smoothed step: (h, h', i, zs'') at its end."""
    dt = p[P_DT]
    m = p[P_MASS]
    f0 = p[P_F0]
    kt = p[P_KT]
    jm = p[P_JM]
    big_h = p[P_H0] + h
    s2 = p[P_L0] * p[P_L0] - big_h * big_h
    g = 2.0 * p[P_RG] / math.sqrt(s2)
    gp = g * big_h / s2
    r_tot = p[P_RI] + re
    a = dt * r_tot / p[P_L]
    e = math.exp(-a)
    phi = -math.expm1(-a) / a
    kr = p[P_KE] / r_tot
    tdt = (1.0 - phi) / a
    c0 = kr * (0.5 + tdt - phi)
    c1 = kr * (0.5 - tdt)
    fgen0 = kt * g * (phi * i + c0 * g * v)
    fknown = p[P_KS] * h + jm * g * gp * v * v + fgen0
    mass_eff = m + jm * g * g
    cgen = kt * c1 * g * g
    fst, _, _ = smooth_stop(p, h, v, w)
    ffree = -m * 0.5 * (a0 + a1) - fst - fknown
    mom = mass_eff * v + dt * ffree
    fr = f0 * math.tanh(mom / (mass_eff * v_eps)) if f0 > 0.0 else 0.0
    vn = (mom - dt * fr) / (mass_eff + dt * cgen)
    w0 = g * v
    w1 = g * vn
    twd = (w1 - w0) / a
    i_new = kr * (w1 - twd) + (i - kr * (w0 - twd)) * e
    return h + dt * vn, vn, i_new, (vn - v) / dt + a1


@njit(cache=True)
def _adj_integrated(
    p: np.ndarray,
    h: float,
    v: float,
    i: float,
    re: float,
    a0: float,
    a1: float,
    v_eps: float,
    w: float,
    hn_b: float,
    vn_b: float,
    in_b: float,
    acc_b: float,
) -> tuple[float, float, float, float]:
    """Adjoint of :func:`_step_integrated`: (h_b, v_b, i_b, re_b)."""
    dt = p[P_DT]
    m = p[P_MASS]
    f0 = p[P_F0]
    kt = p[P_KT]
    jm = p[P_JM]
    big_h = p[P_H0] + h
    s2 = p[P_L0] * p[P_L0] - big_h * big_h
    g = 2.0 * p[P_RG] / math.sqrt(s2)
    gp = g * big_h / s2
    r_tot = p[P_RI] + re
    a = dt * r_tot / p[P_L]
    e = math.exp(-a)
    phi = -math.expm1(-a) / a
    kr = p[P_KE] / r_tot
    tdt = (1.0 - phi) / a
    c0 = kr * (0.5 + tdt - phi)
    c1 = kr * (0.5 - tdt)
    fgen0 = kt * g * (phi * i + c0 * g * v)
    fknown = p[P_KS] * h + jm * g * gp * v * v + fgen0
    mass_eff = m + jm * g * g
    cgen = kt * c1 * g * g
    fst, dfh, dfv = smooth_stop(p, h, v, w)
    ffree = -m * 0.5 * (a0 + a1) - fst - fknown
    mom = mass_eff * v + dt * ffree
    q = mom / (mass_eff * v_eps)
    th = math.tanh(q) if f0 > 0.0 else 0.0
    fr = f0 * th
    den = mass_eff + dt * cgen
    vn = (mom - dt * fr) / den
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
    # vn = (mom - dt fr) / den
    num_b = vt / den
    den_b = -vt * vn / den
    mom_b = num_b
    fr_b = -dt * num_b
    mass_b = 0.0
    if f0 > 0.0:
        q_b = fr_b * f0 * (1.0 - th * th)
        mom_b += q_b / (mass_eff * v_eps)
        mass_b -= q_b * q / mass_eff
    # den = mass_eff + dt cgen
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
    r_b = -kr_b * kr / r_tot + a_b * dt / p[P_L]
    # g = 2 rg / sqrt(s2), gp = g H / s2, H = h0 + h: dg/dH = gp
    g_b += gp_b * big_h / s2
    bh_b = gp_b * g * (s2 + 2.0 * big_h * big_h) / (s2 * s2) + g_b * gp
    h_b += bh_b
    return h_b, v_b, i_b, r_b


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
    ang_s: np.ndarray,
    re_s: np.ndarray,
    acc: np.ndarray,
) -> None:
    """Run the smoothed plant from rest over ``len(acc)`` steps.

    Args:
        integrated: the integrated plant (else the simplified one).
        p: parameter vector of :func:`hal.sim.plant.pack_params`.
        av: floor acceleration (m/s^2), sample j at plant time j dt; step s uses av[s], av[s+1].
        cmd_deg: rheostat command per control period (deg), held for ``steps_per_period``
            steps each (step s uses ``cmd_deg[s // steps_per_period]``).
        angle0: rheostat angle at plant time 0, deg.
        ramp: the rheostat as a first-order hold (the angle goes linearly from the previous
            period's command to this one's over the period) instead of the motor.
        v_eps, w_stop: friction and stop smoothing (m/s, m).
        h_s, v_s, i_s: filled with the state at the start of each step (m, m/s, A).
        ang_s, re_s: filled with each step's rheostat angle (deg) and Re (Ohm).
        acc: filled with each step's seat acceleration zs'' (m/s^2), as the plant's ``zs_acc``.
    """
    n = acc.shape[0]
    h = 0.0
    v = 0.0
    i = 0.0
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
        ang_s[s] = angle
        re_s[s] = re
        if integrated:
            h, v, i, a = _step_integrated(p, h, v, i, re, av[s], av[s + 1], v_eps, w_stop)
        else:
            h, v, a = _step_simplified(p, h, v, re, av[s], av[s + 1], v_eps, w_stop)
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
    cmd_b[:] = 0.0
    hb = 0.0
    vb = 0.0
    ib = 0.0
    ang_b = 0.0  # adjoint of the angle after the step's motor update
    for s in range(n - 1, -1, -1):
        if integrated:
            hb, vb, ib, re_b = _adj_integrated(
                p,
                h_s[s],
                v_s[s],
                i_s[s],
                re_s[s],
                av[s],
                av[s + 1],
                v_eps,
                w_stop,
                hb,
                vb,
                ib,
                acc_b[s],
            )
        else:
            hb, vb, re_b = _adj_simplified(
                p, h_s[s], v_s[s], re_s[s], av[s], av[s + 1], v_eps, w_stop, hb, vb, acc_b[s]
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
