"""``regenctl export RUN --to mf4|mcap``: a telemetry record in the formats engineers' tools open.

ASAM MDF4 for asammdf, CANape, INCA (``--to mf4``), MCAP for Foxglove and PlotJuggler
(``--to mcap``), with the CAN trace of the same run attached when ``--can-trace`` names it
(:mod:`regenctl.studies.export`; docs/records.md). ``regenctl analyze`` reads both back.
"""

from __future__ import annotations

import argparse

from regenctl.cli import common

DESCRIPTION = (
    "Convert a telemetry record (the daemon's CSV, or an MDF4/MCAP record) to ASAM MDF4 "
    "(asammdf, CANape, INCA) or MCAP (Foxglove, PlotJuggler), every value kept; the CAN trace "
    "of the same run can be attached. Needs the records extra: pip install 'regenctl[records]'."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("record", metavar="RUN", help="telemetry CSV of the run (or an .mf4/.mcap)")
    p.add_argument("--to", required=True, choices=("mf4", "mcap"), help="the format to write")
    p.add_argument(
        "--out",
        metavar="FILE",
        default=None,
        help="output file, ending in .mf4 or .mcap (default: RUN with that suffix)",
    )
    p.add_argument(
        "--can-trace",
        metavar="TRACE",
        default=None,
        help="CAN trace of the same run (.blf, .asc, .log) to attach",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def run(args: argparse.Namespace) -> int:
    import os

    from regenctl.runtime.telemetry.reader import TelemetryFileError
    from regenctl.studies.export import export_record

    try:
        out = export_record(args.record, args.to, args.out, args.can_trace)
    except TelemetryFileError as exc:
        raise common.UsageError(str(exc)) from None
    summary = {
        "source": args.record,
        "format": args.to,
        "out": str(out),
        "bytes": os.path.getsize(out),
        "can_trace": args.can_trace,
    }
    common.print_summary(summary, args.json)
    return common.EXIT_OK
