"""Identification from test records (Ning et al. 2018, Sec. 2.3 and 3.1; Table 1 and 2).

Three steps, each from the records of :mod:`regenctl.studies.design.records`:

1. Per force-displacement test: the imposed deflection's frequency, amplitude and phase by a
   least-squares sine fit; then, over the whole cycles after the first (the transient), the
   first-harmonic regression F ~ F0 + k_eq h + c_eq h' on the fitted sine. k_eq is the
   equivalent stiffness (N/m), c_eq the equivalent damping (N s/m; it equals the energy
   dissipated per cycle / (pi A^2 omega), reported too as a cross-check from the raw loop), F0
   the mean force (the rig bias f_b of Eq. 9 when the spring is centred).
2. Table 2 (Eq. 11-12): among tests at one amplitude and frequency (the paper's Fig. 7 set), k0
   and c0 are k_eq and c_eq at the highest resistance, and (ak, bk, ck), (ac, bc, cc) fit
   k_eq - k0 and c_eq - c0 against Re by variable projection (bk, bc by a bounded scalar
   search; ak, ck and ac, cc by linear least squares for each). Needs 4 resistances or more.
3. The integrated model (Eq. 1-10): ke (= kT, Eq. 6 in SI), Ri, f0, ks and f_b, and the
   friction model's own parameters, by ``scipy.optimize.least_squares`` on the measured force
   of every test at once. The model force along the measured deflection is

       F = ks h + g kT i + Jm g (g h'' + g' h'^2) + f_r + f_b       (Eq. 7-9)

   with g = 2 rg / sqrt(L0^2 - (h0 + h)^2) (Eq. 1, 3) and the current from L di/dt = ke g h' -
   (Ri + Re) i (Eq. 4-5) solved exactly for a shaft speed linear between samples. h' and h''
   come from a cubic Savitzky-Golay filter of the measured deflection (over 1/10 of a period).
   The friction f_r is each model of :class:`hal.sim.params.FrictionParams` in turn: Coulomb
   f0 sgn(h') (sgn smoothed over 0.5 % of the peak rate), then Dahl (f0, x_ps) and LuGre (f0,
   x_ps, sigma1, sigma2; no Stribeck peak), their force computed along the smoothed deflection
   by the plant's own bristle update (:func:`hal.sim.plant.friction_along`), each test started
   in its repeating loop. Each model starts from the simpler one's end (x_ps from a log grid);
   :func:`select_friction` keeps the simplest that no more complex one beats by 3 % of the rms
   residual and on BIC, with an x_ps resolved by the strokes tested. L, Jm, rg, L0 and h0 are
   held at the config's values (geometry and nameplate data, not identifiable from these
   tests: the inductance's lag and the rotor's inertia are a few percent of the force). Each
   test's residuals are weighted by 1/sqrt(rows) so every test counts the same; standard
   errors come from the Jacobian at the solution.

A rheostat step test gives the motor's rate limit: the slope of the angle between 10 % and
90 % of each step (least squares), and the dead time before it moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from regenctl.studies.design.records import ForceRecord, Record, StepRecord

#: Each test's first cycle is skipped (the current starts from zero; rigs ramp up).
SKIP_CYCLES = 1


class IdentifyError(ValueError):
    """The records do not allow the identification asked (one-line message)."""


# --- step 1: each test ------------------------------------------------------------------------
@dataclass(frozen=True)
class TestResult:
    """Equivalent coefficients of one force-displacement test."""

    name: str
    re_ohm: float
    freq_hz: float
    amplitude_m: float
    phase_rad: float
    offset_m: float
    k_eq: float  # N/m
    c_eq: float  # N s/m (first harmonic)
    c_energy: float  # N s/m (energy per cycle of the raw loop)
    bias_n: float  # mean force, N
    cycles: int  # whole cycles used
    t0_s: float  # start of the window used, s

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "re_ohm": self.re_ohm,
            "freq_hz": self.freq_hz,
            "amplitude_m": self.amplitude_m,
            "k_eq_npm": self.k_eq,
            "c_eq_nspm": self.c_eq,
            "c_energy_nspm": self.c_energy,
            "bias_n": self.bias_n,
            "cycles": self.cycles,
        }


def _sine_fit(t: np.ndarray, h: np.ndarray) -> tuple[float, float, float, float]:
    """(frequency Hz, amplitude m, phase rad, offset m) of h ~ c + A sin(2 pi f t + phi)."""
    from scipy.optimize import least_squares

    n = len(t)
    dt = float((t[-1] - t[0]) / (n - 1))
    x = h - h.mean()
    pad = 1 << math.ceil(math.log2(n * 8))
    spec = np.abs(np.fft.rfft(x * np.hanning(n), pad))
    spec[0] = 0.0
    f_peak = float(np.fft.rfftfreq(pad, dt)[int(np.argmax(spec))])
    if f_peak <= 0.0:
        raise IdentifyError("no periodic deflection found")
    tt = t - t[0]

    def basis(f: float) -> np.ndarray:
        w = 2.0 * math.pi * f
        return np.column_stack([np.sin(w * tt), np.cos(w * tt), np.ones(n)])

    def resid(p: np.ndarray) -> np.ndarray:
        b = basis(p[0])
        coef, *_ = np.linalg.lstsq(b, h, rcond=None)
        return b @ coef - h

    sol = least_squares(resid, [f_peak], bounds=([0.5 * f_peak], [1.5 * f_peak]), x_scale=[f_peak])
    f = float(sol.x[0])
    coef, *_ = np.linalg.lstsq(basis(f), h, rcond=None)
    a_s, a_c, c = (float(v) for v in coef)
    amp = math.hypot(a_s, a_c)
    phase = math.atan2(a_c, a_s) - 2.0 * math.pi * f * float(t[0])
    return f, amp, phase, c


def analyse_test(rec: ForceRecord) -> TestResult:
    """Step 1 for one test; IdentifyError when it has too few whole cycles."""
    try:
        f, amp, phase, offset = _sine_fit(rec.t, rec.h)
    except IdentifyError as exc:
        raise IdentifyError(f"{rec.path}: {exc}") from None
    if amp <= 0.0:
        raise IdentifyError(f"{rec.path}: the deflection does not move")
    dt = rec.dt_s
    period = 1.0 / f
    t_start = float(rec.t[0]) - dt + SKIP_CYCLES * period
    whole = math.floor((float(rec.t[-1]) - t_start) / period + 1e-6)
    if whole < 1:
        raise IdentifyError(
            f"{rec.path}: {(rec.t[-1] - rec.t[0]) * f:.2f} cycles of {f:.3g} Hz; "
            f"needs {SKIP_CYCLES + 1} whole cycles (the first is skipped)"
        )
    k0 = int(np.searchsorted(rec.t, t_start + 0.5 * dt))
    k1 = int(np.searchsorted(rec.t, t_start + whole * period + 0.5 * dt))
    if k1 - k0 < 20:
        raise IdentifyError(f"{rec.path}: fewer than 20 samples per analysed window")
    t = rec.t[k0:k1]
    w = 2.0 * math.pi * f
    hs = amp * np.sin(w * t + phase)
    hd = amp * w * np.cos(w * t + phase)
    x = np.column_stack([np.ones(len(t)), hs, hd])
    coef, *_ = np.linalg.lstsq(x, rec.force[k0:k1], rcond=None)
    # energy per cycle from the raw loop (trapezoid): work done on the suspension
    lo = max(k0, 1)
    fk = rec.force[lo:k1]
    work = float(np.sum(0.5 * (fk + rec.force[lo - 1 : k1 - 1]) * np.diff(rec.h[lo - 1 : k1])))
    c_energy = work / whole / (math.pi * amp**2 * w)
    return TestResult(
        name=rec.name,
        re_ohm=rec.re_ohm,
        freq_hz=f,
        amplitude_m=amp,
        phase_rad=phase,
        offset_m=offset,
        k_eq=float(coef[1]),
        c_eq=float(coef[2]),
        c_energy=c_energy,
        bias_n=float(coef[0]),
        cycles=whole,
        t0_s=float(t[0]),
    )


# --- step 2: Table 2 --------------------------------------------------------------------------
@dataclass(frozen=True)
class Table2Fit:
    """Eq. 11-12 fitted to k_eq and c_eq against Re at one amplitude and frequency."""

    k0: float
    ak: float
    bk: float
    ck: float
    c0: float
    ac: float
    bc: float
    cc: float
    amplitude_m: float
    freq_hz: float
    resistances: tuple[float, ...]
    k_rms: float  # rms of the fit's residual, N/m
    c_rms: float  # N s/m

    def stiffness(self, re: np.ndarray | float) -> np.ndarray | float:
        """k(Re) of Eq. 11, N/m."""
        return self.k0 + self.ak / (self.bk + re) + self.ck

    def damping(self, re: np.ndarray | float) -> np.ndarray | float:
        """c(Re) of Eq. 12, N s/m."""
        return self.c0 + self.ac / (self.bc + re) + self.cc

    def to_dict(self) -> dict[str, Any]:
        return {
            "k0": self.k0,
            "ak": self.ak,
            "bk": self.bk,
            "ck": self.ck,
            "c0": self.c0,
            "ac": self.ac,
            "bc": self.bc,
            "cc": self.cc,
            "amplitude_m": self.amplitude_m,
            "freq_hz": self.freq_hz,
            "resistances_ohm": list(self.resistances),
            "k_rms_npm": self.k_rms,
            "c_rms_nspm": self.c_rms,
        }


def _fit_hyperbola(re: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float]:
    """a, b, c of y ~ a / (b + Re) + c (b in [1e-3, 1e3] Ohm), and the rms residual."""
    from scipy.optimize import minimize_scalar

    def inner(log_b: float) -> tuple[float, np.ndarray]:
        b = math.exp(log_b)
        x = np.column_stack([1.0 / (b + re), np.ones(len(re))])
        coef, *_ = np.linalg.lstsq(x, y, rcond=None)
        return float(np.sum((x @ coef - y) ** 2)), coef

    grid = np.linspace(math.log(1e-3), math.log(1e3), 121)
    costs = [inner(g)[0] for g in grid]
    j = int(np.argmin(costs))
    lo, hi = grid[max(j - 1, 0)], grid[min(j + 1, len(grid) - 1)]
    sol = minimize_scalar(lambda g: inner(g)[0], bounds=(lo, hi), method="bounded")
    best = float(sol.x) if sol.fun <= costs[j] else float(grid[j])
    cost, coef = inner(best)
    return float(coef[0]), math.exp(best), float(coef[1]), math.sqrt(cost / len(re))


def fit_table2(tests: list[TestResult]) -> Table2Fit:
    """Step 2: the (amplitude, frequency) group with the most resistances (at least 4)."""
    groups: dict[tuple[float, float], list[TestResult]] = {}
    for r in tests:
        key = (round(r.amplitude_m, 4), round(r.freq_hz, 2))
        groups.setdefault(key, []).append(r)

    def distinct(g: list[TestResult]) -> int:
        return len({round(r.re_ohm, 3) for r in g})

    key, group = max(groups.items(), key=lambda kv: (distinct(kv[1]), len(kv[1])))
    if distinct(group) < 4:
        raise IdentifyError(
            f"Table 2 needs tests at 4 or more resistances with one amplitude and frequency "
            f"(the paper's Fig. 7 set); the best group ({key[0] * 1000:g} mm, {key[1]:g} Hz) "
            f"has {distinct(group)}"
        )
    group = sorted(group, key=lambda r: r.re_ohm)
    re = np.array([r.re_ohm for r in group])
    k = np.array([r.k_eq for r in group])
    c = np.array([r.c_eq for r in group])
    top = re == re.max()
    k0, c0 = float(k[top].mean()), float(c[top].mean())
    ak, bk, ck, k_rms = _fit_hyperbola(re, k - k0)
    ac, bc, cc, c_rms = _fit_hyperbola(re, c - c0)
    return Table2Fit(
        k0, ak, bk, ck, c0, ac, bc, cc, key[0], key[1], tuple(float(x) for x in re), k_rms, c_rms
    )


# --- step 3: the integrated model ------------------------------------------------------------
#: Names of the fitted integrated-model parameters, in the order of the parameter vector; the
#: friction model's own follow (:data:`FRICTION_NAMES`).
INTEGRATED_NAMES = ("ke_vspr", "ri_ohm", "f0_n", "ks_npm", "bias_n")
#: The friction models step 3 fits (``hal.sim.params.FRICTION_MODELS``) and their parameters
#: beyond f0 (the :class:`hal.sim.params.FrictionParams` fields; LuGre's Stribeck peak is not
#: fitted: sine tests barely excite it).
FRICTION_NAMES: dict[str, tuple[str, ...]] = {
    "coulomb": (),
    "dahl": ("presliding_m",),
    "lugre": ("presliding_m", "bristle_damping_nspm", "viscous_nspm"),
}
#: A more complex friction model is preferred only when it lowers the weighted rms residual of
#: every test together by at least this fraction (and its BIC): a real improvement of the fit,
#: not the noise or the sampling of a few reversals.
MODEL_GAIN = 0.03
#: A pre-sliding displacement below this fraction of the smallest stroke tested is not resolved
#: (its loop differs from Coulomb's by about 2 % there, less than the reversal's noise).
RESOLVED_FRACTION = 0.02
#: Range searched for x_ps, m.
PRESLIDING_RANGE_M = (1e-6, 0.02)


@dataclass
class IntegratedFit:
    """Eq. 1-10's main parameters and one friction model fitted to every force test at once."""

    values: dict[str, float]
    held: dict[str, float]  # L, Jm, rg, L0, h0 as given
    converged: bool
    message: str
    rms_n: dict[str, float]  # per test
    nrmse: dict[str, float]  # per test: rms residual / std of the measured force
    r2: float  # over all tests
    fitted: dict[str, tuple[np.ndarray, np.ndarray]] = field(repr=False)  # name: (mask, force)
    friction: str = "coulomb"
    stderr: dict[str, float] = field(default_factory=dict)  # 1-sigma, from the Jacobian
    rms_weighted: float = math.nan  # N: rms over the tests, each counting the same
    bic: float = math.nan
    selected: bool = True
    #: per test: the friction part of the fitted force (N), every row
    friction_force: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def friction_params(self) -> Any:
        """The fitted friction as a :class:`hal.sim.params.FrictionParams`."""
        from hal.sim.params import FrictionParams

        kw = {name: self.values[name] for name in FRICTION_NAMES[self.friction]}
        return FrictionParams(model=self.friction, **kw)

    def to_dict(self) -> dict[str, Any]:
        return {
            **self.values,
            "friction": self.friction,
            "stderr": self.stderr,
            "held": self.held,
            "converged": self.converged,
            "message": self.message,
            "rms_n": self.rms_n,
            "nrmse": self.nrmse,
            "r2": self.r2,
            "rms_weighted_n": self.rms_weighted,
            "bic": self.bic,
            "selected": self.selected,
        }


def _derivatives(rec: ForceRecord, freq_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smoothed h, h', h'' of a record: a cubic Savitzky-Golay filter over about 1/10 of a
    period (5 to 51 samples); a cubic over a tenth of a period passes the fundamental."""
    from scipy.signal import savgol_filter

    per_period = 1.0 / (freq_hz * rec.dt_s)
    win = int(min(51, max(5, round(per_period / 10.0)))) | 1
    dt = rec.dt_s
    h = savgol_filter(rec.h, win, 3)
    v = savgol_filter(rec.h, win, 3, deriv=1, delta=dt)
    a = savgol_filter(rec.h, win, 3, deriv=2, delta=dt)
    return h, v, a


class _ForceModel:
    """The integrated model's force along one record's measured deflection."""

    def __init__(self, rec: ForceRecord, test: TestResult, known: Any) -> None:
        self.rec = rec
        h, v, a = _derivatives(rec, test.freq_hz)
        big_h = known.h0_m + h
        s2 = known.l0_m**2 - big_h**2
        if np.any(s2 <= 0.0):
            raise IdentifyError(f"{rec.path}: the deflection leaves the scissor geometry (Eq. 1)")
        self.g = 2.0 * known.rg / np.sqrt(s2)
        gp = self.g * big_h / s2
        self.h = h
        self.v = v
        self.omega = self.g * v
        self.inertia = known.jm_kgm2 * self.g * (self.g * a + gp * v * v)
        # Coulomb's sgn(h'), smoothed over 0.5 % of the peak rate: the measured rate is noisy
        # at a reversal, and a hard sign there fits worse than this (7.8 against 6.5 N rms on
        # generated Coulomb records with 0.5 mm strokes and 10 um deflection noise)
        v_eps = 0.005 * float(np.max(np.abs(v)))
        self.sgn = np.tanh(v / v_eps) if v_eps > 0.0 else np.zeros_like(v)
        self.inductance = known.inductance_h
        self.dt = rec.dt_s
        self.mask = rec.t >= test.t0_s
        self.weight = 1.0 / math.sqrt(int(self.mask.sum()))
        # the bristle models start each evaluation in the repeating loop: the cycle before the
        # analysed window, run until its start is forgotten (the record's first cycle is the
        # rig's transient, which the fit skips)
        self.k0 = int(np.argmax(self.mask))
        self.period_n = max(2, round(1.0 / (test.freq_hz * self.dt)))
        self.amplitude = test.amplitude_m

    def current(self, ke: float, ri: float) -> np.ndarray:
        """Eq. 5 solved exactly between samples (shaft speed linear), from the steady state."""
        from scipy.signal import lfilter

        r_tot = ri + self.rec.re_ohm
        a = self.dt * r_tot / self.inductance
        e = math.exp(-a)
        q = -math.expm1(-a) / a
        kr = ke / r_tot
        b = [kr * (1.0 - q), kr * (q - e)]
        zi = [kr * self.omega[0] - b[0] * self.omega[0]]  # starts at i0 = kr omega0
        i, _ = lfilter(b, [1.0, -e], self.omega, zi=zi)
        return i

    def friction(self, model: str, f0: float, extra: np.ndarray) -> np.ndarray:
        """The friction force (N) of ``model`` with level ``f0`` and its parameters ``extra``
        (as :data:`FRICTION_NAMES`, x_ps as its natural log), along the measured motion."""
        if model == "coulomb":
            return f0 * self.sgn
        from hal.sim.params import FrictionParams
        from hal.sim.plant import friction_along

        x_ps = math.exp(float(extra[0]))
        kw: dict[str, float] = {"presliding_m": x_ps}
        if model == "lugre":
            kw["bristle_damping_nspm"] = float(extra[1])
            kw["viscous_nspm"] = float(extra[2])
        fp = FrictionParams(model=model, **kw)
        k0, n = self.k0, self.period_n
        first = max(0, k0 - n)
        passes = min(200, max(2, math.ceil(2.3 * x_ps / max(self.amplitude, 1e-9)) + 1))
        pre, z = friction_along(
            fp, f0, self.h[first : k0 + 1], self.v[first : k0 + 1], self.dt, 0.0, passes
        )
        main, _ = friction_along(fp, f0, self.h[k0:], self.v[k0:], self.dt, z)
        main[0] = pre[-1]
        out = np.zeros_like(self.h)
        out[k0:] = main
        return out

    def force(self, p: np.ndarray, model: str = "coulomb") -> np.ndarray:
        ke, ri, f0, ks, bias = p[:5]
        return (
            ks * self.h
            + self.g * ke * self.current(ke, ri)
            + self.inertia
            + self.friction(model, f0, p[5:])
            + bias
        )


def _start_values(
    tests: list[TestResult], known: Any, table2: Table2Fit | None
) -> tuple[list[float], list[float], list[float]]:
    """(p0, lower, upper) of the five integrated-model parameters."""
    g0 = 2.0 * known.rg / math.sqrt(known.l0_m**2 - known.h0_m**2)
    bias0 = float(np.mean([t.bias_n for t in tests]))
    if table2 is not None and table2.ac > 0.0:
        w = 2.0 * math.pi * table2.freq_hz
        c_fric = max(table2.c0 + table2.cc, 0.0)
        p0 = [
            math.sqrt(table2.ac) / g0,
            min(max(table2.bc, 1e-2), 1e3),
            c_fric * math.pi * table2.amplitude_m * w / 4.0,
            max(table2.k0, 0.0),
            bias0,
        ]
    else:
        p0 = [known.ke_vspr, known.ri_ohm, known.f0_n, known.ks_npm, bias0]
    lower = [1e-4, 1e-3, 0.0, 0.0, -np.inf]
    upper = [10.0, 1e3, 1e4, 1e6, np.inf]
    p0 = [
        min(max(x, lo * 1.0001 if lo > 0 else lo), hi)
        for x, lo, hi in zip(p0, lower, upper, strict=True)
    ]
    return p0, lower, upper


def fit_integrated(
    recs: list[ForceRecord],
    tests: list[TestResult],
    known: Any,
    table2: Table2Fit | None,
    friction: str = "coulomb",
    start: IntegratedFit | None = None,
) -> IntegratedFit:
    """Step 3: least squares of the integrated model with the ``friction`` model on every test
    at once. ``start`` (a simpler model's fit) gives the starting values; for a bristle model
    without one, x_ps starts at the best of a log grid over :data:`PRESLIDING_RANGE_M`."""
    from scipy.optimize import least_squares

    if friction not in FRICTION_NAMES:
        raise IdentifyError(f"unknown friction model {friction!r}: {', '.join(FRICTION_NAMES)}")
    if len({round(r.re_ohm, 3) for r in recs}) < 2:
        raise IdentifyError(
            "the integrated model needs tests at 2 or more resistances (ke and Ri are told "
            "apart by how the damping changes with Re)"
        )
    models = [_ForceModel(r, t, known) for r, t in zip(recs, tests, strict=True)]
    p0, lower, upper = _start_values(tests, known, table2)
    if start is not None:
        p0 = [start.values[name] for name in INTEGRATED_NAMES]
    scale = [max(abs(x), 1e-3) for x in p0[:4]] + [max(abs(p0[4]), 1.0)]
    names = FRICTION_NAMES[friction]
    lo_x, hi_x = (math.log(x) for x in PRESLIDING_RANGE_M)
    if names:
        lower += [lo_x] + [0.0] * (len(names) - 1)
        upper += [hi_x] + [1e5] * (len(names) - 1)
        scale += [1.0] + [100.0] * (len(names) - 1)

    def resid(p: np.ndarray) -> np.ndarray:
        parts = [(m.force(p, friction) - m.rec.force)[m.mask] * m.weight for m in models]
        return np.concatenate(parts)

    if names:
        extra = [0.0] * (len(names) - 1)
        if start is not None and "presliding_m" in start.values:
            x0 = [math.log(start.values["presliding_m"])]
            extra = [start.values.get(n, 0.0) for n in names[1:]]
        else:
            grid = np.linspace(lo_x + 0.5, hi_x - 0.5, 13)
            costs = [float(np.sum(resid(np.array([*p0, g, *extra])) ** 2)) for g in grid]
            x0 = [float(grid[int(np.argmin(costs))])]
        p0 = [*p0, *x0, *extra]
        p0 = [min(max(x, lo), hi) for x, lo, hi in zip(p0, lower, upper, strict=True)]
    sol = least_squares(resid, p0, bounds=(lower, upper), x_scale=scale, method="trf")
    p = sol.x
    rms, nrmse, fitted, friction_force = {}, {}, {}, {}
    ss_res = ss_tot = 0.0
    n_all = 0
    for m in models:
        f_model = m.force(p, friction)
        e = (f_model - m.rec.force)[m.mask]
        meas = m.rec.force[m.mask]
        rms[m.rec.name] = float(np.sqrt(np.mean(e**2)))
        nrmse[m.rec.name] = float(rms[m.rec.name] / max(np.std(meas), 1e-12))
        ss_res += float(np.sum(e**2))
        ss_tot += float(np.sum((meas - meas.mean()) ** 2))
        n_all += len(e)
        fitted[m.rec.name] = (m.mask, f_model)
        friction_force[m.rec.name] = m.friction(friction, float(p[2]), p[5:])
    held = {
        "inductance_h": known.inductance_h,
        "jm_kgm2": known.jm_kgm2,
        "rg": known.rg,
        "l0_m": known.l0_m,
        "h0_m": known.h0_m,
    }
    values = {name: float(x) for name, x in zip(INTEGRATED_NAMES, p, strict=False)}
    stderr = _stderr(sol, len(models))
    for j, name in enumerate(names):
        x = float(p[5 + j])
        if name == "presliding_m":
            values[name] = math.exp(x)
            stderr[name] = math.exp(x) * stderr.pop(f"p{5 + j}", math.nan)
        else:
            values[name] = x
            stderr[name] = stderr.pop(f"p{5 + j}", math.nan)
    for j, name in enumerate(INTEGRATED_NAMES):
        stderr[name] = stderr.pop(f"p{j}", math.nan)
    # each test counts the same: the mean of the per-test mean squares
    rms_w = math.sqrt(float(np.sum(sol.fun**2)) / len(models))
    k = len(p)
    bic = n_all * math.log(max(rms_w, 1e-300) ** 2) + k * math.log(n_all)
    return IntegratedFit(
        values=values,
        held=held,
        converged=bool(sol.success),
        message=str(sol.message),
        rms_n=rms,
        nrmse=nrmse,
        r2=1.0 - ss_res / ss_tot if ss_tot > 0 else float("nan"),
        fitted=fitted,
        friction=friction,
        stderr=stderr,
        rms_weighted=rms_w,
        bic=bic,
        friction_force=friction_force,
    )


def _stderr(sol: Any, n_tests: int) -> dict[str, float]:
    """1-sigma standard errors of the fitted vector from the Jacobian at the solution (the
    Gauss-Newton covariance, scaled by the residual variance), as ``p0``, ``p1``, ..."""
    jac = np.asarray(sol.jac, dtype=np.float64)
    m, k = jac.shape
    out = {f"p{j}": math.nan for j in range(k)}
    if m <= k:
        return out
    # the residuals carry 1 / sqrt(rows) per test: their variance is sum(r^2) / (m - k) per
    # residual, in the same weighting as the Jacobian's rows
    s2 = float(np.sum(sol.fun**2)) / (m - k)
    try:
        cov = np.linalg.pinv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        return out
    for j in range(k):
        out[f"p{j}"] = float(math.sqrt(max(cov[j, j], 0.0)))
    return out


def select_friction(fits: dict[str, IntegratedFit], smallest_stroke_m: float) -> str:
    """The friction model the tests support: the simplest whose fit a more complex one does not
    beat by :data:`MODEL_GAIN` of the weighted rms residual (and on BIC); coulomb < dahl <
    lugre. A bristle model whose x_ps is below :data:`RESOLVED_FRACTION` of the smallest stroke
    tested (``smallest_stroke_m``) has no pre-sliding these tests can show: Coulomb."""
    order = [m for m in ("coulomb", "dahl", "lugre") if m in fits]
    best = order[0]
    for m in order[1:]:
        a, b = fits[best], fits[m]
        if b.rms_weighted < (1.0 - MODEL_GAIN) * a.rms_weighted and b.bic < a.bic:
            best = m
    x_ps = fits[best].values.get("presliding_m", math.inf)
    if x_ps < RESOLVED_FRACTION * smallest_stroke_m and "coulomb" in fits:
        return "coulomb"
    return best


# --- the rheostat step test -------------------------------------------------------------------
@dataclass(frozen=True)
class StepFit:
    """One step of the rheostat: rate (deg/s, magnitude) and dead time (s)."""

    t_command_s: float
    from_deg: float
    to_deg: float
    rate_deg_s: float
    dead_time_s: float
    samples: int


@dataclass(frozen=True)
class RateFit:
    """The rheostat motor's rate limit from every step of a step test."""

    name: str
    steps: tuple[StepFit, ...]

    @property
    def rate_deg_s(self) -> float:
        """Mean over the steps, deg/s."""
        return float(np.mean([s.rate_deg_s for s in self.steps]))

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "rate_limit_deg_s": self.rate_deg_s,
            "steps": [s.__dict__ for s in self.steps],
        }


def fit_rate(rec: StepRecord, min_step_deg: float = 10.0) -> RateFit:
    """The rate of every command step of at least ``min_step_deg``."""
    cmd, ang, t = rec.command_deg, rec.angle_deg, rec.t
    changes = [k for k in range(1, len(cmd)) if cmd[k] != cmd[k - 1]]
    bounds = [*changes, len(cmd)]
    steps = []
    for j, k in enumerate(changes):
        end = bounds[j + 1]
        start_angle = float(np.median(ang[max(0, k - 10) : k]))
        target = float(cmd[k])
        span = target - start_angle
        if abs(span) < min_step_deg:
            continue
        frac = (ang[k:end] - start_angle) / span
        moving = np.nonzero((frac > 0.1) & (frac < 0.9))[0]
        if len(moving) < 3:
            raise IdentifyError(
                f"{rec.path}: the step at {t[k]:.3f} s has {len(moving)} samples between 10 % "
                "and 90 %: the rheostat is too fast for this sample rate to measure its rate"
            )
        idx = moving + k
        slope, intercept = np.polyfit(t[idx], ang[idx], 1)
        t_move = (start_angle - intercept) / slope
        steps.append(
            StepFit(
                t_command_s=float(t[k]),
                from_deg=start_angle,
                to_deg=target,
                rate_deg_s=abs(float(slope)),
                dead_time_s=float(t_move - t[k - 1]),
                samples=len(idx),
            )
        )
    if not steps:
        raise IdentifyError(f"{rec.path}: no command step of {min_step_deg:g} deg or more")
    return RateFit(rec.name, tuple(steps))


# --- all of it --------------------------------------------------------------------------------
@dataclass
class Report:
    """Everything :func:`identify` found; ``text()`` and ``to_dict()`` print it."""

    tests: list[TestResult]
    table2: Table2Fit | None
    table2_note: str
    integrated: IntegratedFit | None  # the fit with the friction model selected
    integrated_note: str
    rates: list[RateFit]
    plots: list[str] = field(default_factory=list)
    friction_fits: dict[str, IntegratedFit] = field(default_factory=dict)  # every model fitted

    @property
    def converged(self) -> bool:
        return self.integrated is None or self.integrated.converged

    def to_dict(self) -> dict[str, Any]:
        return {
            "tests": [t.to_dict() for t in self.tests],
            "table2": self.table2.to_dict() if self.table2 else None,
            "table2_note": self.table2_note,
            "integrated": self.integrated.to_dict() if self.integrated else None,
            "integrated_note": self.integrated_note,
            "friction_fits": {m: f.to_dict() for m, f in self.friction_fits.items()},
            "rheostat": [r.to_dict() for r in self.rates],
            "plots": self.plots,
        }

    def text(self) -> str:
        out: list[str] = []
        fit_rms = self.integrated.rms_n if self.integrated else {}
        if self.tests:
            out.append("Equivalent stiffness and damping per test (first harmonic, whole cycles)")
            out.append(
                f"  {'test':<28} {'Re Ohm':>7} {'A mm':>6} {'f Hz':>6} {'k_eq N/m':>9} "
                f"{'c_eq N s/m':>10} {'c_energy':>9} {'bias N':>8} {'fit rms N':>9}"
            )
            order = sorted(
                self.tests,
                key=lambda r: (round(r.amplitude_m, 4), round(r.freq_hz, 2), r.re_ohm),
            )
            for t in order:
                rms = f"{fit_rms[t.name]:9.2f}" if t.name in fit_rms else f"{'-':>9}"
                out.append(
                    f"  {t.name:<28} {t.re_ohm:>7.3g} {t.amplitude_m * 1000:>6.2f} "
                    f"{t.freq_hz:>6.3f} {t.k_eq:>9.1f} {t.c_eq:>10.2f} {t.c_energy:>9.2f} "
                    f"{t.bias_n:>8.2f} {rms}"
                )
        if self.table2:
            t2 = self.table2
            out += [
                "",
                f"Table 2 (Eq. 11-12), from the tests at {t2.amplitude_m * 1000:g} mm, "
                f"{t2.freq_hz:g} Hz, Re = {', '.join(f'{r:g}' for r in t2.resistances)} Ohm",
                f"  k0 {t2.k0:10.2f}   ak {t2.ak:10.2f}   bk {t2.bk:8.4f}   ck {t2.ck:9.2f}"
                f"   (fit rms {t2.k_rms:.2f} N/m)",
                f"  c0 {t2.c0:10.2f}   ac {t2.ac:10.2f}   bc {t2.bc:8.4f}   cc {t2.cc:9.2f}"
                f"   (fit rms {t2.c_rms:.2f} N s/m)",
                f"  k: {t2.stiffness(0.0):.1f} (0 Ohm) to {t2.stiffness(50.0):.1f} N/m (50 Ohm); "
                f"c: {t2.damping(0.0):.2f} to {t2.damping(50.0):.2f} N s/m",
                "  as control.model keys: "
                f"{{k0: {t2.k0:.6g}, c0: {t2.c0:.6g}, ak: {t2.ak:.6g}, bk: {t2.bk:.6g}, "
                f"ck: {t2.ck:.6g}, ac: {t2.ac:.6g}, bc: {t2.bc:.6g}, cc: {t2.cc:.6g}}}",
            ]
        elif self.table2_note:
            out += ["", f"Table 2: not fitted: {self.table2_note}"]
        if self.integrated:
            fit = self.integrated
            v = fit.values
            worst = max(fit.nrmse.values()) if fit.nrmse else float("nan")
            out += [
                "",
                "Integrated model (Eq. 1-10), least squares on every test "
                f"({'converged' if fit.converged else 'NOT converged: ' + fit.message}), "
                f"{fit.friction} friction",
                f"  ke = kT {v['ke_vspr']:.4f} V s/rad   Ri {v['ri_ohm']:.3f} Ohm   f0 "
                f"{v['f0_n']:.2f} N   ks {v['ks_npm']:.1f} N/m   f_b {v['bias_n']:.2f} N",
                *_friction_lines(fit),
                "  held: " + ", ".join(f"{k} {x:g}" for k, x in fit.held.items()),
                f"  fit quality: R^2 {fit.r2:.5f}; rms residual / std of the measured force: "
                f"worst test {worst:.2%} (per test: the table's last column)",
            ]
        elif self.integrated_note:
            out += ["", f"Integrated model: not fitted: {self.integrated_note}"]
        if len(self.friction_fits) > 1:
            out += ["", "Friction models (each fitted with the integrated model to every test)"]
            out.append(
                f"  {'model':<8} {'f0 N':>7} {'x_ps mm':>15} {'sigma1 N s/m':>13} "
                f"{'sigma2 N s/m':>13} {'rms N':>7} {'worst nrmse':>11} {'BIC':>12}"
            )
            for m, f in self.friction_fits.items():
                fv, se = f.values, f.stderr
                xps = (
                    f"{fv['presliding_m'] * 1e3:.3f} +- {se['presliding_m'] * 1e3:.3f}"
                    if "presliding_m" in fv
                    else "-"
                )
                s1 = f"{fv['bristle_damping_nspm']:.1f}" if "bristle_damping_nspm" in fv else "-"
                s2 = f"{fv['viscous_nspm']:.1f}" if "viscous_nspm" in fv else "-"
                worst = max(f.nrmse.values()) if f.nrmse else math.nan
                mark = "  <- selected" if f.selected else ""
                out.append(
                    f"  {m:<8} {fv['f0_n']:>7.2f} {xps:>15} {s1:>13} {s2:>13} "
                    f"{f.rms_weighted:>7.3f} {worst:>11.2%} {f.bic:>12.0f}{mark}"
                )
            out.append(
                f"  selected: the simplest model no other beats by {MODEL_GAIN:.0%} of the rms "
                f"residual and on BIC, with an x_ps of at least {RESOLVED_FRACTION:.0%} of the "
                "smallest stroke"
            )
        for r in self.rates:
            out += [
                "",
                f"Rheostat rate limit ({r.name}): {r.rate_deg_s:.1f} deg/s",
                *(
                    f"  step {s.from_deg:.1f} -> {s.to_deg:.1f} deg at {s.t_command_s:.3f} s: "
                    f"{s.rate_deg_s:.1f} deg/s, dead time "
                    f"{round(s.dead_time_s * 1000, 1) + 0.0:.1f} ms"
                    for s in r.steps
                ),
            ]
        if self.plots:
            out += ["", f"plots: {len(self.plots)} files"]
        return "\n".join(out)


def _friction_lines(fit: IntegratedFit) -> list[str]:
    v, se = fit.values, fit.stderr
    if fit.friction == "coulomb":
        return []
    line = (
        f"  friction {fit.friction}: x_ps {v['presliding_m'] * 1e3:.4f} mm "
        f"(+- {se['presliding_m'] * 1e3:.4f}), sigma0 = f0 / x_ps "
        f"{v['f0_n'] / v['presliding_m']:.4g} N/m"
    )
    if fit.friction == "lugre":
        line += (
            f", sigma1 {v['bristle_damping_nspm']:.1f} N s/m, sigma2 {v['viscous_nspm']:.1f} N s/m"
        )
    return [line]


#: What :func:`identify` fits for the friction: every model, then the one the tests support.
FRICTION_CHOICES = ("auto", "coulomb", "dahl", "lugre")


def identify(records: list[Record], known: Any = None, friction: str = "auto") -> Report:
    """All steps on ``records``; ``known`` gives the held integrated-model values (an
    :class:`hal.sim.params.IntegratedParams`; default Table 1). ``friction`` is the friction
    model of step 3; ``auto`` fits Coulomb, Dahl and LuGre (each from the simpler one's end)
    and keeps the one :func:`select_friction` picks."""
    if known is None:
        from hal.sim.params import IntegratedParams

        known = IntegratedParams()
    force = [r for r in records if isinstance(r, ForceRecord)]
    steps = [r for r in records if isinstance(r, StepRecord)]
    tests = [analyse_test(r) for r in force]
    table2, t2_note = None, ""
    integrated, int_note = None, ""
    if force:
        try:
            table2 = fit_table2(tests)
        except IdentifyError as exc:
            t2_note = str(exc)
        try:
            fits = _fit_frictions(force, tests, known, table2, friction)
        except IdentifyError as exc:
            int_note = str(exc)
            fits = {}
    rates = [fit_rate(r) for r in steps]
    if not force and not steps:
        raise IdentifyError("no records")
    if fits:
        chosen = select_friction(fits, min(t.amplitude_m for t in tests))
        for m, f in fits.items():
            f.selected = m == chosen
        integrated = fits[chosen]
    return Report(tests, table2, t2_note, integrated, int_note, rates, friction_fits=fits)


def _fit_frictions(
    force: list[ForceRecord],
    tests: list[TestResult],
    known: Any,
    table2: Table2Fit | None,
    friction: str,
) -> dict[str, IntegratedFit]:
    """Step 3 with the friction model(s) asked: one, or (``auto``) each of Coulomb, Dahl and
    LuGre, every one started from the simpler one's end."""
    if friction not in FRICTION_CHOICES:
        raise IdentifyError(f"unknown friction {friction!r}: {', '.join(FRICTION_CHOICES)}")
    if friction != "auto":
        return {friction: fit_integrated(force, tests, known, table2, friction)}
    fits: dict[str, IntegratedFit] = {}
    fits["coulomb"] = fit_integrated(force, tests, known, table2, "coulomb")
    fits["dahl"] = fit_integrated(force, tests, known, table2, "dahl", start=fits["coulomb"])
    fits["lugre"] = fit_integrated(force, tests, known, table2, "lugre", start=fits["dahl"])
    return fits
