"""The ``regenctl`` command line: :func:`main` and the table of commands (:data:`COMMANDS`).

Commands:
    run            the daemon in real time (default config: the simulated seat, random road)
    simulate       the same loop in virtual time, as fast as it goes, with a summary
    evaluate       compare controllers on one seeded excitation (ISO 2631-1, Tables 3 and 4)
    analyze        the same figures from a recorded telemetry CSV (or its MDF4 / MCAP record)
    export         a telemetry CSV as ASAM MDF4 or MCAP, the CAN trace of the run attached
    replay         re-run a recorded CAN trace (BLF, ASC, candump .log) through the controller
    plant          the bench's simulated seat in real time, behind CAN and a serial pty
    bound          the comfort bound: the clairvoyant optimum of the resistance sequence
    design         H-infinity gains from the config's seat model (Eq. 20), checked independently
    identify       Table 1 / Table 2 parameters and the rheostat rate from test records
    check-config   validate a config file and print the effective configuration
    tune           search a law's parameters for the best ride comfort (local cores or Dask)
    status         what a running daemon is doing (its status socket)
    reload         make a running daemon re-read its config; exit 1 when it was rejected
    campaign       the fault campaign on the simulated seat

Each command is one module of this package (``regenctl.cli.check_config`` for ``check-config``)
with the same three names: ``DESCRIPTION`` (optional, for its ``--help``), ``add_arguments(parser)``
and ``run(args) -> int`` (the exit status). A command module imports at its top only the standard
library and :mod:`regenctl.cli.common`; what it runs is imported inside ``run``. The module top
of this package imports only the standard library and :mod:`regenctl.runtime.signals` (itself
standard library only), installed by the first statement of :func:`main`. Only the chosen
command's module is imported and only its arguments are declared, so ``regenctl --help`` loads
nothing but argparse, and each command loads what it runs and nothing else.

Exit status, the same for every command (docs/deployment.md, "Exit status"):
    0    done; a run stopped by a signal (systemctl stop, SIGTERM, SIGINT) is a success
    1    the command ran to its end but its result is incomplete or failed a check: telemetry
         rows lost, a damaged trace, a design that failed its independent check, an
         identification that did not converge, no tuning candidate within the bounds, a fault
         kind the campaign saw not fail safe
    2    a bad command-line value, or a bad input file named on the command line (a trace, a
         telemetry CSV, a replay record, record files)
    3    a hardware error: a device that cannot be opened or fails beyond recovery
    78   a bad config file (EX_CONFIG of sysexits.h): unreadable, invalid YAML, a bad key, a path
         start-up cannot use, a HAL plugin it chooses that cannot be loaded. Restarting does
         not help: the service unit does not restart on it (RestartPreventExitStatus=78)
    130  interrupted from a terminal (Ctrl-C) in a command that does not treat it as a stop
Every error is one line on standard error (``error: <file>: <key>: <what>`` or
``error: --option: <what>``), after nothing but ``warning:`` lines; nothing starts.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

from regenctl.runtime import signals

#: Every command: its name, the module of this package that holds it, its line in ``--help``.
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("run", "run the daemon in real time"),
    "simulate": ("simulate", "run the loop in virtual time on the simulated seat"),
    "evaluate": ("evaluate", "compare controllers on one seeded excitation"),
    "analyze": ("analyze", "ISO 2631-1 figures of a recorded telemetry CSV, MDF4 or MCAP"),
    "export": ("export", "a telemetry record as ASAM MDF4 or MCAP (asammdf, CANape, Foxglove)"),
    "bound": ("bound", "comfort bound: the clairvoyant optimum of the resistance sequence"),
    "design": ("design", "H-infinity state feedback from the config's seat model (Eq. 20)"),
    "identify": ("identify", "identify Table 1/2 parameters from force-displacement test records"),
    "replay": (
        "replay",
        "re-run a recorded CAN trace through the controller (hal.can section)",
    ),
    "plant": ("plant", "the bench's simulated seat in real time, behind CAN and a serial pty"),
    "check-config": ("check_config", "validate a config file, print the effective config"),
    "tune": (
        "tune",
        "search a law's parameters for the lowest Wk a_w (or VDV) under a stroke bound",
    ),
    "status": ("status", "what a running daemon is doing"),
    "reload": ("reload", "make a running daemon re-read its config and say how it went"),
    "campaign": ("campaign", "the fault campaign (simulated seat)"),
}


def command_module(name: str) -> Any:
    """The module of command ``name`` (imported now)."""
    import importlib

    return importlib.import_module(f"{__name__}.{COMMANDS[name][0]}")


def _chosen(argv: Sequence[str]) -> str | None:
    """The command ``argv`` names: its first word that is not an option (as argparse reads it:
    the top level takes no option but ``-h``)."""
    for i, word in enumerate(argv):
        if word == "--":
            return argv[i + 1] if i + 1 < len(argv) else None
        if not word.startswith("-"):
            return word
    return None


def build_parser(argv: Sequence[str] | None = None) -> Any:
    """The ``regenctl`` parser with the arguments of the command ``argv`` names declared (every
    command's when ``argv`` is None); ``args.handler`` is the chosen command's ``run``."""
    from regenctl.cli.common import Parser

    p = Parser(
        prog="regenctl",
        description="H-infinity controller daemon for an energy-regenerative seat suspension",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = None if argv is None else _chosen(argv)
    for name, (_module, help_line) in COMMANDS.items():
        if argv is not None and name != chosen:
            sub.add_parser(name, help=help_line, add_help=False)
            continue
        module = command_module(name)
        sp = sub.add_parser(name, help=help_line, description=getattr(module, "DESCRIPTION", None))
        module.add_arguments(sp)
        sp.set_defaults(handler=module.run)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``regenctl`` console script; returns the exit status."""
    signals.install(argv)  # first: every signal handled or blocked from here on (a daemon)
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser(argv).parse_args(argv)
    except SystemExit as exc:  # a usage error (one line, printed) or --help
        return exc.code if isinstance(exc.code, int) else 2
    from regenctl.cli.common import exit_status

    try:
        return args.handler(args)
    except (Exception, KeyboardInterrupt) as exc:
        return exit_status(exc)


if __name__ == "__main__":
    sys.exit(main())
