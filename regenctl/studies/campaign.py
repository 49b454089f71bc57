"""The fault campaign: every fault kind on the simulated seat, one command, one table.

``regenctl campaign`` (:mod:`regenctl.cli.campaign`) runs the daemon's loop, exactly
as it is built for ``regenctl run`` (controller, fault detection with overrun storms, telemetry to
a real CSV file), in virtual time on the simulated seat, once per fault kind. Each fault starts at
``onset_s`` and lasts ``duration_s``; the seat rides the config's road (the standard random road
of config/sim.yaml by default) under the config's law.

The faults come from the simulated seat's own knobs (``hal.sim.faults``: freeze, dropout, NaN,
out of range per channel, the stuck rheostat motor) and, for what the seat cannot fake, from
thin wrappers around the :mod:`hal.base` interfaces: a read or write that raises, a sensor that
freezes while still reporting OK (the seat's ``freeze`` with its STALE flag hidden), a
controller that raises, and reads that take longer than a period (an overrun storm).

Per kind the table gives: the fault code the telemetry rows carry, cycles from the onset to the
first row with that code (detection) and to the first fail-safe command, whether control came
back after the fault ended (and after how many cycles), and the rows lost between the loop and
the file (cycles run minus rows read back).
"""

from __future__ import annotations

import csv
import dataclasses
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hal.base import (
    CHANNEL_INDEX,
    HalIOError,
    Health,
    RheostatDrive,
    Sample,
    SensorSource,
    VirtualClock,
)
from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.telemetry.schema import FAULT_NAMES

_FAIL_SAFE = int(Branch.FAIL_SAFE)


# --- wrappers that inject what the simulated seat cannot ------------------------------------
class _Window:
    """Active while the loop clock is in [start, end)."""

    def __init__(self, clock: Any, start_s: float, end_s: float) -> None:
        self.clock, self.start_s, self.end_s = clock, start_s, end_s

    def __bool__(self) -> bool:
        return self.start_s <= self.clock.now() < self.end_s


class FaultySensors(SensorSource):
    """Wraps a sensor source: ``mode`` ``raise`` (HalIOError), ``hide_stale:<channel>`` (a STALE
    channel reported OK: a stuck-at sensor that does not know it), ``slow`` (each read takes
    ``slow_s`` of the virtual clock: the cycle overruns) while the window is active."""

    def __init__(self, inner: SensorSource, mode: str, window: _Window, slow_s: float = 0.0):
        self.inner, self.mode, self.window, self.slow_s = inner, mode, window, slow_s

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    def read(self) -> Sample:
        active = bool(self.window)
        if active and self.mode == "raise":
            raise HalIOError("injected: sensor bus timeout")
        s = self.inner.read()
        if active and self.mode == "slow":
            self.window.clock.advance(self.slow_s)
        if active and self.mode.startswith("hide_stale:"):
            i = CHANNEL_INDEX[self.mode.split(":", 1)[1]]
            if s.health[i] == Health.STALE:
                h = list(s.health)
                h[i] = Health.OK
                s = dataclasses.replace(s, health=tuple(h))
        return s


class FaultyDrive(RheostatDrive):
    """Wraps a drive (not opened again: the seat serves both roles): ``command_angle`` raises
    HalIOError while the window is active."""

    def __init__(self, inner: RheostatDrive, window: _Window) -> None:
        self.inner, self.window = inner, window

    def command_angle(self, angle_deg: float) -> None:
        if self.window:
            raise HalIOError("injected: rheostat controller does not answer")
        self.inner.command_angle(angle_deg)

    def feedback(self) -> tuple[float, Health]:
        return self.inner.feedback()


class FaultyController:
    """Wraps the controller: ``step`` raises while the window is active."""

    def __init__(self, inner: Any, window: _Window) -> None:
        self.inner, self.window = inner, window

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def step(self, sample: Sample) -> Any:
        if self.window:
            raise ZeroDivisionError("injected: controller bug")
        return self.inner.step(sample)


# --- the kinds ------------------------------------------------------------------------------
@dataclass(frozen=True)
class FaultKind:
    """One row of the campaign.

    ``sim`` sets the simulated seat's fault knobs (``hal.sim.faults`` as a mapping, the window
    filled in); ``wrap`` is one of ``sensors:<mode>``, ``drive``, ``controller``;
    ``threatens_control`` says whether the fail-safe is expected (False: the loop reports the
    fault and control goes on).
    """

    name: str
    description: str
    sim: dict[str, Any] = dataclasses.field(default_factory=dict)
    wrap: str = ""
    threatens_control: bool = True


def _ch(channel: str, mode: str, **extra: Any) -> dict[str, Any]:
    return {channel: {"mode": mode, **extra}}


KINDS: tuple[FaultKind, ...] = (
    FaultKind("deflection_freeze", "laser frozen, flagged STALE", _ch("deflection", "freeze")),
    FaultKind(
        "deflection_dropout",
        "half the laser reads lost",
        _ch("deflection", "dropout", dropout_rate=0.5),
    ),
    FaultKind("seat_acc_nan", "seat accelerometer gives NaN", _ch("seat_acc", "nan")),
    FaultKind(
        "base_acc_out_of_range", "base accelerometer saturated", _ch("base_acc", "out_of_range")
    ),
    FaultKind(
        "seat_acc_stuck_ok",
        "seat accelerometer stuck at a plausible value, still reporting OK",
        _ch("seat_acc", "freeze"),
        wrap="sensors:hide_stale:seat_acc",
    ),
    FaultKind(
        "deflection_stuck_ok",
        "laser stuck at a plausible value, still reporting OK",
        _ch("deflection", "freeze"),
        wrap="sensors:hide_stale:deflection",
    ),
    FaultKind("current_nan", "current channel NaN", _ch("current", "nan"), threatens_control=False),
    FaultKind(
        "voltage_out_of_range",
        "voltage channel saturated",
        _ch("voltage", "out_of_range"),
        threatens_control=False,
    ),
    FaultKind(
        "angle_sensor_nan",
        "rheostat angle sensor NaN",
        _ch("rheostat_angle", "nan"),
        threatens_control=False,
    ),
    FaultKind("rheostat_stuck", "rheostat motor stuck", {"rheostat_stuck": {"enabled": True}}),
    FaultKind("sensor_read_error", "every sensor read raises (bus down)", wrap="sensors:raise"),
    FaultKind(
        "rheostat_write_error",
        "rheostat commands fail (controller not answering)",
        wrap="drive",
        threatens_control=False,
    ),
    FaultKind("controller_error", "the control law raises", wrap="controller"),
    FaultKind("overrun_storm", "every read takes 1.5 periods", wrap="sensors:slow"),
)


@dataclass
class CampaignRow:
    """What one kind did."""

    kind: str
    description: str
    code: str
    cycles_to_detect: int | None
    cycles_to_fail_safe: int | None
    fail_safe_expected: bool
    recovered: bool
    cycles_to_recover: int | None
    rows_lost: int
    cycles: int

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _sim_faults(cfg: Any, kind: FaultKind, onset_s: float, duration_s: float) -> Any:
    from hal.params import build, to_plain

    sim = cfg.hal.sim
    faults = to_plain(sim.faults)
    for name, values in kind.sim.items():
        faults[name] = {**faults[name], **values, "start_s": onset_s, "duration_s": duration_s}
    new_faults = build(type(sim.faults), faults, "hal.sim.faults")
    return dataclasses.replace(
        cfg, hal=cfg.hal.with_section("sim", dataclasses.replace(sim, faults=new_faults))
    )


def run_kind(
    cfg: Any, kind: FaultKind, onset_s: float, duration_s: float, total_s: float, workdir: Path
) -> CampaignRow:
    """Run one kind and measure it from its telemetry file."""
    from regenctl.runtime import app
    from regenctl.runtime.telemetry.writer import TelemetryWriter, replace_path

    cfg = _sim_faults(cfg, kind, onset_s, duration_s)
    clock = VirtualClock()
    devices = app.build_hal(cfg, clock)
    sensors, drive = devices
    window = _Window(clock, onset_s, onset_s + duration_s)
    controller: Any = app.build_controller(cfg, app.build_law(cfg))
    if kind.wrap.startswith("sensors:"):
        sensors = FaultySensors(sensors, kind.wrap.split(":", 1)[1], window, 1.5 * cfg.period_s)
    elif kind.wrap == "drive":
        drive = FaultyDrive(drive, window)
    elif kind.wrap == "controller":
        controller = FaultyController(controller, window)
    path = workdir / f"{kind.name}.csv"
    telemetry = TelemetryWriter(replace_path(cfg.telemetry, str(path)))
    detection = app.build_detection(cfg, realtime=True)  # storms too: misses are virtual
    loop = app.build_loop(
        cfg, sensors, drive, controller, clock, telemetry, None, False, detection=detection
    )
    result = app.execute(loop, telemetry, total_s, devices=devices)  # the devices, not wrappers
    return _measure(kind, path, result.cycles, onset_s, duration_s)


def _measure(
    kind: FaultKind, path: Path, cycles: int, onset_s: float, duration_s: float
) -> CampaignRow:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    t0 = float(rows[0]["t_s"])
    t = [float(r["t_s"]) - t0 for r in rows]
    fault = [int(r["fault"]) for r in rows]
    branch = [int(r["branch"]) for r in rows]
    end_s = onset_s + duration_s
    start = next(i for i, x in enumerate(t) if x >= onset_s - 1e-9)
    during = [i for i in range(start, len(rows)) if t[i] < end_s]
    detect = next((i for i in during if fault[i]), None)
    codes = sorted({fault[i] for i in during if fault[i]})
    fs = next((i for i in during if branch[i] == _FAIL_SAFE), None)
    after = [i for i in range(len(rows)) if t[i] >= end_s - 1e-9]
    back = next((i for i in after if fault[i] == 0 and branch[i] != _FAIL_SAFE), None)
    # recovered: control (no fault, no fail-safe) from that row to the end of the run
    recovered = back is not None and all(
        fault[i] == 0 and branch[i] != _FAIL_SAFE for i in after if i >= back
    )
    cycle_of = [int(r["cycle"]) for r in rows]

    def cycles_from(i: int | None, ref: int) -> int | None:
        return None if i is None else cycle_of[i] - cycle_of[ref]

    return CampaignRow(
        kind=kind.name,
        description=kind.description,
        code=",".join(f"{c} {FAULT_NAMES.get(c, '?')}" for c in codes) or "none",
        cycles_to_detect=cycles_from(detect, start),
        cycles_to_fail_safe=cycles_from(fs, start),
        fail_safe_expected=kind.threatens_control,
        recovered=recovered,
        cycles_to_recover=cycles_from(back, after[0]) if after and back is not None else None,
        rows_lost=cycles - len(rows),
        cycles=cycles,
    )


def run_campaign(
    cfg: Any,
    kinds: Sequence[FaultKind] = KINDS,
    onset_s: float = 3.0,
    duration_s: float = 3.0,
    total_s: float = 9.0,
    progress: Callable[[str], None] | None = None,
) -> list[CampaignRow]:
    """Every kind of ``kinds`` on the simulated seat of ``cfg`` (its hal.sim section)."""
    cfg = dataclasses.replace(cfg, hal=dataclasses.replace(cfg.hal, sensors="sim", rheostat="sim"))
    out = []
    with tempfile.TemporaryDirectory(prefix="regenctl-campaign-") as tmp:
        for kind in kinds:
            if progress is not None:
                progress(kind.name)
            out.append(run_kind(cfg, kind, onset_s, duration_s, total_s, Path(tmp)))
    return out


def _cell(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return str(v)


def markdown_table(rows: Sequence[CampaignRow]) -> str:
    """The README table."""
    head = (
        "| fault kind | fault code in the rows | cycles to detect | cycles to fail-safe "
        "| recovered (cycles after the fault ended) | rows lost |\n"
        "|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        fs = _cell(r.cycles_to_fail_safe)
        if not r.fail_safe_expected:
            fs = "none needed" if r.cycles_to_fail_safe is None else f"{fs} (not needed)"
        rec = f"{_cell(r.recovered)} ({_cell(r.cycles_to_recover)})"
        lines.append(
            f"| {r.kind}: {r.description} | {r.code} | {_cell(r.cycles_to_detect)} | {fs} "
            f"| {rec} | {r.rows_lost} |"
        )
    return "\n".join(lines)
