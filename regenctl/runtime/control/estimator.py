"""State estimation for the seat controller: x1 = h, x2 = zs' and h', per sample.

Measured: the deflection h = zs - zv (laser), the seat acceleration zs'' and the floor (seat
base) acceleration zv''. Needed: h, h' (for the mapping, Eq. 22-24) and the seat absolute
velocity x2 = zs' (for the law, Eq. 18), which no sensor gives. The estimator has two parts.

1. Relative motion: a steady-state Kalman filter on [h, h', b], driven by the measured relative
   acceleration a = zs'' - zv'' and corrected by the measured h. b is the relative
   accelerometer bias (a random walk), so a constant bias on either accelerometer does not bias
   h' (it is observable because h is measured). Prediction over the step dt uses a first-order
   hold on the acceleration (exact for a piecewise-linear a):
   h += dt h' + dt^2 (a0 / 3 + a1 / 6), h' += dt (a0 + a1) / 2 with a0, a1 = previous and present
   a - b; then h, h', b += K (h_meas - h). The gains K come from the discrete Riccati equation
   for the nominal period, with measurement variance ``deflection_noise_m**2``, acceleration
   noise variance ``2 acc_noise_mps2**2`` (two accelerometers) entering as [dt^2 / 2, dt, 0],
   and bias random walk ``bias_walk_mps2**2 dt``.
2. Floor velocity: zv' from zv'' through a second-order drift-controlled integrator
   V(s) = s / (s^2 + 2 zeta wc s + wc^2) A(s) (an integrator followed by a second-order
   high-pass at ``hp_corner_hz``, damping ``hp_damping``). Its DC gain is zero, so a constant
   accelerometer bias gives no lasting velocity error (a first-order leaky integrator would
   leave an offset bias / wc). States: v = zv' and f (the restoring term), v' = a - 2 zeta wc v
   - f, f' = wc^2 v, integrated with the trapezoidal rule on a and semi-implicit Euler. Keeping
   f (not a pseudo-position f / wc^2) lets wc change without upsetting the equilibrium f = bias,
   so at start-up wc starts at ``hp_start_corner_hz`` and falls geometrically to
   ``hp_corner_hz`` over ``hp_settle_s``: the unknown initial velocity and the bias settle in
   about a second instead of 1 / (zeta wc) = 4.5 s at the final corner. Then zs' = zv' + h'.

Gain and phase (estimate / truth, noise-free, default parameters at 100 Hz, after the corner
has settled; positive phase = lead), measured by simulating pure sines
(``test_estimator.py::test_gain_and_phase_at_1_2_3_hz_match_the_documented_figures``):

=====  ====================  ====================
 f      h' (Kalman filter)    zv' (drift control)
=====  ====================  ====================
1 Hz   1.0000, -0.01 deg     1.0019, +4.02 deg
2 Hz   0.9997, -0.04 deg     1.0009, +2.01 deg
3 Hz   0.9984, -0.13 deg     0.9992, +1.34 deg
=====  ====================  ====================

So the error of zs' = zv' + h' is almost entirely the drift control's lead on the floor part:
about 2 zeta fc / f times |zv'| (7 % at 1 Hz, 2.3 % at 3 Hz); a lower corner cuts it at the price
of a slower recovery after a restart or a bias change.

Missing or unhealthy channels (``Health`` not OK, or a non-finite value):
- deflection missing: the filter predicts only (coasts on the measured accelerations); after
  ``reseed_after_s`` without a deflection it stops predicting (h held, h' = 0) and re-seeds h
  from the next healthy deflection;
- an accelerometer missing: the relative filter runs as a constant-velocity model (a - b = 0)
  still corrected by h; the floor velocity coasts on a = 0 (it decays through the high-pass);
- :attr:`StateEstimator.valid` is False while any of the three channels has been missing for
  longer than ``max_coast_s`` (default 0: any gap makes the estimate invalid for that cycle), or
  before the first healthy deflection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hal.base import Health, Sample
from hal.params import param

if TYPE_CHECKING:
    import numpy as np

_OK = Health.OK  # a module constant: an enum member lookup costs ~70 ns, three per cycle


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """Tunable numbers of :class:`StateEstimator` (the period comes from the loop rate)."""

    deflection_noise_m: float = param(
        1e-4,
        unit="m",
        doc="standard deviation of the deflection reading noise (Kalman measurement noise)",
        lo=1e-7,
        hi=1e-2,
    )
    acc_noise_mps2: float = param(
        0.05,
        unit="m/s^2",
        doc="standard deviation of each accelerometer's per-sample noise (Kalman process noise)",
        lo=1e-5,
        hi=10.0,
    )
    bias_walk_mps2: float = param(
        1e-3,
        unit="m/s^2/sqrt(s)",
        doc="random-walk intensity of the relative accelerometer bias (Kalman bias state)",
        lo=1e-7,
        hi=1.0,
    )
    hp_corner_hz: float = param(
        0.05,
        unit="Hz",
        doc="corner of the floor-velocity drift control (2nd-order high-pass after integration)",
        lo=1e-3,
        hi=1.0,
    )
    hp_start_corner_hz: float = param(
        0.5,
        unit="Hz",
        doc="drift-control corner at start-up; it falls geometrically to hp_corner_hz",
        lo=1e-3,
        hi=5.0,
    )
    hp_settle_s: float = param(
        10.0,
        unit="s",
        doc="time for the drift-control corner to fall from its start-up value to hp_corner_hz",
        lo=0.0,
        hi=600.0,
    )
    hp_damping: float = param(
        0.7, unit="", doc="damping ratio of the floor-velocity drift control", lo=0.2, hi=2.0
    )
    max_coast_s: float = param(
        0.0,
        unit="s",
        doc="how long a needed channel may be missing before the estimate is declared invalid",
        lo=0.0,
        hi=1.0,
    )
    reseed_after_s: float = param(
        0.5,
        unit="s",
        doc="deflection gap (or sample-time gap) after which the filter re-seeds from h",
        lo=0.01,
        hi=10.0,
    )


def kalman_gains(params: EstimatorParams, period_s: float) -> tuple[float, float, float]:
    """Steady-state Kalman gains (for h, h', b) of the relative-motion filter at ``period_s``.

    K = P H^T / (H P H^T + r) with P from :func:`prior_covariance`.

    Raises:
        ValueError: see :func:`prior_covariance`.
    """
    p = prior_covariance(params, period_s)
    s = p[0, 0] + params.deflection_noise_m**2
    return float(p[0, 0] / s), float(p[1, 0] / s), float(p[2, 0] / s)


def prior_covariance(params: EstimatorParams, period_s: float) -> np.ndarray:
    """Steady-state prior (predicted) covariance P (3x3) of the filter's state [h, h', b].

    Solves the discrete algebraic Riccati equation

        P = F (P - P H^T (H P H^T + r)^-1 H P) F^T + Q,  H = [1, 0, 0],

    with F, Q and r as in the module docstring, by the structured doubling algorithm
    (:func:`solve_dare`: numpy only, so the daemon does not import scipy.linalg, 0.3-0.5 s of
    its start-up, for one 3x3 equation; its gains equal ``scipy.linalg.solve_discrete_are``'s
    to 1e-6 relative at the corners of the parameter ranges, where both solve the equation to
    rounding and the bias gain is determined only to that, a test), then checks the solution
    against the equation (:func:`riccati_residual` at most 1e-9; at the corners of the parameter
    ranges it is below 1e-11).

    Raises:
        ValueError: when ``period_s`` or a noise parameter is not finite and > 0, or the
            equation has no accurate positive-definite solution for these parameters.
    """
    import numpy as np

    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ValueError(f"period_s must be finite and > 0, got {period_s}")
    for name in ("deflection_noise_m", "acc_noise_mps2", "bias_walk_mps2"):
        value = getattr(params, name)
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"Kalman gains: {name} must be finite and > 0, got {value}")
    what = (
        f"deflection_noise_m={params.deflection_noise_m}, acc_noise_mps2="
        f"{params.acc_noise_mps2}, bias_walk_mps2={params.bias_walk_mps2}, period_s={period_s}"
    )
    f, q, r = _filter_matrices(params, period_s)
    # Solved in units of the reading noise (h / sigma, h' dt / sigma, b dt^2 / sigma): the raw
    # covariances span some 20 decades, which costs the solver up to 6 digits.
    sigma = params.deflection_noise_m
    s = np.array([sigma, sigma / period_s, sigma / period_s**2])
    try:
        ps = solve_dare(
            (f * s[None, :] / s[:, None]).T,
            np.array([[1.0], [0.0], [0.0]]),
            q / np.outer(s, s),
            np.array([[r / sigma**2]]),
        )
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"Kalman gains: Riccati equation not solved ({exc}) for {what}") from None
    p = ps * np.outer(s, s)
    if not (np.all(np.isfinite(p)) and np.all(np.diag(p) > 0.0)):
        raise ValueError(f"Kalman gains: no positive-definite steady-state covariance for {what}")
    residual = riccati_residual(p, params, period_s)
    if not residual <= 1e-9:
        raise ValueError(f"Kalman gains: Riccati residual {residual:.3g} > 1e-9 for {what}")
    return p


def _filter_matrices(params: EstimatorParams, dt: float) -> tuple[np.ndarray, np.ndarray, float]:
    """F, Q and r of the relative-motion filter at step ``dt`` (module docstring)."""
    import numpy as np

    f = np.array([[1.0, dt, -0.5 * dt * dt], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
    g = np.array([[0.5 * dt * dt], [dt], [0.0]])
    q = 2.0 * params.acc_noise_mps2**2 * (g @ g.T)
    q[2, 2] += params.bias_walk_mps2**2 * dt
    return f, q, params.deflection_noise_m**2


def solve_dare(
    a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, max_steps: int = 60
) -> np.ndarray:
    """The stabilising solution X of the discrete algebraic Riccati equation

        A^T X A - X - A^T X B (R + B^T X B)^-1 B^T X A + Q = 0

    (``scipy.linalg.solve_discrete_are``'s form), by the structured doubling algorithm (Chu,
    Fan and Lin, "A structure-preserving doubling algorithm for discrete-time algebraic Riccati
    equations", 2005): A_0 = A, G_0 = B R^-1 B^T, H_0 = Q, then with W = I + G_k H_k

        A_k+1 = A_k W^-1 A_k,  G_k+1 = G_k + A_k W^-1 G_k A_k^T,  H_k+1 = H_k + A_k^T H_k W^-1 A_k,

    H_k -> X quadratically (stabilisable, detectable problems; the filter's is both). Stops when
    no entry H_ij changes by more than 1e-15 sqrt(H_ii H_jj) (the states' sizes span 20 decades:
    a test on the largest entry stops before the small ones have converged). Raises ValueError when
    it does not converge in ``max_steps`` or a step is singular (the caller checks the residual
    anyway).
    """
    import numpy as np

    n = a.shape[0]
    eye = np.eye(n)
    ak = np.array(a, dtype=float)
    gk = b @ np.linalg.solve(np.atleast_2d(r), b.T)
    hk = np.array(q, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging problem: checked below
        for _ in range(max_steps):
            w = eye + gk @ hk
            w_a = np.linalg.solve(w, ak)
            w_g = np.linalg.solve(w, gk)
            h_next = hk + ak.T @ hk @ w_a
            gk = gk + ak @ w_g @ ak.T
            ak = ak @ w_a
            hk, prev = 0.5 * (h_next + h_next.T), hk
            if not np.all(np.isfinite(hk)):
                break
            d = np.sqrt(np.abs(np.diag(hk)))
            scale = np.outer(d, d)
            if np.all(np.abs(hk - prev) <= 1e-15 * scale):  # every entry to its own size
                return hk
    raise ValueError(f"the doubling algorithm did not converge in {max_steps} steps")


def riccati_residual(p: np.ndarray, params: EstimatorParams, period_s: float) -> float:
    """Scaled residual of the filter's Riccati equation at a prior covariance ``p`` (3x3).

    max_ij |F (P - P H^T H P / (H P H^T + r)) F^T + Q - P|_ij / sqrt(P_ii P_jj), dimensionless:
    0 at the exact solution; scaling by the diagonal makes states of very different size (h in
    m, b in m/s^2) count alike. ``p`` needs a positive diagonal.
    """
    import numpy as np

    f, q, r = _filter_matrices(params, period_s)
    p = np.asarray(p, dtype=float)
    post = p - np.outer(p[:, 0], p[0, :]) / (p[0, 0] + r)
    resid = f @ post @ f.T + q - p
    diag = np.diag(p)
    return float(np.max(np.abs(resid) / np.sqrt(np.outer(diag, diag))))


class StateEstimator:
    """Per-sample estimator of h, h' and zs' (plain floats; see the module docstring).

    Args:
        params: the tunable numbers.
        period_s: the nominal sample period (the loop period), s.

    Attributes (read after :meth:`update`):
        h_m: deflection estimate, m.
        h_dot_mps: deflection rate estimate, m/s.
        zv_dot_mps: floor velocity estimate, m/s.
        zs_dot_mps: seat absolute velocity estimate x2 = zv' + h', m/s.
        bias_mps2: estimated relative accelerometer bias (zs'' - zv'' sensors), m/s^2.
    """

    __slots__ = (
        "_a_prev",
        "_acc_gap_s",
        "_av_prev",
        "_defl_gap_s",
        "_f",
        "_k0",
        "_k1",
        "_k2",
        "_log_w_rate",
        "_lost",
        "_max_coast_s",
        "_period_s",
        "_reseed_s",
        "_t_prev",
        "_two_zeta",
        "_w",
        "_w_final",
        "_w_start",
        "bias_mps2",
        "h_dot_mps",
        "h_m",
        "initialised",
        "params",
        "zs_dot_mps",
        "zv_dot_mps",
    )

    def __init__(self, params: EstimatorParams, period_s: float) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.params = params
        self._period_s = float(period_s)
        self._k0, self._k1, self._k2 = kalman_gains(params, period_s)
        self._w_final = 2.0 * math.pi * params.hp_corner_hz
        self._w_start = max(2.0 * math.pi * params.hp_start_corner_hz, self._w_final)
        self._two_zeta = 2.0 * params.hp_damping
        ratio = math.log(self._w_final / self._w_start)
        self._log_w_rate = ratio / params.hp_settle_s if params.hp_settle_s > 0.0 else -math.inf
        self._max_coast_s = params.max_coast_s
        self._reseed_s = params.reseed_after_s
        self.reset()

    @property
    def period_s(self) -> float:
        """Nominal sample period, s."""
        return self._period_s

    @property
    def gains(self) -> tuple[float, float, float]:
        """The steady-state Kalman gains for (h, h', b)."""
        return (self._k0, self._k1, self._k2)

    @property
    def valid(self) -> bool:
        """True once seeded and while no needed channel has been missing beyond max_coast_s."""
        return (
            self.initialised
            and self._defl_gap_s <= self._max_coast_s
            and self._acc_gap_s <= self._max_coast_s
        )

    def reset(self) -> None:
        """Forget everything; the next healthy deflection seeds the filter."""
        self.h_m = 0.0
        self.h_dot_mps = 0.0
        self.bias_mps2 = 0.0
        self.zv_dot_mps = 0.0
        self.zs_dot_mps = 0.0
        self.initialised = False
        self._f = 0.0
        self._w = self._w_start
        self._lost = False
        self._a_prev: float | None = None
        self._av_prev: float | None = None
        self._t_prev: float | None = None
        self._defl_gap_s = math.inf
        self._acc_gap_s = math.inf

    def update_sample(self, sample: Sample) -> None:
        """Take one :class:`hal.base.Sample` (uses its time stamp, h, both accelerations)."""
        health = sample.health
        self.update(
            sample.t_s,
            sample.deflection_m,
            sample.seat_acc_mps2,
            sample.base_acc_mps2,
            health[0] == _OK,
            health[1] == _OK,
            health[2] == _OK,
        )

    def coast(self) -> None:
        """Advance one nominal period with no data (the read failed)."""
        t = None if self._t_prev is None else self._t_prev + self._period_s
        self.update(t, 0.0, 0.0, 0.0, False, False, False)

    def update(
        self,
        t_s: float | None,
        h_m: float,
        seat_acc_mps2: float,
        base_acc_mps2: float,
        h_ok: bool = True,
        seat_ok: bool = True,
        base_ok: bool = True,
    ) -> None:
        """Advance the estimate to this sample.

        Args:
            t_s: sample time, s (None: one nominal period after the previous one).
            h_m: measured deflection, m.
            seat_acc_mps2, base_acc_mps2: measured zs'' and zv'', m/s^2.
            h_ok, seat_ok, base_ok: channel health; a non-finite value counts as unhealthy.
        """
        period = self._period_s
        h_ok = h_ok and math.isfinite(h_m)
        seat_ok = seat_ok and math.isfinite(seat_acc_mps2)
        base_ok = base_ok and math.isfinite(base_acc_mps2)

        # Time step from the time stamps; a stalled or backwards clock falls back to nominal.
        t_prev = self._t_prev
        dt = period
        if t_s is not None and t_prev is not None:
            d = t_s - t_prev
            if d > 0.0:
                dt = d
        if t_s is not None and math.isfinite(t_s):
            self._t_prev = t_s
        elif t_prev is not None:
            self._t_prev = t_prev + period
        long_gap = dt > self._reseed_s

        # Channel gap bookkeeping (for validity and re-seeding).
        self._defl_gap_s = 0.0 if h_ok else self._defl_gap_s + dt
        acc_ok = seat_ok and base_ok
        self._acc_gap_s = 0.0 if acc_ok else self._acc_gap_s + dt

        if long_gap or not self.initialised:
            # Start over (bias estimate kept): seed h from a healthy deflection.
            self.zv_dot_mps = 0.0
            self._f = 0.0
            self._w = self._w_start
            self.h_dot_mps = 0.0
            self._lost = False
            self._a_prev = seat_acc_mps2 - base_acc_mps2 if acc_ok else None
            self._av_prev = base_acc_mps2 if base_ok else None
            if h_ok:
                self.h_m = h_m
                self.initialised = True
            else:
                self.initialised = False
            self.zs_dot_mps = 0.0
            return

        # 1. Relative motion: predict with a first-order hold on a - b, correct with h.
        if self._defl_gap_s > self._reseed_s:
            # Deflection lost for too long: hold h, stop predicting, re-seed when it returns.
            self._lost = True
            self.h_dot_mps = 0.0
            self._a_prev = None
        elif self._lost:
            if h_ok:
                self.h_m = h_m
                self.h_dot_mps = 0.0
                self._lost = False
            self._a_prev = seat_acc_mps2 - base_acc_mps2 if acc_ok else None
        else:
            b = self.bias_mps2
            if acc_ok:
                a1 = seat_acc_mps2 - base_acc_mps2
                a0 = self._a_prev if self._a_prev is not None else a1
                self._a_prev = a1
                a0 -= b
                a1 -= b
            else:
                a0 = a1 = 0.0
                self._a_prev = None
            v = self.h_dot_mps
            h = self.h_m + dt * v + dt * dt * (a0 / 3.0 + a1 / 6.0)
            v += 0.5 * dt * (a0 + a1)
            if h_ok:
                e = h_m - h
                h += self._k0 * e
                v += self._k1 * e
                b += self._k2 * e
            self.h_m = h
            self.h_dot_mps = v
            self.bias_mps2 = b

        # 2. Floor velocity through the drift-controlled integrator.
        if base_ok:
            av_prev = self._av_prev if self._av_prev is not None else base_acc_mps2
            a_mid = 0.5 * (av_prev + base_acc_mps2)
            self._av_prev = base_acc_mps2
        else:
            a_mid = 0.0
            self._av_prev = None
        w = self._w
        if w > self._w_final:
            w *= math.exp(self._log_w_rate * dt)
            if w < self._w_final:
                w = self._w_final
            self._w = w
        vz = self.zv_dot_mps
        vz += dt * (a_mid - self._two_zeta * w * vz - self._f)
        self._f += dt * w * w * vz
        self.zv_dot_mps = vz
        self.zs_dot_mps = vz + self.h_dot_mps
