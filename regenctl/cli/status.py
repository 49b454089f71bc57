"""``regenctl status``: what a running daemon is doing, from its status socket.

The daemon (:class:`regenctl.runtime.service.status.StatusServer`) answers every connection
with one JSON document; this client prints it as text (default), as JSON (``--json``) or again every
``--watch`` seconds. The socket is ``--socket``, else the one the config names
(``daemon.status_socket``), else the runtime directory's default
(:func:`regenctl.runtime.service.status.default_status_path`).

Exit status: 0, or 1 when no daemon answers (``error: <socket>: <why>``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from typing import Any

from regenctl.runtime.service.status import default_status_path, read_status


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The status subcommand's options (shared by ``regenctl status`` and ``-m``)."""
    p.add_argument("--socket", metavar="PATH", default=None, help="the daemon's status socket")
    p.add_argument(
        "--config", metavar="FILE", default=None, help="take the socket path from this config"
    )
    p.add_argument("--json", action="store_true", help="print the JSON document")
    p.add_argument(
        "--watch",
        nargs="?",
        type=float,
        const=1.0,
        default=None,
        metavar="S",
        help="print again every S seconds (default 1) until interrupted",
    )


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):
        return ", ".join(f"{k}={_fmt(x)}" for k, x in v.items()) or "none"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v) or "none"
    return "-" if v is None else str(v)


#: (label, key) of the text view, in order; missing keys are skipped.
_TEXT = (
    ("mode", "mode"),
    ("law", "law"),
    ("gains", "gains"),
    ("fail-safe resistance, Ohm", "fail_safe_ohm"),
    ("health", "health"),
    ("last u, N", "u_n"),
    ("Re commanded / at angle, Ohm", None),
    ("angle commanded / measured, deg", None),
    ("power now, W", "power_w"),
    ("energy since start, J", "energy_j"),
    ("cycles / missed / overruns", None),
    ("fail-safe cycles", "fail_safe_cycles"),
    ("end-stop protection cycles", "end_stop_cycles"),
    ("active faults", "active_faults"),
    ("faults seen (cycles)", "faults"),
    ("real time", "realtime"),
    ("reload", "reload"),
    ("restart pending", "restart_pending"),
    ("log lines dropped", "log_lines_dropped"),
    ("uptime, s", "uptime_s"),
    ("pid", "pid"),
)


def render_text(doc: dict[str, Any]) -> str:
    """The status document as aligned text lines."""
    if "error" in doc and len(doc) == 1:
        return f"status error: {doc['error']}"
    lines = []
    for label, key in _TEXT:
        if key is None:
            if label.startswith("Re"):
                v: Any = f"{_fmt(doc.get('re_cmd_ohm'))} / {_fmt(doc.get('re_ohm'))}"
            elif label.startswith("angle"):
                v = f"{_fmt(doc.get('angle_cmd_deg'))} / {_fmt(doc.get('angle_meas_deg'))}"
            else:
                v = (
                    f"{_fmt(doc.get('cycles'))} / {_fmt(doc.get('missed_deadlines'))} / "
                    f"{_fmt(doc.get('overruns'))}"
                )
        elif key in doc:
            v = _fmt(doc[key])
        else:
            continue
        lines.append(f"{label:>32}: {v}")
    for phase, s in (doc.get("timing_us") or {}).items():
        lines.append(f"{'timing ' + phase + ', us':>32}: {_fmt(s)}")
    for role, diag in (doc.get("hal") or {}).items():
        if diag:
            lines.append(f"{'hal ' + role:>32}: {_fmt(diag)}")
    return "\n".join(lines)


def socket_path(args: argparse.Namespace) -> str:
    """The socket to ask: --socket, the config's, or the default."""
    if args.socket:
        return str(args.socket)
    configured = ""
    if args.config:
        from regenctl.runtime.config import load_config

        configured = load_config(args.config).daemon.status_socket
    return str(default_status_path(configured))


def run(args: argparse.Namespace) -> int:
    """Print the status once, or every ``--watch`` seconds; 1 when nothing answers."""
    path = socket_path(args)
    while True:
        try:
            doc = read_status(path)
        except (OSError, ValueError) as exc:
            print(f"error: {path}: {exc}", file=sys.stderr)
            return 1
        if args.json:
            print(json.dumps(doc), flush=True)
        else:
            print(render_text(doc), flush=True)
        if args.watch is None:
            return 0
        try:
            time.sleep(max(0.1, args.watch))
        except KeyboardInterrupt:
            return 0
        if not args.json:
            print(flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="regenctl status", description=__doc__.splitlines()[0])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
