"""``regenctl plant``: the bench's simulated seat in real time, behind CAN and a serial pty.

The plant process loads only ``hal`` (no controller code): its options and its run are
:mod:`hal.sim.bench`'s, the same as ``python -m hal.sim.bench``.
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from hal.sim.bench import add_plant_options

    add_plant_options(p)
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def run(args: argparse.Namespace) -> int:
    from hal.sim.bench import plant_overrides, run_plant
    from regenctl.cli import common
    from regenctl.runtime.log import configure

    log = configure("info", "json", "")
    summary = run_plant(args.config, args.duration, args.record, log, **plant_overrides(args))
    common.print_summary(summary, args.json)
    return 0
