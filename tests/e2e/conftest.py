"""Real ``regenctl`` processes for the end-to-end tests, waited on by handshake, never by clock.

Every wait here is for something the process offers through its public interfaces:

* ``READY=1`` (and the other sd_notify messages) on a datagram socket the test listens on, passed
  as ``NOTIFY_SOCKET`` exactly as systemd would;
* a field of the status socket's JSON answer (``cycles``, ``reload``...);
* a JSON event on standard error (``start``, ``ready``, ``plant_loop_start``...);
* rows in the telemetry file the daemon named in its ``start`` event.

A run ends on a signal (SIGTERM, SIGINT) once what the test needs has been seen, never on a
``--duration`` that a loaded machine can use up before the test got there. The only clock is
:data:`HANG_S`, a deadline that catches a hang, not a slow machine; a wait also ends at once,
with the process's log, when the process exits before the condition holds.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
REGENCTL = [sys.executable, "-m", "regenctl.cli"]
#: Seconds after which a wait counts as a hang: far beyond any healthy run on a loaded machine
#: (a first numba compile in a fresh clone under two busy loops takes well under a minute).
HANG_S = 120.0
#: Seconds between two polls of a file or the status socket.
POLL_S = 0.02

T = TypeVar("T")


def regenctl(*args: str) -> list[str]:
    """The command line of ``regenctl ARGS`` with this interpreter (the worktree's install)."""
    return [*REGENCTL, *args]


def wait_until(
    cond: Callable[[], T],
    what: str,
    *,
    proc: Proc | None = None,
    timeout_s: float = HANG_S,
    interval_s: float = POLL_S,
) -> T:
    """Poll ``cond`` every ``interval_s`` until it returns something truthy, and return that.

    Fails after ``timeout_s`` (a hang), or as soon as ``proc`` has exited without ``cond``
    holding (with the tail of its log), whichever comes first.
    """
    end = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if proc is not None and proc.popen.poll() is not None:
            value = cond()  # what it did just before it exited counts
            if value:
                return value
            pytest.fail(
                f"{proc.name} exited ({proc.popen.returncode}) before {what}:\n{proc.log_tail()}"
            )
        if time.monotonic() > end:
            tail = f":\n{proc.log_tail()}" if proc is not None else ""
            pytest.fail(f"no {what} after {timeout_s:g} s (a hang){tail}")
        time.sleep(interval_s)


#: SCHED_FIFO priority of the test daemons' control thread: as a vehicle's daemon runs, its
#: rate then holds beside CPU-bound neighbours (other tests, busy loops); without CAP_SYS_NICE
#: it logs ``realtime_degraded`` and runs at normal priority.
FIFO_PRIORITY = 10


def sim_config(path: Path, **changes: dict[str, Any]) -> Path:
    """Write config/sim.yaml to ``path`` with the status socket beside it, the memory lock off
    (a test process need not pin its pages; tested in tests/regenctl/runtime/test_daemon.py),
    the control thread at :data:`FIFO_PRIORITY`, and ``changes`` merged section by section
    (``control={"gains": [...]}``)."""
    data = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    data.setdefault("loop", {}).update(lock_memory=False, realtime_priority=FIFO_PRIORITY)
    data["daemon"] = {"status_socket": str(path.parent / "status.sock")}
    for section, values in changes.items():
        data.setdefault(section, {}).update(values)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def csv_rows(path: Path) -> list[dict[str, str]]:
    """The complete rows of a CSV file that may still be written to (a last line without its
    newline is a row being written, left out); [] while the file does not exist."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return []
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    return list(csv.DictReader(io.StringIO(text)))


def read_status(path: Path, timeout_s: float = 10.0) -> dict[str, Any]:
    """The JSON document a status socket answers a connection with (its whole protocol: connect,
    read to the end), like ``regenctl status --json``. OSError while there is no socket, or no
    answer within ``timeout_s``; ValueError for a truncated answer."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(path))
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    return json.loads(data)


class NotifyListener:
    """A datagram socket standing in for systemd's NOTIFY_SOCKET, read by a thread (a socket
    nobody reads fills after about ten datagrams, and the daemon then drops what it sends)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[str] = []
        self._cond = threading.Condition()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._closed.is_set():
            try:
                m = self.sock.recv(4096).decode()
            except TimeoutError:
                continue
            except OSError:
                return
            self._add(m)

    def _add(self, message: str) -> None:
        with self._cond:
            self.messages.append(message)
            self._cond.notify_all()

    def has(self, line: str, after: int = 0) -> bool:
        """Whether a message from index ``after`` on holds ``line`` (one of its lines)."""
        with self._cond:
            return any(line in m.splitlines() for m in self.messages[after:])

    def wait_for(self, line: str, proc: Proc | None = None, after: int = 0) -> list[str]:
        """Wait until a message from index ``after`` on holds ``line``; return all so far."""
        wait_until(lambda: self.has(line, after), f"{line!r} on the notify socket", proc=proc)
        with self._cond:
            return list(self.messages)

    def drain(self) -> list[str]:
        """Every message, once the sender has exited: what it sent is queued in the socket by
        then (a datagram is in the receiver's queue when send returns), so stop the reader and
        take what is left without waiting for anything."""
        self.close()
        with contextlib.suppress(OSError):
            while True:
                try:
                    self._add(self.sock.recv(4096, socket.MSG_DONTWAIT).decode())
                except BlockingIOError:
                    break
        with self._cond:
            return list(self.messages)

    def close(self) -> None:
        if not self._closed.is_set():
            self._closed.set()
            self._thread.join()

    def __del__(self) -> None:  # pragma: no cover - the fixture closes it
        with contextlib.suppress(Exception):
            self.sock.close()


class Proc:
    """A background process with its standard error (JSON lines) and output in files."""

    def __init__(
        self,
        name: str,
        argv: list[str],
        tmp: Path,
        env: dict[str, str] | None = None,
        stderr: Any = None,
        **kw,
    ) -> None:
        """``stderr``: where standard error goes instead of the log file (a dead pipe, a full
        device...); the process's events then cannot be read."""
        self.name = name
        env = dict(os.environ if env is None else env)
        env.pop("JOURNAL_STREAM", None)  # its events go to the file here, not to a journal
        self.log_path = tmp / f"{name}.stderr"
        self.out_path = tmp / f"{name}.stdout"
        with open(self.log_path, "w") as err, open(self.out_path, "w") as out:
            self.popen = subprocess.Popen(
                argv,
                cwd=kw.pop("cwd", ROOT),
                env=env,
                stdout=out,
                stderr=err if stderr is None else stderr,
                **kw,
            )
        self.returncode: int | None = None

    @property
    def pid(self) -> int:
        return self.popen.pid

    def log_tail(self, chars: int = 3000) -> str:
        return self.log_path.read_text(errors="replace")[-chars:]

    def events(self, name: str | None = None) -> list[dict[str, Any]]:
        """The JSON events on standard error so far (other lines skipped), of ``name`` only
        when given."""
        out = []
        for line in self.log_path.read_text(errors="replace").splitlines():
            try:
                e = json.loads(line)
            except ValueError:
                continue
            if isinstance(e, dict) and (name is None or e.get("event") == name):
                out.append(e)
        return out

    def non_json_lines(self) -> list[str]:
        """Lines on standard error that are not one JSON object each."""
        bad = []
        for line in self.log_path.read_text(errors="replace").splitlines():
            try:
                ok = isinstance(json.loads(line), dict)
            except ValueError:
                ok = False
            if not ok:
                bad.append(line)
        return bad

    def wait_handlers_installed(self) -> None:
        """Until the process catches SIGTERM (SigCgt in /proc/PID/status): for ``regenctl``,
        the first statement of ``main`` has run."""
        bit = 1 << (signal.SIGTERM - 1)

        def caught() -> bool:
            try:
                text = Path(f"/proc/{self.pid}/status").read_text()
            except OSError:
                return False
            cgt = next(x for x in text.splitlines() if x.startswith("SigCgt:"))
            return bool(int(cgt.split()[1], 16) & bit)

        wait_until(caught, "a SIGTERM handler", proc=self)

    def wait_event(
        self, name: str, pred: Callable[[dict[str, Any]], bool] = lambda _e: True
    ) -> dict[str, Any]:
        """The first event ``name`` for which ``pred`` holds, once it has been logged."""

        def found() -> dict[str, Any] | None:
            return next((e for e in self.events(name) if pred(e)), None)

        return wait_until(found, f"event {name!r} from {self.name}", proc=self)

    def stop(self, sig: int | None = signal.SIGTERM) -> int:
        """Send ``sig`` (None: none, the process ends by itself) and wait for the exit."""
        if sig is not None and self.popen.poll() is None:
            self.popen.send_signal(sig)
        try:
            self.returncode = self.popen.wait(HANG_S)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
            pytest.fail(f"{self.name} still running {HANG_S:g} s after {sig}:\n{self.log_tail()}")
        return self.returncode

    @property
    def stdout(self) -> str:
        return self.out_path.read_text()

    @property
    def summary(self) -> dict[str, Any]:
        """The end-of-run JSON on standard output (``--json``), after :meth:`stop`."""
        assert self.returncode is not None, "stop() first"
        try:
            return json.loads(self.stdout)
        except ValueError:
            pytest.fail(f"{self.name}: no JSON summary: {self.stdout[-2000:]!r}\n{self.log_tail()}")

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
        self.popen.wait()


class Daemon(Proc):
    """``regenctl run --json`` with NOTIFY_SOCKET on a listener of the test's own."""

    def __init__(
        self,
        tmp: Path,
        config: Path,
        *args: str,
        telemetry: Path | str | None = None,
        watchdog_usec: int | None = 400_000,
        name: str = "daemon",
        **kw,
    ) -> None:
        self.config = config
        self.notify = NotifyListener(tmp / f"{name}.notify")
        env = {**os.environ, "NOTIFY_SOCKET": str(self.notify.path)}
        env.pop("WATCHDOG_PID", None)
        env.pop("WATCHDOG_USEC", None)
        if watchdog_usec is not None:
            env["WATCHDOG_USEC"] = str(watchdog_usec)
        tel = ["--telemetry", str(telemetry)] if telemetry is not None else []
        argv = regenctl("run", "--config", str(config), *tel, "--json", *args)
        super().__init__(name, argv, tmp, env=env, **kw)

    def wait_ready(self) -> None:
        """Until READY=1 reached the notify socket (the first good cycle has run)."""
        self.notify.wait_for("READY=1", proc=self)

    @functools.cached_property
    def telemetry(self) -> Path:
        """The telemetry file this run writes, as its ``start`` event names it."""
        path = self.wait_event("start").get("telemetry")
        assert path, f"{self.name} records no telemetry"
        return Path(path)

    @functools.cached_property
    def status_path(self) -> Path:
        """The status socket: the config's ``daemon.status_socket``, else where the daemon's
        ``status_socket`` event says it bound it."""
        doc = yaml.safe_load(self.config.read_text()) or {}
        configured = (doc.get("daemon") or {}).get("status_socket")
        if configured:
            return Path(configured)
        return Path(self.wait_event("status_socket")["path"])

    def status(self) -> dict[str, Any]:
        """The status socket's answer (OSError while there is none)."""
        return read_status(self.status_path)

    def wait_status(self, pred: Callable[[dict[str, Any]], bool], what: str) -> dict[str, Any]:
        """Poll the status socket until ``pred(answer)`` holds; return that answer."""
        last: list[Any] = [None]

        def check() -> dict[str, Any] | None:
            try:
                doc = self.status()
            except (OSError, ValueError) as exc:
                last[0] = exc
                return None
            last[0] = doc
            return doc if pred(doc) else None

        try:
            return wait_until(check, f"status with {what}", proc=self)
        except pytest.fail.Exception as exc:
            raise AssertionError(f"{exc}\nlast status answer: {last[0]}") from None

    def wait_cycles(self, n: int) -> dict[str, Any]:
        """Until the loop has run ``n`` cycles (status ``cycles``); return that status."""
        return self.wait_status(lambda s: s.get("cycles", 0) >= n, f"cycles >= {n}")

    def rows(self) -> list[dict[str, str]]:
        """The telemetry rows on disk so far (complete lines only)."""
        return csv_rows(self.telemetry)

    def wait_rows(
        self, pred: Callable[[list[dict[str, str]]], bool], what: str
    ) -> list[dict[str, str]]:
        """Poll the telemetry file until ``pred(rows)`` holds; return those rows."""
        path = self.telemetry

        def check() -> list[dict[str, str]] | None:
            got = csv_rows(path)
            return got if pred(got) else None

        return wait_until(check, f"telemetry rows with {what}", proc=self)


def run_bench(
    tmp: Path,
    config: Path,
    cycles: int,
    telemetry: Path,
    record: Path | None = None,
    before_stop: Callable[[Daemon], Any] | None = None,
) -> tuple[Daemon, dict[str, Any]]:
    """The bench as two processes on ``config``: ``regenctl plant`` (at FIFO_PRIORITY, its
    record at ``record`` if given), then, once it publishes, ``regenctl run``; the daemon gets
    SIGTERM once its status shows ``cycles`` cycles after READY (and ``before_stop(daemon)``
    has returned) and must exit 0, the plant SIGINT (it finishes its record) and must exit 0.
    Returns the stopped daemon and its status at ``cycles``."""
    rec = ["--record", str(record)] if record is not None else []
    argv = regenctl("plant", "--config", str(config), *rec)
    plant = Proc("plant", [*argv, "--realtime-priority", str(FIFO_PRIORITY)], tmp)
    run: Daemon | None = None
    try:
        plant.wait_event("plant_loop_start")  # serving the pty and publishing on CAN
        run = Daemon(tmp, config, telemetry=telemetry)
        run.wait_ready()
        status = run.wait_cycles(cycles)
        if before_stop is not None:
            before_stop(run)
        assert run.stop(signal.SIGTERM) == 0, run.log_tail()
    finally:
        if run is not None:
            run.kill()
            run.notify.close()
        plant.stop(signal.SIGINT)  # the plant finishes its record on SIGINT
        plant.kill()
    assert plant.returncode == 0, plant.log_tail()
    return run, status


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[Callable[..., Daemon]]:
    """``daemon(*args, config=..., telemetry=..., watchdog_usec=..., name=...)`` starts a
    :class:`Daemon` (on :func:`sim_config` and ``tmp_path/t.csv`` unless given); whatever is
    still running at the end of the test is killed."""
    made: list[Daemon] = []

    def start(*args: str, config: Path | None = None, **kw) -> Daemon:
        kw.setdefault("telemetry", tmp_path / "t.csv")
        d = Daemon(tmp_path, config or sim_config(tmp_path / "c.yaml"), *args, **kw)
        made.append(d)
        return d

    yield start
    for d in made:
        d.kill()
        d.notify.close()
