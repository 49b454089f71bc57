"""The fixed-rate control cycle: read -> estimate -> law -> map -> command -> record.

One :class:`ControlLoop` serves every mode: with a :class:`hal.base.WallClock` it is the daemon
(vehicle, bench, laptop), with a :class:`hal.base.VirtualClock` it runs a simulation as fast as the
CPU goes. What is evaluated in seconds is exactly what runs in the vehicle.

Time grid: deadlines are ``t0 + k * period`` (absolute, so no drift accumulates). A cycle that
wakes a whole period or more late skips the missed grid points (counted in ``missed_deadlines``
and in the row's ``missed`` column) and runs once, late; it never bursts to catch up, as
ros2_control's controller manager does. ``cycles + missed_deadlines`` equals the number of grid
periods in the run.

Faults never stop the loop:

* any exception from ``read()`` (or a read that returns no Sample): the controller's fail-safe
  command (the configured fail-safe resistance, rate-limited) goes out in the same cycle;
* a sample whose control channels (deflection, seat and base acceleration) are unhealthy or not
  finite: the controller decides, in the same cycle (a force law fails safe at once, or coasts
  for ``control.estimator.max_coast_s``; a fixed law keeps its resistance);
* any exception from ``command_angle()``: recorded and logged; the rheostat stays where it was,
  and the next cycle commands again;
* an exception inside the controller: fail-safe command.

Detected by the loop itself (:class:`FaultDetection`, off unless configured; each leads to the
fail-safe command in the cycle it is detected, where it threatens control, and clears by itself
when the condition is gone):

* ``rheostat_tracking``: the healthy measured rheostat angle stays more than ``tracking_tol_deg``
  away from the previous command for ``tracking_cycles`` cycles (motor stuck or stalled);
* ``overrun_storm``: ``storm_overruns`` or more overrun cycles (work finished after the next
  deadline, or periods skipped) among the last ``storm_window`` cycles;
* ``frozen_sensor``: a channel reporting OK whose value has not changed by a single bit for
  ``stuck_cycles`` cycles (a stuck-at sensor: noise alone moves a live one); fail-safe for the
  control channels, an event only for current, voltage and rheostat angle;
* ``aux_channel``: current, voltage or rheostat angle unhealthy or not finite (event and count;
  control goes on).

Each kind is logged when it starts, while it lasts and when it clears, at most once every
``fault_log_interval_s`` (see :class:`FaultLog`). Telemetry still gets its row; the row's
``fault`` column holds the first code of :data:`FAULT_NAMES` that applied.

Seams for the daemon (:mod:`regenctl.runtime.service.daemon`), none of which costs the cycle more
than a function call: ``after_cycle(snapshot)`` after every cycle, ``after_stats(stats)`` after
every stats line, :attr:`ControlLoop.snapshot` / :attr:`ControlLoop.stats` (immutable
:class:`LoopSnapshot` / :class:`StatsSnapshot`, replaced by one assignment, readable from any
thread), and :meth:`ControlLoop.apply`, the one path for a live change, at a cycle boundary.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from math import isfinite
from typing import Any, NamedTuple

from hal.base import (
    CHANNEL_INDEX,
    CHANNELS,
    Clock,
    HalIOError,
    Health,
    RheostatDrive,
    Sample,
    SensorSource,
)
from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.telemetry.schema import (
    FAULT_AUX,
    FAULT_CONTROLLER,
    FAULT_FROZEN,
    FAULT_NONE,
    FAULT_OVERRUN,
    FAULT_READ,
    FAULT_RHEOSTAT,
    FAULT_SAMPLE,
    FAULT_WRITE,
)
from regenctl.runtime.telemetry.writer import TelemetryWriter
from regenctl.runtime.timing import DurationStats, window_summary_us

#: Channels the control law needs; any other unhealthy channel is logged but does not stop control.
CONTROL_CHANNELS: tuple[str, ...] = ("deflection", "seat_acc", "base_acc")
_CONTROL_MASK = sum(1 << CHANNEL_INDEX[c] for c in CONTROL_CHANNELS)
_ALL_MASK = (1 << len(CHANNELS)) - 1
_VALUE_FIELDS = (
    ("deflection", "deflection_m"),
    ("seat_acc", "seat_acc_mps2"),
    ("base_acc", "base_acc_mps2"),
    ("current", "current_a"),
    ("voltage", "voltage_v"),
    ("rheostat_angle", "rheostat_angle_deg"),
)

_NAN = float("nan")
_AUX_MASK = _ALL_MASK & ~_CONTROL_MASK
_ANGLE_BIT = 1 << CHANNEL_INDEX["rheostat_angle"]
_ALL_BAD: tuple[Health, ...] = (Health.MISSING,) * len(CHANNELS)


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


class LiveChange(NamedTuple):
    """One live change, applied by the loop thread at a cycle boundary (:meth:`ControlLoop.apply`).

    Any field left None is kept. ``law``, ``fail_safe_ohm``, ``end_stop`` and
    ``rate_limit_deg_s`` go to the
    controller's :meth:`~regenctl.runtime.control.controller.Controller.apply_live`; ``controller``
    replaces the controller whole; ``done`` is called (in the loop thread, after the change) with
    the loop, e.g. to log and to tell systemd the reload is over.
    """

    law: Any = None
    fail_safe_ohm: float | None = None
    end_stop: Any = None
    rate_limit_deg_s: float | None = None
    detection: FaultDetection | None = None
    controller: Any = None
    done: Callable[[Any], None] | None = None


class LoopSnapshot(NamedTuple):
    """The loop's state after one cycle (immutable: read it from any thread).

    Attributes:
        t_s: the cycle's deadline on the loop clock, s.
        cycle: grid index of the cycle.
        cycles: cycles run so far.
        missed_deadlines: grid periods skipped so far.
        overruns: cycles whose work ended after the next deadline, so far.
        fail_safe_cycles: cycles that commanded the fail-safe resistance, so far.
        branch: the mapping branch of the cycle (:class:`~regenctl.runtime.control.mapping.Branch`).
        health: per-channel health codes (:data:`hal.base.CHANNELS` order), ints.
        fault: the row's fault code (:data:`FAULT_NAMES`), 0 when none.
        active_faults: the fault kinds active after the cycle.
        u_n: the law's force, N (NaN when none was asked).
        re_cmd_ohm: resistance wanted, Ohm.
        re_at_angle_ohm: resistance at the commanded angle, Ohm.
        angle_cmd_deg, angle_meas_deg: commanded and measured rheostat angle, deg.
        power_w: harvested power Ue Ie of the cycle, W (NaN when not measured).
        energy_j: harvested energy since the start, the sum of P * period over the cycles, J.
        storm: True while an overrun storm is active.
    """

    t_s: float
    cycle: int
    cycles: int
    missed_deadlines: int
    overruns: int
    fail_safe_cycles: int
    branch: int
    health: tuple[int, ...]
    fault: int
    active_faults: tuple[str, ...]
    u_n: float
    re_cmd_ohm: float
    re_at_angle_ohm: float
    angle_cmd_deg: float
    angle_meas_deg: float
    power_w: float
    energy_j: float
    storm: bool


class StatsSnapshot(NamedTuple):
    """The last stats window (made in the loop thread at each stats line; immutable).

    ``timing`` holds the window percentiles, us, per phase (lateness, read, compute, write,
    record); ``faults`` the count of cycles per fault kind since the start.
    """

    t_s: float
    cycles: int
    missed: int
    overruns: int
    timing: dict[str, dict[str, float]]
    faults: dict[str, int]


def health_mask(sample: Sample) -> int:
    """Bit mask of unhealthy channels (bit i set when ``CHANNELS[i]`` is not OK)."""
    mask = 0
    for i, h in enumerate(sample.health):
        if h:
            mask |= 1 << i
    return mask


def _nonfinite_mask(sample: Sample) -> int:
    """Bits of the channels whose value is NaN or infinite (whatever their health says)."""
    mask = 0
    for channel, attr in _VALUE_FIELDS:
        if not isfinite(getattr(sample, attr)):
            mask |= 1 << CHANNEL_INDEX[channel]
    return mask


def _names(mask: int) -> list[str]:
    """Channel names of the bits set in ``mask``."""
    return [CHANNELS[i] for i in range(len(CHANNELS)) if mask >> i & 1]


class FaultLog:
    """Throttled fault events per kind: at most one log line every ``interval_s``.

    A fault is logged when it starts (``fault``), while it lasts (``fault_ongoing``) and when
    it clears (``fault_cleared``), but never more often than once per ``interval_s`` for the
    same kind, also when it keeps coming and going: starts inside the interval are counted
    and reported with the next line (``episodes_not_logged``). ``counts`` has every cycle.
    """

    def __init__(self, log: Any, interval_s: float) -> None:
        self.log = log
        self.interval_s = interval_s
        self.active: dict[str, dict[str, Any]] = {}
        self.counts: dict[str, int] = {}
        self._last_log: dict[str, float] = {}
        self._not_logged: dict[str, int] = {}

    def _may_log(self, kind: str, now: float) -> bool:
        last = self._last_log.get(kind)
        if last is not None and now - last < self.interval_s:
            return False
        self._last_log[kind] = now
        return self.log is not None

    def raise_(self, kind: str, now: float, **details: Any) -> None:
        """Note that fault ``kind`` happened in this cycle."""
        self.counts[kind] = self.counts.get(kind, 0) + 1
        st = self.active.get(kind)
        if st is None:
            st = self.active[kind] = {"since": now, "n": 1, "logged": False}
            if self._may_log(kind, now):
                st["logged"] = True
                self.log.warning(
                    "fault",
                    fault=kind,
                    t_s=round(now, 4),
                    episodes_not_logged=self._not_logged.pop(kind, 0),
                    **details,
                )
            else:
                self._not_logged[kind] = self._not_logged.get(kind, 0) + 1
            return
        st["n"] += 1
        if self._may_log(kind, now):
            st["logged"] = True
            self.log.warning(
                "fault_ongoing",
                fault=kind,
                t_s=round(now, 4),
                cycles=int(st["n"]),
                for_s=round(now - st["since"], 3),
                episodes_not_logged=self._not_logged.pop(kind, 0),
                **details,
            )

    def clear(self, kind: str, now: float) -> None:
        """Note that fault ``kind`` did not happen in this cycle."""
        st = self.active.pop(kind, None)
        if st is not None and st["logged"] and self.log is not None:
            self.log.info(
                "fault_cleared",
                fault=kind,
                t_s=round(now, 4),
                cycles=int(st["n"]),
                lasted_s=round(now - st["since"], 3),
            )


@dataclass
class LoopResult:
    """What a run did: counts and timing figures."""

    cycles: int = 0
    missed_deadlines: int = 0
    periods: int = 0
    duration_s: float = 0.0
    wall_s: float = 0.0
    faults: dict[str, int] = field(default_factory=dict)
    fail_safe_cycles: int = 0
    overruns: int = 0
    energy_j: float = 0.0
    telemetry_rows: int | None = None
    telemetry_rows_lost: int | None = None
    timing: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def real_time_factor(self) -> float:
        """Run time on the loop's clock divided by wall time."""
        return self.duration_s / self.wall_s if self.wall_s > 0 else math.inf

    def as_dict(self) -> dict[str, Any]:
        return {
            "cycles": self.cycles,
            "missed_deadlines": self.missed_deadlines,
            "periods": self.periods,
            "duration_s": round(self.duration_s, 6),
            "wall_s": round(self.wall_s, 4),
            "real_time_factor": round(self.real_time_factor, 2),
            "faults": dict(self.faults),
            "fail_safe_cycles": self.fail_safe_cycles,
            "overruns": self.overruns,
            "energy_j": round(self.energy_j, 6),
            "telemetry_rows": self.telemetry_rows,
            "telemetry_rows_lost": self.telemetry_rows_lost,
            "timing": self.timing,
        }


class ControlLoop:
    """Runs a :class:`regenctl.runtime.control.controller.Controller` against a HAL at a fixed rate.

    ``progress(done_s, total_s)`` (optional) is called every ``progress_interval_s`` of loop
    time, for long virtual-time runs on a terminal.
    """

    def __init__(
        self,
        sensors: SensorSource,
        rheostat: RheostatDrive,
        controller: Any,
        clock: Clock,
        period_s: float,
        *,
        telemetry: TelemetryWriter | None = None,
        log: Any = None,
        phase_offset_s: float = 0.0,
        fault_log_interval_s: float = 5.0,
        stats_interval_s: float = 1.0,
        progress: Callable[[float, float | None], None] | None = None,
        progress_interval_s: float = 10.0,
        detection: FaultDetection | None = None,
        after_cycle: Callable[[LoopSnapshot], None] | None = None,
        after_stats: Callable[[StatsSnapshot], None] | None = None,
        overrun_log_interval_s: float = 1.0,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        self.sensors = sensors
        self.rheostat = rheostat
        self.controller = controller
        self.clock = clock
        self.period_s = float(period_s)
        self.telemetry = telemetry
        self.log = log
        self.phase_offset_s = float(phase_offset_s) % self.period_s
        self.faults = FaultLog(log, fault_log_interval_s)
        self.stats_interval_s = stats_interval_s
        self.progress = progress
        self.progress_interval_s = progress_interval_s
        window = stats_interval_s > 0
        self.lateness = DurationStats(window)
        self.read_time = DurationStats(window)
        self.compute_time = DurationStats(window)
        self.write_time = DurationStats(window)
        self.record_time = DurationStats(window)
        self.detection = detection or FaultDetection()
        self.after_cycle = after_cycle
        self.after_stats = after_stats
        self.overrun_log_interval_s = overrun_log_interval_s
        #: The state after the last cycle (None before the first); see :class:`LoopSnapshot`.
        self.snapshot: LoopSnapshot | None = None
        #: The last stats window (None before the first stats line).
        self.stats: StatsSnapshot | None = None
        self._stop = False
        self._pending: LiveChange | None = None

    # -- control ---------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Ask the loop to stop after the current cycle (safe from a signal handler)."""
        self._stop = True

    def apply(self, change: LiveChange) -> None:
        """Apply ``change`` at the next cycle boundary, in the loop thread (the one live path).

        Safe from any thread; a second change before the boundary replaces the first, so a
        caller passes the whole new live state, not a delta of a delta.
        """
        self._pending = change

    def swap_controller(self, controller: Any) -> None:
        """Replace the controller at the next cycle boundary (a :class:`LiveChange`)."""
        self.apply(LiveChange(controller=controller))

    def _apply_pending(self) -> Any:
        """Apply the pending :class:`LiveChange`; return the controller to use."""
        change = self._pending
        self._pending = None
        if change is None:
            return self.controller
        if change.controller is not None:
            self.controller = change.controller
        live = (change.law, change.fail_safe_ohm, change.end_stop, change.rate_limit_deg_s)
        if any(x is not None for x in live):
            try:
                self.controller.apply_live(
                    law=change.law,
                    fail_safe_ohm=change.fail_safe_ohm,
                    end_stop=change.end_stop,
                    rate_limit_deg_s=change.rate_limit_deg_s,
                )
            except Exception as exc:  # validated before; still, never stop the loop for it
                if self.log is not None:
                    self.log.error("live_change_failed", error=f"{type(exc).__name__}: {exc}")
                return self.controller
        if change.detection is not None:
            self.detection = change.detection
        if change.done is not None:
            change.done(self)
        return self.controller

    def park(self, timeout_s: float = 0.5, tolerance_deg: float = 1.0) -> bool | None:
        """Leave the rheostat at the fail-safe resistance (on stop, fatal error and close).

        Commands the fail-safe angle at once (the motor's own rate limit applies) and, on a
        wall clock, keeps commanding it every period for up to ``timeout_s`` while watching the
        measured angle (the drive's :meth:`~hal.base.RheostatDrive.feedback`, else the sensors'
        ``rheostat_angle`` channel). Returns True when a healthy measured angle came within
        ``tolerance_deg``, False when the command failed or the angle did not get there in
        time, None when nothing reports the angle or the clock is virtual (no waiting: the
        plant would run on past the evaluated record). Never raises.
        """
        c = self.controller
        target = c.fail_safe_ohm * c.deg_per_ohm
        clock = self.clock
        reached: bool | None = None
        angle = _NAN
        error = ""
        end = clock.now() + timeout_s
        while True:
            try:
                self.rheostat.command_angle(target)
            except Exception as exc:  # report, keep trying until the timeout
                error = f"{type(exc).__name__}: {exc}"
                reached = False
            if not clock.realtime:
                break
            angle, health = self._measured_angle()
            if health == Health.OK:
                if abs(angle - target) <= tolerance_deg:
                    reached = True
                    break
                reached = False
            now = clock.now()
            if now >= end:
                break
            clock.sleep_until(min(end, now + self.period_s))
        if self.log is not None:
            event = self.log.info if reached or reached is None else self.log.error
            event(
                "rheostat_parked",
                target_deg=round(target, 3),
                fail_safe_ohm=c.fail_safe_ohm,
                reached=reached,
                measured_deg=round(angle, 3) if isfinite(angle) else None,
                error=error or None,
            )
        return reached

    def _measured_angle(self) -> tuple[float, Health]:
        """The measured rheostat angle and its health: the drive's own, else the sensors'."""
        try:
            angle, health = self.rheostat.feedback()
            if health != Health.MISSING:
                return angle, health
            sample = self.sensors.read()
            return sample.rheostat_angle_deg, sample.channel_health("rheostat_angle")
        except Exception:  # a failing read while parking: not reported
            return _NAN, Health.MISSING

    # -- the cycle -------------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> LoopResult:
        """Run until ``duration_s`` of loop-clock time has passed, or until request_stop()."""
        clock = self.clock
        period = self.period_s
        perf = time.perf_counter
        faults = self.faults
        telemetry = self.telemetry
        controller = self.controller
        res = LoopResult()
        n_periods = None if duration_s is None else max(1, round(duration_s / period))

        gc.collect()
        gc.freeze()  # start-up objects are never scanned again: a full collection costs ~1 us
        now = clock.now()
        t0 = (math.floor(now / period) + 1) * period + self.phase_offset_s
        if t0 - period >= now:
            t0 -= period
        next_stats = t0 + self.stats_interval_s if self.stats_interval_s > 0 else math.inf
        stats_cycles = 0
        stats_missed = 0
        telemetry_errors_seen = 0
        progress = self.progress
        total_s = None if n_periods is None else n_periods * period
        next_progress = self.progress_interval_s if progress is not None else math.inf
        k = 0
        wall0 = perf()
        # fault detection state (FaultDetection); the thresholds are re-read after a change
        det = self.detection
        prev_vals = [_NAN] * len(CHANNELS)
        same = [0] * len(CHANNELS)
        last_cmd = _NAN  # the angle commanded last cycle (NaN: none, or its write failed)
        prev_cmd = _NAN  # the one before: a measured angle may lag a period behind its command
        track_bad = 0
        ring = bytearray(max(1, det.storm_window))
        ring_sum = 0
        storm = False
        overruns_since_log = 0
        next_overrun_log = -math.inf
        realtime = clock.realtime
        energy = 0.0
        after_cycle = self.after_cycle
        if self.log is not None:
            self.log.info("loop_start", period_s=period, t0_s=round(t0, 6), realtime=clock.realtime)
        try:
            while not self._stop and (n_periods is None or k < n_periods):
                if self._pending is not None:
                    controller = self._apply_pending()
                    if self.detection is not det:
                        det = self.detection
                        ring = bytearray(max(1, det.storm_window))
                        ring_sum = 0
                        storm = False
                        track_bad = 0
                        same = [0] * len(CHANNELS)
                    after_cycle = self.after_cycle
                deadline = t0 + k * period
                woke = clock.sleep_until(deadline)
                late = woke - deadline
                missed = 0
                if late >= period:
                    missed = int(late // period)
                    if n_periods is not None:
                        missed = min(missed, n_periods - k - 1)
                    k += missed
                    deadline = t0 + k * period
                    late = woke - deadline
                    res.missed_deadlines += missed
                    stats_missed += missed
                    if missed:
                        faults.raise_("deadline_missed", woke, skipped=missed)
                elif faults.active and "deadline_missed" in faults.active:
                    faults.clear("deadline_missed", woke)

                # read
                p0 = perf()
                fault = FAULT_NONE
                try:
                    sample = self.sensors.read()
                    if not isinstance(sample, Sample):
                        raise HalIOError(f"backend returned {type(sample).__name__}, not a Sample")
                except Exception as exc:  # any HAL failure: fail safe, go on
                    sample = None
                    fault = FAULT_READ
                    faults.raise_("read_error", deadline, error=f"{type(exc).__name__}: {exc}")
                p1 = perf()

                # estimate + law + map
                if sample is not None:
                    if "read_error" in faults.active:
                        faults.clear("read_error", deadline)
                    mask = 0 if sample.healthy else health_mask(sample)
                    if not (
                        isfinite(sample.deflection_m)
                        and isfinite(sample.seat_acc_mps2)
                        and isfinite(sample.base_acc_mps2)
                        and isfinite(sample.current_a)
                        and isfinite(sample.voltage_v)
                        and isfinite(sample.rheostat_angle_deg)
                    ):
                        mask |= _nonfinite_mask(sample)
                    # faults the loop detects itself (each off while its threshold is 0)
                    frozen = 0
                    if det.stuck_cycles:
                        vals = (
                            sample.deflection_m,
                            sample.seat_acc_mps2,
                            sample.base_acc_mps2,
                            sample.current_a,
                            sample.voltage_v,
                            sample.rheostat_angle_deg,
                        )
                        health = sample.health
                        for i in range(len(vals)):
                            v = vals[i]
                            if v == prev_vals[i] and not health[i]:
                                same[i] += 1
                                if same[i] >= det.stuck_cycles:
                                    frozen |= 1 << i
                            else:
                                same[i] = 0
                                prev_vals[i] = v
                    rheostat_bad = False
                    if det.tracking_tol_deg and not mask & _ANGLE_BIT and last_cmd == last_cmd:
                        # Bad when outside the last two commands by more than the tolerance:
                        # a reply or status frame read in this cycle may show where the motor
                        # was before the last command took effect (serial, CAN: one period).
                        # Once the fault is on, only the last command counts (it clears when
                        # the motor is really there, and cannot flap on a changing command).
                        ang = sample.rheostat_angle_deg
                        lo = hi = last_cmd
                        if prev_cmd == prev_cmd and track_bad < det.tracking_cycles:
                            lo, hi = min(lo, prev_cmd), max(hi, prev_cmd)
                        if ang < lo - det.tracking_tol_deg or ang > hi + det.tracking_tol_deg:
                            track_bad += 1
                            rheostat_bad = track_bad >= det.tracking_cycles
                        else:
                            track_bad = 0
                    else:
                        track_bad = 0
                    try:
                        # The controller decides what an unhealthy channel means (fail safe
                        # at once, or coast for control.estimator.max_coast_s): one estimator
                        # update per cycle, never two. A fault the loop detected that threatens
                        # control overrides it: the fail-safe command, in this cycle.
                        if rheostat_bad or storm or frozen & _CONTROL_MASK:
                            cmd = controller.fail_safe(sample)
                        else:
                            cmd = controller.step(sample)
                        if "controller_error" in faults.active:
                            faults.clear("controller_error", deadline)
                    except Exception as exc:  # a controller bug must not stop it
                        faults.raise_(
                            "controller_error", deadline, error=f"{type(exc).__name__}: {exc}"
                        )
                        fault = FAULT_CONTROLLER
                        cmd = controller.fail_safe(None)
                    if mask & _CONTROL_MASK:
                        fault = FAULT_SAMPLE
                        faults.raise_("unhealthy_sample", deadline, channels=_names(mask))
                    elif "unhealthy_sample" in faults.active:
                        faults.clear("unhealthy_sample", deadline)
                    if rheostat_bad:
                        fault = fault or FAULT_RHEOSTAT
                        faults.raise_(
                            "rheostat_tracking",
                            deadline,
                            measured_deg=round(sample.rheostat_angle_deg, 3),
                            commanded_deg=round(last_cmd, 3),
                        )
                    elif "rheostat_tracking" in faults.active:
                        faults.clear("rheostat_tracking", deadline)
                    if storm:
                        fault = fault or FAULT_OVERRUN
                    if frozen:
                        fault = fault or FAULT_FROZEN
                        faults.raise_("frozen_sensor", deadline, channels=_names(frozen))
                    elif "frozen_sensor" in faults.active:
                        faults.clear("frozen_sensor", deadline)
                    if mask & _AUX_MASK:
                        fault = fault or FAULT_AUX
                        faults.raise_("aux_channel", deadline, channels=_names(mask & _AUX_MASK))
                    elif "aux_channel" in faults.active:
                        faults.clear("aux_channel", deadline)
                else:
                    mask = _ALL_MASK
                    cmd = controller.fail_safe(None)
                    track_bad = 0
                if cmd.branch == Branch.FAIL_SAFE:
                    res.fail_safe_cycles += 1
                p2 = perf()

                # command
                try:
                    self.rheostat.command_angle(cmd.angle_cmd_deg)
                    prev_cmd, last_cmd = last_cmd, cmd.angle_cmd_deg
                    if "write_error" in faults.active:
                        faults.clear("write_error", deadline)
                except Exception as exc:  # any HAL failure: report, go on
                    prev_cmd = last_cmd = _NAN
                    resync = getattr(controller, "resync_rheostat", None)
                    if resync is not None:  # the next command steps from the measured angle
                        resync()
                    fault = fault or FAULT_WRITE
                    faults.raise_("write_error", deadline, error=f"{type(exc).__name__}: {exc}")
                p3 = perf()

                # record
                if sample is not None:
                    cur, volt = sample.current_a, sample.voltage_v
                    ang = sample.rheostat_angle_deg
                    sa, ba = sample.seat_acc_mps2, sample.base_acc_mps2
                else:
                    cur = volt = ang = sa = ba = _NAN
                power = cur * volt
                if power == power and not mask & _AUX_MASK:
                    energy += power * period
                if telemetry is not None:
                    telemetry.record(
                        (
                            deadline,
                            k,
                            cmd.x1_m,
                            cmd.h_dot_mps,
                            cmd.x2_mps,
                            sa,
                            ba,
                            cmd.u_n,
                            cmd.u_lim2_n,
                            cmd.branch,
                            cmd.re_cmd_ohm,
                            cmd.angle_cmd_deg,
                            ang,
                            cur,
                            volt,
                            power,
                            mask,
                            fault,
                            late * 1e6,
                            (p1 - p0) * 1e6,
                            (p2 - p1) * 1e6,
                            (p3 - p2) * 1e6,
                            missed,
                            cmd.u_dev_n,
                        )
                    )
                    if telemetry.errors != telemetry_errors_seen:  # a new write error
                        telemetry_errors_seen = telemetry.errors
                        faults.raise_(
                            "telemetry_error",
                            deadline,
                            error=str(telemetry.error),
                            rows_dropped=telemetry.rows_dropped,
                        )
                p4 = perf()
                self.record_time.add(p4 - p3)
                # overruns: the cycle's work ended after the next deadline (wall clock only)
                over = realtime and late + (p4 - p0) >= period
                if over:
                    res.overruns += 1
                    overruns_since_log += 1
                    if deadline >= next_overrun_log and self.log is not None:
                        next_overrun_log = deadline + self.overrun_log_interval_s
                        self.log.warning(
                            "overrun",
                            t_s=round(deadline, 4),
                            overruns=overruns_since_log,
                            lateness_us=round(late * 1e6, 1),
                            read_us=round((p1 - p0) * 1e6, 1),
                            compute_us=round((p2 - p1) * 1e6, 1),
                            write_us=round((p3 - p2) * 1e6, 1),
                            record_us=round((p4 - p3) * 1e6, 1),
                        )
                        overruns_since_log = 0
                if det.storm_window:
                    o = 1 if over or missed else 0
                    i = res.cycles % det.storm_window
                    ring_sum += o - ring[i]
                    ring[i] = o
                    if ring_sum >= det.storm_overruns:
                        storm = True
                        faults.raise_("overrun_storm", deadline, overruns=ring_sum)
                    elif storm:
                        storm = False
                        faults.clear("overrun_storm", deadline)
                self.lateness.add(late)
                self.read_time.add(p1 - p0)
                self.compute_time.add(p2 - p1)
                self.write_time.add(p3 - p2)
                res.cycles += 1
                snap = LoopSnapshot(
                    deadline,
                    k,
                    res.cycles,
                    res.missed_deadlines,
                    res.overruns,
                    res.fail_safe_cycles,
                    cmd.branch,
                    sample.health if sample is not None else _ALL_BAD,
                    fault,
                    tuple(faults.active) if faults.active else (),
                    cmd.u_n,
                    cmd.re_cmd_ohm,
                    cmd.re_at_angle_ohm,
                    cmd.angle_cmd_deg,
                    ang,
                    power,
                    energy,
                    storm,
                )
                self.snapshot = snap
                if after_cycle is not None:
                    after_cycle(snap)
                stats_cycles += 1
                k += 1
                if k * period >= next_progress:
                    progress(k * period, total_s)
                    next_progress += self.progress_interval_s
                if t0 + k * period >= next_stats - 1e-6 * period:  # next cycle opens a window
                    self._stats_line(deadline, stats_cycles, stats_missed, res.overruns)
                    stats_cycles = stats_missed = 0
                    next_stats += self.stats_interval_s * max(
                        1, math.ceil((deadline - next_stats) / self.stats_interval_s)
                    )
        finally:
            gc.unfreeze()
            res.wall_s = perf() - wall0
            res.periods = k
            res.duration_s = k * period
            res.faults = dict(faults.counts)
            res.energy_j = energy
            res.timing = {
                "lateness": self.lateness.summary_us(),
                "read": self.read_time.summary_us(),
                "compute": self.compute_time.summary_us(),
                "write": self.write_time.summary_us(),
                "record": self.record_time.summary_us(),
            }
            if self.log is not None:
                self.log.info(
                    "loop_stop",
                    cycles=res.cycles,
                    missed_deadlines=res.missed_deadlines,
                    wall_s=round(res.wall_s, 3),
                )
        return res

    def _stats_line(self, now: float, cycles: int, missed: int, overruns: int = 0) -> None:
        """The 1 Hz stats event: counts and exact window percentiles since the last line; also
        the :attr:`stats` snapshot and the ``after_stats`` hook."""
        lat = window_summary_us(self.lateness.take_recent())
        comp = window_summary_us(self.compute_time.take_recent())
        rd = window_summary_us(self.read_time.take_recent())
        wr = window_summary_us(self.write_time.take_recent())
        rec = window_summary_us(self.record_time.take_recent())
        if self.log is not None:
            self.log.info(
                "stats",
                t_s=round(now, 3),
                cycles=cycles,
                missed=missed,
                lateness=lat,
                read=rd,
                compute=comp,
                write=wr,
                record=rec,
                active_faults=sorted(self.faults.active),
            )
        self.stats = StatsSnapshot(
            now,
            cycles,
            missed,
            overruns,
            {"lateness": lat, "read": rd, "compute": comp, "write": wr, "record": rec},
            dict(self.faults.counts),
        )
        if self.after_stats is not None:
            self.after_stats(self.stats)
