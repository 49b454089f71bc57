"""``regenctl run``: the daemon in real time, until ``--duration`` or a stop signal.

SIGHUP (``systemctl reload regenctl``) re-reads the config it was started with.
"""

from __future__ import annotations

import argparse
import os

from regenctl.cli import common


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options ``run`` and ``simulate`` share: config, law, duration, telemetry, JSON."""
    common.add_config(p)
    common.add_controller(p)
    p.add_argument(
        "--duration", metavar="S", type=common.positive_seconds, default=None, help="run time, s"
    )
    p.add_argument(
        "--telemetry", metavar="PATH", default=None, help="telemetry CSV path ('' disables it)"
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def check_run_arguments(args: argparse.Namespace, cfg: object) -> None:
    """Reject what the config makes invalid: a law out of range, a run shorter than a cycle."""
    from regenctl.runtime import app

    if args.controller:
        common.parsed("--controller", lambda spec: app.build_law(cfg, spec), args.controller)
    common.check_duration(args.duration, cfg)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p)
    p.add_argument(
        "--view",
        action="store_true",
        help="serve the live view for this run, as view.enabled does (the view section's "
        "address, by default a Foxglove WebSocket on 127.0.0.1:8765; docs/records.md)",
    )


def run(args: argparse.Namespace) -> int:
    from regenctl.runtime import app
    from regenctl.runtime.config import check_paths
    from regenctl.runtime.log import configure

    cfg = common.load(args.config)
    check_run_arguments(args, cfg)
    check_paths(cfg, args.config or "", args.telemetry)
    if args.view:  # an override, as --telemetry: the config stays as loaded (SIGHUP compares it)
        from hal.params import ConfigError
        from regenctl.runtime.view import SDK_MISSING, sdk_installed

        if not sdk_installed():
            raise ConfigError("--view", SDK_MISSING)
    log = configure(cfg.logging.level, cfg.logging.format, cfg.logging.path)
    reload_from = common.config_path(args.config)
    result = app.run_realtime(
        cfg,
        log,
        args.duration,
        args.telemetry,
        args.controller,
        config_path=os.path.abspath(reload_from) if reload_from else None,  # SIGHUP re-reads it
        view=args.view,
    )
    common.print_summary(result.as_dict(), args.json)
    return common.telemetry_status(result)
