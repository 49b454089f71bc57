"""The live view in the running daemon (``app.run_realtime`` in this process: the simulated seat
on the wall clock, telemetry on): a client that never reads leaves the loop and the telemetry as
they are; a view that cannot start is logged and the run goes on without it; without
``view.enabled`` no view starts. (A client of a ``regenctl run --view`` process receiving rows
equal to its telemetry file: ``tests/e2e/test_view_process.py``.)

No fixed run time and no fixed sleep: the client starts once the view logged its address
(``view_started``), connects once the port answers, knows its subscription is live from the
first status message, and the run ends on a stop request once the client is done. Timing is
measured in ``benchmarks/bench_view.py``, never asserted here.
"""

from __future__ import annotations

import asyncio
import io
import json
import socket
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Any

from regenctl.runtime import app
from regenctl.runtime.config import Config, parse_config
from regenctl.runtime.log import configure
from regenctl.runtime.records.messages import TOPIC_ROW, TOPIC_STATUS
from tests.regenctl.runtime.foxglove_client import Client

WAIT_S = 120.0


def _cfg(tmp_path, **view: Any) -> Config:
    return parse_config(
        {
            "loop": {"lock_memory": False},
            "daemon": {"status_max_clients": 0, "watchdog": False},
            "view": {"enabled": True, "port": 0, "status_interval_s": 0.2, **view},
            "telemetry": {"path": str(tmp_path / "run.csv")},
            "logging": {"level": "info"},
        }
    )


def _events(buf: io.StringIO, name: str) -> list[dict]:
    out = []
    for line in buf.getvalue().splitlines():
        try:
            e = json.loads(line)
        except ValueError:
            continue
        if e.get("event") == name:
            out.append(e)
    return out


def _wait_event(buf: io.StringIO, *names: str) -> dict:
    """The first of the events ``names`` logged (waits for it: the daemon's own handshake)."""
    end = time.monotonic() + WAIT_S
    while time.monotonic() < end:
        for name in names:
            found = _events(buf, name)
            if found:
                return found[0]
        time.sleep(0.02)  # a polling interval, not a readiness guess
    raise AssertionError(f"none of {names} logged in {WAIT_S:.0f} s")


def run_daemon(
    monkeypatch, cfg: Config, client: Callable[[int], Awaitable[Any]] | None
) -> tuple[Any, Any, io.StringIO]:
    """``run_realtime(cfg)`` here; ``client(port)`` in a thread once the view is up (None: no
    client, the run stops after its first good cycle). Returns the loop's result, the client's
    result and the daemon's log."""
    buf = io.StringIO()
    log = configure("info", "json", "", stream=buf)
    loops: list[Any] = []
    build_loop = app.build_loop

    def capture(*args: Any, **kw: Any) -> Any:
        loops.append(build_loop(*args, **kw))
        return loops[-1]

    monkeypatch.setattr(app, "build_loop", capture)
    out: dict[str, Any] = {}

    def body() -> None:
        try:
            if client is None:
                _wait_event(buf, "ready")  # the first good cycle
            else:
                started = _wait_event(buf, "view_started", "view_failed")
                assert started["event"] == "view_started", started
                out["client"] = asyncio.run(client(int(started["url"].rsplit(":", 1)[1])))
        except BaseException as exc:  # reported by the caller
            out["error"] = exc
        finally:
            loops[0].request_stop()  # built before the view starts

    t = threading.Thread(target=body, daemon=True)
    t.start()
    result = app.run_realtime(cfg, log)
    t.join(WAIT_S)
    if "error" in out:
        raise out["error"]
    return result, out.get("client"), buf


def _file(tmp_path) -> dict[int, str]:
    """The telemetry file's rows by cycle number."""
    lines = (tmp_path / "run.csv").read_text().splitlines()[1:]
    return {int(line.split(",", 2)[1]): line for line in lines}


def test_a_client_that_never_reads_leaves_the_loop_and_the_telemetry_as_they_are(
    monkeypatch, tmp_path
):
    """One client subscribes and never reads again (then crashes); a second one watches the
    view's status until 300 more rows went out past the stalled one. Every cycle has its row
    in the file and in the view's hand-off."""

    async def client(port: int) -> tuple[int, int]:
        small = socket.socket()  # a small receive buffer: the stall reaches the server soon
        small.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        small.connect(("127.0.0.1", port))
        stalled = await Client.connect(port, sock=small)
        await stalled.subscribe(TOPIC_ROW)
        stalled.ws.transport.pause_reading()  # never reads again
        watcher = await Client.connect(port)
        await watcher.subscribe(TOPIC_STATUS)
        ((_, doc),) = await watcher.messages(TOPIC_STATUS, 1)
        start = doc["view"]["rows_published"]
        while doc["view"]["rows_published"] < start + 300:
            ((_, doc),) = await watcher.messages(TOPIC_STATUS, 1)
        stalled.ws.transport.abort()  # and then it crashes
        await watcher.ws.close()
        return start, doc["view"]["rows_published"]

    cfg = _cfg(tmp_path, client_backlog=8)
    result, (start, end), buf = run_daemon(monkeypatch, cfg, client)
    assert end >= start + 300
    by_cycle = _file(tmp_path)
    assert len(by_cycle) == result.telemetry_rows == result.cycles > 300
    assert result.telemetry_rows_lost == 0
    assert result.cycles + result.missed_deadlines == result.periods
    (stopped,) = _events(buf, "view_stopped")
    assert stopped["rows_offered"] == result.cycles and stopped["errors"] == 0
    assert stopped["rows_dropped"] == 0  # the view's own hand-off kept up with the loop


def test_a_view_that_cannot_start_is_logged_and_the_run_goes_on(monkeypatch, tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result, _, buf = run_daemon(monkeypatch, _cfg(tmp_path, port=port), None)
    (failed,) = _events(buf, "view_failed")
    assert f"cannot listen on 127.0.0.1:{port}" in failed["error"]
    assert not _events(buf, "view_started")
    assert result.cycles > 0 and len(_file(tmp_path)) == result.telemetry_rows == result.cycles


def test_without_view_enabled_no_view_is_started(monkeypatch, tmp_path):
    cfg = _cfg(tmp_path, enabled=False)
    result, _, buf = run_daemon(monkeypatch, cfg, None)
    assert not _events(buf, "view_started") and not _events(buf, "view_failed")
    assert result.cycles > 0
