"""What the commands share: the parser, the exit statuses, the argument types, the default
config, the summary and progress printers.

Standard library only at the top: every command module imports this at its own top, and
``regenctl --help`` must not pay for anything a command does not run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable
from typing import Any

DEFAULT_CONFIG = "config/sim.yaml"
CONFIG_HELP = f"YAML config (default: {DEFAULT_CONFIG} if present, else built-in)"
PLANTS = ("integrated", "simplified")

#: Longest --duration / --settle accepted, s (30 days): beyond it a typo, not a run.
MAX_DURATION_S = 30 * 86400.0
#: Largest --seed (a 64-bit signed integer, as a config's seed).
MAX_SEED = 2**63 - 1

# Exit statuses (see the docstring of regenctl.cli and docs/deployment.md, "Exit status").
EXIT_OK = 0
#: The command ran to its end but its result is incomplete or failed a check (telemetry rows
#: lost, a damaged trace, a design that failed its independent check, no feasible candidate).
EXIT_FAILED = 1
#: A bad command-line value (or a bad input file named on the command line).
EXIT_USAGE = 2
#: The hardware failed (a device missing or broken at start-up or beyond recovery).
EXIT_HARDWARE = 3
#: A bad config file (EX_CONFIG of sysexits.h): restarting will not help.
EXIT_CONFIG = 78
#: Interrupted at a terminal (Ctrl-C) outside ``run``, whose stop by signal is a success.
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """A command-line value that parsed as a string but does not mean anything valid."""


class Parser(argparse.ArgumentParser):
    """argparse with errors on one line, in the config errors' form (``error: --opt: what``)."""

    def error(self, message: str) -> Any:  # type: ignore[override]
        text = " ".join(message.split())
        if text.startswith("argument "):
            text = text[len("argument ") :]
            opt, sep, rest = text.partition(": ")
            text = f"{opt.split('/')[-1]}: {rest}" if sep else text
        self.exit(EXIT_USAGE, f"error: {text} (see {self.prog} --help)\n")


def err(text: str) -> None:
    """One line on standard error. A dead or full standard error (a log reader gone) must not
    change what a command does: the line is dropped and stderr is replaced by /dev/null at the
    Python level (descriptor 2 stays, so the event log still counts its own losses)."""
    try:
        print(text, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        sys.stderr = open(os.devnull, "w")  # noqa: SIM115 - replaces stderr for good


def parsed(what: str, parse: Callable[..., Any], text: Any, *args: Any) -> Any:
    """``parse(text, *args)``, turning its ValueError into a UsageError naming ``what``
    (an empty ``what`` when the message already names its subject)."""
    try:
        return parse(text, *args)
    except ValueError as exc:
        raise UsageError(f"{what}: {exc}" if what else str(exc)) from None


# --- argument types ---------------------------------------------------------------------------
def number(
    lo: float | None = None,
    hi: float | None = None,
    *,
    above: bool = False,
    integer: bool = False,
    infinite: bool = False,
    what: str = "",
    unit: str = "",
) -> Callable[[str], Any]:
    """An argparse type: a number (a whole one with ``integer``) >= ``lo`` (> ``lo`` with
    ``above``) and <= ``hi``; finite unless ``infinite`` (then ``inf`` is taken).

    Text that is no such number gives ``expected <what> (a number > 0), got 'x'``; a number above
    ``hi`` gives ``<x> <unit> is above the maximum <hi> <unit>``, as a config key would.
    """
    kind = "a whole number" if integer else "a number"
    if lo is not None:
        kind += f" {'>' if above else '>='} {lo:g}"
    expected = f"expected {what} ({kind})" if what else f"expected {kind}"
    suffix = f" {unit}" if unit else ""

    def parse(text: str) -> float | int:
        try:
            value: float | int = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{expected}, got {text!r}") from None
        low = lo is not None and (value <= lo if above else value < lo)
        if math.isnan(value) or (math.isinf(value) and not infinite) or low:
            raise argparse.ArgumentTypeError(f"{expected}, got {text!r}")
        if hi is not None and value > hi:
            shown, limit = (str(value), str(hi)) if integer else (f"{value:g}", f"{hi:g}")
            raise argparse.ArgumentTypeError(
                f"{shown}{suffix} is above the maximum {limit}{suffix}"
            )
        return value

    return parse


#: A duration > 0, s, at most :data:`MAX_DURATION_S`.
positive_seconds = number(0.0, MAX_DURATION_S, above=True, what="seconds", unit="s")
#: A duration >= 0, s, at most :data:`MAX_DURATION_S`.
nonnegative_seconds = number(0.0, MAX_DURATION_S, what="seconds", unit="s")
#: A seed: a whole number in [0, 2**63 - 1].
seed = number(0, MAX_SEED, integer=True)
#: A finite number > 0.
positive = number(0.0, above=True)


def add_config(p: argparse.ArgumentParser, text: str = CONFIG_HELP) -> None:
    """``--config FILE`` (default: :data:`DEFAULT_CONFIG` if present, see :func:`load`)."""
    p.add_argument("--config", metavar="FILE", default=None, help=text)


def add_controller(p: argparse.ArgumentParser) -> None:
    """``--controller SPEC``: the law, as :func:`regenctl.runtime.control.laws` parses it; the
    forms in the help are the law registry's (no numpy: the law modules are light)."""
    from regenctl.runtime.control import laws

    help_text = f"{laws.help_text()} (default: control.law of the config)"
    p.add_argument("--controller", metavar="SPEC", default=None, help=help_text)


# --- config -----------------------------------------------------------------------------------
def config_path(path: str | None) -> str | None:
    """``path``, or :data:`DEFAULT_CONFIG` when none is given and it exists (else None: the
    built-in defaults)."""
    if path is None and os.path.exists(DEFAULT_CONFIG):
        return DEFAULT_CONFIG
    return path


def load(path: str | None, *, quiet: bool = False) -> Any:
    """The config of ``--config`` (or the default one, or the built-in defaults, saying so on
    standard error); its warnings on standard error. Raises ConfigError for a bad file."""
    from regenctl.runtime.config import load_config

    source = config_path(path)
    if source is None and not quiet:
        err(
            f"warning: no --config given and no {DEFAULT_CONFIG} in {os.getcwd()}: "
            "using the built-in defaults"
        )
    cfg = load_config(source)
    if not quiet:
        for text in cfg.warnings():
            err(f"warning: {source or 'built-in defaults'}: {text}")
    return cfg


def check_duration(duration_s: float | None, cfg: Any) -> None:
    """A run shorter than one control period has nothing to show: UsageError."""
    if duration_s is not None and duration_s < cfg.period_s:
        raise UsageError(
            f"--duration: {duration_s:g} s is shorter than one control period ({cfg.period_s:g} s)"
        )


def need_matplotlib(option: str = "--plots") -> None:
    """Plots need the optional plotting dependency; say how to get it."""
    import importlib.util

    if importlib.util.find_spec("matplotlib") is None:
        raise UsageError(f"{option} needs matplotlib: pip install 'regenctl[plots]'")


# --- output -----------------------------------------------------------------------------------
def print_summary(summary: dict[str, Any], as_json: bool) -> None:
    """A run's summary: one JSON object, or aligned ``key: value`` lines (nested keys dotted)."""
    if as_json:
        print(json.dumps(summary, sort_keys=False))
        return

    def show(prefix: str, value: Any) -> None:
        if isinstance(value, dict) and any(isinstance(v, dict) for v in value.values()):
            for k, v in value.items():
                show(f"{prefix}.{k}", v)
        elif isinstance(value, dict):
            inner = ", ".join(f"{k}={v}" for k, v in value.items()) or "none"
            print(f"{prefix:>26}: {inner}")
        else:
            print(f"{prefix:>26}: {value}")

    for key, value in summary.items():
        show(key, value)


def telemetry_status(result: Any) -> int:
    """Exit status of a run: 1 (with an error line) when telemetry lost rows, else 0."""
    lost = result.telemetry_rows_lost
    if lost:
        err(
            f"error: telemetry: {lost} of {result.cycles} rows did not reach the file "
            "(see the telemetry_error events)"
        )
        return EXIT_FAILED
    return EXIT_OK


def progress() -> Callable[[str], None] | None:
    """A printer of progress lines for a terminal; None when standard error is piped."""
    if not sys.stderr.isatty():
        return None
    return lambda line: print(f"  {line}", file=sys.stderr, flush=True)


def sim_progress() -> Callable[[float, float | None], None] | None:
    """A one-line ``simulated 120 / 3600 s`` counter on a terminal; None when piped."""
    if not sys.stderr.isatty():
        return None

    def show(done_s: float, total_s: float | None) -> None:
        total = f" / {total_s:.0f}" if total_s else ""
        print(f"\r  simulated {done_s:.0f}{total} s", end="", file=sys.stderr, flush=True)

    return show


# --- errors -----------------------------------------------------------------------------------
def exit_status(exc: BaseException) -> int:
    """The exit status for what a command raised, after printing its one ``error:`` line
    (module docstring of :mod:`regenctl.cli`). What is not an expected error (a bug) is raised
    again, with its traceback."""
    from hal.base import HalError
    from hal.params import ConfigError
    from hal.registry import PluginError

    if isinstance(exc, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    if isinstance(exc, BrokenPipeError):  # `regenctl ... | head`: the reader left
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILED
    if isinstance(exc, UsageError):
        err(f"error: {exc}")
        return EXIT_USAGE
    if isinstance(exc, PluginError):  # a backend the config chose that cannot be loaded
        err(f"error: {exc}")
        return EXIT_CONFIG
    if isinstance(exc, ConfigError):
        err(f"error: {exc}")
        # a command-line value checked by the config's rules (--telemetry) is a usage error
        return EXIT_USAGE if exc.key.startswith("--") else EXIT_CONFIG
    if isinstance(exc, HalError):
        if isinstance(exc, ValueError):  # a bad input file (e.g. a replay CSV), not the hardware
            err(f"error: {exc}")
            return EXIT_USAGE
        err(f"error: hardware: {exc}")
        return EXIT_HARDWARE
    if isinstance(exc, OSError):
        where = f"{exc.filename}: " if exc.filename else ""
        err(f"error: {where}{exc.strerror or exc}")
        return EXIT_USAGE
    raise exc
