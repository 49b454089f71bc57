"""The ``regenctl`` command line.

Subcommands:
    run            the daemon in real time (default config: the simulated seat, random road)
    simulate       the same loop in virtual time, as fast as it goes, with a summary
    check-config   validate a config file and print the effective configuration

Every bad input gives ``error: <what>`` on standard error and exit status 2; nothing starts.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

DEFAULT_CONFIG = "config/sim.yaml"


class UsageError(Exception):
    """A command-line value that parsed as a string but does not mean anything valid."""


def _parsed(what: str, parse: Any, text: str, *args: Any) -> Any:
    """``parse(text, *args)``, turning its ValueError into a UsageError naming ``what``."""
    try:
        return parse(text, *args)
    except ValueError as exc:
        raise UsageError(f"{what}: {exc}") from None


def _positive_seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds (a number > 0), got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected seconds (a number > 0), got {text!r}")
    return v


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="regenctl",
        description="H-infinity controller daemon for an energy-regenerative seat suspension",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--config", metavar="FILE", default=None,
                        help=f"YAML config (default: {DEFAULT_CONFIG} if present, else built-in)")
        sp.add_argument("--controller", metavar="SPEC", default=None,
                        help="hinf | hinf:K1,K2 | fixed:<ohm> | skyhook | skyhook:<c> "
                             "(default: control.law of the config)")
        sp.add_argument("--duration", metavar="S", type=_positive_seconds, default=None,
                        help="run time, s")
        sp.add_argument("--telemetry", metavar="PATH", default=None,
                        help="telemetry CSV path ('' disables it)")
        sp.add_argument("--json", action="store_true", help="print the summary as one JSON object")

    r = sub.add_parser("run", help="run the daemon in real time")
    common(r)
    s = sub.add_parser("simulate", help="run the loop in virtual time on the simulated seat")
    common(s)
    s.add_argument("--scenario", metavar="S", default=None,
                   help="sine | sweep | bump | random | replay:<csv>, with optional "
                        "key=value overrides, e.g. sine:freq_hz=2 (default: the config's)")
    s.add_argument("--plant", choices=("integrated", "simplified"), default=None,
                   help="simulated plant model (default: the config's)")
    s.add_argument("--seed", type=int, default=None, help="seed for road and sensor noise")
    c = sub.add_parser("check-config", help="validate a config file, print the effective config")
    c.add_argument("file", metavar="FILE")
    return p


def _load(path: str | None):
    import os

    from regenctl.config import load_config

    if path is None and os.path.exists(DEFAULT_CONFIG):
        path = DEFAULT_CONFIG
    return load_config(path)


def _print_summary(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, sort_keys=False))
        return
    for key, value in summary.items():
        if isinstance(value, dict):
            inner = ", ".join(f"{k}={v}" for k, v in value.items())
            print(f"{key:>24}: {inner}")
        else:
            print(f"{key:>24}: {value}")


def _cmd_run(args: argparse.Namespace) -> int:
    from regenctl import app
    from regenctl.control.laws import parse_controller
    from regenctl.log import configure

    cfg = _load(args.config)
    if args.controller:
        _parsed("--controller", parse_controller, args.controller)
    log = configure(cfg.logging.level, cfg.logging.format, cfg.logging.path)
    result = app.run_realtime(cfg, log, args.duration, args.telemetry, args.controller)
    summary = result.as_dict()
    _print_summary(summary, args.json)
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from hal.sim.excitation import parse_scenario
    from regenctl import app
    from regenctl.evaluation.runs import simulation_summary
    from regenctl.log import configure

    cfg = app.with_overrides(_load(args.config), plant=args.plant, seed=args.seed)
    log = configure("warning", cfg.logging.format, cfg.logging.path)
    excitation = None
    if args.scenario:
        excitation = _parsed("--scenario", parse_scenario, args.scenario, cfg.hal.excitation)
    if args.controller:
        _parsed("--controller", lambda spec: app.build_law(cfg, spec), args.controller)
    sim = app.simulate(
        cfg,
        log,
        duration_s=args.duration,
        excitation=excitation,
        controller_spec=args.controller,
        telemetry_path=args.telemetry or None,
    )
    summary = {"scenario": args.scenario or cfg.hal.excitation.kind, "plant": cfg.hal.sim.plant}
    summary.update(simulation_summary(sim))
    _print_summary(summary, args.json)
    return 0


def _cmd_check_config(args: argparse.Namespace) -> int:
    from regenctl.config import load_config, render

    cfg = load_config(args.file)
    print(f"# {args.file}: valid. Effective configuration (defaults filled in):")
    print(render(cfg))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``regenctl`` console script; returns the exit status."""
    args = _parser().parse_args(argv)
    from hal.base import HalError
    from regenctl.schema import ConfigError

    handlers = {"run": _cmd_run, "simulate": _cmd_simulate, "check-config": _cmd_check_config}
    try:
        return handlers[args.command](args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except HalError as exc:
        print(f"error: hardware: {exc}", file=sys.stderr)
        return 3
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
