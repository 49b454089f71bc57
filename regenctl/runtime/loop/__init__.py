"""The fixed-rate control cycle: wait -> read -> decide -> command -> record -> publish.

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

Detected by the loop itself (:class:`FaultDetection`, off unless configured; the detectors of
:mod:`regenctl.runtime.loop.detectors`; each leads to the fail-safe command in the cycle it is
detected, where it threatens control, and clears by itself when the condition is gone):

* ``rheostat_tracking``: the healthy measured rheostat angle stays more than ``tracking_tol_deg``
  outside the last two commands, not turning towards them by more than that a cycle, for
  ``tracking_cycles`` cycles (motor stuck or stalled);
* ``overrun_storm``: ``storm_overruns`` or more overrun cycles (work finished after the next
  deadline, or periods skipped) among the last ``storm_window`` cycles;
* ``frozen_sensor``: a channel reporting OK whose value has not changed by a single bit for
  ``stuck_cycles`` cycles (a stuck-at sensor: noise alone moves a live one); fail-safe for the
  control channels, an event only for current, voltage and rheostat angle;
* ``aux_channel``: current, voltage or rheostat angle unhealthy or not finite (event and count;
  control goes on).

Each kind is logged when it starts, while it lasts and when it clears, at most once every
``fault_log_interval_s`` (see :class:`FaultLog`). Telemetry still gets its row; the row's
``fault`` column holds the first code of
:data:`~regenctl.runtime.telemetry.schema.FAULT_NAMES` that applied.

Seams for the daemon (:mod:`regenctl.runtime.service.daemon`), none of which costs the cycle more
than a function call: ``after_cycle(snapshot)`` after every cycle, ``after_row(row)`` with every
telemetry row (the live view's hand-off), ``after_stats(stats)`` after every stats line,
:attr:`ControlLoop.snapshot` / :attr:`ControlLoop.stats` (immutable :class:`LoopSnapshot` /
:class:`StatsSnapshot`, replaced by one assignment, readable from any thread),
:meth:`ControlLoop.apply`, the one path for a live change (one mailbox: the change is applied
whole, in the loop thread, between two cycles, and its ``done`` called once it is in effect; see
:class:`LiveChange`), and :attr:`ControlLoop.wait_until`, the wait stage's waker.

The package: :mod:`~regenctl.runtime.loop.control_loop` (the stages), :mod:`~regenctl.runtime.
loop.detectors`, :mod:`~regenctl.runtime.loop.faults` (health masks, the throttled fault log),
:mod:`~regenctl.runtime.loop.records` (live change, snapshots, result).
"""

from regenctl.runtime.loop.control_loop import ControlLoop
from regenctl.runtime.loop.detectors import (
    FaultDetection,
    FrozenSensor,
    OverrunStorm,
    RheostatTracking,
)
from regenctl.runtime.loop.faults import FaultLog, health_mask
from regenctl.runtime.loop.records import LiveChange, LoopResult, LoopSnapshot, StatsSnapshot

__all__ = [
    "ControlLoop",
    "FaultDetection",
    "FaultLog",
    "FrozenSensor",
    "LiveChange",
    "LoopResult",
    "LoopSnapshot",
    "OverrunStorm",
    "RheostatTracking",
    "StatsSnapshot",
    "health_mask",
]
