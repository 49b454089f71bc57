"""`regenctl run` as a real process on the simulated seat: sd_notify against a datagram socket
the test listens on, SIGTERM, SIGKILL and what the telemetry keeps.

No timed assertions: the tests wait for events (notify datagrams, status answers) with generous
timeouts and check what happened, not how fast.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
REGENCTL = [sys.executable, "-m", "regenctl.cli"]
WAIT_S = 60.0


def write_config(path: Path, **changes: dict) -> Path:
    """config/sim.yaml with the status socket under ``path``'s directory and ``changes``
    merged section by section (``control={"gains": [...]}``)."""
    data = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    data.setdefault("loop", {})["lock_memory"] = False  # fast start; tested in test_daemon.py
    data["daemon"] = {"status_socket": str(path.parent / "status.sock")}
    for section, values in changes.items():
        data.setdefault(section, {}).update(values)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


class Listener:
    """A datagram socket standing in for systemd's NOTIFY_SOCKET, read by a thread (a socket
    nobody reads fills after about ten datagrams, and the daemon then drops what it sends)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[str] = []
        self._cond = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._closed:
            try:
                m = self.sock.recv(4096).decode()
            except TimeoutError:
                continue
            except OSError:
                return
            with self._cond:
                self.messages.append(m)
                self._cond.notify_all()

    def wait_for(self, line: str, timeout_s: float = WAIT_S, after: int = 0) -> list[str]:
        """Wait until a message from index ``after`` on holds ``line``; return all so far."""
        with self._cond:
            ok = self._cond.wait_for(
                lambda: any(line in m.splitlines() for m in self.messages[after:]), timeout_s
            )
            assert ok, f"no {line!r} in {self.messages[-5:]}"
            return list(self.messages)

    def drain(self) -> list[str]:
        time.sleep(0.3)  # what was sent before the process ended is read by then
        with self._cond:
            return list(self.messages)

    def close(self) -> None:
        self._closed = True
        self._thread.join(2.0)
        self.sock.close()


class DaemonProc:
    """``regenctl run`` with a notify listener, a tmp telemetry file and a tmp status socket."""

    def __init__(self, tmp: Path, config: Path, *args: str, watchdog_usec: int = 400_000):
        self.tmp = tmp
        self.config = config
        self.telemetry = tmp / "t.csv"
        self.log_path = tmp / "log.jsonl"
        self.status_path = tmp / "status.sock"
        self.notify = Listener(tmp / "notify.sock")
        env = {**os.environ, "NOTIFY_SOCKET": str(self.notify.path)}
        env["WATCHDOG_USEC"] = str(watchdog_usec)
        env.pop("WATCHDOG_PID", None)
        self.log_file = open(self.log_path, "w")  # noqa: SIM115 - closed in finish()
        self.proc = subprocess.Popen(
            [*REGENCTL, "run", "--config", str(config), "--telemetry", str(self.telemetry), *args],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=self.log_file,
            text=True,
        )

    def status(self) -> dict:
        from regenctl.runtime.service.status import read_status

        return read_status(self.status_path)

    def wait_status(self, pred, timeout_s: float = WAIT_S) -> dict:
        """Poll the status socket until ``pred(doc)`` holds."""
        end = time.monotonic() + timeout_s
        while True:
            try:
                doc = self.status()
                if pred(doc):
                    return doc
            except OSError:
                doc = None
            if time.monotonic() > end:
                raise AssertionError(f"status never satisfied the condition: {doc}")
            time.sleep(0.05)

    def events(self, name: str | None = None) -> list[dict]:
        out = []
        for line in self.log_path.read_text().splitlines():
            try:
                e = json.loads(line)
            except ValueError:
                continue
            if name is None or e.get("event") == name:
                out.append(e)
        return out

    def finish(self, sig: int | None = signal.SIGTERM) -> int:
        if sig is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            self.proc.wait(WAIT_S)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self.log_file.close()
        self.stdout = self.proc.stdout.read() if self.proc.stdout else ""
        return self.proc.returncode


def rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture
def daemon(tmp_path):
    made: list[DaemonProc] = []

    def start(*args: str, config: Path | None = None, **kw) -> DaemonProc:
        d = DaemonProc(tmp_path, config or write_config(tmp_path / "c.yaml"), *args, **kw)
        made.append(d)
        return d

    yield start
    for d in made:
        if d.proc.poll() is None:
            d.proc.kill()
            d.proc.wait()
        d.notify.close()


def test_notify_ready_watchdog_status_and_sigterm_parks_flushes_and_exits_0(daemon):
    d = daemon()
    d.notify.wait_for("READY=1")
    d.notify.wait_for("WATCHDOG=1")
    doc = d.wait_status(lambda s: s.get("cycles", 0) >= 150)  # a stats line has passed
    assert doc["mode"] == "control" and doc["ready"] is True
    assert set(doc["health"].values()) == {"OK"}
    assert doc["notify"]["watchdog_interval_s"] == pytest.approx(0.1)
    assert doc["energy_j"] > 0 and doc["timing_us"]["lateness"]["p50_us"] >= 0
    assert d.finish(signal.SIGTERM) == 0
    messages = d.notify.drain()
    status = [m for m in messages if m.startswith("STATUS=")]
    assert status and "Re " in status[-1]
    assert messages.index(next(m for m in messages if "READY=1" in m)) < messages.index(
        next(m for m in messages if m == "WATCHDOG=1")
    )  # READY first: the watchdog starts with the first good cycle
    assert any("STOPPING=1" in m for m in messages)
    parked = d.events("rheostat_parked")
    assert parked and parked[-1]["reached"] is True and parked[-1]["fail_safe_ohm"] == 5.0
    summary_rows = int(
        next(line for line in d.stdout.splitlines() if "telemetry_rows:" in line).split(":")[1]
    )
    assert len(rows(d.telemetry)) == summary_rows > 0  # flushed and closed: nothing lost
    assert not d.status_path.exists()  # the socket file is removed


def test_sigkill_loses_at_most_about_a_second_of_rows_and_the_file_stays_readable(daemon):
    d = daemon()
    d.notify.wait_for("READY=1")
    doc = d.wait_status(lambda s: s.get("cycles", 0) >= 650)  # analyze needs 5 s
    d.proc.send_signal(signal.SIGKILL)
    d.proc.wait(WAIT_S)
    last = doc["cycle"]
    got = rows(d.telemetry)
    assert got, "nothing reached the file"
    lost = last - int(got[-1]["cycle"])
    # flush_interval_s = 1 s plus one batch of 10 rows; the status was read before the kill,
    # so the true loss is at most this many rows more (the time to send the signal)
    assert lost <= 100 + 10 + 25
    out = subprocess.run(
        [*REGENCTL, "analyze", str(d.telemetry), "--settle", "0", "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=WAIT_S,
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)
    d.finish(None)
