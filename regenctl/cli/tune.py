"""``regenctl tune``: search a law's parameters for the lowest Wk a_w (or VDV) under a stroke
bound, on local cores or a Dask cluster; or (``--tradeoff``) sweep the LQ law's energy knob.

The search is :mod:`regenctl.studies.tune`, imported inside :func:`run`.

Exit status: 0 done; 1 no candidate met the deflection / end-stop bound; 2 a bad command-line
value; 78 a bad config file.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from regenctl.cli import common

_WHOLE = {lo: common.number(lo, integer=True) for lo in (0, 1)}


def _range(text: str) -> tuple[str, tuple[float, float, bool]]:
    """``--param KEY=LO:HI[:log]``."""
    key, eq, rng = text.partition("=")
    parts = rng.split(":")
    if not eq or len(parts) not in (2, 3) or (len(parts) == 3 and parts[2] != "log"):
        raise argparse.ArgumentTypeError(f"expected KEY=LO:HI[:log], got {text!r}")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers in {text!r}") from None
    return key.strip(), (lo, hi, len(parts) == 3)


def _setting(text: str) -> tuple[str, float]:
    """``--set KEY=VALUE``."""
    key, _eq, val = text.partition("=")
    try:
        return key.strip(), float(val)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected KEY=NUMBER, got {text!r}") from None


def add_arguments(t: argparse.ArgumentParser) -> None:
    from regenctl.studies import tune  # the module's top is the standard library only

    t.add_argument("--config", metavar="FILE", default=None, help="YAML config (plant, model)")
    t.add_argument("--law", choices=sorted(tune.spaces()), default="lq", help="law to tune (lq)")
    t.add_argument(
        "--scenario",
        metavar="S",
        action="append",
        default=None,
        help="scenario (repeatable; default: the standard random road)",
    )
    t.add_argument("--plant", choices=common.PLANTS, default=None)
    t.add_argument(
        "--seed", type=common.seed, default=None, help="road/noise seed (default: config's)"
    )
    t.add_argument("--metric", choices=("fw_rms", "vdv"), default="fw_rms")
    t.add_argument(
        "--duration",
        type=common.positive_seconds,
        default=60.0,
        help="evaluated seconds per run",
    )
    t.add_argument(
        "--settle", type=common.nonnegative_seconds, default=5.0, help="seconds before evaluation"
    )
    t.add_argument(
        "--max-deflection",
        type=common.positive,
        default=0.055,
        metavar="M",
        help="stroke bound, m",
    )
    t.add_argument(
        "--max-hits", type=_WHOLE[0], default=0, help="end-stop hits allowed per scenario"
    )
    t.add_argument(
        "--param",
        type=_range,
        action="append",
        default=None,
        metavar="KEY=LO:HI[:log]",
        help="search range (repeatable; replaces the law's default box)",
    )
    t.add_argument(
        "--set",
        type=_setting,
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="hold a parameter fixed (repeatable)",
    )
    t.add_argument("--initial", type=_WHOLE[1], default=16, help="candidates in the first batch")
    t.add_argument("--rounds", type=_WHOLE[0], default=2, help="refinement rounds")
    t.add_argument("--per-round", type=_WHOLE[1], default=8, help="candidates per refinement round")
    t.add_argument("--search-seed", type=common.seed, default=0)
    t.add_argument(
        "--workers", type=_WHOLE[1], default=None, help="local processes (default: cores)"
    )
    t.add_argument("--scheduler", metavar="ADDR", default=None, help="Dask scheduler address")
    t.add_argument("--write", metavar="FILE", default=None, help="store the best law here")
    t.add_argument(
        "--tradeoff",
        action="store_true",
        help="sweep the LQ energy knob 0..1 instead; print a_w against harvested power",
    )
    t.add_argument("--plot", metavar="PNG", default=None, help="trade-off plot (with --tradeoff)")


def run(args: argparse.Namespace) -> int:
    """0 done, 1 no candidate met the bounds, 2 a bad argument."""
    if args.plot:
        if not args.tradeoff:
            raise common.UsageError("--plot draws the trade-off: give --tradeoff with it")
        common.need_matplotlib("--plot")
    from hal.params import ConfigError

    cfg = common.load(args.config)
    common.check_duration(args.duration, cfg)
    try:
        return _run(args, cfg)
    except ConfigError:
        raise  # a config file (--write's): exit 78, as every command
    except ValueError as exc:
        common.err(f"error: tune: {exc}")
        return common.EXIT_USAGE


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _tradeoff(args: argparse.Namespace, cfg: Any, scenarios: list[Any], ex: Any) -> int:
    from regenctl.studies import tune

    base = tune.config_values(cfg, "lq")
    base.update(dict(args.set or []))
    energies = [i / 10 for i in range(11)]
    pts = tune.tradeoff(cfg, scenarios, base, energies, args.duration, args.settle, ex, _say)
    print("energy  a_w (m/s^2)  mean power (W)")
    for lam, aw, pw in pts:
        print(f"{lam:6.2f}  {aw:11.4f}  {pw:14.3f}")
    if args.plot:
        tune.plot_tradeoff(pts, args.plot, f"LQ energy blend, {cfg.hal.sim.plant} plant")
        _say(f"wrote {args.plot}")
    return 0


def _run(args: argparse.Namespace, cfg: Any) -> int:
    from hal.sim.excitation import parse_scenario
    from regenctl.runtime import app
    from regenctl.studies import tune
    from regenctl.studies.evaluation import compare

    cfg = app.with_overrides(cfg, plant=args.plant, seed=args.seed)
    scenarios = [parse_scenario(s) for s in args.scenario or [compare.STANDARD_RANDOM_SCENARIO]]
    with tune.make_executor(args.scheduler, args.workers) as ex:
        if args.tradeoff:
            return _tradeoff(args, cfg, scenarios, ex)
        result = tune.tune(
            cfg,
            scenarios,
            args.law,
            dict(args.param) if args.param else None,
            dict(args.set or []),
            args.metric,
            args.max_deflection,
            args.max_hits,
            args.duration,
            args.settle,
            args.initial,
            args.rounds,
            args.per_round,
            args.search_seed,
            ex,
            _say,
        )
    if result.best is None:
        print("no candidate met the deflection / end-stop bound", file=sys.stderr)
        return common.EXIT_FAILED
    print(f"best: {result.best.line(args.metric)}")
    print(f"tried {len(result.candidates)} candidates x {len(scenarios)} scenarios")
    if args.write:
        from regenctl.studies.configfile import write_keys

        write_keys(args.write, tune.config_keys_for(args.law, result.best.values))
        print(f"wrote {args.write}")
    return 0
