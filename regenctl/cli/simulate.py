"""``regenctl simulate``: the daemon's loop in virtual time on the simulated seat, as fast as it
goes, with a summary (ISO 2631-1 figures of the seat's true motion)."""

from __future__ import annotations

import argparse
import sys

from regenctl.cli import common
from regenctl.cli.run import add_run_arguments, check_run_arguments

SCENARIO_HELP = (
    "sine | sweep | bump | random | replay:<csv>, with optional "
    "key=value overrides, e.g. sine:freq_hz=2 (default: the config's)"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p)
    p.add_argument("--scenario", metavar="S", default=None, help=SCENARIO_HELP)
    p.add_argument(
        "--plant",
        choices=common.PLANTS,
        default=None,
        help="simulated plant model (default: the config's)",
    )
    p.add_argument("--seed", type=common.seed, default=None, help="seed for road and sensor noise")


def run(args: argparse.Namespace) -> int:
    from hal.sim.excitation import parse_scenario
    from regenctl.runtime import app
    from regenctl.runtime.log import configure
    from regenctl.studies.evaluation.runs import TruthAccumulator, simulation_summary

    cfg = app.with_overrides(common.load(args.config), plant=args.plant, seed=args.seed)
    log = configure("warning", cfg.logging.format, cfg.logging.path)
    excitation = None
    if args.scenario:
        excitation = common.parsed(
            "--scenario", parse_scenario, args.scenario, cfg.hal.sim.excitation
        )
    check_run_arguments(args, cfg)
    sim = app.simulate(
        cfg,
        log,
        duration_s=args.duration,
        excitation=excitation,
        controller_spec=args.controller,
        telemetry_path=args.telemetry or None,
        progress=common.sim_progress(),
        stream_truth=TruthAccumulator(cfg.hal.sim.dt_s),  # flat memory over hours
    )
    if sys.stderr.isatty():
        print(file=sys.stderr)
    summary = {"scenario": args.scenario or cfg.hal.sim.excitation.kind, "plant": cfg.hal.sim.plant}
    summary.update(simulation_summary(sim))
    common.print_summary(summary, args.json)
    return common.telemetry_status(sim.loop)
