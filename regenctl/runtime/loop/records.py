"""What goes into the loop and what comes out of it: a live change, the per-cycle and per-window
snapshots (immutable, readable from any thread) and the result of a run."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from regenctl.runtime.loop.detectors import FaultDetection


class LiveChange(NamedTuple):
    """One live change, applied by the loop thread at a cycle boundary (:meth:`ControlLoop.apply`).

    Any field left None is kept. ``law``, ``fail_safe_ohm``, ``end_stop`` and ``rate_limit_deg_s``
    go to the controller's :meth:`~regenctl.runtime.control.controller.Controller.apply_live`
    (which applies them at once: it is called in the loop thread, between two cycles);
    ``controller`` replaces the controller whole; ``detection`` retunes the loop's detectors.

    The change is all or nothing. ``done(loop)`` is called in the loop thread once every part of
    it is in effect and before the next cycle starts: that cycle and every later one run with the
    new values, and no cycle ever runs with part of them. ``failed(loop, reason)`` is called
    instead when nothing of it was applied: the controller refused it (``reason`` names the
    error), or another change handed in before the boundary replaced it (``"superseded"``).
    """

    law: Any = None
    fail_safe_ohm: float | None = None
    end_stop: Any = None
    rate_limit_deg_s: float | None = None
    detection: FaultDetection | None = None
    controller: Any = None
    done: Callable[[Any], None] | None = None
    failed: Callable[[Any, str], None] | None = None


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
        fault: the row's fault code (:data:`~regenctl.runtime.telemetry.schema.FAULT_NAMES`), 0
            when none.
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
