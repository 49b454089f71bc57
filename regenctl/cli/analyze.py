"""``regenctl analyze RECORD``: the ISO 2631-1 figures of a recorded run (the telemetry CSV, or
its MDF4 / MCAP record made by ``regenctl export``)."""

from __future__ import annotations

import argparse
import json
import os

from regenctl.cli import common


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "telemetry", metavar="RECORD", help="telemetry CSV, or its .mf4 / .mcap (regenctl export)"
    )
    common.add_config(
        p,
        "the config the run used, for the rheostat's degrees per Ohm "
        "(default: 2 deg/Ohm, the paper's rheostat)",
    )
    p.add_argument(
        "--settle",
        metavar="S",
        type=common.nonnegative_seconds,
        default=0.0,
        help="seconds skipped at the start of the record",
    )
    p.add_argument("--plots", metavar="DIR", default=None, help="write PNG plots here")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from regenctl.studies.evaluation import analysis

    if not os.path.isfile(args.telemetry):
        raise common.UsageError(f"{args.telemetry}: no such file")
    if args.plots:
        common.need_matplotlib()
    deg_per_ohm = 2.0
    if args.config:
        from regenctl.runtime.config import load_config

        deg_per_ohm = load_config(args.config).control.rheostat.deg_per_ohm
    report = common.parsed(
        "",
        lambda p: analysis.analyze_telemetry(
            p, plots_dir=args.plots, settle_s=args.settle, deg_per_ohm=deg_per_ohm
        ),
        args.telemetry,
    )
    print(json.dumps(report, indent=2) if args.json else analysis.telemetry_text(report))
    return 0
