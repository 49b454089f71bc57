"""The service around the control loop: signals, sd_notify and watchdog, SIGHUP reload, the
status socket and the real-time setup.

:mod:`regenctl.runtime.app` (the composition root) builds the HAL, the controller and the
:class:`~regenctl.runtime.loop.ControlLoop`; :class:`Daemon` attaches to the loop's seams and
nothing else: the ``after_cycle`` / ``after_stats`` hooks, the immutable snapshots and
:meth:`~regenctl.runtime.loop.ControlLoop.apply` (the one live-change path). It works with whatever
backend the config names: it only calls the :mod:`hal.base` interfaces (``diagnostics()``).

Threads: the loop runs in the calling (main) thread, which alone is made SCHED_FIFO, pinned and
freed of collector pauses, at its first cycle, so the telemetry writer, the status server and
the reload thread (all started before) keep normal scheduling. Nothing here blocks the cycle:
a notify datagram is sent with ``MSG_DONTWAIT`` (dropped and counted when the socket is full),
the status server and the reload run in their own threads, and a reload reaches the loop as one
:class:`~regenctl.runtime.loop.LiveChange` taken over at a cycle boundary.

sd_notify (systemd's protocol, written here in a few lines: one datagram per message to the
``NOTIFY_SOCKET`` path, ``@`` for the abstract namespace):

* ``READY=1`` after the first good cycle (no fault, not fail-safe);
* ``WATCHDOG=1`` from the loop's own thread every ``WATCHDOG_USEC / 4`` while cycles complete
  and no overrun storm is active (a stuck or starved loop lets ``WatchdogSec=`` fire); only
  when ``WATCHDOG_PID`` is unset or this process;
* ``STATUS=...`` a one-line summary every stats line;
* ``RELOADING=1`` (with ``MONOTONIC_USEC``) / ``READY=1`` around a reload; ``STOPPING=1`` on
  SIGTERM / SIGINT and at the end.
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import os
import selectors
import signal
import socket
import stat
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hal.base import CHANNELS, Health, libc
from hal.params import ConfigError, iter_params
from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.log import log_drops
from regenctl.runtime.loop import ControlLoop, LiveChange, LoopSnapshot, StatsSnapshot

#: GIL switch interval for the daemon: a background thread hands the GIL back within 0.5 ms
#: (Python's default is 5 ms) when the control thread wakes.
SWITCH_INTERVAL_S = 0.0005
#: Longest a status client may take to accept its answer before it is dropped, s.
STATUS_SEND_TIMEOUT_S = 1.0
#: Most status answers rendered per second (a connection flood gets a cached answer).
STATUS_RENDER_INTERVAL_S = 0.1


# --- sd_notify ------------------------------------------------------------------------------
class Notifier:
    """sd_notify over a datagram socket; every send is non-blocking and never raises.

    ``address`` defaults to ``$NOTIFY_SOCKET``; without one, every send is a no-op (``enabled``
    False). ``watchdog_interval_s`` is how often to send ``WATCHDOG=1`` (a quarter of
    ``$WATCHDOG_USEC``), or None when systemd did not ask for it (or asked another PID).
    """

    def __init__(self, address: str | None = None, env: dict[str, str] | None = None) -> None:
        env = dict(os.environ) if env is None else env
        address = env.get("NOTIFY_SOCKET", "") if address is None else address
        self.address: str | bytes = ""
        self.sent = 0
        self.dropped = 0
        self.last_error = ""
        self._sock: socket.socket | None = None
        if address:
            self.address = "\0" + address[1:] if address.startswith("@") else address
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            except OSError as exc:
                self.last_error = str(exc)
                self._sock = None
        self.watchdog_interval_s: float | None = None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_interval_s = int(usec) / 4e6

    @property
    def enabled(self) -> bool:
        """True when there is a socket to notify."""
        return self._sock is not None

    def send(self, *lines: str) -> bool:
        """Send one datagram of ``lines``; False when disabled, full or failed (counted)."""
        sock = self._sock
        if sock is None:
            return False
        try:
            sock.sendto("\n".join(lines).encode(), socket.MSG_DONTWAIT, self.address)
        except OSError as exc:  # BlockingIOError when the listener does not read: drop it
            self.dropped += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


# --- real-time setup ------------------------------------------------------------------------
@dataclass
class RealtimeState:
    """What the real-time setup got; ``degraded`` lists every refusal (shown in the status)."""

    policy: str = "SCHED_OTHER"
    priority: int = 0
    cpu: int | None = None
    memory_locked: bool = False
    gc: str = "default"
    degraded: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy,
            "priority": self.priority,
            "cpu": self.cpu,
            "memory_locked": self.memory_locked,
            "gc": self.gc,
            "degraded": list(self.degraded),
        }


_MCL_CURRENT = 1
_MCL_FUTURE = 2


def _mlockall() -> str:
    """mlockall(MCL_CURRENT | MCL_FUTURE); '' on success, else the error text."""
    import ctypes

    try:
        if libc().mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            return ""
        return os.strerror(ctypes.get_errno())
    except (OSError, AttributeError) as exc:
        return str(exc)


def lock_memory(st: RealtimeState) -> None:
    """mlockall for the whole process, before the loop starts (it takes about a second with
    numba's code mapped: never inside the cycle). A refusal goes to ``st.degraded``."""
    error = _mlockall()
    if error:
        st.degraded.append(f"mlockall refused: {error}")
    else:
        st.memory_locked = True


def realtime_setup(
    priority: int, cpu: int, log: Any, st: RealtimeState | None = None
) -> RealtimeState:
    """Make the calling thread the control thread: SCHED_FIFO at ``priority`` (0: keep normal
    scheduling), pinned to ``cpu`` (-1: any), the collector off (the loop calls
    :func:`collect_in_slack` instead). Every refusal (also an earlier :func:`lock_memory`'s) is
    logged as an error and recorded in ``degraded``; the daemon runs on without it."""
    st = st or RealtimeState()
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            st.policy, st.priority = "SCHED_FIFO", priority
        except (OSError, AttributeError) as exc:
            st.degraded.append(f"SCHED_FIFO {priority} refused: {exc}")
    if cpu >= 0:
        try:
            os.sched_setaffinity(0, {cpu})
            st.cpu = cpu
        except (OSError, AttributeError, ValueError) as exc:
            st.degraded.append(f"pinning to CPU {cpu} refused: {exc}")
    gc.disable()
    st.gc = "off in the cycle; generations 0-1 collected right after a stats line"
    for text in st.degraded:
        log.error("realtime_degraded", detail=text)
    log.info("realtime", **st.as_dict())
    return st


def realtime_undo(st: RealtimeState) -> None:
    """Back to normal scheduling on every CPU, memory unlocked and the collector on (when the
    run is over)."""
    if st.policy == "SCHED_FIFO":
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    if st.cpu is not None:
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setaffinity(0, range(os.cpu_count() or 1))
    if st.memory_locked:  # a process that goes on (a test, a tool) must not stay locked
        with contextlib.suppress(OSError, AttributeError):
            if libc().munlockall() == 0:
                st.memory_locked = False
    gc.enable()


def collect_in_slack() -> None:
    """Collect the young generations now, in the slack right after a cycle (~0.1-1.6 ms)."""
    gc.collect(1)


# --- config reload --------------------------------------------------------------------------
def _flat(cfg: Any) -> dict[str, tuple[Any, bool]]:
    return {key: (value, bool(meta.get("live"))) for key, value, meta in iter_params(cfg)}


def config_diff(running: Any, started: Any, new: Any) -> tuple[list[str], list[str]]:
    """(live keys that differ from the ``running`` live values, restart-only keys that differ
    from what the daemon ``started`` with)."""
    a, s, b = _flat(running), _flat(started), _flat(new)
    live = [k for k, (v, is_live) in b.items() if is_live and a.get(k, (None,))[0] != v]
    restart = [k for k, (v, is_live) in b.items() if not is_live and s.get(k, (None,))[0] != v]
    restart += [k for k in s if k not in b]
    return live, restart


# --- status ---------------------------------------------------------------------------------
def default_status_path(configured: str = "", env: dict[str, str] | None = None) -> Path:
    """The status socket: ``configured``, else status.sock under the runtime directory."""
    if configured:
        return Path(configured)
    env = dict(os.environ) if env is None else env
    if env.get("RUNTIME_DIRECTORY"):
        return Path(env["RUNTIME_DIRECTORY"].split(":")[0]) / "status.sock"
    if env.get("XDG_RUNTIME_DIR"):
        return Path(env["XDG_RUNTIME_DIR"]) / "regenctl" / "status.sock"
    return Path(f"/tmp/regenctl-{os.getuid()}") / "status.sock"


def _num(x: float, nd: int = 4) -> float | None:
    return round(x, nd) if isinstance(x, (int, float)) and math.isfinite(x) else None


_MODES = {int(Branch.FAIL_SAFE): "fail_safe", int(Branch.FIXED): "fixed"}


def _json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float as None (JSON has no NaN), tuples as lists."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


class StatusServer:
    """A Unix stream socket (mode 0660) that answers each connection with one JSON document.

    The client need not send anything; whatever it sends is read and thrown away. The answer is
    rendered at most every :data:`STATUS_RENDER_INTERVAL_S` (a flood of connections gets the
    cached one) and sent without blocking; then the server shuts its side and reads (discarding)
    until the client closes. A client that takes nothing, or does not close, for
    :data:`STATUS_SEND_TIMEOUT_S` is dropped; beyond ``max_clients`` open connections a new one
    is closed at once. All of it runs in this server's own thread at normal priority.
    """

    def __init__(self, path: Path, render: Callable[[], dict[str, Any]], max_clients: int = 8):
        self.path = Path(path)
        self.render = render
        self.max_clients = max_clients
        self.served = 0
        self.refused = 0
        self._sel = selectors.DefaultSelector()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = os.pipe()
        self._stop = False
        self._cache: bytes = b""
        self._cache_t = -math.inf
        self._clients: dict[socket.socket, list[Any]] = {}

    def start(self) -> None:
        """Bind (replacing a stale socket file), chmod 0660 and start serving."""
        self.path.parent.mkdir(parents=True, exist_ok=True, mode=0o750)
        with contextlib.suppress(FileNotFoundError):
            if stat.S_ISSOCK(os.lstat(self.path).st_mode):
                os.unlink(self.path)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        old = os.umask(0o117)
        try:
            sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, 0o660)
        sock.listen(16)
        sock.setblocking(False)
        self._sock = sock
        self._sel.register(sock, selectors.EVENT_READ, "accept")
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._thread = threading.Thread(target=self._serve, name="regenctl-status", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop serving and remove the socket file."""
        self._stop = True
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(2.0)
        for c in list(self._clients):
            self._drop(c)
        if self._sock is not None:
            self._sock.close()
            with contextlib.suppress(OSError):
                os.unlink(self.path)
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _answer(self) -> bytes:
        now = time.monotonic()
        if now - self._cache_t >= STATUS_RENDER_INTERVAL_S:
            try:
                text = json.dumps(_json_safe(self.render()), allow_nan=False, default=str)
            except Exception as exc:  # a bug in rendering must not kill the server
                text = json.dumps({"error": f"{type(exc).__name__}: {exc}"})
            self._cache = (text + "\n").encode()
            self._cache_t = now
        return self._cache

    def _drop(self, c: socket.socket) -> None:
        self._clients.pop(c, None)
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(c)
        c.close()

    def _serve(self) -> None:
        while not self._stop:
            timeout = STATUS_SEND_TIMEOUT_S if self._clients else None
            for key, events in self._sel.select(timeout):
                if key.data == "wake":
                    return
                if key.data == "accept":
                    self._accept()
                    continue
                c = key.fileobj
                assert isinstance(c, socket.socket)
                try:
                    self._handle(c, events)
                except Exception:  # whatever went wrong with one client, serve the others
                    self._drop(c)
            now = time.monotonic()
            for c, (_buf, since, _eof) in list(self._clients.items()):
                if now - since > STATUS_SEND_TIMEOUT_S:
                    self._drop(c)

    def _handle(self, c: socket.socket, events: int) -> None:
        if events & selectors.EVENT_READ:
            try:
                eof = not c.recv(4096)  # whatever a client sends is thrown away
            except OSError:
                eof = True
            if eof:  # the client closed: done with it
                self._drop(c)
                return
        if events & selectors.EVENT_WRITE and c in self._clients:
            self._send(c)

    def _accept(self) -> None:
        assert self._sock is not None
        try:
            c, _ = self._sock.accept()
        except OSError:
            return
        if len(self._clients) >= self.max_clients:
            self.refused += 1
            c.close()
            return
        c.setblocking(False)
        self._clients[c] = [self._answer(), time.monotonic(), False]
        self._sel.register(c, selectors.EVENT_READ | selectors.EVENT_WRITE)

    def _send(self, c: socket.socket) -> None:
        st = self._clients[c]
        try:
            n = c.send(st[0])
        except BlockingIOError:
            return
        except OSError:
            self._drop(c)
            return
        st[0] = st[0][n:]
        st[1] = time.monotonic()  # progress: the send timeout counts from here
        if not st[0]:
            # answered: end our side and wait (reading) for the client to close. Closing now
            # with its garbage unread would reset the connection and lose the answer.
            self.served += 1
            st[2] = True
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_WR)
            self._sel.modify(c, selectors.EVENT_READ)


def read_status(path: str | os.PathLike[str], timeout_s: float = 2.0) -> dict[str, Any]:
    """Connect to a daemon's status socket and return its JSON document (OSError if none)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(os.fspath(path))
        chunks = []
        while True:
            b = s.recv(65536)
            if not b:
                break
            chunks.append(b)
    return json.loads(b"".join(chunks))


# --- the daemon -----------------------------------------------------------------------------
class Daemon:
    """Attaches the service concerns to a built loop; use :meth:`attached` around the run.

    Args:
        cfg: the configuration the loop was built from (as loaded from ``config_path``).
        loop: the loop (its controller is a
        :class:`~regenctl.runtime.control.controller.Controller`). log: the structlog logger.
        config_path: the file SIGHUP re-reads (None: a reload is refused and logged).
        load: ``load(path) -> Config`` (raises ConfigError).
        make_change: ``make_change(cfg, done) -> LiveChange`` with every live key of ``cfg``.
        set_log_level: ``set_log_level(level)``, called in the loop thread when it changes.
        notifier: the sd_notify sender (default: from the environment).
        law_spec: what the law in use is called (for the status).
    """

    def __init__(
        self,
        cfg: Any,
        loop: ControlLoop,
        log: Any,
        *,
        config_path: str | None,
        load: Callable[[str], Any],
        make_change: Callable[[Any, Any], LiveChange],
        set_log_level: Callable[[str], None] | None = None,
        notifier: Notifier | None = None,
        law_spec: str = "",
    ) -> None:
        self.cfg_started = cfg
        self.cfg_live = cfg
        self.loop = loop
        self.log = log
        self.config_path = config_path
        self.load = load
        self.make_change = make_change
        self.set_log_level = set_log_level
        self.notify = notifier or Notifier()
        self.law_spec = law_spec
        self.rt = RealtimeState()
        self.started_wall = time.time()
        self.ready = False
        self.stopping = False
        self.stop_signal = ""
        self.reloads = {"requested": 0, "applied": 0, "rejected": 0}
        self.last_reload: dict[str, Any] = {}
        self.restart_pending: list[str] = []
        self.status_path: Path | None = None
        self.status: StatusServer | None = None
        self._first = True
        self._next_wd = 0.0
        self._reload_event = threading.Event()
        self._reload_thread: threading.Thread | None = None
        self._old_handlers: dict[int, Any] = {}

    # -- loop hooks (loop thread) --------------------------------------------------------------
    def _after_cycle(self, snap: LoopSnapshot) -> None:
        if self._first:
            self._first = False
            dc = self.cfg_started.loop
            self.rt = realtime_setup(dc.realtime_priority, dc.cpu, self.log, self.rt)
        if not self.ready and snap.fault == 0 and snap.branch != Branch.FAIL_SAFE:
            self.ready = True
            self.notify.send("READY=1", f"STATUS={self._summary(snap)}")
            self.log.info("ready", cycle=snap.cycle, notify=self.notify.enabled)
        wd = self.notify.watchdog_interval_s
        if wd is not None and self.cfg_started.daemon.watchdog and not snap.storm:
            now = time.monotonic()
            if now >= self._next_wd:
                self._next_wd = now + wd
                self.notify.send("WATCHDOG=1")

    def _after_stats(self, stats: StatsSnapshot) -> None:
        snap = self.loop.snapshot
        if snap is not None and self.ready:
            self.notify.send(f"STATUS={self._summary(snap, stats)}")
        collect_in_slack()

    def _summary(self, snap: LoopSnapshot, stats: StatsSnapshot | None = None) -> str:
        mode = _MODES.get(int(snap.branch), "control")
        parts = [mode, self.law_spec or "", f"Re {snap.re_at_angle_ohm:.1f} Ohm"]
        if math.isfinite(snap.power_w):
            parts.append(f"P {snap.power_w:.2f} W")
        parts.append(f"E {snap.energy_j:.1f} J")
        if stats is not None:
            p99 = stats.timing.get("lateness", {}).get("p99_us")
            if p99 is not None:
                parts.append(f"late p99 {p99:.0f} us")
        parts.append("faults: " + (",".join(snap.active_faults) or "none"))
        if self.rt.degraded:
            parts.append("RT degraded")
        return ", ".join(p for p in parts if p)

    # -- signals (main thread, between bytecodes of the loop) ------------------------------------
    # A handler only sets flags and sends a datagram: logging from it could re-enter a write
    # the main thread was in the middle of; the signal is logged by whoever acts on it.
    def _on_stop(self, signum: int, _frame: Any) -> None:
        self.stop_signal = signal.Signals(signum).name
        self.stopping = True
        self.notify.send("STOPPING=1")
        self.loop.request_stop()

    def _on_hup(self, signum: int, _frame: Any) -> None:
        self._reload_event.set()

    # -- reload (its own thread) ---------------------------------------------------------------
    def _reload_worker(self) -> None:
        while True:
            self._reload_event.wait()
            self._reload_event.clear()
            if self.stopping:
                return
            self.log.info("signal", signal="SIGHUP")
            self.reload()

    def reload(self) -> bool:
        """Re-read the config; hand its live keys to the loop (True) or keep the running config.

        Validation happens here, off the cycle: an invalid file, a law that cannot be built or
        a fail-safe resistance out of range leaves everything as it is and logs
        ``reload_rejected`` with the ``error: <file>: <key>: ...`` text. Changed restart-only
        keys are logged as ``reload_needs_restart`` and not applied at all; the live keys are
        applied together at the next cycle boundary.
        """
        self.reloads["requested"] += 1
        mono_us = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
        self.notify.send("RELOADING=1", f"MONOTONIC_USEC={mono_us}")
        t = time.time()
        if not self.config_path:
            return self._rejected(t, "error: no config file to reload (started without --config)")
        try:
            new = self.load(self.config_path)
            live, restart = config_diff(self.cfg_live, self.cfg_started, new)
            change = self.make_change(new, None)
        except ConfigError as exc:
            return self._rejected(t, f"error: {exc}")
        except (ValueError, OSError) as exc:
            return self._rejected(t, f"error: {self.config_path}: {exc}")
        self.restart_pending = restart
        if restart:
            self.log.warning(
                "reload_needs_restart",
                keys=restart,
                detail="restart-only keys changed; they keep their running values until restart",
            )
        level = new.logging.level

        def done(_loop: Any) -> None:  # in the loop thread, at the cycle boundary
            if self.set_log_level is not None and level != self.cfg_live.logging.level:
                self.set_log_level(level)
            self.cfg_live = new
            self.law_spec = change.law.spec() if change.law is not None else self.law_spec
            self.reloads["applied"] += 1
            self.last_reload = {
                "at": t,
                "result": "applied",
                "changed": live,
                "restart_pending": restart,
            }
            self.notify.send("READY=1", "STATUS=reloaded")
            self.log.info("reloaded", changed=live, restart_pending=restart, law=self.law_spec)

        self.loop.apply(change._replace(done=done))
        return True

    def _rejected(self, t: float, text: str) -> bool:
        self.reloads["rejected"] += 1
        self.last_reload = {"at": t, "result": "rejected", "error": text}
        self.log.error("reload_rejected", error=text, detail="the running config stays in place")
        self.notify.send("READY=1", "STATUS=reload rejected: " + text[:200])
        return False

    # -- status --------------------------------------------------------------------------------
    def status_doc(self) -> dict[str, Any]:
        """The status document (from the loop's snapshots; called in the status thread)."""
        snap = self.loop.snapshot
        stats = self.loop.stats
        ctl = self.loop.controller
        law = getattr(ctl, "law", None)
        doc: dict[str, Any] = {
            "pid": os.getpid(),
            "uptime_s": round(time.time() - self.started_wall, 1),
            "config": self.config_path,
            "ready": self.ready,
            "stopping": self.stopping,
            "law": self.law_spec,
            "gains": list(getattr(law, "gains", ()) or ()) or None,
            "fail_safe_ohm": getattr(ctl, "fail_safe_ohm", None),
            "end_stop_cycles": getattr(ctl, "end_stop_cycles", None),
            "realtime": self.rt.as_dict(),
            "notify": {
                "socket": bool(self.notify.enabled),
                "watchdog_interval_s": self.notify.watchdog_interval_s,
                "sent": self.notify.sent,
                "dropped": self.notify.dropped,
            },
            "reload": {**self.reloads, "last": self.last_reload},
            "restart_pending": self.restart_pending,
            "log_lines_dropped": log_drops(),
        }
        if snap is None:
            doc["mode"] = "starting"
        else:
            doc.update(
                mode=_MODES.get(int(snap.branch), "control"),
                t_s=round(snap.t_s, 3),
                cycle=snap.cycle,
                cycles=snap.cycles,
                missed_deadlines=snap.missed_deadlines,
                overruns=snap.overruns,
                fail_safe_cycles=snap.fail_safe_cycles,
                health={c: Health(h).name for c, h in zip(CHANNELS, snap.health, strict=True)},
                u_n=_num(snap.u_n, 2),
                re_cmd_ohm=_num(snap.re_cmd_ohm, 3),
                re_ohm=_num(snap.re_at_angle_ohm, 3),
                angle_cmd_deg=_num(snap.angle_cmd_deg, 2),
                angle_meas_deg=_num(snap.angle_meas_deg, 2),
                power_w=_num(snap.power_w, 4),
                energy_j=_num(snap.energy_j, 3),
                active_faults=list(snap.active_faults),
            )
        if stats is not None:
            doc["timing_us"] = stats.timing
            doc["faults"] = stats.faults
        hal = {}
        for name, dev in (("sensors", self.loop.sensors), ("rheostat", self.loop.rheostat)):
            try:
                hal[name] = dev.diagnostics()
            except Exception as exc:  # a backend's bug must not break the status
                hal[name] = {"error": str(exc)}
        doc["hal"] = hal
        return doc

    # -- lifecycle -----------------------------------------------------------------------------
    @contextlib.contextmanager
    def attached(self) -> Iterator[Daemon]:
        """Hooks, signal handlers, reload thread and status server around a run of the loop."""
        loop = self.loop
        loop.after_cycle = self._after_cycle
        loop.after_stats = self._after_stats
        in_main = threading.current_thread() is threading.main_thread()
        if in_main:
            for s, h in (
                (signal.SIGTERM, self._on_stop),
                (signal.SIGINT, self._on_stop),
                (signal.SIGHUP, self._on_hup),
            ):
                self._old_handlers[s] = signal.signal(s, h)
        self._reload_thread = threading.Thread(
            target=self._reload_worker, name="regenctl-reload", daemon=True
        )
        self._reload_thread.start()
        dcfg = self.cfg_started.daemon
        if dcfg.status_max_clients > 0:
            self.status_path = default_status_path(dcfg.status_socket)
            server = StatusServer(self.status_path, self.status_doc, dcfg.status_max_clients)
            try:
                server.start()
                self.status = server
                self.log.info("status_socket", path=str(self.status_path))
            except OSError as exc:
                self.log.error("status_socket_failed", path=str(self.status_path), error=str(exc))
        if self.cfg_started.loop.lock_memory:
            lock_memory(self.rt)
        old_switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        try:
            yield self
        finally:
            if self.stop_signal:
                self.log.info("signal", signal=self.stop_signal)
            self.stopping = True
            self.notify.send("STOPPING=1")
            sys.setswitchinterval(old_switch)
            realtime_undo(self.rt)
            for s, h in self._old_handlers.items():
                signal.signal(s, h)
            self._reload_event.set()
            if self.status is not None:
                self.status.stop()
            loop.after_cycle = loop.after_stats = None
            self.notify.close()
