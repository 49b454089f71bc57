"""The live view: the loop's telemetry rows and the status document on a Foxglove WebSocket server.

An engineer at the bench opens the Foxglove app (or any client of the Foxglove SDK's WebSocket
protocol, subprotocol ``foxglove.sdk.v1``), connects to ``ws://HOST:PORT`` and plots the row's
signals (deflection, accelerations, u, Re commanded and measured, current, voltage, power,
health, fault, timing) as they are measured, on the topics of
:mod:`regenctl.runtime.records.messages`: the same JSON messages and schema as the MCAP records
of ``regenctl export``, so one layout serves both.

It never costs the cycle:

* the loop thread hands each row over with :meth:`LiveView.offer` (the loop's ``after_row``): a
  counter and, every ``decimation`` rows, one ``deque.append`` (no lock, no wake-up, no
  encoding);
* the hand-off is a ``deque`` bounded at ``queue_rows``: when the view's own thread falls behind,
  the oldest rows are overwritten (counted in ``rows_dropped``), never the loop blocked;
* the view's thread wakes every ``interval_s``, encodes what arrived (JSON) and hands it to the
  Foxglove SDK, whose server runs on its own native threads without the GIL; while no client is
  subscribed to the rows, they are taken from the hand-off and counted (``rows_unwatched``), not
  encoded, so a view nobody watches holds the GIL next to never;
* a client that reads slowly or not at all loses the oldest messages of its own backlog
  (``client_backlog`` per client, the SDK drops them), a crashed or flooding client is the SDK's
  to drop, and neither reaches the loop or the telemetry;
* the status document (the same as ``regenctl status``) is rendered in the view's thread once
  per ``status_interval_s`` while a client is subscribed to it.

The view's threads are started before the loop's first cycle makes the loop thread SCHED_FIFO
(``loop.realtime_priority``), so they keep normal scheduling.

The SDK's own log (its server's threads: each invalid frame of a client, each failed handshake)
stays in the SDK: it is set to log nothing (``SDK_LOG_LEVEL``, above what it ever logs), since
each record that reaches Python takes the GIL from the SDK's thread, and a client sending garbage
as fast as it could then made the SCHED_FIFO loop miss a quarter of its deadlines on a loaded
machine (``benchmarks/bench_view.py --fifo 10 --modes garbage``, docs/records.md). A client is
told of its errors by the SDK itself (a ``status`` message). Where ``FOXGLOVE_LOG_LEVEL``
overrides that (debugging), what reaches Python goes into the daemon's log as
``view_client_error`` events, at most one a ``CLIENT_ERROR_INTERVAL_S`` with the count not logged
meanwhile (``client_errors`` counts them all), never as bare lines on stderr.

The server binds to loopback by default: from a laptop, tunnel the port over SSH
(``ssh -N -L 8765:127.0.0.1:8765 user@vehicle``, then connect the app to ``ws://localhost:8765``);
binding to another address opens the view to everyone on that network (no authentication).

The Foxglove SDK is an optional extra (``pip install 'regenctl[view]'``), imported by
:meth:`LiveView.start` only: a daemon without ``view.enabled`` never loads it.
"""

from __future__ import annotations

import collections
import contextlib
import ipaddress
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from hal.params import param
from regenctl.runtime.records import messages as m

#: Topics this view publishes.
TOPICS = (m.TOPIC_ROW, m.TOPIC_STATUS)
#: Least time between two ``view_client_error`` events (the rest are counted), s.
CLIENT_ERROR_INTERVAL_S = 10.0
#: The Python logger the Foxglove SDK's native code logs to.
SDK_LOGGER = "foxglove"
#: The SDK's log level: it logs nothing at CRITICAL or above, so nothing reaches Python.
SDK_LOG_LEVEL = logging.CRITICAL


@dataclass(frozen=True)
class ViewConfig:
    """The live view (a Foxglove WebSocket server in the daemon; ``regenctl run --view``)."""

    enabled: bool = param(False, doc="serve the live view (needs the view extra: foxglove-sdk)")
    host: str = param(
        "127.0.0.1",
        doc="address to listen on; loopback by default (from a laptop: an SSH tunnel, "
        "docs/records.md); any other opens the view to that network, unauthenticated",
    )
    port: int = param(8765, lo=0, hi=65535, doc="TCP port of the WebSocket server (0: any free)")
    decimation: int = param(1, lo=1, hi=10000, doc="publish every N-th row (1: at the loop's rate)")
    queue_rows: int = param(
        1000, lo=1, hi=1_000_000, doc="rows the hand-off from the loop holds before the oldest go"
    )
    client_backlog: int = param(
        256, lo=1, hi=100_000, doc="messages queued per client before its oldest are dropped"
    )
    interval_s: float = param(
        0.02, unit="s", lo=0.001, hi=1.0, doc="how often the view's thread publishes what arrived"
    )
    status_interval_s: float = param(
        1.0, unit="s", lo=0.0, hi=3600.0, doc="status document period (0: none)"
    )

    def __post_init__(self) -> None:
        if not self.host or any(c.isspace() for c in self.host):
            raise ValueError(f"host: expected an address or host name, got {self.host!r}")


def is_loopback(host: str) -> bool:
    """True when ``host`` names only this machine (127.0.0.0/8, ::1, ``localhost``)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: not known to be loopback
        return False


class ViewError(RuntimeError):
    """The live view cannot start (the SDK is missing, the port is taken or not allowed)."""


#: What a live view says when the Foxglove SDK is not installed.
SDK_MISSING = "the live view needs the Foxglove SDK: pip install 'regenctl[view]'"


def sdk_installed() -> bool:
    """True when the Foxglove SDK can be imported (found without importing it)."""
    import importlib.util

    return importlib.util.find_spec("foxglove") is not None


class LiveView:
    """The Foxglove WebSocket server and the thread that feeds it from the loop's rows.

    Args:
        config: the ``view`` section.
        status: returns the status document (called in the view's thread), or None for none.
        log: structlog logger for the view's own events (start, stop, errors), or None.
        wall_offset_s: added to a row's ``t_s`` for the message's log time, s (default: wall
            time minus CLOCK_MONOTONIC, the daemon's loop clock).
    """

    def __init__(
        self,
        config: ViewConfig,
        status: Callable[[], dict[str, Any]] | None = None,
        log: Any = None,
        wall_offset_s: float | None = None,
    ) -> None:
        self.config = config
        self.status = status
        self.log = log
        self.wall_offset_s = (
            time.time() - time.monotonic() if wall_offset_s is None else wall_offset_s
        )
        self._queue: collections.deque[Sequence[float]] = collections.deque(
            maxlen=config.queue_rows
        )
        self._every = config.decimation
        self._skip = 0
        self.rows_offered = 0  # rows the loop handed over (before decimation)
        self.rows_queued = 0  # rows put in the hand-off (after decimation)
        self.rows_published = 0  # messages handed to the server
        self.rows_unwatched = 0  # rows taken while no client was subscribed (not encoded)
        self.status_published = 0
        self.errors = 0  # rows or status documents that could not be published
        self.last_error = ""
        self.client_errors = 0  # what the SDK logged about clients (invalid messages, ...)
        self._client_error_at = -CLIENT_ERROR_INTERVAL_S
        self._client_errors_suppressed = 0
        self._last_client_error = ""
        self._sdk_handler: logging.Handler | None = None
        self._sdk_propagate = True
        self._server: Any = None
        self._context: Any = None
        self._row_channel: Any = None
        self._status_channel: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # -- loop-thread side ------------------------------------------------------------------
    def offer(self, row: Sequence[float]) -> None:
        """Hand one telemetry row (:data:`~regenctl.runtime.telemetry.schema.COLUMNS` order) to
        the view. Never blocks, never raises; keeps every ``decimation``-th row."""
        self.rows_offered += 1
        if self._skip:
            self._skip -= 1
            return
        self._skip = self._every - 1
        self._queue.append(row)  # bounded: the oldest row goes when the view is behind
        self.rows_queued += 1

    @property
    def rows_dropped(self) -> int:
        """Rows the view's thread did not take in time (the hand-off overwrote them)."""
        taken = self.rows_published + self.rows_unwatched + self.errors
        return max(0, self.rows_queued - taken - len(self._queue))

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def port(self) -> int:
        """The port the server listens on (the configured one, or the one chosen for 0)."""
        if self._server is None:
            raise ViewError("the live view is not running")
        return int(self._server.port)

    def start(self) -> None:
        """Start the server and the view's thread. Raises :class:`ViewError` with the reason."""
        try:
            import foxglove
        except ImportError:
            raise ViewError(SDK_MISSING) from None
        import json

        cfg = self.config
        self._attach_sdk_log(foxglove)
        ctx = foxglove.Context()
        schema = foxglove.Schema(
            name=m.ROW_SCHEMA_NAME,
            encoding="jsonschema",
            data=json.dumps(m.row_json_schema()).encode(),
        )
        self._row_channel = foxglove.Channel(
            m.TOPIC_ROW,
            schema=schema,
            message_encoding=m.ENCODING,
            context=ctx,
            metadata={"schema_version": m.ROW_SCHEMA_VERSION},
        )
        self._status_channel = foxglove.Channel(
            m.TOPIC_STATUS, message_encoding="json", context=ctx
        )
        try:
            self._server = foxglove.start_server(
                name="regenctl",
                host=cfg.host,
                port=cfg.port,
                context=ctx,
                message_backlog_size=cfg.client_backlog,
            )
        except Exception as exc:  # the SDK raises RuntimeError for a bind failure
            self._detach_sdk_log()
            raise ViewError(
                f"view: cannot listen on {cfg.host}:{cfg.port}: {' '.join(str(exc).split())}"
            ) from None
        self._context = ctx
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="regenctl-view", daemon=True)
        self._thread.start()
        if self.log is not None:
            self.log.info(
                "view_started",
                url=f"ws://{cfg.host}:{self.port}",
                decimation=cfg.decimation,
                topics=list(TOPICS),
            )
            if not is_loopback(cfg.host):
                self.log.warning(
                    "view_exposed",
                    host=cfg.host,
                    detail="the live view is open, unauthenticated, to every host that reaches "
                    "this address; bind 127.0.0.1 and use an SSH tunnel (docs/records.md)",
                )

    def stop(self) -> None:
        """Publish what is left, stop the thread and the server (idempotent)."""
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            thread.join(timeout=5.0)
        server, self._server = self._server, None
        if server is not None:
            with contextlib.suppress(Exception):
                server.stop()
            self._detach_sdk_log()
            if self.log is not None:
                self.log.info("view_stopped", **self.counters())

    def __enter__(self) -> LiveView:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def counters(self) -> dict[str, int]:
        """What the view did (for the status document and the stop event)."""
        return {
            "rows_offered": self.rows_offered,
            "rows_published": self.rows_published,
            "rows_unwatched": self.rows_unwatched,
            "rows_dropped": self.rows_dropped,
            "status_published": self.status_published,
            "errors": self.errors,
            "client_errors": self.client_errors,
        }

    # -- the SDK's log (its native threads) ------------------------------------------------
    def _attach_sdk_log(self, foxglove: Any) -> None:
        """Keep the SDK's log in the SDK (:data:`SDK_LOG_LEVEL`; its first call decides, once per
        process; ``FOXGLOVE_LOG_LEVEL`` overrides it), and take what still reaches Python into
        :meth:`_sdk_record`."""
        root = logging.getLogger()
        before = list(root.handlers)
        foxglove.set_log_level(SDK_LOG_LEVEL)  # before any server
        for h in root.handlers[:]:  # the SDK's logging.basicConfig: not ours to configure
            if h not in before:
                root.removeHandler(h)
        sdk = logging.getLogger(SDK_LOGGER)
        view = self

        class _Handler(logging.Handler):
            def emit(self, record: logging.LogRecord) -> None:
                view._sdk_record(record)

        self._sdk_handler = _Handler(logging.NOTSET)
        self._sdk_propagate = sdk.propagate
        sdk.addHandler(self._sdk_handler)
        sdk.propagate = False  # not to Python's last-resort handler: bare lines on stderr

    def _detach_sdk_log(self) -> None:
        handler, self._sdk_handler = self._sdk_handler, None
        if handler is not None:
            sdk = logging.getLogger(SDK_LOGGER)
            sdk.removeHandler(handler)
            sdk.propagate = self._sdk_propagate
            self._flush_client_errors(final=True)

    def _sdk_record(self, record: logging.LogRecord) -> None:
        """One record of the SDK (in one of its threads): counted; logged at most once a
        :data:`CLIENT_ERROR_INTERVAL_S`."""
        self.client_errors += 1
        with contextlib.suppress(Exception):
            self._last_client_error = " ".join(record.getMessage().split())[:300]
        now = time.monotonic()
        if now - self._client_error_at < CLIENT_ERROR_INTERVAL_S:
            self._client_errors_suppressed += 1
            return
        self._client_error_at = now
        self._flush_client_errors()

    def _flush_client_errors(self, final: bool = False) -> None:
        """Log the last SDK error and how many were not logged since the event before (at the
        end: only if some were not)."""
        n = self._client_errors_suppressed
        if final and not n:
            return
        self._client_errors_suppressed = 0
        if self.log is not None:
            with contextlib.suppress(Exception):
                self.log.warning("view_client_error", error=self._last_client_error, suppressed=n)

    # -- view-thread side ------------------------------------------------------------------
    def _fail(self, what: str, exc: BaseException) -> None:
        self.errors += 1
        first = not self.last_error
        self.last_error = f"{what}: {type(exc).__name__}: {exc}"
        if first and self.log is not None:  # once: a broken row must not flood the log
            self.log.error("view_error", error=self.last_error)

    def _publish_rows(self) -> None:
        q, channel, offset = self._queue, self._row_channel, self.wall_offset_s
        encode, row_message = m.encode, m.row_message
        if not channel.has_sinks():  # nobody subscribed: take the rows, encode nothing
            n = len(q)
            for _ in range(n):
                q.popleft()
            self.rows_unwatched += n
            return
        while q:
            try:
                row = q.popleft()
            except IndexError:
                return
            try:
                t_ns = m.log_time_ns(row[0] + offset)
                channel.log(encode(row_message(row)), log_time=t_ns)
                self.rows_published += 1
            except Exception as exc:  # a bad row: counted, the next one goes on
                self._fail("row", exc)

    def _publish_status(self) -> None:
        if self.status is None or not self._status_channel.has_sinks():
            return
        try:
            doc = m.json_safe(self.status())
            doc["view"] = self.counters()
            self._status_channel.log(m.encode(doc), log_time=time.time_ns())
            self.status_published += 1
        except Exception as exc:
            self._fail("status", exc)

    def _run(self) -> None:
        cfg = self.config
        next_status = time.monotonic()
        while not self._stop.wait(cfg.interval_s):
            self._publish_rows()
            if cfg.status_interval_s > 0 and time.monotonic() >= next_status:
                next_status = time.monotonic() + cfg.status_interval_s
                self._publish_status()
        self._publish_rows()
