"""Every signal the daemon can receive, handled from the first instruction of the entry point.

:func:`install` is the first statement of ``regenctl.cli.main``. For the daemon (``regenctl run``
started as a process, ``main()`` without an argument list) it sorts every signal into one of:

* **stop** (SIGTERM, SIGINT, SIGQUIT): a Python handler in the main thread. During start-up it
  writes one line (``signal``, ``phase: starting``) and raises :class:`StopRequested`, a
  ``SystemExit(0)``: whatever the main thread is doing (an import that takes seconds, a device
  open, the wait for a device) is abandoned, the ``finally`` blocks on the way out close and
  park what was opened, and the process exits 0. Raising is the only way to leave a blocking
  call or an import; no flag could be polled there. Once the loop runs (:func:`running`, from
  the first cycle) it only calls the daemon's ``on_stop`` (flags: the loop ends after its cycle,
  then parks, flushes, writes the summary and exits 0): an exception in the middle of a cycle
  would cut it. After the first stop request the others are counted, nothing more (they must
  not cut the parking short). SIGQUIT is a stop too: a daemon holding a rheostat leaves it
  parked whoever asked it to quit (``systemctl kill -s QUIT``); there is no core to dump.
* **watched** (SIGHUP and every signal whose default action would end or stop the process:
  SIGUSR1, SIGUSR2, SIGALRM, SIGIO, SIGVTALRM, SIGPROF, SIGXCPU, SIGXFSZ, SIGPWR, SIGSTKFLT,
  SIGTSTP, SIGTTIN, SIGTTOU and the real-time signals): blocked in every thread (the mask is set
  before any thread exists and threads inherit it) and taken by one watcher thread with
  ``sigtimedwait``. A blocked standard signal is pending at most once, so a storm costs the
  control thread nothing and the watcher a wake-up per signal it drains; it logs
  ``signal_ignored`` (with the sender's pid and uid) at most once a second per signal, with the
  count since the line before. SIGHUP is the reload when the loop runs (``on_hup``, coalesced by
  the daemon); during start-up it is kept and done once the loop runs, with a line saying so.
* **kept at their defaults**: SIGCHLD, SIGWINCH, SIGURG, SIGCONT (harmless), SIGPIPE (Python
  ignores it: a dead reader is an EPIPE error of the write), the fault signals SIGSEGV, SIGBUS,
  SIGFPE, SIGILL, SIGTRAP, SIGSYS (a Python handler cannot recover from them) and SIGABRT
  (systemd's watchdog signal: a stuck loop must die and be restarted). SIGKILL and SIGSTOP
  cannot be caught.

Any other command, and ``main([...])`` called as a library (a test, a tool), leaves the
process's signals alone: a tool interrupted by Ctrl-C still ends with KeyboardInterrupt.

Standard library only (it runs before anything is imported).
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from regenctl.runtime import journal

#: Commands that are daemons: their signals are handled here from the first instruction.
DAEMON_COMMANDS = frozenset({"run"})
#: Signals that ask the daemon to stop.
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGQUIT)
#: Signals left at their default action (see the module docstring for why).
DEFAULTS_KEPT = frozenset(
    {
        signal.SIGCHLD,
        signal.SIGWINCH,
        signal.SIGURG,
        signal.SIGCONT,
        signal.SIGPIPE,
        signal.SIGSEGV,
        signal.SIGBUS,
        signal.SIGFPE,
        signal.SIGILL,
        signal.SIGTRAP,
        signal.SIGSYS,
        signal.SIGABRT,
        signal.SIGKILL,
        signal.SIGSTOP,
    }
)
#: Seconds between two ``signal_ignored`` lines for the same signal.
LOG_INTERVAL_S = 1.0
#: Real-time signals glibc keeps for itself (NPTL): not ours to block.
_GLIBC_RESERVED = frozenset({32, 33})


def signal_name(signum: int) -> str:
    """``SIGTERM``, ``SIGRTMIN+3``, ... for a signal number."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        if signal.SIGRTMIN <= signum <= signal.SIGRTMAX:
            return f"SIGRTMIN+{signum - signal.SIGRTMIN}"
        return f"signal {signum}"


def watched_signals() -> frozenset[int]:
    """Every catchable signal that is neither a stop nor kept at its default (SIGHUP included)."""
    out = set()
    for s in signal.valid_signals():
        n = int(s)
        if n in DEFAULTS_KEPT or n in STOP_SIGNALS or n in _GLIBC_RESERVED:
            continue
        out.add(n)
    return frozenset(out)


class StopRequested(SystemExit):
    """Raised in the main thread by a stop signal during start-up: exit status 0."""

    def __init__(self, signum: int) -> None:
        super().__init__(0)
        self.signum = signum


class SignalControl:
    """The process's signal state (one per process, made by :func:`install`).

    ``phase``: ``starting`` (a stop raises), ``running`` (a stop calls ``on_stop``), ``stopping``
    (a stop is only counted). ``counts``: signals received, by name. ``stop_signal``: the name
    of the first stop signal, '' before one.
    """

    def __init__(self) -> None:
        self.phase = "starting"
        self.stop_signal = ""
        #: the stop was logged by the handler itself (during start-up): no second line
        self.stop_logged = False
        self.counts: dict[str, int] = {}
        self.on_stop: Callable[[int], None] | None = None
        self.on_hup: Callable[[], None] | None = None
        self.log: Any = None
        self.hup_pending = False
        self.watched = watched_signals()
        self._unlogged: dict[int, int] = {}
        self._last_logged: dict[int, float] = {}
        self._last_sender: dict[int, tuple[int, int]] = {}
        self._lock = threading.Lock()  # taken by the watcher and by running() only
        self._wake_r, self._wake_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self._thread: threading.Thread | None = None

    # -- the stop handler (main thread, between two bytecodes) ------------------------------
    def _on_stop_signal(self, signum: int, _frame: Any) -> None:
        name = signal_name(signum)
        self.counts[name] = self.counts.get(name, 0) + 1  # a dict update: no lock, no I/O wait
        if self.phase == "stopping":
            return
        if self.phase == "starting":
            self.phase = "stopping"
            self.stop_signal = name
            self.stop_logged = True
            journal.write_event(
                {
                    "event": "signal",
                    "signal": name,
                    "phase": "starting",
                    "detail": "stop requested during start-up: the rheostat is parked if it "
                    "was opened, then exit 0",
                },
                "info",
            )
            raise StopRequested(signum)
        self.phase = "stopping"
        self.stop_signal = name
        callback = self.on_stop
        if callback is not None:
            callback(signum)

    # -- phases (main thread) -------------------------------------------------------------
    def running(self, on_stop: Callable[[int], None], on_hup: Callable[[], None]) -> None:
        """The loop runs: a stop calls ``on_stop(signum)`` instead of raising, SIGHUP calls
        ``on_hup()``. A SIGHUP kept from start-up is handed over now."""
        with self._lock:
            self.on_stop, self.on_hup = on_stop, on_hup
            if self.phase == "starting":
                self.phase = "running"
            hup, self.hup_pending = self.hup_pending, False
        if self.phase == "stopping" and self.stop_signal:  # a raise that was swallowed
            on_stop(getattr(signal.Signals, self.stop_signal, signal.SIGTERM))
        if hup:
            on_hup()

    def stopped(self) -> None:
        """The loop is over: stops are only counted from now on, SIGHUP ignored (logged)."""
        with self._lock:
            self.phase = "stopping"
            self.on_hup = None

    # -- the watcher thread ----------------------------------------------------------------
    def _emit(self, level: str, event: str, **fields: Any) -> None:
        log = self.log
        if log is not None:
            with contextlib.suppress(Exception):
                getattr(log, level)(event, **fields)
                return
        journal.write_event({"event": event, **fields}, level)

    def _watch(self) -> None:
        watched = list(self.watched)
        while True:
            try:
                info = signal.sigtimedwait(watched, LOG_INTERVAL_S)
            except (OSError, InterruptedError):
                info = None
            now = time.monotonic()
            if info is not None:
                self._received(info.si_signo, info.si_pid, info.si_uid, now)
            self._flush_counts(now)

    def _received(self, signum: int, pid: int, uid: int, now: float) -> None:
        name = signal_name(signum)
        self.counts[name] = self.counts.get(name, 0) + 1
        self._last_sender[signum] = (pid, uid)
        if signum == signal.SIGHUP:
            with self._lock:
                callback = self.on_hup if self.phase == "running" else None
                if callback is None and self.phase == "starting":
                    self.hup_pending = True
            if callback is not None:
                callback()
                return
            if self.phase == "starting":
                detail = "during start-up: the reload is done once the loop runs"
            else:
                detail = "the daemon is stopping: no reload"
            self._throttled(signum, now, "signal_deferred", detail)
            return
        self._throttled(signum, now, "signal_ignored", "logged and ignored")

    def _throttled(self, signum: int, now: float, event: str, detail: str) -> None:
        self._unlogged[signum] = self._unlogged.get(signum, 0) + 1
        if now - self._last_logged.get(signum, -1e9) >= LOG_INTERVAL_S:
            self._log_count(signum, now, event, detail)

    def _log_count(self, signum: int, now: float, event: str, detail: str) -> None:
        n = self._unlogged.pop(signum, 0)
        if not n:
            return
        self._last_logged[signum] = now
        pid, uid = self._last_sender.get(signum, (0, 0))
        self._emit(
            "warning",
            event,
            signal=signal_name(signum),
            count=n,
            sender_pid=pid,
            sender_uid=uid,
            phase=self.phase,
            detail=detail,
        )

    def _flush_counts(self, now: float) -> None:
        for signum in list(self._unlogged):
            if now - self._last_logged.get(signum, -1e9) >= LOG_INTERVAL_S:
                event = "signal_deferred" if signum == signal.SIGHUP else "signal_ignored"
                self._log_count(
                    signum, now, event, "logged and ignored (the count since the line before)"
                )

    def start_watcher(self) -> None:
        self._thread = threading.Thread(target=self._watch, name="regenctl-signals", daemon=True)
        self._thread.start()

    # -- a wait that a stop interrupts -----------------------------------------------------
    def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` in the main thread; a stop signal ends it at once (by raising
        :class:`StopRequested` during start-up), wherever the kernel delivered it: the wakeup
        descriptor wakes the ``select``."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            with contextlib.suppress(InterruptedError):
                r, _, _ = select.select([self._wake_r], [], [], left)
                if r:
                    with contextlib.suppress(OSError):
                        os.read(self._wake_r, 512)


_CONTROL: SignalControl | None = None


def current() -> SignalControl | None:
    """The process's signal control, or None where :func:`install` left the signals alone."""
    return _CONTROL


def _command(argv: list[str]) -> str:
    return next((a for a in argv if not a.startswith("-")), "")


def install(argv: list[str] | None = None) -> SignalControl | None:
    """The first statement of ``regenctl.cli.main(argv)``: for a daemon command run as the
    process (``argv`` None), every signal is handled or blocked from here on (see the module
    docstring); under journald standard output and error become journal writers. Returns the
    control, or None when the signals are left alone."""
    global _CONTROL
    if argv is not None or _CONTROL is not None:
        return _CONTROL
    if threading.current_thread() is not threading.main_thread():
        return None
    if _command(sys.argv[1:]) not in DAEMON_COMMANDS:
        return None
    ctl = SignalControl()
    signal.pthread_sigmask(signal.SIG_BLOCK, ctl.watched)
    for s in STOP_SIGNALS:
        signal.signal(s, ctl._on_stop_signal)
    signal.set_wakeup_fd(ctl._wake_w, warn_on_full_buffer=False)
    _CONTROL = ctl
    journal.route_stdio()
    ctl.start_watcher()
    return ctl
