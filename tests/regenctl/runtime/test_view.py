"""The live view: a real WebSocket client speaking the Foxglove SDK's protocol subscribes and gets
the rows the loop handed over, equal to them; slow, stalled and crashed clients change nothing for
the loop's side; the hand-off is bounded; a port in use is one clear error."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import socket
import sys
import time

import pytest

from regenctl.runtime.records.messages import TOPIC_ROW, TOPIC_STATUS, row_values
from regenctl.runtime.telemetry.schema import COLUMNS
from regenctl.runtime.view import LiveView, ViewConfig, ViewError
from tests.regenctl.runtime.foxglove_client import Client


def _row(k: int, t0: float = 1000.0) -> tuple:
    row = [0.0] * len(COLUMNS)
    row[0], row[1] = t0 + k * 0.01, k
    row[COLUMNS.index("h_m")] = 0.001 * k
    row[COLUMNS.index("current_a")] = math.nan if k % 7 == 0 else 0.1 * k
    row[COLUMNS.index("fault")] = 7 if k % 7 == 0 else 0
    row[COLUMNS.index("health")] = 8 if k % 7 == 0 else 0
    row[COLUMNS.index("branch")] = 1
    return tuple(row)


def _same(a: tuple, b: list[float]) -> bool:
    return all((x != x and y != y) or x == y for x, y in zip(a, b, strict=True))


def _config(**kw) -> ViewConfig:
    kw.setdefault("status_interval_s", 0.05)  # the client's subscription handshake: quick
    return ViewConfig(enabled=True, port=0, **kw)


def _view(wall_offset_s: float | None = None, **kw) -> LiveView:
    """A view on a free port with a status document (the clients' subscription handshake)."""
    return LiveView(_config(**kw), status=lambda: {"mode": "test"}, wall_offset_s=wall_offset_s)


def test_a_subscribed_client_receives_every_row_equal_to_the_one_handed_over():
    rows = [_row(k) for k in range(300)]

    async def go(view: LiveView) -> list[tuple[int, dict]]:
        c = await Client.connect(view.port)
        schema = json.loads(c.channels[TOPIC_ROW]["schema"])
        assert schema["title"] == "regenctl.TelemetryRow"
        assert c.channels[TOPIC_ROW]["encoding"] == "json"
        await c.subscribe(TOPIC_ROW)
        for r in rows:
            view.offer(r)
        got = await c.messages(TOPIC_ROW, len(rows))
        await c.ws.close()
        return got

    with _view(wall_offset_s=1.7e9) as view:
        got = asyncio.run(go(view))
    assert [msg["cycle"] for _, msg in got] == list(range(300))
    for r, (t_ns, msg) in zip(rows, got, strict=True):
        assert _same(r, row_values(msg))
        assert t_ns == round((r[0] + 1.7e9) * 1e9)
    assert got[7][1]["fault_name"] == "aux_channel" and got[7][1]["unhealthy"] == ["current"]
    assert view.rows_dropped == 0 and view.errors == 0


def test_decimation_publishes_every_nth_row():
    async def go(view: LiveView) -> list[int]:
        c = await Client.connect(view.port)
        await c.subscribe(TOPIC_ROW)
        for k in range(30):
            view.offer(_row(k))
        got = await c.messages(TOPIC_ROW, 10)
        await c.ws.close()
        return [msg["cycle"] for _, msg in got]

    with _view(decimation=3) as view:
        assert asyncio.run(go(view)) == list(range(0, 30, 3))
    assert view.rows_offered == 30 and view.rows_published == 10


def test_the_status_document_goes_out_as_strict_json_with_the_views_counters():
    doc = {"mode": "control", "u_n": math.nan, "timing_us": {"lateness": {"p99_us": 12.5}}}

    async def go(view: LiveView) -> dict:
        c = await Client.connect(view.port)
        await c.subscribe(TOPIC_STATUS)
        ((_, msg),) = await c.messages(TOPIC_STATUS, 1)
        await c.ws.close()
        return msg

    with LiveView(_config(status_interval_s=0.05), status=lambda: doc) as view:
        msg = asyncio.run(go(view))
    assert msg["mode"] == "control" and msg["u_n"] is None
    assert msg["timing_us"]["lateness"]["p99_us"] == 12.5
    assert set(msg["view"]) >= {"rows_offered", "rows_published", "rows_dropped"}


def test_a_client_that_never_reads_stalls_nothing_and_a_reading_one_still_gets_the_latest():
    """A stalled client (subscribed, never reading: its TCP window fills) loses messages of its
    own backlog; the loop's side (offer) and the other client go on."""
    n = 20000

    async def go(view: LiveView) -> int:
        stalled = await Client.connect(view.port)
        await stalled.subscribe(TOPIC_ROW)
        stalled.ws.transport.pause_reading()  # never reads again: the kernel buffers fill
        reader = await Client.connect(view.port)
        await reader.subscribe(TOPIC_ROW)
        for k in range(n):
            view.offer(_row(k))
            if k % 1000 == 0:
                await asyncio.sleep(0.01)  # let the view's thread and the reader run
        last = -1
        while last < n - 1:  # the reader keeps up, whatever the stalled one does
            ((_, msg),) = await reader.messages(TOPIC_ROW, 1)
            last = msg["cycle"]
        await reader.ws.close()
        stalled.ws.transport.abort()  # and then it crashes
        late = await Client.connect(view.port)  # the view still serves after the crash
        await late.subscribe(TOPIC_ROW)
        view.offer(_row(n))
        ((_, msg),) = await late.messages(TOPIC_ROW, 1)
        await late.ws.close()
        assert msg["cycle"] == n
        return last

    with _view(queue_rows=n, client_backlog=64) as view:
        assert asyncio.run(go(view)) == n - 1
    assert view.rows_published == n + 1 and view.errors == 0 and view.rows_dropped == 0


def test_rows_nobody_subscribed_to_are_taken_from_the_hand_off_without_being_encoded(
    monkeypatch,
):
    from regenctl.runtime.records import messages

    encoded: list[int] = []
    real = messages.row_message
    monkeypatch.setattr(messages, "row_message", lambda row: encoded.append(row[1]) or real(row))

    async def go(view: LiveView) -> int:
        for k in range(50):
            view.offer(_row(k))
        end = time.monotonic() + 30
        while view.rows_unwatched < 50 and time.monotonic() < end:
            await asyncio.sleep(0.01)  # polling the view's thread, which takes them
        assert view.rows_unwatched == 50 and encoded == [] and view.rows_published == 0
        c = await Client.connect(view.port)
        await c.subscribe(TOPIC_ROW)
        view.offer(_row(50))
        ((_, msg),) = await c.messages(TOPIC_ROW, 1)
        await c.ws.close()
        return msg["cycle"]

    with _view() as view:
        assert asyncio.run(go(view)) == 50
    assert encoded == [50] and view.rows_dropped == 0 and view.counters()["rows_unwatched"] == 50


def test_the_hand_off_is_bounded_and_counts_what_it_drops():
    view = LiveView(_config(queue_rows=100))  # not started: nothing takes the rows
    for k in range(1000):
        view.offer(_row(k))
    assert len(view._queue) == 100 and view.rows_dropped == 900
    assert view._queue[0][1] == 900  # the newest rows are kept


def test_a_bad_row_is_counted_and_the_next_ones_go_on():
    async def go(view: LiveView) -> list[int]:
        c = await Client.connect(view.port)
        await c.subscribe(TOPIC_ROW)
        view.offer(_row(0))
        view.offer((1.0, 2.0))  # a broken row (a bug upstream)
        view.offer(_row(2))
        got = await c.messages(TOPIC_ROW, 2)
        await c.ws.close()
        return [msg["cycle"] for _, msg in got]

    with _view() as view:
        assert asyncio.run(go(view)) == [0, 2]
    assert view.errors == 1 and "row: ValueError" in view.last_error


def test_a_port_in_use_is_one_clear_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ViewError, match=f"view: cannot listen on 127.0.0.1:{port}: ") as err:
            LiveView(ViewConfig(enabled=True, port=port)).start()
        assert "\n" not in str(err.value)


def test_without_the_sdk_the_view_says_how_to_get_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "foxglove", None)
    with pytest.raises(ViewError, match=r"pip install 'regenctl\[view\]'"):
        LiveView(_config()).start()


def test_a_host_with_blanks_is_refused():
    with pytest.raises(ValueError, match="host"):
        ViewConfig(host="127.0.0.1 ")


def test_the_view_section_is_off_by_default_and_checked_like_every_section():
    from hal.params import ConfigError
    from regenctl.runtime.config import Config, parse_config

    assert Config().view.enabled is False and Config().view.host == "127.0.0.1"
    with pytest.raises(ConfigError, match=r"x\.yaml: view\.port: 70000 is above the maximum"):
        parse_config({"view": {"port": 70000}}, "x.yaml")
    with pytest.raises(ConfigError, match=r"view\.decimation: 0 is below the minimum 1"):
        parse_config({"view": {"decimation": 0}}, "x.yaml")


def test_check_config_refuses_an_enabled_view_without_the_sdk(monkeypatch):
    import importlib.util

    from hal.params import ConfigError
    from regenctl.runtime.config import check_paths, parse_config

    cfg = parse_config({"view": {"enabled": True}, "telemetry": {"enabled": False}})
    check_paths(cfg, "x.yaml")  # the SDK is installed here
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "foxglove" else real(n, *a)
    )
    with pytest.raises(ConfigError, match=r"x\.yaml: view\.enabled: .*regenctl\[view\]"):
        check_paths(cfg, "x.yaml")


class _Log:
    """A structlog-like logger that keeps the events (from any thread)."""

    def __init__(self) -> None:
        self.events: list[tuple[str, str, dict]] = []

    def _add(self, level: str, event: str, **kw) -> None:
        self.events.append((level, event, kw))

    def info(self, event: str, **kw) -> None:
        self._add("info", event, **kw)

    def warning(self, event: str, **kw) -> None:
        self._add("warning", event, **kw)

    def error(self, event: str, **kw) -> None:
        self._add("error", event, **kw)

    def named(self, event: str) -> list[dict]:
        return [kw for _, e, kw in self.events if e == event]


def test_a_client_that_connects_and_disconnects_in_a_loop_changes_nothing():
    """300 connections dropped at every stage (mid-handshake, after the adverts, subscribed)
    while rows go on: no row lost in the hand-off, no error, and a client after them gets every
    row it subscribed to."""
    import websockets

    from tests.regenctl.runtime.foxglove_client import SUBPROTOCOL

    k = 0

    def offer(n: int) -> None:
        nonlocal k
        for _ in range(n):
            view.offer(_row(k))
            k += 1

    async def go() -> list[int]:
        for i in range(300):
            stage = i % 3
            if stage == 0:  # TCP only, gone before the WebSocket handshake ends
                _, w = await asyncio.open_connection("127.0.0.1", view.port)
                w.write(b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n")
                w.transport.abort()
            elif stage == 1:  # the handshake done, gone without a close frame
                ws = await websockets.connect(
                    f"ws://127.0.0.1:{view.port}", subprotocols=[SUBPROTOCOL]
                )
                ws.transport.abort()
            else:  # subscribed, then gone (a crashed app)
                c = await Client.connect(view.port)
                await c.subscribe(TOPIC_ROW)
                c.ws.transport.abort()
            offer(10)
        c = await Client.connect(view.port)
        await c.subscribe(TOPIC_ROW)
        offer(200)
        got = [msg["cycle"] for _, msg in await c.messages(TOPIC_ROW, 1)]
        while got[-1] < k - 1:  # rows still in the hand-off at the subscription come first
            got += [msg["cycle"] for _, msg in await c.messages(TOPIC_ROW, 1)]
        await c.ws.close()
        return got

    log = _Log()
    view = LiveView(_config(queue_rows=100_000), status=lambda: {"mode": "test"}, log=log)
    with view:
        got = asyncio.run(go())
    assert got == list(range(got[0], 3200)) and got[0] <= 3000  # every row, none twice
    assert view.rows_offered == view.rows_queued == 3200
    assert view.rows_dropped == 0 and view.errors == 0
    assert view.rows_published + view.rows_unwatched == 3200
    assert not log.named("view_error")


def test_garbage_from_clients_is_answered_by_the_sdk_and_never_reaches_the_daemon(capfd):
    """Frames that are not the protocol (text that is no JSON, unknown ops, unknown channels,
    binary junk, a 5 MB frame), bytes that are no WebSocket at all and a plain HTTP request:
    the SDK answers the client (a status message) or drops it; none of it reaches Python (the
    SDK's log stays in the SDK: no GIL taken per bad frame, no bare line on stderr), and the next
    client gets its rows."""
    garbage = [
        "not json",
        "{}",
        json.dumps({"op": "nope"}),
        json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 999}]}),
        json.dumps({"op": "subscribe", "subscriptions": "x"}),
        b"\x00\x01garbage",
        b"\xff" * 100_000,
        "x" * 5_000_000,
    ]

    async def go(view: LiveView) -> tuple[list[dict], int]:
        c = await Client.connect(view.port)
        answers = []
        for frame in garbage:
            await c.ws.send(frame)
            while True:  # the SDK answers each bad frame with a status message
                reply = await asyncio.wait_for(c.ws.recv(), 30)
                if isinstance(reply, str) and json.loads(reply)["op"] == "status":
                    answers.append(json.loads(reply))
                    break
        await c.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [12345]}))  # ignored
        await c.ws.close()
        for junk in (b"\x16\x03\x01\x02\x00" * 1000, b"GET / HTTP/1.1\r\nHost: x\r\n\r\n"):
            r, w = await asyncio.open_connection("127.0.0.1", view.port)
            w.write(junk)
            with contextlib.suppress(ConnectionResetError):  # or reset, the junk unread
                assert await asyncio.wait_for(r.read(), 30) == b""  # closed, nothing served
            w.close()
        good = await Client.connect(view.port)
        await good.subscribe(TOPIC_ROW)
        view.offer(_row(1))
        ((_, msg),) = await good.messages(TOPIC_ROW, 1)
        await good.ws.close()
        return answers, msg["cycle"]

    import logging

    log = _Log()
    root_handlers = list(logging.getLogger().handlers)
    with LiveView(_config(), status=lambda: {"mode": "test"}, log=log) as view:
        assert logging.getLogger().handlers == root_handlers  # the process's logging untouched
        answers, cycle = asyncio.run(go(view))
        stderr_while_running = capfd.readouterr().err
    assert cycle == 1
    assert len(answers) == len(garbage) and all(a["level"] == 2 for a in answers)
    assert "Unknown channel ID: 999" in [a["message"] for a in answers]
    assert view.client_errors == 0 and not log.named("view_client_error")
    assert not log.named("view_error") and view.errors == 0
    assert "Invalid message" not in stderr_while_running + capfd.readouterr().err


def test_what_the_sdk_logs_where_foxglove_log_level_lets_it_is_logged_once_per_interval():
    """FOXGLOVE_LOG_LEVEL (debugging) lets the SDK's records reach Python: they go into the
    daemon's log as ``view_client_error`` events, one per CLIENT_ERROR_INTERVAL_S with the count
    not logged meanwhile, the last of them at the stop."""
    import logging

    from regenctl.runtime import view as view_module

    log = _Log()
    view = LiveView(_config(), log=log)
    clock = [100.0]
    orig = view_module.time.monotonic
    try:
        view_module.time.monotonic = lambda: clock[0]

        def record(msg: str) -> None:
            view._sdk_record(logging.LogRecord("foxglove", logging.ERROR, "", 0, msg, (), None))

        record("Invalid message from 127.0.0.1:1: expected\nvalue")
        for k in range(999):
            record(f"Invalid message from 127.0.0.1:{k}")
        clock[0] += view_module.CLIENT_ERROR_INTERVAL_S
        record("Dropping client 127.0.0.1:7: handshake failed")
        record("x" * 10_000)
        record("the last")
    finally:
        view_module.time.monotonic = orig
    view._flush_client_errors(final=True)
    view._flush_client_errors(final=True)  # nothing left: no event
    events = log.named("view_client_error")
    assert [e["suppressed"] for e in events] == [0, 999, 2]
    assert events[0]["error"] == "Invalid message from 127.0.0.1:1: expected value"  # one line
    assert events[1]["error"].startswith("Dropping client") and events[2]["error"] == "the last"
    assert view.client_errors == 1003 and view.counters()["client_errors"] == 1003


def test_a_view_on_an_address_other_than_loopback_is_warned_about():
    from regenctl.runtime.view import is_loopback

    assert is_loopback("127.0.0.1") and is_loopback("127.3.2.1") and is_loopback("::1")
    assert is_loopback("localhost") and is_loopback("LOCALHOST")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.10")
    assert not is_loopback("vehicle.local")  # a name: not known to be loopback
    for host, warned in (("127.0.0.1", False), ("0.0.0.0", True)):
        log = _Log()
        with LiveView(ViewConfig(enabled=True, host=host, port=0), log=log):
            pass
        assert bool(log.named("view_exposed")) is warned, host
