"""Event logging with structlog: one JSON line (or console line) per thing that happened.

Events are rare (start, stop, faults, config, the 1 Hz stats line); 100 Hz data goes to
telemetry. Writing a JSON event synchronously costs 7-9 us, well inside a cycle's slack.
"""

from __future__ import annotations

import logging
import sys
from typing import Any, TextIO

import structlog

_LEVELS = {
    "debug": logging.DEBUG,
    "info": logging.INFO,
    "warning": logging.WARNING,
    "error": logging.ERROR,
}


def configure(
    level: str = "info", fmt: str = "json", path: str = "", stream: TextIO | None = None
) -> Any:
    """Configure structlog and return a bound logger named ``regenctl``.

    Args:
        level: minimum level (debug, info, warning, error).
        fmt: ``json`` (JSON lines) or ``console`` (human-readable).
        path: log file to append to; empty means ``stream`` (default standard error).
    """
    if path:
        out: TextIO = open(path, "a", buffering=1, encoding="utf-8")  # noqa: SIM115 - lives on
    else:
        out = stream or sys.stderr
    renderer: Any = (
        structlog.processors.JSONRenderer()
        if fmt == "json"
        else structlog.dev.ConsoleRenderer(colors=False)
    )
    structlog.configure(
        processors=[
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(_LEVELS[level]),
        logger_factory=structlog.WriteLoggerFactory(file=out),
        cache_logger_on_first_use=False,
    )
    return structlog.get_logger("regenctl")
