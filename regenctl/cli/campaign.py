"""``regenctl campaign``: every fault kind on the simulated seat, one table (the campaign is
:mod:`regenctl.studies.campaign`, imported inside :func:`run`).

Exit status: 0 every kind was detected, failed safe where it had to and recovered, with no row
lost; 1 otherwise; 2 a bad command-line value; 78 a bad config file.
"""

from __future__ import annotations

import argparse
import json

from regenctl.cli import common


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config", metavar="FILE", default=None, help="config (default config/sim.yaml)"
    )
    p.add_argument(
        "--onset", type=common.nonnegative_seconds, default=3.0, metavar="S", help="fault start, s"
    )
    p.add_argument(
        "--fault-duration",
        type=common.positive_seconds,
        default=3.0,
        metavar="S",
        help="fault length, s",
    )
    p.add_argument(
        "--seconds", type=common.positive_seconds, default=9.0, metavar="S", help="run length, s"
    )
    p.add_argument("--only", default=None, metavar="KIND[,KIND]", help="run only these kinds")
    p.add_argument("--json", action="store_true", help="print JSON rows instead of the table")


def run(args: argparse.Namespace) -> int:
    """Run the campaign; 1 when a kind was not detected, did not fail safe or recover."""
    from regenctl.studies.campaign import KINDS, markdown_table, run_campaign

    cfg = common.load(args.config)
    if not args.seconds > args.onset + args.fault_duration:
        raise common.UsageError("need 0 <= --onset and --onset + --fault-duration < --seconds")
    kinds = KINDS
    if args.only:
        wanted = set(args.only.split(","))
        unknown = wanted - {k.name for k in KINDS}
        if unknown:
            known = ", ".join(k.name for k in KINDS)
            raise common.UsageError(f"--only: unknown kinds {sorted(unknown)} (known: {known})")
        kinds = tuple(k for k in KINDS if k.name in wanted)
    progress = common.progress()
    rows = run_campaign(cfg, kinds, args.onset, args.fault_duration, args.seconds, progress)
    if args.json:
        print(json.dumps([r.as_dict() for r in rows]))
    else:
        print(markdown_table(rows))
    bad = [
        r
        for r in rows
        if not r.recovered
        or r.rows_lost
        or (r.fail_safe_expected and r.cycles_to_fail_safe is None)
        or r.cycles_to_detect is None
    ]
    return common.EXIT_FAILED if bad else common.EXIT_OK
