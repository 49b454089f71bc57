"""``regenctl bound``: the comfort bound of the config's seat (the computation is
:mod:`regenctl.studies.bound.optimum`, imported by :func:`run`: numba and scipy stay out of the
parser)."""

from __future__ import annotations

import argparse
import json
import sys

from regenctl.cli import common

DESCRIPTION = (
    "Minimise the seat's Wk a_w over the resistance commanded at each control "
    "period with the whole excitation known in advance (a bound on any causal law, not a "
    "law): adjoint gradient through the plant, L-BFGS-B from two starts, figure replayed "
    "on the true plant."
)
#: Longest --duration, s: the bound holds the whole window's trajectory in memory.
MAX_DURATION_S = 1e5


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_config(p)
    p.add_argument(
        "--scenario", metavar="S", default=None, help="as for simulate (default: the config's)"
    )
    p.add_argument("--plant", choices=common.PLANTS, default=None)
    p.add_argument(
        "--duration",
        metavar="S",
        type=common.number(0.0, MAX_DURATION_S, above=True, what="seconds", unit="s"),
        default=None,
        help="evaluated length, s (default: the excitation's, or 60 s)",
    )
    p.add_argument("--seed", type=common.seed, default=None, help="seed of the road")
    p.add_argument("--no-friction", action="store_true", help="the plant without friction (f0 = 0)")
    p.add_argument(
        "--rate-limit",
        metavar="DEG_S",
        type=common.number(1.0, 1e5),
        default=None,
        help="rheostat motor rate limit, deg/s (default: hal.sim.rheostat.rate_limit_deg_s)",
    )
    p.add_argument(
        "--maxiter",
        type=common.number(1, 100000, integer=True),
        default=None,
        help="L-BFGS-B iterations per start (default 2000)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    """Print the bound for the config's seat."""
    from hal.sim.excitation import make_excitation, parse_scenario
    from regenctl.studies.bound.optimum import BoundError, BoundParams, compute_bound, sim_for
    from regenctl.studies.evaluation import compare

    cfg = common.load(args.config)
    common.check_duration(args.duration, cfg)  # the bound's figures need a window of commands
    sim = sim_for(cfg.hal.sim, args.plant, args.seed, args.no_friction, args.rate_limit)
    base = getattr(sim, "excitation", None) or getattr(cfg.hal, "excitation", None)
    exc = (
        common.parsed("--scenario", parse_scenario, args.scenario, base) if args.scenario else base
    )
    settle = compare.default_settle_s(exc)
    if args.duration is not None:
        duration = float(args.duration)
    else:
        d = make_excitation(exc, dt_s=sim.dt_s, seed=int(sim.seed)).duration_s
        duration = float(d) if d else 60.0  # as regenctl evaluate
    params = BoundParams() if args.maxiter is None else BoundParams(maxiter=int(args.maxiter))
    progress = (lambda s: print(s, file=sys.stderr)) if sys.stderr.isatty() else None
    try:
        res = compute_bound(
            sim, exc, duration, settle, float(cfg.period_s), params, progress=progress
        )
    except BoundError as exc:
        print(f"error: bound: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(res.to_dict(), indent=2) if args.json else res.text())
    return 0
