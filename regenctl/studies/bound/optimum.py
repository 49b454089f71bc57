"""The comfort bound: the clairvoyant optimum of the resistance sequence (``regenctl bound``).

For one scenario and one plant, :func:`compute_bound` finds the rheostat command sequence that
minimises the seat's ISO 2631-1 Wk a_w with the whole floor motion known in advance. No causal
law, whatever it measures or predicts, can do better on that seat with that rheostat at that
control rate: the figure is a bound on every law, not a law. The problem is not convex and
L-BFGS-B finds a local optimum, so the figure is a reachable sequence's a_w: an upper estimate of
the true clairvoyant optimum (two starts agreeing says it does not depend on the start).

Problem (all in SI units, Ohm for resistances):

* Decision variables: the resistance command c_k of each control period (100 Hz by default),
  held over the plant's internal steps of the period (zero-order hold), for the settling time
  and the evaluated window alike (K = (settle + duration) / period of them).
* The plant: the step physics of :mod:`hal.sim.plant`, called by
  :mod:`regenctl.studies.bound.kernels` (which adds the reverse pass), including the rheostat
  motor, which turns toward c_k at its rate limit each 1 ms step exactly as the simulated
  seat's does. Any command sequence is thus physically
  possible; the motor enforces the rate limit (rate_limit_deg_s / deg_per_ohm, Ohm/s).
* Range: box bounds r_min <= c_k <= r_max, handled exactly by L-BFGS-B.
* Rate limit: in the plant (above), plus a smooth penalty
  ``rate_penalty * sum_k max(0, |c_k - c_(k-1)| - rate * period)^2`` (Ohm^2, added to a_w^2
  normalised by the start's a_w^2). It is zero on every sequence the motor follows exactly
  (each command reached within its period) and keeps the optimiser off sequences whose commands
  the motor cannot reach, where the gradient through the saturated motor is zero.
* Stroke: the plant's bump stops, smoothed (softplus) for the gradient; a sequence that drives
  the seat into them pays for it in acceleration.
* Cost: a_w^2 of the window (the evaluation's 60 s after 5 s of settling), computed as the
  evaluation computes it (:func:`regenctl.studies.evaluation.iso2631.weight`, method ``fft``: mean
  removed, then the exact analog Wk applied by FFT with zero padding). That operator is linear
  and causal (a convolution, truncated); its adjoint is the same operator in reversed time,
  ``rev(W(rev(g)))``, exact to rounding (:func:`wk_adjoint`; tested).
* Gradient: reverse mode through the whole record, hand-written in numba
  (:func:`regenctl.studies.bound.kernels.adjoint`), one forward and one backward pass per
  evaluation; checked against central finite differences in the tests.
* Optimiser: ``scipy.optimize.minimize(method="L-BFGS-B")`` from two starts (the best fixed
  resistance, and the middle of the range), which should agree within 1 %.

Friction: every model of :class:`hal.sim.params.FrictionParams`. Dahl and LuGre friction enter
the gradient model as the plant has them (their update is continuous in the velocity); only
Coulomb friction is smoothed.

Smoothing: Coulomb friction (tanh of the step's free momentum, width ``v_eps_mps``; with
friction, one L-BFGS-B run per width, 5 then 1 mm/s, each from the previous end) and the stops
(softplus, width ``stop_width_m``). The figures reported are never the smoothed model's:
every start's optimum is replayed on the true plant (:meth:`BoundProblem.replay`: the seat of
:mod:`hal.sim.seat` in a virtual-time loop commanding the precomputed resistance each period,
as the control loop would, with no law), and the a_w of that replay is the bound. Where no
start beats the best fixed resistance on the true plant, the bound is the best fixed resistance
(a sequence too) and the result says so.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.fft

from hal.base import VirtualClock
from hal.params import param
from hal.sim.excitation import ExcitationParams, make_excitation
from hal.sim.params import FrictionParams, SimSeatParams
from hal.sim.plant import P_DEG_PER_OHM, P_VD, pack_params, resistance_of_angle
from hal.sim.seat import SimulatedSeat
from regenctl.runtime.control.weighting import get_weighting
from regenctl.studies.bound import kernels as bound_kernels
from regenctl.studies.evaluation.iso2631 import a_w, weighting_response

Progress = Callable[[str], None] | None

_PAD_TIME_CONSTANTS = 25.0  # as iso2631.weight


@dataclass(frozen=True)
class BoundParams:
    """Settings of :func:`compute_bound` (defaults are what ``regenctl bound`` uses)."""

    v_eps_mps: tuple[float, ...] = param(
        (0.005, 0.001),
        unit="m/s",
        lo=1e-5,
        hi=1.0,
        doc="friction smoothing for the gradient, f0 tanh(v / v_eps): one L-BFGS-B run per "
        "value, each from the last one's end (continuation; a plant without Coulomb friction, "
        "or with Dahl or LuGre friction, which is not smoothed, runs the first only). 1 mm/s "
        "is close to the true stick threshold f0 dt / m = 0.75 mm/s",
    )
    stop_width_m: float = param(
        2e-4,
        unit="m",
        lo=1e-6,
        hi=0.01,
        doc="bump-stop smoothing width (softplus) for the gradient",
    )
    rate_penalty: float = param(
        5e-4,
        unit="1/Ohm^2",
        lo=0.0,
        hi=1e6,
        doc="weight of the squared excess of a command step over the rheostat's reach in one "
        "period (the cost is a_w^2 over the start's a_w^2)",
    )
    rheostat_model: str = param(
        "motor",
        choices=("auto", "motor", "ramp"),
        doc="rheostat in the gradient model: the motor (exact, kinked where it reaches its "
        "command inside a period), a ramp from command to command over each period (smooth), "
        "or auto (ramp when the motor cannot cross the range in one period)",
    )
    max_record_s: float = param(
        600.0,
        unit="s",
        lo=0.01,
        hi=86400.0,
        doc="longest record (settling + evaluated window) the bound accepts: it keeps about "
        "0.5 kB per plant step (states, adjoint, the Wk FFT, the replay's record), 300 MB for "
        "600 s at 1 kHz",
    )
    maxiter: int = param(2000, lo=1, hi=100000, doc="L-BFGS-B iterations per start and stage")
    maxcor: int = param(20, lo=3, hi=200, doc="L-BFGS-B memory (correction pairs)")
    ftol: float = param(1e-9, lo=0.0, hi=1.0, doc="L-BFGS-B relative cost tolerance")
    gtol: float = param(1e-9, lo=0.0, hi=1.0, doc="L-BFGS-B projected-gradient tolerance")


@dataclass
class Start:
    """One optimiser start and where it ended.

    Attributes:
        name: ``best-fixed`` or ``mid-range`` (or ``constant:X``).
        start_ohm: the constant resistance it started from, Ohm.
        commands_ohm: the optimised command per control period, Ohm.
        model_aw: a_w of the smoothed model at the end (last friction smoothing), m/s^2.
        true_aw: a_w of the replay on the true plant, m/s^2.
        iterations, evaluations: L-BFGS-B iterations and cost evaluations (all stages).
        message: the optimiser's stop reason.
        max_rate_excess_ohm: largest command step beyond the rheostat's one-period reach, Ohm
            (the motor saturates there; 0 when every command is reached).
        wall_s: time taken, s.
    """

    name: str
    start_ohm: float
    commands_ohm: np.ndarray
    model_aw: float
    true_aw: float
    iterations: int
    evaluations: int
    message: str
    max_rate_excess_ohm: float
    wall_s: float


@dataclass
class BoundResult:
    """What :func:`compute_bound` found (a_w in m/s^2, resistances in Ohm)."""

    plant: str
    friction_n: float
    friction: str  # the friction model and its parameters (FrictionParams.describe)
    rate_limit_ohm_s: float
    period_s: float
    duration_s: float
    settle_s: float
    best_fixed_ohm: float
    best_fixed_aw: float
    bound_aw: float
    starts: list[Start]
    wall_s: float
    best_fixed_tried: list[tuple[float, float]] = field(default_factory=list)
    bound_from: str = ""
    re_ohm: np.ndarray | None = None  # the bound's resistance reached, per control period

    @property
    def gain_pct(self) -> float:
        """(bound - best fixed) / best fixed, % (negative: the bound is lower)."""
        return (self.bound_aw - self.best_fixed_aw) / self.best_fixed_aw * 100.0

    @property
    def starts_spread_pct(self) -> float:
        """Largest difference between the starts' true a_w, % of the smallest."""
        vals = [s.true_aw for s in self.starts]
        return (max(vals) - min(vals)) / min(vals) * 100.0 if vals else math.nan

    def text(self) -> str:
        """The report ``regenctl bound`` prints."""
        lines = [
            f"Plant: {self.plant}, friction: {self.friction}, rheostat "
            f"{self.rate_limit_ohm_s:g} Ohm/s; {self.duration_s:g} s evaluated after "
            f"{self.settle_s:g} s settling, one command per {1000 * self.period_s:g} ms",
            f"best fixed: {self.best_fixed_ohm:.2f} Ohm, a_w {self.best_fixed_aw:.4f} m/s^2",
            f"bound:      a_w {self.bound_aw:.4f} m/s^2 ({self.gain_pct:+.2f} % against best "
            f"fixed; from {self.bound_from})",
        ]
        for s in self.starts:
            lines.append(
                f"  start {s.name} ({s.start_ohm:.2f} Ohm): true a_w {s.true_aw:.4f}, model "
                f"{s.model_aw:.4f} m/s^2, {s.iterations} iterations, {s.evaluations} "
                f"evaluations, {s.wall_s:.1f} s; max rate excess {s.max_rate_excess_ohm:.3f} "
                f"Ohm; {s.message}"
            )
        lines.append(f"starts agree within {self.starts_spread_pct:.2f} %")
        lines.append(f"wall time {self.wall_s:.1f} s")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (``regenctl bound --json``); command sequences left out."""
        return {
            "plant": self.plant,
            "friction_n": self.friction_n,
            "friction": self.friction,
            "rate_limit_ohm_s": self.rate_limit_ohm_s,
            "period_s": self.period_s,
            "duration_s": self.duration_s,
            "settle_s": self.settle_s,
            "best_fixed_ohm": self.best_fixed_ohm,
            "best_fixed_aw": self.best_fixed_aw,
            "bound_aw": self.bound_aw,
            "gain_pct": self.gain_pct,
            "bound_from": self.bound_from,
            "starts_spread_pct": self.starts_spread_pct,
            "starts": [
                {
                    "name": s.name,
                    "start_ohm": s.start_ohm,
                    "true_aw": s.true_aw,
                    "model_aw": s.model_aw,
                    "iterations": s.iterations,
                    "evaluations": s.evaluations,
                    "message": s.message,
                    "max_rate_excess_ohm": s.max_rate_excess_ohm,
                    "wall_s": s.wall_s,
                }
                for s in self.starts
            ],
            "best_fixed_tried": [[r, v] for r, v in self.best_fixed_tried],
            "wall_s": self.wall_s,
        }


def _one_blas_thread() -> Any:
    """A context in which BLAS runs on one thread (threadpoolctl, when installed).

    L-BFGS-B's vector updates call BLAS; on this 2-core machine shared by other processes,
    OpenBLAS's own threads made them 20 times slower (18 ms per iteration for 400 variables)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - optional
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


# --- the Wk operator and its adjoint -------------------------------------------------------------
class WkOperator:
    """The FFT Wk weighting of :func:`regenctl.studies.evaluation.iso2631.weight` for records of
    ``n`` samples at ``fs_hz``, without its mean removal: y = W x (a causal convolution, truncated
    to n samples), and its adjoint W^T g = rev(W rev(g))."""

    def __init__(self, n: int, fs_hz: float, name: str = "Wk") -> None:
        w = get_weighting(name)
        n_pad = math.ceil(_PAD_TIME_CONSTANTS / w.slowest_decay_rate() * fs_hz)
        self.n = n
        self.n_fft = scipy.fft.next_fast_len(n + n_pad, real=True)
        self.response = weighting_response(w.name, scipy.fft.rfftfreq(self.n_fft, 1.0 / fs_hz))

    def apply(self, x: np.ndarray) -> np.ndarray:
        """W x, m/s^2 (x of length n)."""
        spectrum = scipy.fft.rfft(x, self.n_fft)
        spectrum *= self.response
        return scipy.fft.irfft(spectrum, self.n_fft)[: self.n]

    def adjoint(self, g: np.ndarray) -> np.ndarray:
        """W^T g: the same filter run over the reversed record, reversed back."""
        return self.apply(g[::-1])[::-1]


def wk_adjoint(op: WkOperator, g: np.ndarray) -> np.ndarray:
    """Alias of :meth:`WkOperator.adjoint` (the gradient of a_w^2 passes through it)."""
    return op.adjoint(g)


# --- the problem ---------------------------------------------------------------------------------
class BoundError(ValueError):
    """The bound cannot be computed for the record asked (one-line message for the CLI)."""


def _check_record(
    duration_s: float, settle_s: float, period_s: float, dt_s: float, max_record_s: float
) -> None:
    """The record must hold at least one control period in its window, a whole number of plant
    steps per period, and fit in ``max_record_s``; BoundError otherwise."""
    if not (isinstance(period_s, (int, float)) and math.isfinite(period_s) and period_s > 0):
        raise BoundError(f"the control period must be a positive number of seconds, got {period_s}")
    spp = round(period_s / dt_s)
    if spp < 1 or not math.isclose(spp * dt_s, period_s, rel_tol=1e-9):
        raise BoundError(
            f"the control period {period_s:g} s is not a whole number of {dt_s:g} s plant steps"
        )
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise BoundError(f"the duration must be a positive number of seconds, got {duration_s}")
    if not (math.isfinite(settle_s) and settle_s >= 0):
        raise BoundError(f"the settling time must be 0 s or more, got {settle_s}")
    if round(duration_s / period_s, 6) < 1.0:
        raise BoundError(
            f"the duration {duration_s:g} s is shorter than one control period "
            f"({period_s:g} s): the evaluated window needs at least one command"
        )
    if settle_s + duration_s > max_record_s:
        raise BoundError(
            f"the record of {settle_s:g} s settling + {duration_s:g} s is longer than "
            f"{max_record_s:g} s (BoundParams.max_record_s: about 0.5 kB per "
            f"{dt_s * 1000:g} ms plant step)"
        )


class BoundProblem:
    """A scenario on a plant, with the cost a_w^2 and its gradient over command sequences.

    Args:
        sim: the simulated seat (plant, rheostat, step ``dt_s``, seed of the road).
        excitation: the floor motion.
        duration_s: evaluated window, s (after ``settle_s``).
        settle_s: simulated before the window, s.
        period_s: control period, s (a whole number of plant steps).
        params: smoothing and optimiser settings.
    """

    def __init__(
        self,
        sim: SimSeatParams,
        excitation: ExcitationParams,
        duration_s: float,
        settle_s: float = 5.0,
        period_s: float = 0.01,
        params: BoundParams | None = None,
    ) -> None:
        self.sim = sim
        self.excitation = excitation
        self.params = params or BoundParams()
        dt = float(sim.dt_s)
        _check_record(duration_s, settle_s, period_s, dt, self.params.max_record_s)
        spp = round(period_s / dt)
        self.dt_s = dt
        self.fs_hz = 1.0 / dt
        self.period_s = float(period_s)
        self.steps_per_period = spp
        self.n_periods = math.ceil(round((settle_s + duration_s) / dt, 6) / spp)
        self.n_steps = self.n_periods * spp
        self.w0 = round(settle_s / dt)
        self.w1 = self.w0 + round(duration_s / dt)
        if self.w1 > self.n_steps:
            raise ValueError("window runs past the simulated record")
        self.duration_s = float(duration_s)
        self.settle_s = float(settle_s)
        exc = make_excitation(excitation, dt_s=dt, seed=int(sim.seed))
        _, _, av = exc.next_block(self.n_steps + 1)
        self.av = np.ascontiguousarray(av, dtype=np.float64).copy()
        #: the model's parameter vector: the plant's, without the rectifier drop (see kernels)
        self.p = pack_params(sim)
        self.p[P_VD] = 0.0
        rh = sim.rheostat
        self.r_min = float(rh.r_min_ohm)
        self.r_max = float(rh.r_max_ohm)
        self.deg_per_ohm = float(self.p[P_DEG_PER_OHM])
        self.rate_ohm_s = float(rh.rate_limit_deg_s) / float(rh.deg_per_ohm)
        self.reach_ohm = self.rate_ohm_s * self.period_s
        self.angle0 = min(max(float(rh.initial_angle_deg), 0.0), float(rh.angle_max_deg))
        self.re0 = resistance_of_angle(self.angle0, rh)
        self.integrated = sim.plant == "integrated"
        section = getattr(sim, sim.plant)
        self.friction_n = float(section.f0_n)
        self.friction = section.friction
        #: the friction is Coulomb's, smoothed for the gradient (Dahl and LuGre are not)
        self.smoothed_friction = self.friction_n > 0 and self.friction.model == "coulomb"
        #: friction smoothing in use, m/s (the first of ``params.v_eps_mps`` until optimise)
        self.v_eps = float(self.params.v_eps_mps[0])
        self.ramp = self.params.rheostat_model == "ramp" or (
            self.params.rheostat_model == "auto" and self.reach_ohm < self.r_max - self.r_min
        )
        self.wk = WkOperator(self.w1 - self.w0, self.fs_hz)
        n = self.n_steps
        self._h = np.zeros(n)
        self._v = np.zeros(n)
        self._i = np.zeros(n)
        self._z = np.zeros(n)
        self._ang = np.zeros(n)
        self._re = np.zeros(n)
        self._acc = np.zeros(n)
        self._acc_b = np.zeros(n)
        self._cmd_b = np.zeros(self.n_periods)

    # --- model -----------------------------------------------------------------------------
    def _forward(self, commands_ohm: np.ndarray) -> np.ndarray:
        cmd = np.ascontiguousarray(commands_ohm, dtype=np.float64) * self.deg_per_ohm
        bound_kernels.forward(
            self.integrated,
            self.p,
            self.av,
            cmd,
            self.steps_per_period,
            self.angle0,
            self.ramp,
            self.v_eps,
            self.params.stop_width_m,
            self._h,
            self._v,
            self._i,
            self._z,
            self._ang,
            self._re,
            self._acc,
        )
        return cmd

    def model_aw2(self, commands_ohm: np.ndarray) -> float:
        """a_w^2 of the smoothed model for a command sequence, (m/s^2)^2."""
        self._forward(commands_ohm)
        x = self._acc[self.w0 : self.w1]
        y = self.wk.apply(x - x.mean())
        return float(np.mean(y * y))

    def aw2_and_gradient(self, commands_ohm: np.ndarray) -> tuple[float, np.ndarray]:
        """a_w^2 of the smoothed model and its gradient per command, ((m/s^2)^2, per Ohm)."""
        cmd = self._forward(commands_ohm)
        x = self._acc[self.w0 : self.w1]
        y = self.wk.apply(x - x.mean())
        nw = y.size
        j = float(np.mean(y * y))
        gx = self.wk.adjoint(2.0 * y / nw)
        gx -= gx.mean()  # adjoint of the mean removal (a symmetric projection)
        self._acc_b[:] = 0.0
        self._acc_b[self.w0 : self.w1] = gx
        bound_kernels.adjoint(
            self.integrated,
            self.p,
            self.av,
            cmd,
            self.steps_per_period,
            self.angle0,
            self.ramp,
            self.v_eps,
            self.params.stop_width_m,
            self._h,
            self._v,
            self._i,
            self._z,
            self._ang,
            self._re,
            self._acc_b,
            self._cmd_b,
        )
        return j, self._cmd_b * self.deg_per_ohm

    def rate_penalty(self, commands_ohm: np.ndarray) -> tuple[float, np.ndarray]:
        """sum max(0, |c_k - c_(k-1)| - reach)^2 (Ohm^2) and its gradient (Ohm)."""
        c = np.asarray(commands_ohm, dtype=np.float64)
        d = np.diff(c)
        ex = np.maximum(np.abs(d) - self.reach_ohm, 0.0)
        grad = np.zeros_like(c)
        gd = 2.0 * ex * np.sign(d)
        grad[1:] += gd
        grad[:-1] -= gd
        return float(np.sum(ex * ex)), grad

    def max_rate_excess(self, commands_ohm: np.ndarray) -> float:
        """Largest |c_k - c_(k-1)| beyond the one-period reach, Ohm."""
        d = np.abs(np.diff(np.asarray(commands_ohm, dtype=np.float64)))
        return float(max(np.max(d, initial=0.0) - self.reach_ohm, 0.0))

    def reached_ohm(self, commands_ohm: np.ndarray) -> np.ndarray:
        """The resistance the motor reaches at the end of each period, Ohm (the model's)."""
        self._forward(commands_ohm)
        return self._re[self.steps_per_period - 1 :: self.steps_per_period].copy()

    # --- true plant ---------------------------------------------------------------------------
    def replay(self, commands_ohm: np.ndarray) -> dict[str, np.ndarray]:
        """Run the true plant (:class:`hal.sim.seat.SimulatedSeat`, no smoothing) in virtual
        time, commanding ``commands_ohm[k]`` at the start of period k; return its truth record
        over the evaluated window (``OUT_COLUMNS``)."""
        c = np.asarray(commands_ohm, dtype=np.float64)
        if c.shape != (self.n_periods,):
            raise ValueError(f"expected {self.n_periods} commands, got shape {c.shape}")
        clock = VirtualClock()
        exc = make_excitation(self.excitation, dt_s=self.dt_s, seed=int(self.sim.seed))
        seat = SimulatedSeat(self.sim, exc, clock, record_truth=True)
        seat.open()
        try:
            for k in range(self.n_periods):
                clock.sleep_until(k * self.period_s)
                seat.command_angle(float(c[k]) * self.deg_per_ohm)
            clock.sleep_until(self.n_periods * self.period_s)
            seat.sync()
            truth = seat.truth_record()
        finally:
            seat.close()
        # row 0 is plant time 0; row s + 1 is the state after step s
        return {k: v[self.w0 + 1 : self.w1 + 1] for k, v in truth.items()}

    def true_aw(self, commands_ohm: np.ndarray) -> float:
        """a_w of the true plant's seat over the window, m/s^2 (as the evaluation takes it)."""
        w = self.replay(commands_ohm)
        return a_w(w["zs_acc"], self.fs_hz)

    def constant(self, re_ohm: float) -> np.ndarray:
        """A command sequence holding ``re_ohm``."""
        return np.full(self.n_periods, float(re_ohm))

    # --- optimisation -----------------------------------------------------------------------
    def optimise(self, x0: np.ndarray, name: str, progress: Progress = None) -> Start:
        """L-BFGS-B from ``x0`` (Ohm per period); the end replayed on the true plant."""
        from scipy.optimize import minimize

        t0 = time.perf_counter()
        bp = self.params
        x = np.clip(np.asarray(x0, dtype=np.float64), self.r_min, self.r_max)
        start_ohm = float(x[0])
        stages = bp.v_eps_mps if self.smoothed_friction else bp.v_eps_mps[:1]
        count = [0]
        iterations = 0
        message = ""
        for v_eps in stages:
            self.v_eps = float(v_eps)
            j_ref = self.model_aw2(x)
            if not j_ref > 0:
                raise BoundError("the start's a_w is zero (a still floor?): nothing to optimise")

            def fun(x: np.ndarray, j_ref: float = j_ref) -> tuple[float, np.ndarray]:
                count[0] += 1
                j, g = self.aw2_and_gradient(x)
                pen, gp = self.rate_penalty(x)
                return j / j_ref + bp.rate_penalty * pen, g / j_ref + bp.rate_penalty * gp

            def callback(xk: np.ndarray) -> None:
                if progress is not None and count[0] % 50 == 0:
                    progress(f"  {name}: {count[0]} evaluations, {time.perf_counter() - t0:.0f} s")

            with _one_blas_thread():
                res = minimize(
                    fun,
                    x,
                    jac=True,
                    method="L-BFGS-B",
                    bounds=[(self.r_min, self.r_max)] * self.n_periods,
                    callback=callback,
                    options={
                        "maxiter": bp.maxiter,
                        "maxfun": 2 * bp.maxiter,
                        "maxcor": bp.maxcor,
                        "ftol": bp.ftol,
                        "gtol": bp.gtol,
                    },
                )
            x = np.clip(res.x, self.r_min, self.r_max)
            iterations += int(res.nit)
            message = str(res.message)
        model = math.sqrt(self.model_aw2(x))
        true = self.true_aw(x)
        return Start(
            name=name,
            start_ohm=start_ohm,
            commands_ohm=x,
            model_aw=model,
            true_aw=true,
            iterations=iterations,
            evaluations=count[0],
            message=message if len(stages) == 1 else f"{len(stages)} friction stages; {message}",
            max_rate_excess_ohm=self.max_rate_excess(x),
            wall_s=time.perf_counter() - t0,
        )

    def best_fixed(self) -> tuple[float, float, list[tuple[float, float]]]:
        """The constant resistance with the lowest true a_w (the search of
        :func:`regenctl.studies.evaluation.compare.find_best_fixed`, on :meth:`true_aw`):
        (Ohm, a_w m/s^2, every resistance tried with its a_w)."""
        from regenctl.studies.evaluation.compare import find_best_fixed

        best = find_best_fixed(lambda re: self.true_aw(self.constant(re)), self.r_min, self.r_max)
        return best.re_ohm, best.fw_rms, best.tried


def compute_bound(
    sim: SimSeatParams,
    excitation: ExcitationParams,
    duration_s: float,
    settle_s: float = 5.0,
    period_s: float = 0.01,
    params: BoundParams | None = None,
    starts: tuple[str, ...] = ("best-fixed", "mid-range"),
    progress: Progress = None,
) -> BoundResult:
    """The comfort bound of ``sim`` on ``excitation`` (see the module docstring).

    Args:
        sim: the simulated seat (its plant, rheostat and road seed).
        excitation: the floor motion.
        duration_s: evaluated window, s; ``settle_s`` simulated before it.
        period_s: control period (one command each), s.
        params: smoothing and optimiser settings.
        starts: ``best-fixed``, ``mid-range`` or ``constant:X`` (Ohm), one optimisation each.
        progress: called with a line now and then.
    """
    t0 = time.perf_counter()
    prob = BoundProblem(sim, excitation, duration_s, settle_s, period_s, params)

    def say(text: str) -> None:
        if progress is not None:
            progress(text)

    for name in starts:
        if name not in ("best-fixed", "mid-range") and not name.startswith("constant:"):
            raise BoundError(f"unknown start {name!r}: best-fixed, mid-range or constant:X")
    re_fix, aw_fix, tried = prob.best_fixed()
    say(f"best fixed {re_fix:.2f} Ohm: a_w {aw_fix:.4f} m/s^2 ({time.perf_counter() - t0:.1f} s)")
    results: list[Start] = []
    for name in starts:
        if name == "best-fixed":
            r0 = re_fix
        elif name == "mid-range":
            r0 = 0.5 * (prob.r_min + prob.r_max)
        elif name.startswith("constant:"):
            r0 = float(name.split(":", 1)[1])
        else:
            raise BoundError(f"unknown start {name!r}: best-fixed, mid-range or constant:X")
        s = prob.optimise(prob.constant(r0), name, progress)
        say(
            f"start {name}: true a_w {s.true_aw:.4f} (model {s.model_aw:.4f}) m/s^2, "
            f"{s.iterations} iterations, {s.wall_s:.1f} s"
        )
        results.append(s)
    best = min(results, key=lambda s: s.true_aw)
    if best.true_aw < aw_fix:
        bound_aw, source, seq = best.true_aw, f"start {best.name}", best.commands_ohm
    else:
        bound_aw, source = aw_fix, "the best fixed resistance (no start beat it)"
        seq = prob.constant(re_fix)
    return BoundResult(
        plant=sim.plant,
        friction_n=prob.friction_n,
        friction=prob.friction.describe(prob.friction_n),
        rate_limit_ohm_s=prob.rate_ohm_s,
        period_s=prob.period_s,
        duration_s=prob.duration_s,
        settle_s=prob.settle_s,
        best_fixed_ohm=re_fix,
        best_fixed_aw=aw_fix,
        bound_aw=bound_aw,
        starts=results,
        wall_s=time.perf_counter() - t0,
        best_fixed_tried=tried,
        bound_from=source,
        re_ohm=prob.reached_ohm(seq),
    )


# --- evaluate --bound ----------------------------------------------------------------------------
def captured_pct(aw: float, best_fixed_aw: float, bound_aw: float) -> float:
    """A law's gain over best fixed as a share of the bound's gain, %: (aw - best) / (bound -
    best) * 100 (100 = reaches the bound, 0 = no better than best fixed, negative = worse).
    NaN where the bound gains nothing over best fixed."""
    gain = bound_aw - best_fixed_aw
    if not (abs(gain) > 1e-12 * best_fixed_aw):
        return math.nan
    return (aw - best_fixed_aw) / gain * 100.0 + 0.0  # + 0.0: no "-0 %"


def add_to_comparison(
    comparison: Any,
    cfg: Any,
    excitation: ExcitationParams,
    params: BoundParams | None = None,
    progress: Progress = None,
) -> BoundResult:
    """Add the bound to a :class:`regenctl.studies.evaluation.compare.Comparison` (``regenctl
    evaluate
    --bound``): a ``bound`` run (every Table 3 figure, from the replay of the bound's sequence
    on the true plant) and one line per controller giving its gain over best fixed as a share
    of the bound's ("captures N % of the achievable"). Best fixed is the comparison's
    ``best-fixed`` run when it has one, else the bound's own search."""
    from regenctl.studies.evaluation.compare import Run, decimated_traces
    from regenctl.studies.evaluation.iso2631 import ride_metrics
    from regenctl.studies.evaluation.report import BEST_FIXED
    from regenctl.studies.evaluation.runs import run_metrics

    sim = cfg.hal.sim
    res = compute_bound(
        sim,
        excitation,
        comparison.duration_s,
        comparison.settle_s,
        float(cfg.period_s),
        params,
        progress=progress,
    )
    prob = BoundProblem(
        sim, excitation, comparison.duration_s, comparison.settle_s, float(cfg.period_s), params
    )
    best_start = min(res.starts, key=lambda s: s.true_aw)
    seq = (
        best_start.commands_ohm
        if best_start.true_aw < res.best_fixed_aw
        else prob.constant(res.best_fixed_ohm)
    )
    w = prob.replay(seq)
    metrics: dict[str, float] = dict(ride_metrics(w["zs_acc"], w["zv_acc"], prob.fs_hz))
    metrics.update(run_metrics(w))
    engaged = (w["endstop_force"] != 0.0).astype(np.int8)
    metrics["end_stop_hits"] = float(np.count_nonzero(np.diff(engaged) > 0) + engaged[0])
    metrics["missed_deadlines"] = 0.0
    metrics["fail_safe_cycles"] = 0.0
    metrics["wall_s"] = res.wall_s
    comparison.runs["bound"] = Run(
        controller="bound",
        law="bound",  # not a law: a precomputed sequence (Comparison.labels knows it)
        metrics=metrics,
        traces=decimated_traces(w, max(1, round(prob.fs_hz / 250.0))),
    )
    if BEST_FIXED in comparison.runs:
        bf = float(comparison.runs[BEST_FIXED].metrics["fw_rms"])
    else:
        bf = res.best_fixed_aw
    lines = [
        f"bound: FW-RMS {res.bound_aw:.4f} m/s^2, {(res.bound_aw - bf) / bf * 100:+.2f} % against "
        f"best fixed {bf:.4f} (clairvoyant optimum of the resistance sequence; starts agree "
        f"within {res.starts_spread_pct:.2f} %, {res.wall_s:.0f} s)"
    ]
    shares: dict[str, float] = {}
    for c, run in comparison.runs.items():
        if c == "bound":
            continue
        pct = captured_pct(float(run.metrics["fw_rms"]), bf, res.bound_aw)
        shares[c] = pct
        text = f"{pct:.0f} %" if math.isfinite(pct) else "n/a"
        lines.append(f"  {c}: captures {text} of the achievable")
    comparison.notes.extend(lines)
    comparison.extra["bound"] = {**res.to_dict(), "captures_pct": shares, "best_fixed_fw_rms": bf}
    return res


def check_evaluate_record(
    cfg: Any,
    excitation: ExcitationParams,
    duration_s: float | None,
    settle_s: float | None = None,
    params: BoundParams | None = None,
) -> None:
    """BoundError now when the bound cannot be computed for the record ``regenctl evaluate``
    would take (``duration_s`` / ``settle_s`` None: the evaluation's defaults), before any
    simulation runs."""
    from regenctl.studies.evaluation import compare

    settle = compare.default_settle_s(excitation) if settle_s is None else float(settle_s)
    if duration_s is None:
        duration_s = compare.natural_duration_s(cfg, excitation)
    bp = params or BoundParams()
    _check_record(
        float(duration_s), settle, float(cfg.period_s), float(cfg.hal.sim.dt_s), bp.max_record_s
    )


def evaluate_with_bound(
    cfg: Any,
    excitation: ExcitationParams,
    controllers: Any = None,
    duration_s: float | None = None,
    progress: Progress = None,
    params: BoundParams | None = None,
    **kwargs: Any,
) -> Any:
    """``regenctl evaluate --bound``: :func:`regenctl.studies.evaluation.compare.evaluate` of
    ``controllers`` (its default set when None; ``kwargs`` passed on), then the bound added to
    the comparison (:func:`add_to_comparison`). Returns the
    :class:`~regenctl.studies.evaluation.compare.Comparison`."""
    from regenctl.studies.evaluation import compare
    from regenctl.studies.evaluation.report import DEFAULT_CONTROLLERS

    check_evaluate_record(cfg, excitation, duration_s, kwargs.get("settle_s"), params)
    names = DEFAULT_CONTROLLERS if controllers is None else controllers
    result = compare.evaluate(cfg, excitation, names, duration_s, progress=progress, **kwargs)
    add_to_comparison(result, cfg, excitation, params, progress)
    return result


def sim_for(
    sim: SimSeatParams,
    plant: str | None = None,
    seed: int | None = None,
    no_friction: bool = False,
    rate_limit_deg_s: float | None = None,
) -> SimSeatParams:
    """``sim`` with the plant, seed, friction (off: f0 = 0 and the Coulomb model, so no LuGre
    viscous term either) and rheostat rate limit replaced."""
    import dataclasses

    changes: dict[str, Any] = {}
    if plant is not None:
        changes["plant"] = plant
    if seed is not None:
        changes["seed"] = int(seed)
    sim = dataclasses.replace(sim, **changes) if changes else sim
    if no_friction:
        section = getattr(sim, sim.plant)
        section = dataclasses.replace(section, f0_n=0.0, friction=FrictionParams())
        sim = dataclasses.replace(sim, **{sim.plant: section})
    if rate_limit_deg_s is not None:
        rh = dataclasses.replace(sim.rheostat, rate_limit_deg_s=float(rate_limit_deg_s))
        sim = dataclasses.replace(sim, rheostat=rh)
    return sim
