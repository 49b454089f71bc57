"""``regenctl status``: what a running daemon is doing, from its status socket.

The daemon (:class:`regenctl.runtime.service.status.StatusServer`) answers every connection
with one JSON document; this client prints it as text (default), as JSON (``--json``) or again
every ``--watch`` seconds.

Where it looks, in order (:func:`candidates`): ``--socket`` alone when given; else the socket
the config names (``--config``, ``daemon.status_socket``), ``$RUNTIME_DIRECTORY``,
``/run/regenctl/`` (systemd's ``RuntimeDirectory=``, where the unit puts it), then
``$XDG_RUNTIME_DIR/regenctl/`` and ``/tmp/regenctl-<uid>/``. The first that answers is used; the
last two are used only when this user (or root) owns the directory and nobody else can write
in it (another user could have planted a socket there). When none answers, the error names
every place and why.

Nothing from the server is trusted: the exchange has a deadline (``--timeout``) and a size cap,
the answer must be a JSON object whose known fields have their types, and control characters
are stripped before anything reaches the terminal.

Exit status: 0, or 1 when no daemon answers or the answer is not a status document (one
``error:`` line).
"""

from __future__ import annotations

import argparse
import json
import os
import stat
import sys
import time
from collections.abc import Sequence
from typing import Any

from regenctl.runtime.service.status import StatusError, read_status

#: The status socket's file name in a runtime directory.
SOCKET_NAME = "status.sock"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The status subcommand's options (shared by ``regenctl status`` and ``-m``)."""
    p.add_argument("--socket", metavar="PATH", default=None, help="the daemon's status socket")
    p.add_argument(
        "--config", metavar="FILE", default=None, help="take the socket path from this config"
    )
    p.add_argument("--json", action="store_true", help="print the JSON document")
    p.add_argument(
        "--timeout",
        type=float,
        default=2.0,
        metavar="S",
        help="longest wait for a whole answer, s (default 2)",
    )
    p.add_argument(
        "--watch",
        nargs="?",
        type=float,
        const=1.0,
        default=None,
        metavar="S",
        help="print again every S seconds (default 1) until interrupted",
    )


def clean(text: str) -> str:
    """``text`` without control or format characters (escape sequences, bidi overrides, ...):
    a string from the server never drives the terminal."""
    return "".join(ch if ch.isprintable() else "?" for ch in text)


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):
        return ", ".join(f"{clean(str(k))}={_fmt(x)}" for k, x in v.items()) or "none"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v) or "none"
    return "-" if v is None else clean(str(v))


# -- the document's shape ------------------------------------------------------------------------
_NUM = (int, float)
#: The type each known field must have (a tuple of types; None allowed where listed).
_FIELDS: dict[str, tuple[type, ...]] = {
    "pid": (int,),
    "uptime_s": _NUM,
    "config": (str, type(None)),
    "ready": (bool,),
    "stopping": (bool,),
    "law": (str,),
    "gains": (list, type(None)),
    "fail_safe_ohm": (*_NUM, type(None)),
    "end_stop_cycles": (int, type(None)),
    "realtime": (dict,),
    "notify": (dict,),
    "reload": (dict,),
    "restart_pending": (list,),
    "log_lines_dropped": (int,),
    "signals": (dict,),
    "mode": (str,),
    "waiting_for": (dict,),
    "t_s": _NUM,
    "cycle": (int,),
    "cycles": (int,),
    "missed_deadlines": (int,),
    "overruns": (int,),
    "fail_safe_cycles": (int,),
    "health": (dict,),
    "u_n": (*_NUM, type(None)),
    "re_cmd_ohm": (*_NUM, type(None)),
    "re_ohm": (*_NUM, type(None)),
    "angle_cmd_deg": (*_NUM, type(None)),
    "angle_meas_deg": (*_NUM, type(None)),
    "power_w": (*_NUM, type(None)),
    "energy_j": (*_NUM, type(None)),
    "active_faults": (list,),
    "timing_us": (dict,),
    "faults": (dict,),
    "hal": (dict,),
}
_TYPE_NAMES = {
    int: "an integer",
    float: "a number",
    str: "a string",
    bool: "true/false",
    list: "a list",
    dict: "an object",
    type(None): "null",
}


def _kind(v: Any) -> str:
    return _TYPE_NAMES.get(type(v), type(v).__name__)


def check_document(doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` when it is a status document: ``pid`` and ``mode`` there, every known field of
    its type (true/false is no integer here); :class:`StatusError` naming the field otherwise.
    A document that is only ``{"error": ...}`` is the daemon saying why it cannot answer."""
    if isinstance(doc.get("error"), str) and "pid" not in doc:
        raise StatusError(f"the daemon says: {clean(doc['error'])[:300]}")
    for key in ("pid", "mode"):
        if key not in doc:
            raise StatusError(f"not a regenctl status document: no {key!r}")
    for key, types in _FIELDS.items():
        if key not in doc:
            continue
        v = doc[key]
        ok = isinstance(v, types) and not (isinstance(v, bool) and bool not in types)
        if not ok:
            want = " or ".join(_TYPE_NAMES.get(t, t.__name__) for t in types)
            raise StatusError(f"status document: {key}: expected {want}, got {_kind(v)}")
    return doc


#: (label, key) of the text view, in order; missing keys are skipped.
_TEXT = (
    ("mode", "mode"),
    ("waiting for", "waiting_for"),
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
    ("signals received", "signals"),
    ("uptime, s", "uptime_s"),
    ("pid", "pid"),
)


def render_text(doc: dict[str, Any]) -> str:
    """The status document as aligned text lines."""
    if "error" in doc and len(doc) == 1:
        return f"status error: {_fmt(doc['error'])}"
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
        lines.append(f"{'timing ' + clean(str(phase)) + ', us':>32}: {_fmt(s)}")
    for role, diag in (doc.get("hal") or {}).items():
        if diag:
            lines.append(f"{'hal ' + clean(str(role)):>32}: {_fmt(diag)}")
    return "\n".join(lines)


def _env_dirs(env: dict[str, str]) -> list[str]:
    return [d for d in env.get("RUNTIME_DIRECTORY", "").split(":") if d]


def candidates(
    args: argparse.Namespace, env: dict[str, str] | None = None
) -> list[tuple[str, bool]]:
    """(socket path, only-if-mine) in the order they are tried; only-if-mine marks a place any
    user could have made (``$XDG_RUNTIME_DIR``, ``/tmp``)."""
    env = dict(os.environ) if env is None else env
    if args.socket:
        return [(str(args.socket), False)]
    out: list[tuple[str, bool]] = []
    if args.config:
        from regenctl.runtime.config import load_config

        configured = load_config(args.config).daemon.status_socket
        if configured:
            out.append((configured, False))
    out += [(os.path.join(d, SOCKET_NAME), False) for d in _env_dirs(env)]
    out.append((f"/run/regenctl/{SOCKET_NAME}", False))
    if env.get("XDG_RUNTIME_DIR"):
        out.append((os.path.join(env["XDG_RUNTIME_DIR"], "regenctl", SOCKET_NAME), True))
    out.append((f"/tmp/regenctl-{os.getuid()}/{SOCKET_NAME}", True))
    seen: set[str] = set()
    return [c for c in out if not (c[0] in seen or seen.add(c[0]))]  # type: ignore[func-returns-value]


def _untrusted(path: str, mine_only: bool) -> str:
    """Why the socket at ``path`` is not one to ask ('' when it may be asked)."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return "no such socket"
    except OSError as exc:
        return exc.strerror or str(exc)
    if not stat.S_ISSOCK(st.st_mode):
        return "not a socket"
    if mine_only:
        parent = os.path.dirname(path)
        try:
            dst = os.lstat(parent)
        except OSError as exc:
            return exc.strerror or str(exc)
        uid = os.getuid()
        if stat.S_ISLNK(dst.st_mode) or not stat.S_ISDIR(dst.st_mode):
            return f"{parent} is not a directory of its own (a link?): not trusted"
        if dst.st_uid not in (0, uid):
            return f"{parent} is owned by uid {dst.st_uid}, not by this user: not trusted"
        if dst.st_mode & 0o022:
            return f"{parent} is writable by others: not trusted"
    return ""


def find_and_read(args: argparse.Namespace) -> tuple[str, dict[str, Any]]:
    """The first place that answers and its checked document. OSError naming every place
    looked at when none answers; StatusError when the one that answered sent no document."""
    looked = []
    for path, mine_only in candidates(args):
        why = _untrusted(path, mine_only)
        if why:
            looked.append(f"{path} ({why})")
            continue
        try:
            doc = read_status(path, timeout_s=args.timeout)
        except StatusError as exc:
            raise StatusError(f"{path}: {exc}") from None
        except OSError as exc:
            looked.append(f"{path} ({exc.strerror or exc})")
            continue
        try:
            return path, check_document(doc)
        except StatusError as exc:
            raise StatusError(f"{path}: {exc}") from None
    raise OSError(2, "no regenctl daemon answers; looked at: " + "; ".join(looked))


def run(args: argparse.Namespace) -> int:
    """Print the status once, or every ``--watch`` seconds; 1 when nothing answers."""
    if not (args.timeout > 0 and args.timeout <= 3600):
        print(
            f"error: --timeout: expected seconds in (0, 3600], got {args.timeout:g}",
            file=sys.stderr,
        )
        return 2
    path = None
    while True:
        try:
            if path is None:
                path, doc = find_and_read(args)
            else:  # --watch: the same daemon again
                doc = check_document(read_status(path, timeout_s=args.timeout))
        except StatusError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        except OSError as exc:
            where = f"{path}: " if path else ""
            print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
            return 1
        if args.json:
            print(json.dumps(doc, ensure_ascii=True), flush=True)  # escapes control characters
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
