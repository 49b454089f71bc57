"""``regenctl reload --pid PID``: make a running daemon re-read its config and say how it went.

For ``ExecReload=`` (systemd 252 has no ``Type=notify-reload``): ``systemctl reload regenctl``
then fails when the new file was rejected and succeeds when it was applied, instead of always
succeeding as ``kill -HUP`` does.

It reads the daemon's status (``--socket``, else found as ``regenctl status`` finds it, not
through the config file: that may be the very file that is wrong; its ``pid`` must be
``PID``), notes how many reloads the daemon has started, sends SIGHUP, and waits on the status
socket for a reload started after that (the daemon numbers them: ``reload.last.id``) to end:
``applied`` (the loop took the new live keys over at a cycle boundary) or ``rejected`` (the
file is invalid: the running config stays). A reload started after the note read the file
after the operator edited it, so it is the one this command caused, or a later one that covers
it (SIGHUPs that arrive while one runs are coalesced into the next).

Exit status: 0 applied, 1 rejected or no answer in time (``--timeout``), 2 usage. Under journald
the result is one journal entry (err when it failed).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from collections.abc import Sequence
from typing import Any

from regenctl.cli import status as status_cli
from regenctl.runtime import journal
from regenctl.runtime.service.status import StatusError, read_status

#: How often the status is read while waiting, s.
POLL_S = 0.05


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--pid", type=int, required=True, help="the daemon's PID ($MAINPID)")
    p.add_argument("--socket", metavar="PATH", default=None, help="the daemon's status socket")
    p.add_argument(
        "--timeout",
        type=float,
        default=20.0,
        metavar="S",
        help="longest wait for the reload to end, s (default 20)",
    )


def _say(ok: bool, text: str, fields: dict[str, Any]) -> None:
    if journal.under_journald():
        journal.write_event(
            {"event": "reload_result", "message": text, **fields}, "info" if ok else "error"
        )
    else:
        print(text, file=sys.stdout if ok else sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    """Send SIGHUP to ``--pid`` and wait for the reload it caused; 0 applied, 1 not."""
    if args.pid <= 1:
        print(f"error: --pid: expected the daemon's PID, got {args.pid}", file=sys.stderr)
        return 2
    if not 0 < args.timeout <= 3600:
        print(
            f"error: --timeout: expected seconds in (0, 3600], got {args.timeout:g}",
            file=sys.stderr,
        )
        return 2
    q = argparse.Namespace(socket=args.socket, config=None, timeout=2.0)
    try:
        path, doc = status_cli.find_and_read(q)
    except (StatusError, OSError) as exc:
        _say(False, f"error: reload: {exc}", {"pid": args.pid})
        return 1
    if doc.get("pid") != args.pid:
        _say(
            False,
            f"error: reload: {path} is the status socket of pid {doc.get('pid')}, not of "
            f"{args.pid}",
            {"pid": args.pid},
        )
        return 1
    before = _started(doc)
    try:
        os.kill(args.pid, signal.SIGHUP)
    except OSError as exc:
        _say(False, f"error: reload: pid {args.pid}: {exc.strerror}", {"pid": args.pid})
        return 1
    end = time.monotonic() + args.timeout
    last: dict[str, Any] = {}
    while time.monotonic() < end:
        time.sleep(POLL_S)
        try:
            doc = status_cli.check_document(read_status(path, timeout_s=2.0))
        except (StatusError, OSError) as exc:
            _say(False, f"error: reload: {path}: {exc}", {"pid": args.pid})
            return 1
        last = (doc.get("reload") or {}).get("last") or {}
        rid = last.get("id")
        if isinstance(rid, int) and rid > before and last.get("result") in ("applied", "rejected"):
            return _report(rid, last)
    shown = f" (reload {last.get('id')} {last.get('result')})" if last else ""
    _say(
        False, f"error: reload: no reload ended within {args.timeout:g} s{shown}", {"pid": args.pid}
    )
    return 1


def _started(doc: dict[str, Any]) -> int:
    r = doc.get("reload") or {}
    n = r.get("started", r.get("requested", 0))
    return n if isinstance(n, int) else 0


def _report(rid: int, last: dict[str, Any]) -> int:
    clean = status_cli.clean
    if last.get("result") == "applied":
        changed = ", ".join(clean(str(k)) for k in last.get("changed") or []) or "nothing"
        pending = last.get("restart_pending") or []
        more = (
            f"; restart needed for {', '.join(clean(str(k)) for k in pending)}" if pending else ""
        )
        _say(
            True,
            f"reload {rid} applied: changed {changed}{more}",
            {"reload": rid, "result": "applied", "changed": last.get("changed") or []},
        )
        return 0
    error = clean(str(last.get("error", "")))
    _say(
        False,
        f"error: reload {rid} rejected: {error}",
        {"reload": rid, "result": "rejected", "error": error},
    )
    return 1


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="regenctl reload", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
