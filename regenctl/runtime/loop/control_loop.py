"""The control loop: a fixed-rate cycle of six named stages, and the one mailbox for a live change.

A cycle is ``wait -> read -> decide -> command -> record -> publish`` (:meth:`ControlLoop.run`
reads as that list), each stage a method of a few dozen lines:

1. **wait** (:meth:`ControlLoop._wait`): sleep to the cycle's grid point through
   :attr:`ControlLoop.wait_until` (the clock's ``sleep_until`` unless another waker is given: the
   seam for a cycle that starts when its input has arrived); skip the grid points a late wake-up
   missed.
2. **read** (:meth:`ControlLoop._read`): one sample from the sensors; any exception is a read
   fault.
3. **decide** (:meth:`ControlLoop._decide`): the sample's health mask, the loop's detectors
   (:mod:`regenctl.runtime.loop.detectors`), the controller's command (its fail-safe where a
   detected fault threatens control), and the cycle's faults reported.
4. **command** (:meth:`ControlLoop._command`): the angle to the rheostat drive.
5. **record** (:meth:`ControlLoop._record`): the telemetry row (to the telemetry writer, and to
   ``after_row``, the live view's hand-off, when one is set), the harvested energy.
6. **publish** (:meth:`ControlLoop._publish`): overruns and the storm detector, the timing
   statistics, the :class:`LoopSnapshot` and ``after_cycle``, progress and the stats line.

The state of a run (grid, counters, the cycle in progress) lives in one :class:`_Run` that the
stages share: the stages hand each other the sample and the command and write the rest there,
so a cycle allocates nothing the old single-function loop did not (its row, its snapshot).
"""

from __future__ import annotations

import gc
import math
import threading
import time
from collections.abc import Callable
from math import isfinite
from typing import Any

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
from regenctl.runtime.loop.detectors import (
    FaultDetection,
    FrozenSensor,
    OverrunStorm,
    RheostatTracking,
)
from regenctl.runtime.loop.faults import (
    FaultLog,
    channel_names,
    health_mask,
    nonfinite_mask,
    preview_bad,
)
from regenctl.runtime.loop.records import LiveChange, LoopResult, LoopSnapshot, StatsSnapshot
from regenctl.runtime.telemetry.schema import (
    CONTROL_MASK,
    FAULT_AUX,
    FAULT_CONTROLLER,
    FAULT_FROZEN,
    FAULT_NONE,
    FAULT_OVERRUN,
    FAULT_READ,
    FAULT_RHEOSTAT,
    FAULT_SAMPLE,
    FAULT_WRITE,
    PREVIEW_BIT,
)
from regenctl.runtime.telemetry.writer import TelemetryWriter
from regenctl.runtime.timing import DurationStats, window_summary_us

_NAN = float("nan")
_ALL_MASK = (1 << len(CHANNELS)) - 1
_AUX_MASK = _ALL_MASK & ~CONTROL_MASK
#: Faults of these channels are ``aux_channel`` faults: every channel the law can do without,
#: and the preview (a preview law falls back by itself; the fault is counted like any other).
_AUX_FAULT_MASK = _AUX_MASK | PREVIEW_BIT
_ANGLE_BIT = 1 << CHANNEL_INDEX["rheostat_angle"]
_ALL_BAD: tuple[Health, ...] = (Health.MISSING,) * len(CHANNELS)
_FAIL_SAFE = int(Branch.FAIL_SAFE)  # a module constant: an enum lookup costs ~70 ns a cycle
_perf = time.perf_counter
_new_snapshot = tuple.__new__


class _Run:
    """What one :meth:`ControlLoop.run` keeps between stages and cycles.

    Grid: ``t0`` (s), ``period`` (s), ``k`` (grid index of the cycle), ``n_periods`` (inf when
    endless). The cycle in progress: ``deadline`` (s), ``late`` (s), ``missed`` (grid points
    skipped before it), ``fault`` (row code), ``mask`` (unhealthy channel bits), ``p0``..``p4``
    (``perf_counter`` at the start of read and the end of read, decide, command and record),
    ``power`` (W) and ``angle_meas`` (deg) for the snapshot. ``telemetry``: where the record
    stage sends the row (the telemetry writer, a :class:`_RowTee` when ``after_row`` is set, or
    None), chosen once at the start of the run.
    """

    __slots__ = (
        "angle_meas",
        "deadline",
        "energy",
        "fault",
        "k",
        "late",
        "mask",
        "missed",
        "n_periods",
        "next_overrun_log",
        "next_progress",
        "next_stats",
        "overruns_since_log",
        "p0",
        "p1",
        "p2",
        "p3",
        "p4",
        "period",
        "power",
        "realtime",
        "res",
        "stats_cycles",
        "stats_missed",
        "t0",
        "telemetry",
        "telemetry_errors",
        "total_s",
        "wall0",
    )


class _RowTee:
    """The record stage's sink when :attr:`ControlLoop.after_row` is set: the row to the
    telemetry writer (if any) first, then to ``after_row``; the writer's error counters seen
    through it. Chosen once per run, so a loop without ``after_row`` runs the record stage of a
    loop without the hook, not a test more."""

    __slots__ = ("after_row", "errors", "loop", "writer")

    def __init__(
        self,
        writer: TelemetryWriter | None,
        after_row: Callable[[tuple], None],
        loop: ControlLoop,
    ) -> None:
        self.writer = writer
        self.after_row = after_row
        self.loop = loop
        self.errors = writer.errors if writer is not None else 0

    @property
    def error(self) -> BaseException | None:
        return self.writer.error if self.writer is not None else None

    @property
    def rows_dropped(self) -> int:
        return self.writer.rows_dropped if self.writer is not None else 0

    def record(self, row: tuple) -> None:
        writer = self.writer
        if writer is not None:
            writer.record(row)
            self.errors = writer.errors
        after_row = self.after_row
        if after_row is not None:
            try:
                after_row(row)  # the live view: one append
            except Exception as exc:  # a broken hook must not stop the loop
                self.after_row = None
                self.loop._after_row_failed(exc)


class ControlLoop:
    """Runs a :class:`regenctl.runtime.control.controller.Controller` against a HAL at a fixed rate.

    ``progress(done_s, total_s)`` (optional) is called every ``progress_interval_s`` of loop
    time, for long virtual-time runs on a terminal. ``wait_until(deadline_s) -> woke_s`` (default
    ``clock.sleep_until``) is the wait stage's waker: it returns the wake-up time on the loop
    clock, and may return before the deadline when the period's input is complete (the cycle then
    starts early: its grid point and index are the same, and its lateness is negative).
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
        after_row: Callable[[tuple], None] | None = None,
        after_stats: Callable[[StatsSnapshot], None] | None = None,
        overrun_log_interval_s: float = 1.0,
        wait_until: Callable[[float], float] | None = None,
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
        #: ``after_row(row)`` with each cycle's telemetry row (the tuple the writer gets, in
        #: :data:`~regenctl.runtime.telemetry.schema.COLUMNS` order), also without a telemetry
        #: writer: the live view's hand-off (:meth:`regenctl.runtime.view.LiveView.offer`). Read
        #: when a run starts (set it before :meth:`run`). It must not block; an exception from
        #: it is logged once (``after_row_failed``) and detaches it for the rest of the run.
        self.after_row = after_row
        self.after_stats = after_stats
        self.overrun_log_interval_s = overrun_log_interval_s
        #: The wait stage's waker (see the class docstring).
        self.wait_until: Callable[[float], float] = wait_until or clock.sleep_until
        #: The state after the last cycle (None before the first); see :class:`LoopSnapshot`.
        self.snapshot: LoopSnapshot | None = None
        #: The last stats window (None before the first stats line).
        self.stats: StatsSnapshot | None = None
        self._stop = False
        self._pending: LiveChange | None = None
        self._mailbox = threading.Lock()
        self._frozen = FrozenSensor()
        self._tracking = RheostatTracking()
        self._storm = OverrunStorm()

    # -- control ---------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Ask the loop to stop after the current cycle (safe from a signal handler)."""
        self._stop = True

    def apply(self, change: LiveChange) -> None:
        """Hand ``change`` to the loop: the one path for a live change (see :class:`LiveChange`).

        Safe from any thread, but not from a signal handler (it takes a lock the loop thread may
        hold: a handler sets a flag for a thread that calls this). The loop thread takes the
        change at the next cycle boundary and applies it there, whole, before that cycle starts;
        then calls ``change.done(loop)``. A second change handed in before the boundary replaces
        the first (a caller passes the whole new live state, not a delta of a delta), whose
        ``failed(loop, "superseded")`` is called here, in the caller's thread. A change handed
        in while no run is going on waits for the next
        :meth:`run`.
        """
        with self._mailbox:
            old, self._pending = self._pending, change
        if old is not None and old.failed is not None:
            old.failed(self, "superseded")

    def swap_controller(self, controller: Any) -> None:
        """Replace the controller at the next cycle boundary (a :class:`LiveChange`)."""
        self.apply(LiveChange(controller=controller))

    def _take_change(self) -> None:
        """Apply the pending :class:`LiveChange` (loop thread, between two cycles)."""
        with self._mailbox:
            change, self._pending = self._pending, None
        if change is None:
            return
        controller = change.controller if change.controller is not None else self.controller
        live = (change.law, change.fail_safe_ohm, change.end_stop, change.rate_limit_deg_s)
        try:
            if any(x is not None for x in live):  # at once, or nothing of it (ValueError)
                controller.apply_live(
                    law=change.law,
                    fail_safe_ohm=change.fail_safe_ohm,
                    end_stop=change.end_stop,
                    rate_limit_deg_s=change.rate_limit_deg_s,
                )
        except Exception as exc:  # validated before; still, never stop the loop for it
            reason = f"{type(exc).__name__}: {exc}"
            if self.log is not None:
                self.log.error("live_change_failed", error=reason)
            self._callback(change.failed, reason)
            return
        self.controller = controller
        if change.detection is not None:
            self._retune(change.detection)
        self._callback(change.done)

    def _callback(self, fn: Callable[..., None] | None, *args: Any) -> None:
        """A live change's ``done`` or ``failed``: an exception in it is logged, not raised."""
        if fn is None:
            return
        try:
            fn(self, *args)
        except Exception as exc:
            if self.log is not None:
                self.log.error("live_change_callback_failed", error=f"{type(exc).__name__}: {exc}")

    def _retune(self, det: FaultDetection) -> None:
        """New detection thresholds: each detector counts afresh (a storm in progress ends)."""
        self.detection = det
        self._frozen.stuck_cycles = det.stuck_cycles
        self._frozen.reset()
        self._tracking.tol_deg = det.tracking_tol_deg
        self._tracking.cycles = det.tracking_cycles
        self._tracking.reset()
        if self._storm.active:
            self.faults.clear("overrun_storm", self.clock.now())
        self._storm = OverrunStorm(det.storm_window, det.storm_overruns)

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
        """Run until ``duration_s`` of loop-clock time has passed, or until request_stop().

        Each cycle is the six stages of the module docstring; a live change handed to
        :meth:`apply` is taken between two cycles.
        """
        r = self._begin(duration_s)
        wait, read, decide = self._wait, self._read, self._decide
        command, record, publish = self._command, self._record, self._publish
        try:
            while not self._stop and r.k < r.n_periods:
                if self._pending is not None:
                    self._take_change()
                wait(r)
                sample = read(r)
                cmd = decide(r, sample)
                command(r, cmd)
                record(r, sample, cmd)
                publish(r, sample, cmd)
        finally:
            self._end(r)
        return r.res

    def _begin(self, duration_s: float | None) -> _Run:
        """A new run: the grid's first point, fresh counters and detectors, start-up objects
        frozen out of the garbage collector (a full collection then costs ~1 us)."""
        period = self.period_s
        r = _Run()
        r.res = LoopResult()
        r.period = period
        n = None if duration_s is None else max(1, round(duration_s / period))
        r.n_periods = math.inf if n is None else n
        r.total_s = None if n is None else n * period
        gc.collect()
        gc.freeze()
        now = self.clock.now()
        t0 = (math.floor(now / period) + 1) * period + self.phase_offset_s
        if t0 - period >= now:
            t0 -= period
        r.t0 = t0
        r.next_stats = t0 + self.stats_interval_s if self.stats_interval_s > 0 else math.inf
        r.next_progress = self.progress_interval_s if self.progress is not None else math.inf
        r.k = r.stats_cycles = r.stats_missed = r.telemetry_errors = r.overruns_since_log = 0
        r.next_overrun_log = -math.inf
        r.realtime = self.clock.realtime
        r.energy = 0.0
        after_row = self.after_row
        r.telemetry = (
            self.telemetry if after_row is None else _RowTee(self.telemetry, after_row, self)
        )
        det = self.detection
        self._frozen = FrozenSensor(det.stuck_cycles)
        self._tracking = RheostatTracking(det.tracking_tol_deg, det.tracking_cycles)
        self._storm = OverrunStorm(det.storm_window, det.storm_overruns)
        r.wall0 = _perf()
        if self.log is not None:
            self.log.info("loop_start", period_s=period, t0_s=round(t0, 6), realtime=r.realtime)
        return r

    def _wait(self, r: _Run) -> None:
        """Stage 1: sleep to the grid point ``t0 + k period``. A wake-up a whole period or more
        late skips the grid points it missed (counted; the cycle runs once, late, never a burst
        to catch up, as ros2_control's controller manager does)."""
        period = r.period
        deadline = r.t0 + r.k * period
        woke = self.wait_until(deadline)
        late = woke - deadline
        missed = 0
        faults = self.faults
        if late >= period:
            missed = min(int(late // period), r.n_periods - r.k - 1)
            r.k += missed
            deadline = r.t0 + r.k * period
            late = woke - deadline
            r.res.missed_deadlines += missed
            r.stats_missed += missed
            if missed:
                faults.raise_("deadline_missed", woke, skipped=missed)
        elif faults.active and "deadline_missed" in faults.active:
            faults.clear("deadline_missed", woke)
        r.deadline = deadline
        r.late = late
        r.missed = missed

    def _read(self, r: _Run) -> Sample | None:
        """Stage 2: one sample; any exception, or anything but a Sample, is a read fault."""
        p0 = _perf()
        try:
            sample = self.sensors.read()
            if not isinstance(sample, Sample):
                raise HalIOError(f"backend returned {type(sample).__name__}, not a Sample")
        except Exception as exc:  # any HAL failure: fail safe, go on
            sample = None
            r.fault = FAULT_READ
            self.faults.raise_("read_error", r.deadline, error=f"{type(exc).__name__}: {exc}")
        else:
            r.fault = FAULT_NONE
        r.p0 = p0
        r.p1 = _perf()
        return sample

    def _decide(self, r: _Run, sample: Sample | None) -> Any:
        """Stage 3: the command. The controller decides what an unhealthy channel means (fail
        safe at once, or coast for ``control.estimator.max_coast_s``: one estimator update per
        cycle, never two); a fault the loop detected that threatens control (a frozen control
        channel, a rheostat that does not follow, an overrun storm) overrides it with the
        fail-safe command, in this cycle. Without a sample: the fail-safe."""
        controller = self.controller
        faults = self.faults
        if sample is None:
            r.mask = _ALL_MASK
            self._tracking.reset()
            cmd = controller.fail_safe(None)
        else:
            if "read_error" in faults.active:
                faults.clear("read_error", r.deadline)
            mask = 0 if sample.healthy else health_mask(sample)
            if sample.preview is not None and preview_bad(sample):
                mask |= PREVIEW_BIT
            # one test for six values: a NaN or an infinity makes the sum non-finite (a sum that
            # overflows only sends the exact per-channel test below, which finds nothing)
            if not isfinite(
                sample.deflection_m
                + sample.seat_acc_mps2
                + sample.base_acc_mps2
                + sample.current_a
                + sample.voltage_v
                + sample.rheostat_angle_deg
            ):
                mask |= nonfinite_mask(sample)
            frozen = self._frozen.update(sample)
            stalled = self._tracking.update(sample.rheostat_angle_deg, not mask & _ANGLE_BIT)
            storm = self._storm.active
            try:
                if stalled or storm or frozen & CONTROL_MASK:
                    cmd = controller.fail_safe(sample)
                else:
                    cmd = controller.step(sample)
                if "controller_error" in faults.active:
                    faults.clear("controller_error", r.deadline)
            except Exception as exc:  # a controller bug must not stop it
                faults.raise_("controller_error", r.deadline, error=f"{type(exc).__name__}: {exc}")
                r.fault = FAULT_CONTROLLER
                cmd = controller.fail_safe(None)
            r.mask = mask
            if mask or frozen or stalled or storm or faults.active:
                self._report(r, sample, frozen, stalled, storm)
        if cmd.branch == _FAIL_SAFE:
            r.res.fail_safe_cycles += 1
        r.p2 = _perf()
        return cmd

    def _report(self, r: _Run, sample: Sample, frozen: int, stalled: bool, storm: bool) -> None:
        """The faults a sample showed: each kind raised or cleared, and the row's code (the
        first that applied, an unhealthy control channel first)."""
        faults = self.faults
        active = faults.active
        deadline = r.deadline
        mask = r.mask
        fault = r.fault
        if mask & CONTROL_MASK:
            fault = FAULT_SAMPLE
            faults.raise_("unhealthy_sample", deadline, channels=channel_names(mask))
        elif "unhealthy_sample" in active:
            faults.clear("unhealthy_sample", deadline)
        if stalled:
            fault = fault or FAULT_RHEOSTAT
            faults.raise_(
                "rheostat_tracking",
                deadline,
                measured_deg=round(sample.rheostat_angle_deg, 3),
                commanded_deg=round(self._tracking.last_deg, 3),
            )
        elif "rheostat_tracking" in active:
            faults.clear("rheostat_tracking", deadline)
        if storm:
            fault = fault or FAULT_OVERRUN
        if frozen:
            fault = fault or FAULT_FROZEN
            faults.raise_("frozen_sensor", deadline, channels=channel_names(frozen))
        elif "frozen_sensor" in active:
            faults.clear("frozen_sensor", deadline)
        if mask & _AUX_FAULT_MASK:
            fault = fault or FAULT_AUX
            faults.raise_("aux_channel", deadline, channels=channel_names(mask & _AUX_FAULT_MASK))
        elif "aux_channel" in active:
            faults.clear("aux_channel", deadline)
        r.fault = fault

    def _command(self, r: _Run, cmd: Any) -> None:
        """Stage 4: the angle to the drive. A failed write is reported; the rheostat stays
        where it was, and the next command steps from the measured angle."""
        angle = cmd.angle_cmd_deg
        try:
            self.rheostat.command_angle(angle)
            self._tracking.commanded(angle)
            if "write_error" in self.faults.active:
                self.faults.clear("write_error", r.deadline)
        except Exception as exc:  # any HAL failure: report, go on
            self._tracking.write_failed()
            resync = getattr(self.controller, "resync_rheostat", None)
            if resync is not None:
                resync()
            r.fault = r.fault or FAULT_WRITE
            self.faults.raise_("write_error", r.deadline, error=f"{type(exc).__name__}: {exc}")
        r.p3 = _perf()

    def _record(self, r: _Run, sample: Sample | None, cmd: Any) -> None:
        """Stage 5: the harvested energy and the telemetry row (:data:`~regenctl.runtime.
        telemetry.schema.COLUMNS` order) to the run's sink (the writer, or the writer and
        ``after_row``: :class:`_RowTee`); a new telemetry write error is a fault."""
        if sample is not None:
            cur, volt = sample.current_a, sample.voltage_v
            ang = sample.rheostat_angle_deg
            sa, ba = sample.seat_acc_mps2, sample.base_acc_mps2
        else:
            cur = volt = ang = sa = ba = _NAN
        power = cur * volt
        if power == power and not r.mask & _AUX_MASK:
            r.energy += power * r.period
        r.power = power
        r.angle_meas = ang
        telemetry = r.telemetry
        if telemetry is not None:
            p1, p2 = r.p1, r.p2
            telemetry.record(
                (
                    r.deadline,
                    r.k,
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
                    r.mask,
                    r.fault,
                    r.late * 1e6,
                    (p1 - r.p0) * 1e6,
                    (p2 - p1) * 1e6,
                    (r.p3 - p2) * 1e6,
                    r.missed,
                    cmd.u_dev_n,
                )
            )
            if telemetry.errors != r.telemetry_errors:  # a new write error
                r.telemetry_errors = telemetry.errors
                self.faults.raise_(
                    "telemetry_error",
                    r.deadline,
                    error=str(telemetry.error),
                    rows_dropped=telemetry.rows_dropped,
                )
        r.p4 = _perf()

    def _after_row_failed(self, exc: Exception) -> None:
        """``after_row`` raised (the row is in the telemetry already): logged once; the hook is
        detached for the rest of the run, the loop goes on at its rate."""
        self.after_row = None
        if self.log is not None:
            self.log.error("after_row_failed", error=f"{type(exc).__name__}: {exc}")

    def _publish(self, r: _Run, sample: Sample | None, cmd: Any) -> None:
        """Stage 6: overruns (the cycle's work ended after the next deadline, wall clock only)
        and the storm detector, the timing statistics, the snapshot and ``after_cycle``, then
        progress and the stats line; the next grid index."""
        p0, p4 = r.p0, r.p4
        late, period, res, deadline = r.late, r.period, r.res, r.deadline
        over = r.realtime and late + (p4 - p0) >= period
        if over:
            self._overrun(r)
        storm = self._storm
        if storm.window:
            was = storm.active
            if storm.update(over or r.missed):
                self.faults.raise_("overrun_storm", deadline, overruns=storm.count)
            elif was:
                self.faults.clear("overrun_storm", deadline)
        p1, p2, p3 = r.p1, r.p2, r.p3
        self.lateness.add(late)
        self.read_time.add(p1 - p0)
        self.compute_time.add(p2 - p1)
        self.write_time.add(p3 - p2)
        self.record_time.add(p4 - p3)
        res.cycles += 1
        active = self.faults.active
        snap = _new_snapshot(  # LoopSnapshot(...) without its Python-level __new__
            LoopSnapshot,
            (
                deadline,
                r.k,
                res.cycles,
                res.missed_deadlines,
                res.overruns,
                res.fail_safe_cycles,
                cmd.branch,
                sample.health if sample is not None else _ALL_BAD,
                r.fault,
                tuple(active) if active else (),
                cmd.u_n,
                cmd.re_cmd_ohm,
                cmd.re_at_angle_ohm,
                cmd.angle_cmd_deg,
                r.angle_meas,
                r.power,
                r.energy,
                storm.active,
            ),
        )
        self.snapshot = snap
        after_cycle = self.after_cycle
        if after_cycle is not None:
            after_cycle(snap)
        r.stats_cycles += 1
        k = r.k = r.k + 1
        if k * period >= r.next_progress:
            self.progress(k * period, r.total_s)  # type: ignore[misc]
            r.next_progress += self.progress_interval_s
        if r.t0 + k * period >= r.next_stats - 1e-6 * period:  # next cycle opens a window
            self._stats_line(deadline, r.stats_cycles, r.stats_missed, res.overruns)
            r.stats_cycles = r.stats_missed = 0
            r.next_stats += self.stats_interval_s * max(
                1, math.ceil((deadline - r.next_stats) / self.stats_interval_s)
            )

    def _overrun(self, r: _Run) -> None:
        """Count an overrun; log it (with the cycle's phases) at most once a log interval."""
        r.res.overruns += 1
        r.overruns_since_log += 1
        if r.deadline >= r.next_overrun_log and self.log is not None:
            r.next_overrun_log = r.deadline + self.overrun_log_interval_s
            p0, p1, p2, p3, p4 = r.p0, r.p1, r.p2, r.p3, r.p4
            self.log.warning(
                "overrun",
                t_s=round(r.deadline, 4),
                overruns=r.overruns_since_log,
                lateness_us=round(r.late * 1e6, 1),
                read_us=round((p1 - p0) * 1e6, 1),
                compute_us=round((p2 - p1) * 1e6, 1),
                write_us=round((p3 - p2) * 1e6, 1),
                record_us=round((p4 - p3) * 1e6, 1),
            )
            r.overruns_since_log = 0

    def _end(self, r: _Run) -> None:
        """The run's figures into its result (however it ended); the garbage collector back."""
        gc.unfreeze()
        res = r.res
        res.wall_s = _perf() - r.wall0
        res.periods = r.k
        res.duration_s = r.k * r.period
        res.faults = dict(self.faults.counts)
        res.energy_j = r.energy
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
