"""Floor excitations for the simulated seat: the cabin floor motion zv, zv', zv''.

The seat model (Eq. 13 of Ning et al. 2018, and the integrated model Eq. 1-10) is driven by the
cabin floor displacement zv and velocity zv'; the base accelerometer reads zv''. An
:class:`Excitation` hands out all three, sample by sample on the plant's step ``dt_s``, in blocks::

    exc = make_excitation(ExcitationParams(kind="sweep"), dt_s=1e-3, seed=1)
    zv, zv_dot, zv_ddot = exc.next_block(10)      # the next 10 ms

Kinds (the paper's tests, section 5):

- ``sine``: z = A w(t) sin(2 pi f t), with an optional raised-cosine fade-in w(t).
- ``sweep``: linear chirp z = A sin(phi), phi = 2 pi (f0 t + (f1 - f0) t^2 / (2 T)) (Fig. 15).
- ``bump``: a raised-cosine bump of height H and length L passed at speed V (Fig. 19).
- ``random``: an ISO 8608 road (class A..H, speed V) seen through a quarter-car "cabin" filter
  (Fig. 20-22, Table 3).
- ``replay``: a recorded floor displacement or acceleration read from a CSV file.

Every kind gives zv' and zv'' consistently with zv: analytically (sine, sweep, bump), from the
state of one exactly discretised linear system (random), or as exact derivatives / integrals of
one spline (replay). Nothing is differentiated numerically sample by sample.

Blocks are cut from chunks of :data:`CHUNK_SAMPLES` samples generated at once (vectorised, or one
compiled loop for the random road), so a call costs about a microsecond; chunk boundaries sit at
fixed sample indices, so any sequence of block sizes gives exactly the same samples. Returned
arrays are read-only views. Past its natural duration (:attr:`Excitation.duration_s`), a sweep,
bump or replay holds the floor still at its end displacement with zero velocity and acceleration.
"""

from __future__ import annotations

import abc
import csv
import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hal.base import HalInitError
from hal.params import check
from hal.sim.params import (  # the parameter dataclasses live with the other sim params
    ISO8608_GD_N0,
    ISO8608_N0,
    KINDS,
    BumpParams,
    ExcitationParams,
    RandomRoadParams,
    ReplayParams,
    SineParams,
    SweepParams,
)

#: Samples generated per internal chunk (4.096 s at the usual 1 ms step).
CHUNK_SAMPLES = 4096


Block = tuple[np.ndarray, np.ndarray, np.ndarray]


# --- the interface --------------------------------------------------------------------------
class Excitation(abc.ABC):
    """A floor motion sampled at t = k * dt_s, k = 0, 1, 2, ...

    Attributes:
        name: the kind ("sine", "sweep", "bump", "random", "replay").
        dt_s: sample step, s.
        duration_s: natural length, s, or None when endless. Past it the floor holds still at
            its end displacement (zero velocity and acceleration); no error is raised.
    """

    name: str
    dt_s: float
    duration_s: float | None

    def __init__(self, name: str, dt_s: float, duration_s: float | None) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
        self.name = name
        self.dt_s = float(dt_s)
        self.duration_s = duration_s
        self._z = self._v = self._a = np.empty(0)
        self._i = 0  # read position in the current buffer
        self._len = 0  # length of the current buffer
        self._buf_k0 = 0  # sample index of the buffer's first sample
        self._next_chunk_k = 0  # sample index of the next chunk to generate

    def next_block(self, n: int) -> Block:
        """zv (m), zv' (m/s), zv'' (m/s^2) at the next n samples, as read-only float64 views.

        Blocks are contiguous: k calls with n give exactly the samples of one call with k * n.
        """
        i = self._i
        j = i + n
        if j <= self._len and n >= 0:
            self._i = j
            return self._z[i:j], self._v[i:j], self._a[i:j]
        return self._refill(n)

    def reset(self) -> None:
        """Back to t = 0; the same samples (same seed) follow."""
        self._z = self._v = self._a = np.empty(0)
        self._i = self._len = self._buf_k0 = self._next_chunk_k = 0
        self._restart()

    @property
    def time_s(self) -> float:
        """Time of the next sample to be handed out, s."""
        return (self._buf_k0 + self._i) * self.dt_s

    def _refill(self, n: int) -> Block:
        if n < 0:
            raise ValueError(f"block length must be >= 0, got {n}")
        i = self._i
        zs, vs, as_ = [self._z[i:]], [self._v[i:]], [self._a[i:]]
        have = self._len - i
        while have < n or have == 0:
            z, v, a = self._generate(self._next_chunk_k, CHUNK_SAMPLES)
            self._next_chunk_k += CHUNK_SAMPLES
            zs.append(z)
            vs.append(v)
            as_.append(a)
            have += CHUNK_SAMPLES
        self._buf_k0 += i
        self._z, self._v, self._a = (np.concatenate(p) for p in (zs, vs, as_))
        for arr in (self._z, self._v, self._a):
            arr.flags.writeable = False
        self._len = have
        self._i = n
        return self._z[:n], self._v[:n], self._a[:n]

    def _times(self, k0: int, m: int) -> np.ndarray:
        return np.arange(k0, k0 + m, dtype=np.float64) * self.dt_s

    @abc.abstractmethod
    def _generate(self, k0: int, m: int) -> Block:
        """zv, zv', zv'' at sample indices k0 .. k0 + m - 1 (called with increasing k0)."""

    def _restart(self) -> None:  # noqa: B027 - optional hook, most kinds keep no state
        """Reset internal state (random generators, filter states) to t = 0."""


def _raised_cosine(t: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ramp w(t) = (1 - cos(pi t / length)) / 2 on [0, length], 0 before and 1 after.

    Returns w, w' (1/s), w'' (1/s^2). w and w' are continuous; w'' steps at both ends.
    """
    if length <= 0.0:
        one = np.ones_like(t)
        return one, np.zeros_like(t), np.zeros_like(t)
    inside = (t > 0.0) & (t < length)
    c = math.pi / length
    x = c * np.clip(t, 0.0, length)
    w = np.where(t >= length, 1.0, np.where(inside, 0.5 * (1.0 - np.cos(x)), 0.0))
    w1 = np.where(inside, 0.5 * c * np.sin(x), 0.0)
    w2 = np.where(inside, 0.5 * c * c * np.cos(x), 0.0)
    return w, w1, w2


def _modulate(
    amp: float,
    env: tuple[np.ndarray, np.ndarray, np.ndarray],
    car: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> Block:
    """z = amp * w * s with exact first and second derivatives (product rule)."""
    w, w1, w2 = env
    s, s1, s2 = car
    return amp * w * s, amp * (w1 * s + w * s1), amp * (w2 * s + 2.0 * w1 * s1 + w * s2)


class SineExcitation(Excitation):
    """z = A w(t) sin(2 pi f t), w a raised-cosine fade-in over ``fade_in_periods`` periods.

    With a whole number of fade-in periods, zv, zv' and zv'' are all continuous (zv'' = 0 at
    t = 0 and at the end of the fade). Endless.
    """

    def __init__(self, p: SineParams, dt_s: float) -> None:
        super().__init__("sine", dt_s, None)
        self.params = p
        self._omega = 2.0 * math.pi * p.freq_hz
        self._fade_s = p.fade_in_periods / p.freq_hz

    def _generate(self, k0: int, m: int) -> Block:
        t = self._times(k0, m)
        w = self._omega
        s, c = np.sin(w * t), np.cos(w * t)
        return _modulate(
            self.params.amplitude_m, _raised_cosine(t, self._fade_s), (s, w * c, -w * w * s)
        )


class SweepExcitation(Excitation):
    """Linear chirp z = A w(t) sin(phi), phi = 2 pi (f0 t + (f1 - f0) t^2 / (2 T)), 0 <= t <= T.

    phi' = 2 pi (f0 + (f1 - f0) t / T) (instantaneous frequency f0 -> f1), phi'' = 2 pi
    (f1 - f0) / T; zv' = A phi' cos(phi), zv'' = A (phi'' cos(phi) - phi'^2 sin(phi)) when
    w = 1. w(t) is 1 unless ``fade_s`` > 0 (raised-cosine taper at both ends). With the bare
    chirp the floor starts with velocity 2 pi f0 A, as in the paper's simulation. Past T the
    floor holds z(T) still.
    """

    def __init__(self, p: SweepParams, dt_s: float) -> None:
        super().__init__("sweep", dt_s, p.duration_s)
        self.params = p

    def _generate(self, k0: int, m: int) -> Block:
        p = self.params
        big_t = p.duration_s
        t_raw = self._times(k0, m)
        after = t_raw > big_t
        t = np.minimum(t_raw, big_t)
        k = (p.f1_hz - p.f0_hz) / big_t
        phi = 2.0 * math.pi * (p.f0_hz * t + 0.5 * k * t * t)
        d1 = 2.0 * math.pi * (p.f0_hz + k * t)
        d2 = 2.0 * math.pi * k
        s, c = np.sin(phi), np.cos(phi)
        carrier = (s, d1 * c, d2 * c - d1 * d1 * s)
        fade = min(p.fade_s, 0.5 * big_t)
        w_in = _raised_cosine(t, fade)
        w_out = _raised_cosine(big_t - t, fade)
        env = (
            w_in[0] * w_out[0],
            w_in[1] * w_out[0] - w_in[0] * w_out[1],
            w_in[2] * w_out[0] - 2.0 * w_in[1] * w_out[1] + w_in[0] * w_out[2],
        )
        z, v, a = _modulate(p.amplitude_m, env, carrier)
        v[after] = 0.0
        a[after] = 0.0
        return z, v, a


class BumpExcitation(Excitation):
    """Raised-cosine bump z = H/2 (1 - cos(2 pi (t - t0) / tau)) for t0 <= t <= t0 + tau.

    tau = L / V is the passage time (V from ``speed_kmh`` / 3.6, m/s); zv' = H pi / tau
    sin(.), zv'' = 2 H (pi / tau)^2 cos(.). The floor is still before and after (zv'' steps by
    2 H (pi / tau)^2 at both ends, inherent to this bump shape). Natural duration
    t0 + tau + ``tail_s``.
    """

    def __init__(self, p: BumpParams, dt_s: float) -> None:
        self.passage_s = p.length_m / (p.speed_kmh / 3.6)
        super().__init__("bump", dt_s, p.start_s + self.passage_s + p.tail_s)
        self.params = p

    def _generate(self, k0: int, m: int) -> Block:
        p = self.params
        tau = self.passage_s
        t = self._times(k0, m) - p.start_s
        on = (t >= 0.0) & (t <= tau)
        x = 2.0 * math.pi * np.clip(t, 0.0, tau) / tau
        wb = 2.0 * math.pi / tau
        h = 0.5 * p.height_m
        z = np.where(on, h * (1.0 - np.cos(x)), 0.0)
        v = np.where(on, h * wb * np.sin(x), 0.0)
        a = np.where(on, h * wb * wb * np.cos(x), 0.0)
        return z, v, a


# --- random road ----------------------------------------------------------------------------
def _lti_run_py(
    ad: np.ndarray, bd: np.ndarray, c: np.ndarray, x: np.ndarray, w: np.ndarray, y: np.ndarray
) -> None:
    """y[:, k] = C x_k; x_{k+1} = Ad x_k + Bd w_k (x updated in place)."""
    nx = x.shape[0]
    ny = c.shape[0]
    xn = np.empty(nx)
    for k in range(w.shape[0]):
        for r in range(ny):
            acc = 0.0
            for i in range(nx):
                acc += c[r, i] * x[i]
            y[r, k] = acc
        for i in range(nx):
            acc = bd[i] * w[k]
            for j in range(nx):
                acc += ad[i, j] * x[j]
            xn[i] = acc
        for i in range(nx):
            x[i] = xn[i]


_LTI_RUN: Callable[..., None] | None = None


def _lti_run() -> Callable[..., None]:
    """The state recursion compiled with numba on first use (keeps ``import`` light)."""
    global _LTI_RUN
    if _LTI_RUN is None:
        from numba import njit

        _LTI_RUN = njit(cache=True)(_lti_run_py)
    return _LTI_RUN


class RandomRoadExcitation(Excitation):
    """ISO 8608 road elevation r(t) at speed V, through a cabin filter to the floor zv.

    Road (method: shaped white noise, chosen because it streams without end and gives the
    elevation's derivatives from its state). ISO 8608 gives the one-sided displacement PSD
    Gd(n) = Gd(n0) (n / n0)^-2, n0 = 0.1 cycles/m. At speed V the temporal PSD is
    G(f) = Gd(n0) n0^2 V / f^2 (f = n V). It is realised as white noise (one-sided PSD
    S_w = (2 pi n0)^2 Gd(n0) V) through

        R(s) / W(s) = 1 / (s + wc) * wh^2 / (s^2 + sqrt(2) wh s + wh^2),

    wc = 2 pi n_c V (low cut, so the elevation does not wander without bound) and wh =
    2 pi n_h V (2nd-order Butterworth: the tyre envelopes wavelengths shorter than about
    1 / n_h; this also makes r twice differentiable). Between 0.05 and 2 cycles/m (defaults
    n_c = 0.01, n_h = 5) the model departs from the ISO line by less than 0.2 dB.

    Cabin ``quarter_car``: sprung mass ms (the floor) on spring ks and damper cs over an
    unsprung mass mu on tyre stiffness kt, road input at the tyre:
    zv / r = mu wt^2 P / (mu (s^2 + wt^2)(s^2 + P) + s^2 P), P = 2 zeta wb s + wb^2, wb^2 =
    ks / ms, wt^2 = kt / mu, mu = mu / ms. zv'' comes from the suspension force, not from a
    derivative. Cabin ``none``: zv = r (a road-following platform; its zv'' is dominated by
    the envelope band, so it is not a cab-floor level).

    Discretisation: the noise is held constant over each step (ZOH, variance S_w / (2 dt)) and
    the whole chain is discretised exactly with the matrix exponential, so the three outputs
    are exact samples of one continuous trajectory and its derivatives. The ZOH droop,
    sinc^2(f dt), is below 0.15 dB up to f = 0.1 / dt. The chain starts at rest at t = 0; the
    floor acceleration is stationary after about 1 / (zeta wb) s, the elevation after about
    1 / wc s. ``scale`` multiplies every output. Endless.
    """

    def __init__(self, p: RandomRoadParams, dt_s: float, seed: int) -> None:
        super().__init__("random", dt_s, None)
        self.params = p
        self.seed = int(seed)
        self.speed_mps = p.speed_kmh / 3.6
        a, b, c = self.continuous_model(p)
        self._a_c, self._b_c, self._c_c = a, b, c
        from scipy.linalg import expm

        nx = a.shape[0]
        big = np.zeros((nx + 1, nx + 1))
        big[:nx, :nx] = a * dt_s
        big[:nx, nx] = b * dt_s
        e = expm(big)
        self._ad = np.ascontiguousarray(e[:nx, :nx])
        self._bd = np.ascontiguousarray(e[:nx, nx])
        self._c = np.ascontiguousarray(c * p.scale)
        s_w = (2.0 * math.pi * ISO8608_N0) ** 2 * ISO8608_GD_N0[p.iso_class] * self.speed_mps
        self._sigma = math.sqrt(s_w / (2.0 * dt_s))
        self._kernel = _lti_run()
        self._restart()

    @staticmethod
    def continuous_model(p: RandomRoadParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C) of the road + cabin chain driven by unit white noise; C gives zv, zv', zv''.

        States: r, r', r'' (road), then zu, zu', zs, zs' for the quarter car.
        """
        v = p.speed_kmh / 3.6
        wc = 2.0 * math.pi * p.low_cut_cpm * v
        wh = 2.0 * math.pi * p.envelope_cpm * v
        # (s + wc)(s^2 + sqrt2 wh s + wh^2) = s^3 + a2 s^2 + a1 s + a0
        a2 = wc + math.sqrt(2.0) * wh
        a1 = math.sqrt(2.0) * wh * wc + wh * wh
        a0 = wc * wh * wh
        road = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-a0, -a1, -a2]])
        if p.cabin == "none":
            b = np.array([0.0, 0.0, wh * wh])
            return road, b, np.eye(3)
        wb = 2.0 * math.pi * p.body_freq_hz
        wt = 2.0 * math.pi * p.wheel_freq_hz
        mu = p.mass_ratio
        kb, cb = wb * wb, 2.0 * p.body_damping * wb  # per unit sprung mass
        a = np.zeros((7, 7))
        a[:3, :3] = road
        # zu'' = wt^2 (r - zu) - (kb (zu - zs) + cb (zu' - zs')) / mu
        a[3, 4] = 1.0
        a[4, 0] = wt * wt
        a[4, 3] = -wt * wt - kb / mu
        a[4, 4] = -cb / mu
        a[4, 5] = kb / mu
        a[4, 6] = cb / mu
        # zs'' = kb (zu - zs) + cb (zu' - zs')
        a[5, 6] = 1.0
        a[6, 3] = kb
        a[6, 4] = cb
        a[6, 5] = -kb
        a[6, 6] = -cb
        b = np.zeros(7)
        b[2] = wh * wh
        c = np.zeros((3, 7))
        c[0, 5] = 1.0
        c[1, 6] = 1.0
        c[2] = a[6]
        return a, b, c

    def cabin_transfer(self, f_hz: np.ndarray | float) -> np.ndarray:
        """Designed floor / road displacement transfer zv / r at f_hz (complex; 1 for none)."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=np.float64))
        a, b, c = self._a_c, self._b_c, self._c_c
        road_c = np.zeros(a.shape[0])
        road_c[0] = 1.0
        out = np.empty(f.shape, dtype=np.complex128)
        eye = np.eye(a.shape[0])
        for i, fi in enumerate(f):
            x = np.linalg.solve(2j * math.pi * fi * eye - a, b)
            out[i] = (c[0] @ x) / (road_c @ x)
        return out

    def floor_psd(self, f_hz: np.ndarray, derivative: int = 0) -> np.ndarray:
        """Designed one-sided PSD of zv (0), zv' (1) or zv'' (2) at f_hz (continuous model).

        Units m^2/Hz, (m/s)^2/Hz, (m/s^2)^2/Hz; includes ``scale``. For calibration: e.g.
        the ISO 2631-1 weighted floor RMS is sqrt(integral of |Wk|^2 floor_psd(f, 2) df).
        """
        f = np.asarray(f_hz, dtype=np.float64)
        a, b, c = self._a_c, self._b_c, self._c_c
        s_w = (2.0 * math.pi * ISO8608_N0) ** 2 * ISO8608_GD_N0[self.params.iso_class]
        s_w *= self.speed_mps
        eye = np.eye(a.shape[0])
        h = np.array(
            [c[derivative] @ np.linalg.solve(2j * math.pi * fi * eye - a, b) for fi in f.ravel()]
        ).reshape(f.shape)
        return s_w * self.params.scale**2 * np.abs(h) ** 2

    def _restart(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._x = np.zeros(self._ad.shape[0])

    def _generate(self, k0: int, m: int) -> Block:
        w = self._rng.standard_normal(m) * self._sigma
        y = np.empty((3, m))
        self._kernel(self._ad, self._bd, self._c, self._x, w, y)
        return y[0], y[1], y[2]


# --- replay ---------------------------------------------------------------------------------
#: Longest replay record accepted, s: it is resampled to the plant step and held in memory
#: (about 80 bytes per sample at 1 kHz: 300 MB for an hour).
MAX_REPLAY_S = 3600.0
#: Largest replay file read, bytes.
MAX_REPLAY_BYTES = 500_000_000
#: Largest magnitude accepted for each quantity (SI): beyond is corrupt data, not a floor.
REPLAY_LIMITS = {"time": 1e9, "displacement": 100.0, "acceleration": 1000.0}
#: A step between time stamps longer than this many median steps (and than
#: :data:`MAX_REPLAY_GAP_S`) is a gap in the record: interpolating across it would invent motion.
MAX_REPLAY_GAP_STEPS = 10.0
MAX_REPLAY_GAP_S = 0.1


class ReplayError(HalInitError, ValueError):
    """A replay file cannot be used (missing, malformed, bad column, bad values)."""


class ReplayExcitation(Excitation):
    """A recorded floor motion, resampled to dt_s; t = 0 is the file's first time stamp.

    Resampling: a cubic interpolating spline through the file's samples, evaluated on the
    grid t_first + k dt_s up to the last time stamp.

    Displacement files: the resampled zv is low-passed with a zero-phase 4th-order Butterworth
    (``smooth_hz``, forward and backward so there is no delay; odd padding of 3 / smooth_hz s),
    then a quintic interpolating spline through it gives zv, zv', zv'' as exact derivatives of
    one smooth curve.

    Acceleration files: the resampled acceleration's least-squares line (sensor offset and
    linear drift) is removed; optionally (``drift_cut_hz`` > 0) a zero-phase Butterworth
    high-pass (2nd order, forward and backward, even padding of 3 / drift_cut_hz s) removes
    slow wander, at the price of edge transients lasting about 1 / drift_cut_hz at both ends. A
    cubic spline through the result is integrated exactly twice, and the least-squares cubic
    p(t) of that double integral (the unknown initial displacement and velocity, and what is
    left of the drift) is removed consistently: zv = integral2 - p, zv' = integral1 - p',
    zv'' = acceleration - p''. zv(0) and zv'(0) need not be zero (the record starts in motion).

    Past the record's end the floor holds its last displacement still.
    """

    def __init__(self, p: ReplayParams, dt_s: float) -> None:
        t, values, quantity = self.read_csv(p)
        self.quantity = quantity
        grid = t[0] + np.arange(math.floor((t[-1] - t[0]) / dt_s + 1e-9) + 1) * dt_s
        super().__init__("replay", dt_s, float(grid[-1] - t[0]))
        self.params = p
        self.source_path = p.path
        from scipy.interpolate import CubicSpline, make_interp_spline
        from scipy.signal import butter, detrend, sosfiltfilt

        fs = 1.0 / dt_s
        x = CubicSpline(t, values)(grid) if len(t) >= 4 else np.interp(grid, t, values)
        tg = grid - t[0]
        if quantity == "displacement":
            if p.smooth_hz > 0.0 and len(x) > 27 and p.smooth_hz < 0.5 * fs:
                sos = butter(4, p.smooth_hz, "lowpass", fs=fs, output="sos")
                x = sosfiltfilt(sos, x, padlen=min(len(x) - 1, int(3.0 * fs / p.smooth_hz)))
            spl = make_interp_spline(tg, x, k=5) if len(x) > 5 else None
            if spl is None:
                z, v, a = x, np.zeros_like(x), np.zeros_like(x)
            else:
                z, v, a = spl(tg), spl(tg, 1), spl(tg, 2)
        else:
            x = detrend(x) if len(x) > 1 else x - x
            if p.drift_cut_hz > 0.0 and len(x) > 15 and p.drift_cut_hz < 0.5 * fs:
                sos = butter(2, p.drift_cut_hz, "highpass", fs=fs, output="sos")
                pad = min(len(x) - 1, int(3.0 * fs / p.drift_cut_hz))
                x = sosfiltfilt(sos, x, padtype="even", padlen=pad)
            if len(x) > 3:
                acc = make_interp_spline(tg, x, k=3)
                z = acc.antiderivative(2)(tg)
                base = np.polynomial.Polynomial.fit(tg, z, 3)
                z = z - base(tg)
                v = acc.antiderivative(1)(tg) - base.deriv(1)(tg)
                a = acc(tg) - base.deriv(2)(tg)
            else:
                z, v, a = np.zeros_like(x), np.zeros_like(x), x
        self._rec = (np.asarray(z, float), np.asarray(v, float), np.asarray(a, float))

    @staticmethod
    def read_csv(p: ReplayParams) -> tuple[np.ndarray, np.ndarray, str]:
        """Read (time s, values, quantity) from ``p.path``; checks every documented condition.

        Raises:
            ReplayError: missing file, not a regular file (a directory, FIFO or device), larger
                than :data:`MAX_REPLAY_BYTES`, no header, missing column, too few rows,
                non-numeric or NaN cell, a repeated header, a value beyond
                :data:`REPLAY_LIMITS`, non-monotonic time, a gap in time (see
                :data:`MAX_REPLAY_GAP_STEPS`), a span longer than :data:`MAX_REPLAY_S`.
        """
        import io

        from hal.files import FileRefused, open_regular

        path = Path(p.path)
        if not p.path:
            raise ReplayError("replay: no file given (expected replay:<path.csv>)")
        try:  # a bounded read: a FIFO or device refused at once, the size checked first
            with (
                open_regular(str(path), MAX_REPLAY_BYTES, "replay record") as raw,
                io.TextIOWrapper(raw, encoding="utf-8", newline="") as fh,
            ):
                rows = list(csv.reader(fh))
        except FileRefused as exc:
            raise ReplayError(f"replay: {exc}") from None
        except UnicodeDecodeError as exc:
            raise ReplayError(f"replay: {path}: not UTF-8 text (byte {exc.start})") from None
        except csv.Error as exc:
            raise ReplayError(f"replay: {path}: not a CSV file: {exc}") from None
        if not rows:
            raise ReplayError(f"replay: {path}: empty file (expected a header row)")
        header = [h.strip() for h in rows[0]]
        want = {"displacement": p.displacement_column, "acceleration": p.acceleration_column}
        quantity = p.quantity
        if quantity == "auto":
            quantity = "displacement" if p.displacement_column in header else "acceleration"
        for col in (p.time_column, want[quantity]):
            if col not in header:
                raise ReplayError(
                    f"replay: {path}: no column {col!r} (header: {', '.join(header)}); "
                    f"expected {p.time_column!r} and {p.displacement_column!r} (displacement, "
                    f"m) or {p.acceleration_column!r} (acceleration, m/s^2)"
                )
        it, iv = header.index(p.time_column), header.index(want[quantity])
        data = np.empty((len(rows) - 1, 2))
        limits = (REPLAY_LIMITS["time"], REPLAY_LIMITS[quantity])
        for r, row in enumerate(rows[1:]):
            if [c.strip() for c in row] == header:
                raise ReplayError(
                    f"replay: {path}: line {r + 2}: repeated header (two records joined?)"
                )
            for j, (idx, col) in enumerate(((it, p.time_column), (iv, want[quantity]))):
                try:
                    val = float(row[idx])
                except (IndexError, ValueError):
                    val = math.nan
                if not math.isfinite(val):
                    cell = row[idx] if idx < len(row) else "<missing>"
                    raise ReplayError(
                        f"replay: {path}: line {r + 2}: column {col!r}: {cell[:40]!r} is not a "
                        "finite number"
                    )
                if abs(val) > limits[j]:
                    raise ReplayError(
                        f"replay: {path}: line {r + 2}: column {col!r}: {val:g} is out of "
                        f"range (|x| <= {limits[j]:g} {'s' if j == 0 else quantity + ' SI'})"
                    )
                data[r, j] = val
        if data.shape[0] < 2:
            raise ReplayError(f"replay: {path}: needs at least 2 data rows, has {data.shape[0]}")
        t = data[:, 0]
        bad = np.flatnonzero(np.diff(t) <= 0.0)
        if bad.size:
            r = int(bad[0]) + 1
            raise ReplayError(
                f"replay: {path}: time is not strictly increasing at line {r + 2} "
                f"({t[r - 1]!r} then {t[r]!r})"
            )
        span = float(t[-1] - t[0])
        if span > MAX_REPLAY_S:
            raise ReplayError(
                f"replay: {path}: the record spans {span:g} s, more than {MAX_REPLAY_S:g} s "
                "(it is resampled to the plant step in memory); split it"
            )
        steps = np.diff(t)
        median = float(np.median(steps))
        gap = int(np.argmax(steps))
        if steps[gap] > max(MAX_REPLAY_GAP_STEPS * median, MAX_REPLAY_GAP_S):
            raise ReplayError(
                f"replay: {path}: a gap of {steps[gap]:g} s in time at line {gap + 3} (the "
                f"median step is {median:g} s): the record is not continuous"
            )
        return t, data[:, 1], quantity

    def _generate(self, k0: int, m: int) -> Block:
        z, v, a = self._rec
        n = len(z)
        idx = np.arange(k0, k0 + m)
        inside = idx < n
        idx = np.minimum(idx, n - 1)
        return z[idx], np.where(inside, v[idx], 0.0), np.where(inside, a[idx], 0.0)


# --- factory and command line ---------------------------------------------------------------
def make_excitation(params: ExcitationParams, dt_s: float, seed: int) -> Excitation:
    """Build the excitation ``params.kind`` with the plant's step dt_s (s) and a seed.

    The seed matters for ``random`` only. Parameters are checked against their bounds.

    Raises:
        ValueError: a parameter out of bounds, a bad kind or dt_s.
        ReplayError: a replay file problem.
    """
    check(params)
    kind = params.kind
    if kind == "sine":
        return SineExcitation(params.sine, dt_s)
    if kind == "sweep":
        return SweepExcitation(params.sweep, dt_s)
    if kind == "bump":
        return BumpExcitation(params.bump, dt_s)
    if kind == "random":
        return RandomRoadExcitation(params.random, dt_s, seed)
    return ReplayExcitation(params.replay, dt_s)


_FORM = (
    "expected <kind>[:key=value,...] with kind one of sine, sweep, bump, random, replay "
    "(e.g. sine:freq_hz=2,amplitude_m=0.01 or random:iso_class=D,speed_kmh=60), "
    "or replay:<path.csv>[,key=value,...]"
)


def _convert(text: str, current: Any) -> Any:
    if isinstance(current, bool):
        low = text.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{text!r} is not a boolean")
    if isinstance(current, int):
        return int(text)
    if isinstance(current, float):
        return float(text)
    return text.strip()


def parse_scenario(text: str, base: ExcitationParams | None = None) -> ExcitationParams:
    """Parse a command-line scenario such as ``sweep``, ``sine:freq_hz=2`` or ``replay:f.csv``.

    Overrides start from ``base`` (defaults when None); the kind is set to the one named.

    Raises:
        ValueError: unknown kind or key, unconvertible or out-of-bounds value; the message
            shows the expected form and the valid keys.
    """
    base = base if base is not None else ExcitationParams()
    kind, _, rest = text.strip().partition(":")
    kind = kind.strip()
    if kind not in KINDS:
        raise ValueError(f"bad scenario {text!r}: unknown kind {kind!r}; {_FORM}")
    sub = getattr(base, kind)
    fields = {f.name: f for f in dataclasses.fields(sub)}
    keys = ", ".join(fields)
    changes: dict[str, Any] = {}
    items = [s for s in rest.split(",")] if rest.strip() else []
    for n, item in enumerate(items):
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq and kind == "replay" and n == 0:
            key, value = "path", item.strip()
        elif not eq or not key:
            raise ValueError(
                f"bad scenario {text!r}: {item!r} is not key=value; {_FORM}; keys for "
                f"{kind}: {keys}"
            )
        if key not in fields:
            raise ValueError(
                f"bad scenario {text!r}: unknown key {key!r} for {kind}; valid keys: {keys}; "
                f"{_FORM}"
            )
        try:
            changes[key] = _convert(value, getattr(sub, key))
        except ValueError as exc:
            raise ValueError(
                f"bad scenario {text!r}: {key}={value!r}: {exc}; valid keys for {kind}: {keys}"
            ) from None
    try:
        new_sub = check(dataclasses.replace(sub, **changes), kind)
    except ValueError as exc:
        raise ValueError(f"bad scenario {text!r}: {exc}; valid keys for {kind}: {keys}") from None
    return dataclasses.replace(base, kind=kind, **{kind: new_sub})
