"""Sensor model and fault injection of the simulated seat.

Each channel of :data:`hal.base.CHANNELS` reads one column of the plant's internal-rate output
rows (a ring buffer, so a delay is a look-back of whole internal steps):

    reading = quantise(true(t - delay) + bias + noise),  noise ~ N(0, noise_std^2)

saturated at the measuring range, where the channel reports ``Health.OUT_OF_RANGE``. Noise and
dropout draws come from a ``numpy.random.Generator`` seeded with ``SimSeatParams.seed``, drawn in
blocks, one row per read: the same seed and the same sequence of reads give the same readings.

Faults (:class:`hal.sim.params.ChannelFaultParams`), active on the plant clock during
[start_s, start_s + duration_s):

* ``freeze``: the value stays at the last reading delivered before the fault; ``STALE``.
* ``dropout``: a fraction ``dropout_rate`` of reads is lost; a lost read repeats the last
  delivered value, ``STALE``; the others are normal readings.
* ``nan``: NaN, ``INVALID``.
* ``out_of_range``: 10% of the span beyond the upper range end (inf for an unbounded range),
  ``OUT_OF_RANGE``.

The stuck-rheostat fault lives in the plant kernel (the motor does not move).

The preview channel (:class:`PreviewSensor`, ``hal.sim.preview``) reads the floor velocity ahead
through the same kernel, as a one-channel sensor with a random stream of its own.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hal.base import CHANNELS, Health, Preview
from hal.sim.params import (
    FAULT_MODES,
    ChannelFaultParams,
    ChannelSensorParams,
    FaultsParams,
    PreviewParams,
    SensorsParams,
)
from hal.sim.plant import COL

#: The plant output column each sensor channel measures, in :data:`hal.base.CHANNELS` order.
CHANNEL_COLUMNS: tuple[str, ...] = (
    "h",
    "zs_acc",
    "zv_acc",
    "load_current",
    "load_voltage",
    "angle_deg",
)

# per-channel parameter layout
C_DELAY = 0  # delay in whole internal steps
C_BIAS = 1
C_STD = 2
C_QUANTUM = 3
C_LO = 4
C_HI = 5
C_MODE = 6  # index into FAULT_MODES
C_START = 7
C_END = 8
C_DROP = 9
N_C = 10

M_NONE, M_FREEZE, M_DROPOUT, M_NAN, M_OOR = range(len(FAULT_MODES))

#: Reads per block of pre-drawn random numbers.
NOISE_BLOCK = 4096
#: Base of the health key: key = sum(code_c * HEALTH_BASE**c).
HEALTH_BASE = 8


@njit(cache=True)
def sense(
    out: np.ndarray,
    last_row: int,
    cp: np.ndarray,
    cols: np.ndarray,
    noise: np.ndarray,
    uni: np.ndarray,
    ctr: np.ndarray,
    held: np.ndarray,
    t: float,
    vals: np.ndarray,
) -> None:
    """Read every channel once at plant time ``t`` (row ``last_row`` holds the newest step).

    Writes the readings to ``vals[:n]`` and the health key sum(code_c * 8**c) to ``vals[n]``.
    ``ctr[0]`` is the row of ``noise``/``uni`` to use; it is advanced by one.
    """
    rows = out.shape[0]
    nch = cols.shape[0]
    pos = ctr[0]
    key = 0.0
    weight = 1.0
    for c in range(nch):
        r = last_row - int(cp[c, C_DELAY])
        if r < 0:
            r = 0
        x = out[r % rows, cols[c]]
        val = x + cp[c, C_BIAS] + cp[c, C_STD] * noise[pos, c]
        q = cp[c, C_QUANTUM]
        if q > 0.0:
            val = math.floor(val / q + 0.5) * q
        lo = cp[c, C_LO]
        hi = cp[c, C_HI]
        code = 0
        if not math.isfinite(val):
            code = 3
        elif val < lo:
            val = lo
            code = 2
        elif val > hi:
            val = hi
            code = 2
        mode = int(cp[c, C_MODE])
        if mode != M_NONE and cp[c, C_START] <= t < cp[c, C_END]:
            if mode == M_FREEZE:
                val = held[c]
                code = 1
            elif mode == M_DROPOUT:
                if uni[pos, c] < cp[c, C_DROP]:
                    val = held[c]
                    code = 1
                else:
                    held[c] = val
            elif mode == M_NAN:
                val = math.nan
                code = 3
            else:
                span = hi - lo
                val = hi + 0.1 * span if math.isfinite(span) else math.inf
                code = 2
        else:
            held[c] = val
        vals[c] = val
        key += code * weight
        weight *= HEALTH_BASE
    vals[nch] = key
    ctr[0] = pos + 1


def _channel_row(s: ChannelSensorParams, f: ChannelFaultParams, dt_s: float) -> list[float]:
    row = [0.0] * N_C
    row[C_DELAY] = float(round(s.delay_s / dt_s))
    row[C_BIAS] = s.bias
    row[C_STD] = s.noise_std
    row[C_QUANTUM] = s.quantum
    row[C_LO] = s.range_lo
    row[C_HI] = s.range_hi
    row[C_MODE] = float(FAULT_MODES.index(f.mode))
    row[C_START] = f.start_s
    row[C_END] = f.start_s + f.duration_s
    row[C_DROP] = f.dropout_rate
    return row


class SensorModel:
    """Delay, bias, noise, quantisation, range and faults of every channel.

    Args:
        sensors: per-channel sensor parameters.
        faults: per-channel faults (the rheostat fault is handled by the plant).
        dt_s: the plant's internal step, s (delays are rounded to whole steps).
        seed: seed of the noise and dropout streams.
    """

    def __init__(
        self, sensors: SensorsParams, faults: FaultsParams, dt_s: float, seed: int
    ) -> None:
        self.cp = np.array(
            [_channel_row(getattr(sensors, ch), getattr(faults, ch), dt_s) for ch in CHANNELS]
        )
        self.cols = np.array([COL[name] for name in CHANNEL_COLUMNS], dtype=np.int64)
        self.max_delay_steps = int(self.cp[:, C_DELAY].max())
        self._seed = seed
        self._n = len(CHANNELS)
        self.vals = np.zeros(self._n + 1)
        self.held = np.zeros(self._n)
        self.ctr = np.zeros(1, dtype=np.int64)
        self._health_cache: dict[float, tuple[Health, ...]] = {}
        self.reset(np.zeros(len(COL)))

    def reset(self, initial_row: np.ndarray) -> None:
        """Restart the random streams and hold the true values of ``initial_row`` (+ bias)."""
        self._rng = np.random.Generator(np.random.PCG64(self._seed))
        self._refill()
        self.held[:] = initial_row[self.cols] + self.cp[:, C_BIAS]

    def _refill(self) -> None:
        self.noise = self._rng.standard_normal((NOISE_BLOCK, self._n))
        self.uni = self._rng.random((NOISE_BLOCK, self._n))
        self.ctr[0] = 0

    def health_of(self, key: float) -> tuple[Health, ...]:
        """The per-channel health tuple encoded by ``key`` (cached)."""
        health = self._health_cache.get(key)
        if health is None:
            k = int(key)
            codes = []
            for _ in range(self._n):
                codes.append(Health(k % HEALTH_BASE))
                k //= HEALTH_BASE
            health = tuple(codes)
            self._health_cache[key] = health
        return health

    def read(
        self, out: np.ndarray, last_row: int, t_plant_s: float
    ) -> tuple[list[float], tuple[Health, ...]]:
        """Readings (``CHANNELS`` order, plain floats) and their health at plant time ``t``."""
        if self.ctr[0] >= NOISE_BLOCK:
            self._refill()
        sense(
            out,
            last_row,
            self.cp,
            self.cols,
            self.noise,
            self.uni,
            self.ctr,
            self.held,
            t_plant_s,
            self.vals,
        )
        v = self.vals.tolist()
        return v, self.health_of(v[self._n])


#: Spawn key of the preview channel's random stream (the other channels use the bare seed).
PREVIEW_STREAM = 16


class PreviewSensor:
    """The simulated preview channel: noise, bias, quantisation, range and faults on the true
    floor velocity ``lead_steps`` plant steps ahead (:class:`hal.sim.params.PreviewParams`).

    The same kernel as the other channels (:func:`sense`, one channel), its random stream
    spawned from the seat's seed with :data:`PREVIEW_STREAM`: the same seed and reads give the
    same previews, and the other channels' readings do not depend on whether it is on.

    Args:
        params: the channel's settings (``hal.sim.preview``).
        faults: its fault (``hal.sim.faults.preview``).
        dt_s: the plant step, s (the lead is rounded to whole steps).
        seed: the seat's seed.
    """

    def __init__(
        self, params: PreviewParams, faults: ChannelFaultParams, dt_s: float, seed: int
    ) -> None:
        self.lead_steps = round(params.lead_s / dt_s)
        self.lead_s = self.lead_steps * dt_s
        self.cp = np.array([_channel_row(params.sensor(), faults, dt_s)])
        self.cols = np.zeros(1, dtype=np.int64)
        self._seed = np.random.SeedSequence(seed, spawn_key=(PREVIEW_STREAM,))
        self._true = np.zeros((1, 1))
        self.vals = np.zeros(2)
        self.held = np.zeros(1)
        self.ctr = np.zeros(1, dtype=np.int64)
        self.reset(0.0)

    def reset(self, initial_mps: float) -> None:
        """Restart the random stream and hold ``initial_mps`` (+ bias) for a freeze at t = 0."""
        self._rng = np.random.Generator(np.random.PCG64(self._seed))
        self._refill()
        self.held[0] = initial_mps + self.cp[0, C_BIAS]

    def _refill(self) -> None:
        self.noise = self._rng.standard_normal((NOISE_BLOCK, 1))
        self.uni = self._rng.random((NOISE_BLOCK, 1))
        self.ctr[0] = 0

    def read(self, true_mps: float, t_plant_s: float) -> Preview:
        """The preview read at plant time ``t_plant_s`` of the true floor velocity ahead."""
        if self.ctr[0] >= NOISE_BLOCK:
            self._refill()
        self._true[0, 0] = true_mps
        sense(
            self._true,
            0,
            self.cp,
            self.cols,
            self.noise,
            self.uni,
            self.ctr,
            self.held,
            t_plant_s,
            self.vals,
        )
        return Preview(float(self.vals[0]), self.lead_s, Health(int(self.vals[1])))
