"""The faults the loop detects itself, each a small object with ``update(...)`` and ``reset()``.

A detector knows nothing of logging or of the fail-safe: it turns what one cycle saw into "is
the fault there now", and the loop (:mod:`regenctl.runtime.loop.control_loop`) reports it and
decides what it means. Each is off while its threshold is 0 (:class:`FaultDetection`), and costs
a cycle one call and a few comparisons: they run 100 times a second on the control thread.

* :class:`FrozenSensor`: a channel reporting OK whose value has not changed by a single bit for
  ``stuck_cycles`` cycles (a stuck-at sensor: noise alone moves a live one).
* :class:`RheostatTracking`: the healthy measured rheostat angle stays more than
  ``tracking_tol_deg`` outside the last two commands, without turning towards them by more than
  that a cycle, for ``tracking_cycles`` cycles (a motor stuck or stalled).
* :class:`OverrunStorm`: ``storm_overruns`` or more overrun cycles (work finished after the next
  deadline, or periods skipped) among the last ``storm_window`` cycles.
"""

from __future__ import annotations

from typing import NamedTuple

from hal.base import CHANNELS, Sample

_NAN = float("nan")
_N = len(CHANNELS)


class FaultDetection(NamedTuple):
    """Thresholds of the faults the loop detects itself (0 switches a detection off).

    Attributes:
        stuck_cycles: a channel reporting OK with a bit-identical value for this many cycles
            is frozen (0: off).
        tracking_tol_deg: largest healthy |measured - previous commanded| rheostat angle, deg
            (0: off).
        tracking_cycles: cycles the angle error must last to be a rheostat fault.
        storm_window: cycles over which overruns are counted (0: off).
        storm_overruns: overrun cycles within the window that make a storm.
    """

    stuck_cycles: int = 0
    tracking_tol_deg: float = 0.0
    tracking_cycles: int = 5
    storm_window: int = 0
    storm_overruns: int = 10


class FrozenSensor:
    """Bit-identical values on a channel that reports OK, ``stuck_cycles`` cycles in a row.

    ``update(sample)`` returns the bit mask of the frozen channels (bit i = ``CHANNELS[i]``).
    """

    __slots__ = ("_counting", "_last", "_same", "stuck_cycles")

    def __init__(self, stuck_cycles: int = 0) -> None:
        self.stuck_cycles = stuck_cycles
        self._last: tuple[float, ...] = (_NAN,) * _N
        self._same = [0] * _N
        self._counting = False  # some channel repeated its value last cycle

    def update(self, sample: Sample) -> int:
        """The channels frozen after this sample (0 while the detection is off)."""
        stuck = self.stuck_cycles
        if not stuck:
            return 0
        last = self._last
        vals = (
            d := sample.deflection_m,
            s := sample.seat_acc_mps2,
            b := sample.base_acc_mps2,
            c := sample.current_a,
            v := sample.voltage_v,
            a := sample.rheostat_angle_deg,
        )
        self._last = vals
        if not self._counting and (
            d != last[0]
            and s != last[1]
            and b != last[2]
            and c != last[3]
            and v != last[4]
            and a != last[5]
        ):
            return 0  # every value moved and nothing was counting: the usual cycle
        health = sample.health
        same = self._same
        frozen = 0
        counting = False
        for i in range(_N):
            if vals[i] == last[i] and not health[i]:
                n = same[i] = same[i] + 1
                counting = True
                if n >= stuck:
                    frozen |= 1 << i
            else:
                same[i] = 0
        self._counting = counting
        return frozen

    def reset(self) -> None:
        """Count afresh (a new threshold); the last values are kept, so a channel that repeats
        its value counts from its next sample."""
        self._same = [0] * _N
        self._counting = False


class RheostatTracking:
    """A healthy measured angle outside the last two commands by more than ``tol_deg`` and not
    moving towards them by more than ``tol_deg`` a cycle, ``cycles`` cycles in a row: a motor
    stuck or stalled.

    Outside the last two, not the last one: a reply or status frame read in this cycle may show
    where the motor was before the last command took effect (serial, CAN: one period). Moving
    towards them counts as following: a motor that turns at its rate limit on a ramp the
    controller rate-limits to the same rate never catches up with a command that reached it
    late, and stays more than a period behind for as long as the ramp lasts (the two-process
    bench: 7 such episodes in 6000 cycles on a quiet machine, every one a motor turning 13-15
    deg a cycle towards the command). A motor that does not turn, turns away, or turns slower
    than ``tol_deg`` a cycle (300 deg/s at 3 deg and 100 Hz; the rheostat's is 1500) is
    counted. Once the fault is on, only the last command counts (it clears when the motor is
    really there or turning towards it, and cannot flap on a changing command). The loop tells
    it every command that went out (:meth:`commanded`) and every write that failed
    (:meth:`write_failed`: the motor may be anywhere, nothing is checked until the next command
    went out).
    """

    __slots__ = ("_bad", "_meas", "cycles", "last_deg", "prev_deg", "tol_deg")

    def __init__(self, tol_deg: float = 0.0, cycles: int = 5) -> None:
        self.tol_deg = tol_deg
        self.cycles = cycles
        self.last_deg = _NAN  # the angle commanded last cycle (NaN: none, or its write failed)
        self.prev_deg = _NAN  # the one before
        self._bad = 0
        self._meas = _NAN  # the healthy measured angle of the last check (NaN: none)

    def update(self, angle_deg: float, healthy: bool) -> bool:
        """True when the motor has not followed for ``cycles`` cycles (False while off)."""
        tol = self.tol_deg
        last = self.last_deg
        before = self._meas
        self._meas = angle_deg if healthy else _NAN
        if not (tol and healthy and last == last):
            self._bad = 0
            return False
        lo = hi = last
        prev = self.prev_deg
        if prev == prev and self._bad < self.cycles:  # [lo, hi] spans both commands
            if prev < last:
                lo = prev
            else:
                hi = prev
        if angle_deg < lo - tol:
            turning = angle_deg - before > tol  # False when there is no angle before (NaN)
        elif angle_deg > hi + tol:
            turning = before - angle_deg > tol
        else:
            self._bad = 0
            return False
        if turning:
            self._bad = 0
            return False
        self._bad += 1
        return self._bad >= self.cycles

    def commanded(self, angle_deg: float) -> None:
        """The command ``angle_deg`` went out this cycle."""
        self.prev_deg = self.last_deg
        self.last_deg = angle_deg

    def write_failed(self) -> None:
        """The command of this cycle failed: where the motor is, is unknown."""
        self.prev_deg = self.last_deg = _NAN

    def reset(self) -> None:
        """Forget the error count (a cycle without a sample, or a new threshold)."""
        self._bad = 0


class OverrunStorm:
    """``overruns`` or more overrun cycles among the last ``window`` (a ring of 0/1).

    ``update(overran)`` once per cycle; :attr:`active` is True while the storm lasts and
    :attr:`count` is the overruns in the window.
    """

    __slots__ = ("_i", "_ring", "active", "count", "overruns", "window")

    def __init__(self, window: int = 0, overruns: int = 10) -> None:
        self.window = window
        self.overruns = overruns
        self._ring = bytearray(max(1, window))
        self._i = 0
        self.count = 0
        self.active = False

    def update(self, overran: bool) -> bool:
        """Count this cycle; True while a storm is active (False while off)."""
        if not self.window:
            return False
        o = 1 if overran else 0
        ring = self._ring
        i = self._i
        self.count += o - ring[i]
        ring[i] = o
        self._i = i + 1 if i + 1 < self.window else 0
        self.active = self.count >= self.overruns
        return self.active

    def reset(self) -> None:
        """An empty window, no storm."""
        self._ring = bytearray(max(1, self.window))
        self._i = 0
        self.count = 0
        self.active = False
