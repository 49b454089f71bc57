"""``regenctl bound``: its arguments and handler (kept apart from
:mod:`regenctl.studies.bound.optimum` so that building the CLI parser imports neither numba nor
scipy)."""

from __future__ import annotations

import argparse
import math
from typing import Any


def _number(lo: float, hi: float, integer: bool = False) -> Any:
    """An argparse type: a finite number in [lo, hi] (lo excluded when it is 0 for floats)."""

    def parse(text: str) -> float | int:
        try:
            value: float | int = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        ok = math.isfinite(value) and lo <= value <= hi and (integer or lo > 0 or value > 0)
        if not ok:
            left = "(" if not integer and lo == 0 else "["
            raise argparse.ArgumentTypeError(
                f"expected a number in {left}{lo:g}, {hi:g}], got {text}"
            )
        return value

    return parse


def add_parser(sub: Any, config_help: str) -> None:
    """The ``bound`` subcommand's arguments (``regenctl bound``)."""
    b = sub.add_parser(
        "bound",
        help="comfort bound: the clairvoyant optimum of the resistance sequence",
        description="Minimise the seat's Wk a_w over the resistance commanded at each control "
        "period with the whole excitation known in advance (a bound on any causal law, not a "
        "law): adjoint gradient through the plant, L-BFGS-B from two starts, figure replayed "
        "on the true plant.",
    )
    b.add_argument("--config", metavar="FILE", default=None, help=config_help)
    b.add_argument(
        "--scenario", metavar="S", default=None, help="as for simulate (default: the config's)"
    )
    b.add_argument("--plant", choices=("integrated", "simplified"), default=None)
    b.add_argument(
        "--duration",
        metavar="S",
        type=_number(0.0, 1e5),
        default=None,
        help="evaluated length, s (default: the excitation's, or 60 s)",
    )
    b.add_argument(
        "--seed", type=_number(0, 2**63 - 1, integer=True), default=None, help="seed of the road"
    )
    b.add_argument(
        "--no-friction", action="store_true", help="the plant without Coulomb friction (f0 = 0)"
    )
    b.add_argument(
        "--rate-limit",
        metavar="DEG_S",
        type=_number(1.0, 1e5),
        default=None,
        help="rheostat motor rate limit, deg/s (default: hal.sim.rheostat.rate_limit_deg_s)",
    )
    b.add_argument(
        "--maxiter",
        type=_number(1, 100000, integer=True),
        default=None,
        help="L-BFGS-B iterations per start (default 2000)",
    )
    b.add_argument("--json", action="store_true", help="print one JSON object")


def run_command(args: Any, cfg: Any) -> int:
    """``regenctl bound``: print the bound for the config's seat (``cfg`` already loaded)."""
    import json
    import sys

    from hal.sim.excitation import make_excitation, parse_scenario
    from regenctl.studies.bound.optimum import BoundParams, compute_bound, sim_for
    from regenctl.studies.evaluation import compare

    sim = sim_for(cfg.hal.sim, args.plant, args.seed, args.no_friction, args.rate_limit)
    base = getattr(sim, "excitation", None) or getattr(cfg.hal, "excitation", None)
    exc = parse_scenario(args.scenario, base) if args.scenario else base
    settle = compare.default_settle_s(exc)
    if args.duration is not None:
        duration = float(args.duration)
    else:
        d = make_excitation(exc, dt_s=sim.dt_s, seed=int(sim.seed)).duration_s
        duration = float(d) if d else 60.0  # as regenctl evaluate
    params = BoundParams() if args.maxiter is None else BoundParams(maxiter=int(args.maxiter))
    progress = (lambda s: print(s, file=sys.stderr)) if sys.stderr.isatty() else None
    res = compute_bound(sim, exc, duration, settle, float(cfg.period_s), params, progress=progress)
    print(json.dumps(res.to_dict(), indent=2) if args.json else res.text())
    return 0
