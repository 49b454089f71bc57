"""``regenctl replay TRACE``: a recorded CAN trace (BLF, ASC, candump .log) through the controller.

The trace's sensor frames (decoded and checked as the live CAN backend does) feed the loop; a
drive that only records takes the commands. The run ends with the trace; the summary adds the
trace's frame counters and how the replayed commands differ from the ones recorded in the trace
(RHEO_CMD).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from regenctl.cli import common


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "trace", metavar="TRACE", help="recorded CAN traffic: .blf, .asc, .log (candump), ..."
    )
    common.add_config(
        p,
        f"{common.CONFIG_HELP}; its hal.can section names the DBC, signals and timeouts the "
        "trace was recorded with",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="follow the trace in real time (default: as fast as it goes, in virtual time)",
    )
    p.add_argument(
        "--telemetry", metavar="PATH", default=None, help="telemetry CSV path (default: none)"
    )
    common.add_controller(p)
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def _finite(value: Any) -> Any:
    """``value`` with every NaN or infinite float as None: JSON has neither (an undefined
    figure, such as a command difference with no commands, is null)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from hal.base import HalInitError, VirtualClock, WallClock
    from hal.can.replay import RecordingDrive, TraceSensorSource, compare_commands
    from regenctl.runtime import app
    from regenctl.runtime.log import configure
    from regenctl.runtime.telemetry.writer import TelemetryWriter, replace_path

    cfg = common.load(args.config)
    # the trace's rheostat followed the recorded commands, not these: no tracking detection
    detect = dataclasses.replace(cfg.loop.detect, tracking_tol_deg=0.0)
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, detect=detect))
    log = configure("warning", cfg.logging.format, cfg.logging.path)
    law = common.parsed("--controller", lambda sp: app.build_law(cfg, sp), args.controller)
    clock = WallClock(spin_s=cfg.loop.spin_s) if args.realtime else VirtualClock()
    sensors = TraceSensorSource(args.trace, cfg.hal.section("can"), clock)
    drive = RecordingDrive(clock)
    try:
        sensors.open()
    except HalInitError as exc:
        raise common.UsageError(str(exc)) from None
    telemetry = None
    if args.telemetry:
        telemetry = TelemetryWriter(replace_path(cfg.telemetry, args.telemetry))
    loop = app.build_loop(
        cfg, sensors, drive, app.build_controller(cfg, law), clock, telemetry, log, args.realtime
    )
    sensors.on_end = loop.request_stop
    try:
        result = app.execute(loop, telemetry, None)
    finally:
        sensors.close()
    summary: dict[str, Any] = {"trace": args.trace, "law": law.spec()}
    summary["trace_s"] = round(sensors.duration_s or 0.0, 6)
    summary["trace_frames"] = sensors.frames_read
    summary.update(result.as_dict())
    summary.update(compare_commands(sensors, drive))
    for key, value in sensors.diagnostics().items():
        if ("." in key and not key.endswith(".received")) or key == "unknown_id":
            summary[key] = value
    if sensors.error:
        summary["trace_error"] = sensors.error
    common.print_summary(_finite(summary), args.json)
    status = common.telemetry_status(result)
    if sensors.error:
        common.err(
            f"error: {args.trace}: damaged after {sensors.frames_read} frames: {sensors.error}"
        )
        status = max(status, common.EXIT_FAILED)
    return status
