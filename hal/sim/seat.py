"""The simulated seat: plant + rheostat motor + sensors + faults behind the HAL interfaces.

``SimulatedSeat`` is a :class:`hal.base.SensorSource` and a :class:`hal.base.RheostatDrive`.
Its plant runs at a fixed internal step ``dt_s`` on its own clock, whose 0 is ``clock.now()`` at
:meth:`SimulatedSeat.open`. Every :meth:`~SimulatedSeat.read` and
:meth:`~SimulatedSeat.command_angle` first advances the plant by the whole internal steps that
fit up to ``clock.now()`` (the remainder is carried), so in wall time the plant catches up after
a stall and in virtual time it follows the virtual clock exactly.

The floor motion comes from a :class:`hal.sim.excitation.Excitation` at the same step, fetched in
blocks ahead of use (it does not depend on the seat); its sample ``j`` is the floor at plant time
``j * dt_s``. Because it is known ahead, the seat can give the preview channel
(``hal.sim.preview``, :class:`hal.base.Preview`): each read's floor velocity ``lead_s`` after the
read's time, through :class:`hal.sim.sensors.PreviewSensor` (noise, faults).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from hal.base import Clock, HalIOError, RheostatDrive, Sample, SensorSource
from hal.sim.params import SimSeatParams
from hal.sim.plant import (
    N_OUT,
    OUT_COLUMNS,
    S_CMD,
    S_HITS,
    initial_row,
    kernel_for,
    new_state,
    pack_params,
)
from hal.sim.sensors import PreviewSensor, SensorModel

if TYPE_CHECKING:
    from hal.sim.excitation import Excitation

#: Floor samples fetched from the excitation per block.
EXCITATION_BLOCK = 1000
#: Rows added to the truth record when it is full (at least; it doubles).
RECORD_CHUNK = 65536
#: Rows per block handed to a truth sink (:meth:`SimulatedSeat.stream_truth`): 1.2 MB.
STREAM_BLOCK = 8192
#: Fraction of a step forgiven when counting whole steps up to now (absorbs the rounding of a
#: virtual clock advanced by 0.01 s many times; 1 us at a 1 ms step).
_STEP_EPS = 1e-3


class SeatTruth(NamedTuple):
    """True plant outputs after the latest internal step (SI units, see ``OUT_COLUMNS``)."""

    t: float
    zs: float
    zs_dot: float
    zs_acc: float
    zv: float
    zv_dot: float
    zv_acc: float
    h: float
    h_dot: float
    omega: float
    i: float
    load_current: float
    load_voltage: float
    power: float
    re_ohm: float
    angle_deg: float
    endstop_force: float
    susp_force: float
    friction_force: float


if SeatTruth._fields != OUT_COLUMNS:
    raise ImportError("SeatTruth fields out of step with hal.sim.plant.OUT_COLUMNS")


class SimulatedSeat(SensorSource, RheostatDrive):
    """A simulated seat suspension (plant, rheostat motor, sensors, faults).

    Args:
        params: the seat's parameters.
        excitation: floor motion at the step ``params.dt_s``.
        clock: the clock the plant follows (``VirtualClock`` or ``WallClock``).
        record_truth: keep every internal step's true outputs for :meth:`truth_record`
            (1 kHz data for ISO 2631 evaluation; about 150 kB per simulated second, so 2 GB
            for 4 simulated hours). For long runs, :meth:`stream_truth` hands the rows to a
            sink in blocks instead, and memory stays flat.
    """

    def __init__(
        self,
        params: SimSeatParams,
        excitation: Excitation,
        clock: Clock,
        record_truth: bool = False,
    ) -> None:
        if not math.isclose(excitation.dt_s, params.dt_s, rel_tol=1e-9, abs_tol=0.0):
            raise ValueError(
                f"excitation step {excitation.dt_s} s differs from the plant step {params.dt_s} s"
            )
        self.params = params
        self._excitation = excitation
        self._clock = clock
        self._record = record_truth
        self._dt = params.dt_s
        self._inv_dt = 1.0 / params.dt_s
        self._kernel = kernel_for(params.plant)
        self._p = pack_params(params)
        self._sensors = SensorModel(params.sensors, params.faults, params.dt_s, params.seed)
        pv = params.preview
        self._preview = (
            PreviewSensor(pv, params.faults.preview, params.dt_s, params.seed)
            if pv.enabled
            else None
        )
        self._lead = self._preview.lead_steps if self._preview is not None else 0
        ring = 64
        while ring < self._sensors.max_delay_steps + 2:
            ring *= 2
        self._ring_rows = ring
        self._angle_max = params.rheostat.angle_max_deg
        self._open = False
        self._t_open = 0.0
        self._steps = 0
        self._state = new_state(params)
        self._out = np.zeros((ring, N_OUT))
        self._zv = self._vv = self._av = np.zeros(0)
        self._ex_pos = 0
        self._ex_n = 0
        self._sink: Callable[[np.ndarray], None] | None = None
        self._sink_rows = STREAM_BLOCK
        self._sent = 0  # next step index (row) not yet handed to the sink

    def stream_truth(
        self, sink: Callable[[np.ndarray], None] | None, block_rows: int = STREAM_BLOCK
    ) -> None:
        """Hand the true record to ``sink`` in blocks instead of keeping it (bounded memory).

        ``sink(rows)`` receives consecutive blocks of at most ``block_rows`` rows (a float64
        array of shape ``(n, len(OUT_COLUMNS))``, columns as ``OUT_COLUMNS``, row 0 of the first
        block = plant time 0), each exactly once, in order; the last block is handed over by
        :meth:`flush_truth` (called by :meth:`close`). The seat keeps a ring of
        ``2 * block_rows`` rows, whatever the run's length. Needs ``record_truth=True``; call it
        before :meth:`open`. ``None`` returns to keeping the whole record.
        """
        if not self._record:
            raise RuntimeError("stream_truth() needs SimulatedSeat(record_truth=True)")
        if self._open:
            raise RuntimeError("stream_truth() must be called before open()")
        if block_rows < 1:
            raise ValueError(f"block_rows must be >= 1, got {block_rows}")
        self._sink = sink
        self._sink_rows = int(block_rows)

    def flush_truth(self) -> None:
        """Hand the rows not yet given to the truth sink over now (nothing without a sink)."""
        if self._sink is None:
            return
        cap = self._out.shape[0]
        while self._sent <= self._steps:
            stop = min(self._steps + 1, self._sent + self._sink_rows)
            idx = np.arange(self._sent, stop) % cap
            block = self._out[idx]
            self._sent = stop
            self._sink(block)

    # --- lifecycle --------------------------------------------------------------------------
    def open(self) -> None:
        """Start the plant at rest at its equilibrium, plant time 0 = ``clock.now()``.

        Idempotent while open (the seat is both the sensor source and the drive); after
        :meth:`close` it starts afresh (the excitation is reset).
        """
        if self._open:
            return
        self._excitation.reset()
        self._steps = 0
        self._zv = self._vv = self._av = np.zeros(0)
        self._ex_n = self._ex_pos = 0
        self._extend(1 + self._lead)
        self._state = new_state(self.params, zv_acc0=float(self._av[0]))
        row0 = initial_row(self.params, self._state, self._zv[0], self._vv[0], self._av[0])
        self._ex_pos = 1
        if self._record and self._sink is not None:
            rows = max(2 * self._sink_rows, 2 * self._ring_rows)
        else:
            rows = RECORD_CHUNK if self._record else self._ring_rows
        self._out = np.zeros((rows, N_OUT))
        self._sent = 0
        self._out[0] = row0
        self._sensors.reset(row0)
        if self._preview is not None:
            self._preview.reset(float(self._vv[self._lead]))
        self._t_open = self._clock.now()
        self._open = True

    def close(self) -> None:
        """Stop; the truth record stays available (or is handed to the sink). Safe to call
        twice."""
        if self._open:
            self.flush_truth()
        self._open = False

    # --- plant ------------------------------------------------------------------------------
    def _extend(self, ahead: int) -> None:
        """Fetch floor blocks until the buffer holds ``ahead`` samples from the read position.

        The buffer keeps the sample before the read position (index ``_ex_pos - 1`` is the
        floor at the newest step, :meth:`read`'s preview of lead 0) and everything after it.
        """
        while self._ex_n - self._ex_pos < ahead:
            zv, vv, av = self._excitation.next_block(EXCITATION_BLOCK)
            n = len(zv)
            if n == 0 or len(vv) != n or len(av) != n:
                # an empty block would make sync() spin forever; unequal ones would misread
                raise HalIOError(
                    f"excitation {type(self._excitation).__name__} gave a block of "
                    f"{len(zv)}/{len(vv)}/{len(av)} samples for {EXCITATION_BLOCK} asked"
                )
            keep = max(self._ex_pos - 1, 0)
            self._zv = np.concatenate((self._zv[keep:], np.asarray(zv, dtype=np.float64)))
            self._vv = np.concatenate((self._vv[keep:], np.asarray(vv, dtype=np.float64)))
            self._av = np.concatenate((self._av[keep:], np.asarray(av, dtype=np.float64)))
            self._ex_pos -= keep
            self._ex_n = len(self._zv)

    def _grow(self, rows_needed: int) -> None:
        cap = self._out.shape[0]
        new = np.zeros((max(2 * cap, rows_needed + RECORD_CHUNK), N_OUT))
        new[: self._steps + 1] = self._out[: self._steps + 1]
        self._out = new

    def sync(self) -> int:
        """Advance the plant by the whole internal steps up to ``clock.now()``; return them."""
        if not self._open:
            raise HalIOError("simulated seat is not open")
        n = int((self._clock.now() - self._t_open) * self._inv_dt + _STEP_EPS) - self._steps
        done = 0
        while n > 0:
            avail = self._ex_n - self._ex_pos
            if avail <= 0:
                self._extend(1)
                avail = self._ex_n - self._ex_pos
            m = n if n < avail else avail
            if self._sink is not None:
                # rows are overwritten in a ring: hand over what the next m steps would
                # overwrite (the sensors' delay ring is far shorter than half the ring)
                half = self._out.shape[0] // 2
                if m > half:
                    m = half
                if self._steps + m - self._sent >= half:
                    self.flush_truth()
            elif self._record and self._steps + m + 1 > self._out.shape[0]:
                self._grow(self._steps + m + 1)
            self._kernel(
                m,
                self._state,
                self._p,
                self._zv,
                self._vv,
                self._av,
                self._ex_pos,
                self._out,
                self._steps + 1,
            )
            self._ex_pos += m
            self._steps += m
            n -= m
            done += m
        return done

    # --- HAL interfaces ---------------------------------------------------------------------
    def read(self) -> Sample:
        """Advance to now and return the sensors' reading of the newest internal step."""
        self.sync()
        t = self._steps * self._dt
        v, health = self._sensors.read(self._out, self._steps, t)
        pv = self._preview
        preview = None
        if pv is not None:
            lead = self._lead
            if self._ex_n - self._ex_pos < lead:
                self._extend(lead)
            preview = pv.read(float(self._vv[self._ex_pos - 1 + lead]), t)
        return Sample(self._t_open + t, v[0], v[1], v[2], v[3], v[4], v[5], health, preview)

    def command_angle(self, angle_deg: float) -> None:
        """Advance to now, then command the rheostat to ``angle_deg`` (clamped to its travel).

        Raises HalIOError for a non-finite command.
        """
        a = float(angle_deg)
        if not math.isfinite(a):
            raise HalIOError(f"rheostat command is not finite: {angle_deg!r}")
        self.sync()
        self._state[S_CMD] = 0.0 if a < 0.0 else (self._angle_max if a > self._angle_max else a)

    # --- inspection -------------------------------------------------------------------------
    @property
    def steps(self) -> int:
        """Internal steps taken since open."""
        return self._steps

    @property
    def plant_time_s(self) -> float:
        """Plant time of the newest step, s (0 at open)."""
        return self._steps * self._dt

    @property
    def t_open_s(self) -> float:
        """``clock.now()`` at open, s."""
        return self._t_open

    @property
    def excitation_duration_s(self) -> float | None:
        """Natural length of the floor excitation, s (None: endless, e.g. a random road)."""
        return self._excitation.duration_s

    @property
    def preview_lead_s(self) -> float | None:
        """The preview channel's lead, s (rounded to plant steps); None when it is off."""
        return self._preview.lead_s if self._preview is not None else None

    @property
    def end_stop_hits(self) -> int:
        """Entries into an end stop since open."""
        return int(self._state[S_HITS])

    @property
    def commanded_angle_deg(self) -> float:
        """The rheostat command in force, deg."""
        return float(self._state[S_CMD])

    @property
    def truth(self) -> SeatTruth:
        """True outputs after the newest internal step (no sensor effects)."""
        return SeatTruth(*self._out[self._steps % self._out.shape[0]].tolist())

    def truth_record(self) -> dict[str, np.ndarray]:
        """Every internal step's true outputs since open (row 0 = plant time 0), as float64
        columns named as ``OUT_COLUMNS``. Needs ``record_truth=True``."""
        if not self._record:
            raise RuntimeError("truth_record() needs SimulatedSeat(record_truth=True)")
        if self._sink is not None:
            raise RuntimeError("the truth record is streamed to a sink (stream_truth)")
        n = self._steps + 1
        return {name: self._out[:n, j].copy() for j, name in enumerate(OUT_COLUMNS)}
