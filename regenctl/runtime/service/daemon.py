"""The service around the control loop: signals, sd_notify and watchdog, SIGHUP reload, the
status socket and the real-time setup (the parts: :mod:`.notify`, :mod:`.realtime`,
:mod:`.status`).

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

* ``READY=1`` after the first good cycle: not fail-safe, and no fault but ``aux_channel`` (a
  channel the law can do without: current, voltage, rheostat angle, the preview), which the
  ``STATUS=`` line names. A broken current sensor or a preview sender that never came must not
  keep a controlling daemon from starting: without READY, systemd would fail the start and
  restart it, and the seat would get no control at all;
* ``WATCHDOG=1`` from the loop's own thread every ``WATCHDOG_USEC / 4`` while cycles complete
  and no overrun storm is active (a stuck or starved loop lets ``WatchdogSec=`` fire); only
  when ``WATCHDOG_PID`` is unset or this process;
* ``STATUS=...`` a one-line summary every stats line;
* ``RELOADING=1`` (with ``MONOTONIC_USEC``) / ``READY=1`` around a reload; ``STOPPING=1`` on
  SIGTERM / SIGINT and at the end.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from hal.base import CHANNELS, HalInitError, Health
from hal.params import ConfigError, iter_params
from regenctl.runtime import signals
from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.log import log_drops
from regenctl.runtime.loop import ControlLoop, LiveChange, LoopSnapshot, StatsSnapshot
from regenctl.runtime.service.notify import Notifier
from regenctl.runtime.service.realtime import (
    SWITCH_INTERVAL_S,
    RealtimeState,
    collect_in_slack,
    lock_memory,
    realtime_setup,
    realtime_undo,
)
from regenctl.runtime.service.status import StatusServer, default_status_path
from regenctl.runtime.telemetry.schema import FAULT_AUX, FAULT_NAMES

#: First wait before a missing device is tried again, s (doubled up to daemon.device_retry_max_s).
DEVICE_RETRY_FIRST_S = 0.5
#: errno values that mean "the device is not there (yet)": the open is tried again. EACCES: udev
#: has not yet given the new node its group; EAFNOSUPPORT: the kernel's CAN support is not loaded
#: (yet: it comes with the interface's driver).
_MISSING = frozenset(
    {
        errno.ENOENT,
        errno.ENODEV,
        errno.ENXIO,
        errno.ENETDOWN,
        errno.EACCES,
        errno.EIO,
        errno.EAFNOSUPPORT,
    }
)


def device_missing(exc: BaseException) -> bool:
    """True when a HAL open failed because its device is absent (a CAN interface not there,
    a serial port missing or not yet accessible): worth waiting for. A bad DBC, a port locked
    by another daemon (EBUSY) or a bad value is not."""
    seen = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        code = getattr(e, "errno", None)
        if code is None:
            code = getattr(e, "error_code", None)  # python-can's CanInitializationError
        if isinstance(code, int) and code in _MISSING:
            return True
        text = str(e)
        if "No such device" in text or "No such file or directory" in text:
            return True
        e = e.__cause__ or e.__context__
    return False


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


def _num(x: float, nd: int = 4) -> float | None:
    return round(x, nd) if isinstance(x, (int, float)) and math.isfinite(x) else None


_MODES = {int(Branch.FAIL_SAFE): "fail_safe", int(Branch.FIXED): "fixed"}


# --- the daemon -----------------------------------------------------------------------------
_AUX_NAME = FAULT_NAMES[FAULT_AUX]


def _only_aux(snap: LoopSnapshot) -> bool:
    """True when the cycle had no fault, or only channels the law can do without."""
    return snap.fault in (0, FAULT_AUX) and all(f == _AUX_NAME for f in snap.active_faults)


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
        #: requested: SIGHUPs (or calls) taken; started: reloads run (each gets the next id)
        self.reloads = {"requested": 0, "started": 0, "applied": 0, "rejected": 0}
        self.last_reload: dict[str, Any] = {}
        #: what the start-up waits for (a missing device), or None
        self.waiting: dict[str, Any] | None = None
        self._signals = signals.current()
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
            if self._signals is not None:  # from now on a stop sets flags, SIGHUP reloads
                self._signals.running(self._request_stop, self._reload_event.set)
            dc = self.cfg_started.loop
            self.rt = realtime_setup(dc.realtime_priority, dc.cpu, self.log, self.rt)
        if not self.ready and snap.branch != Branch.FAIL_SAFE and _only_aux(snap):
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
        self._request_stop(signum)

    def _request_stop(self, signum: int) -> None:
        self.stop_signal = signals.signal_name(signum)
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
        self.reloads["started"] += 1
        rid = self.reloads["started"]
        mono_us = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
        self.notify.send("RELOADING=1", f"MONOTONIC_USEC={mono_us}")
        t = time.time()
        self.last_reload = {"id": rid, "at": t, "result": "validating"}
        if not self.config_path:
            return self._rejected(
                rid, t, "error: no config file to reload (started without --config)"
            )
        try:
            new = self.load(self.config_path)
            live, restart = config_diff(self.cfg_live, self.cfg_started, new)
            change = self.make_change(new, None)
        except ConfigError as exc:
            return self._rejected(rid, t, f"error: {exc}")
        except (ValueError, OSError) as exc:
            return self._rejected(rid, t, f"error: {self.config_path}: {exc}")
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
                "id": rid,
                "at": t,
                "result": "applied",
                "applied_at": time.time(),
                "changed": live,
                "restart_pending": restart,
            }
            self.notify.send("READY=1", "STATUS=reloaded")
            self.log.info(
                "reloaded", reload=rid, changed=live, restart_pending=restart, law=self.law_spec
            )

        # until the loop takes it over at its next cycle boundary (and calls done there)
        self.last_reload = {"id": rid, "at": t, "result": "pending", "changed": live}
        self.loop.apply(change._replace(done=done))
        return True

    def _rejected(self, rid: int, t: float, text: str) -> bool:
        self.reloads["rejected"] += 1
        self.last_reload = {"id": rid, "at": t, "result": "rejected", "error": text}
        self.log.error(
            "reload_rejected", reload=rid, error=text, detail="the running config stays in place"
        )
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
            "signals": dict(self._signals.counts) if self._signals is not None else {},
        }
        if snap is None:
            doc["mode"] = "waiting_for_device" if self.waiting else "starting"
            if self.waiting:
                doc["waiting_for"] = dict(self.waiting)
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

    # -- devices (main thread, start-up) ----------------------------------------------------------
    def open_device(self, device: Any) -> None:
        """``device.open()``, tried again with a back-off while the device is missing.

        The wait starts at :data:`DEVICE_RETRY_FIRST_S` and doubles up to
        ``daemon.device_retry_max_s`` (0: no wait, the error goes up at once). Each try logs
        ``waiting_for_device`` (warning) with the error, the status document shows
        ``mode: waiting_for_device`` and ``waiting_for``, and systemd gets ``STATUS=`` and
        ``EXTEND_TIMEOUT_USEC=`` (the start-up timeout is pushed past the next try). A stop
        signal during the wait ends it at once (exit 0).
        """
        limit = float(getattr(self.cfg_started.daemon, "device_retry_max_s", 10.0))
        delay = DEVICE_RETRY_FIRST_S
        attempts = 0
        since = time.time()
        name = type(getattr(device, "sensors", device)).__name__
        while True:
            try:
                device.open()
            except HalInitError as exc:
                if limit <= 0 or not device_missing(exc):
                    raise
                attempts += 1
                delay = min(delay, limit)
                self.waiting = {
                    "device": name,
                    "error": str(exc),
                    "attempts": attempts,
                    "since": since,
                    "next_try_s": delay,
                }
                self.log.warning(
                    "waiting_for_device",
                    device=name,
                    error=str(exc),
                    attempts=attempts,
                    next_try_s=delay,
                )
                self.notify.send(
                    f"STATUS=waiting for device: {str(exc)[:200]}",
                    f"EXTEND_TIMEOUT_USEC={int((delay + 10.0) * 1e6)}",
                )
                if self._signals is not None:
                    self._signals.sleep(delay)
                else:
                    time.sleep(delay)
                delay *= 2
                continue
            if self.waiting is not None:
                self.log.info(
                    "device_ready", device=name, attempts=attempts + 1, waited_s=time.time() - since
                )
                self.waiting = None
            return

    # -- lifecycle -----------------------------------------------------------------------------
    @contextlib.contextmanager
    def attached(self) -> Iterator[Daemon]:
        """Hooks, signal handlers, reload thread and status server around a run of the loop."""
        loop = self.loop
        loop.after_cycle = self._after_cycle
        loop.after_stats = self._after_stats
        in_main = threading.current_thread() is threading.main_thread()
        if self._signals is not None:
            self._signals.log = self.log  # the watcher logs through the non-blocking sink
        elif in_main:  # a library call (a test): handlers for this run only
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
        old_switch = sys.getswitchinterval()
        try:  # a stop signal may raise anywhere from here on: the finally undoes what was done
            dcfg = self.cfg_started.daemon
            if dcfg.status_max_clients > 0:
                self.status_path = default_status_path(dcfg.status_socket)
                server = StatusServer(self.status_path, self.status_doc, dcfg.status_max_clients)
                try:
                    server.start()
                    self.status = server
                    self.log.info("status_socket", path=str(self.status_path))
                except OSError as exc:
                    self.log.error(
                        "status_socket_failed", path=str(self.status_path), error=str(exc)
                    )
            if self.cfg_started.loop.lock_memory:
                lock_memory(self.rt)
            sys.setswitchinterval(SWITCH_INTERVAL_S)
            yield self
        finally:
            logged = self._signals is not None and self._signals.stop_logged
            if self.stop_signal and not logged:  # one line per stop
                self.log.info("signal", signal=self.stop_signal)
            self.stopping = True
            self.notify.send("STOPPING=1")
            sys.setswitchinterval(old_switch)
            realtime_undo(self.rt)
            for s, h in self._old_handlers.items():
                signal.signal(s, h)
            if self._signals is not None:
                self._signals.stopped()
            self._reload_event.set()
            if self.status is not None:
                self.status.stop()
            loop.after_cycle = loop.after_stats = None
            self.notify.close()
