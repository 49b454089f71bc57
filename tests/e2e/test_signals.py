"""Every standard signal on a real `regenctl run` process, mid-run and during start-up.

Handshakes only, no fixed sleeps: the notify socket's READY=1 (the loop runs), the status socket
(what the daemon counted), ``/proc/<pid>/status`` (the stop handlers are installed, the first
statement of ``main``) and the exit of the process. A stop signal at any moment after the first
statement exits 0 with one ``signal`` line (and the rheostat parked once it was opened); every
other signal that would end the process by default is logged (throttled) and ignored.
"""

from __future__ import annotations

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
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from regenctl.runtime.service.status import read_status

ROOT = Path(__file__).resolve().parents[2]
WAIT_S = 90.0
REGENCTL = [sys.executable, "-m", "regenctl.cli"]
#: Signals whose default action ends (or stops) a process, that the daemon must survive.
IGNORED = [
    signal.SIGUSR1,
    signal.SIGUSR2,
    signal.SIGALRM,
    signal.SIGIO,
    signal.SIGVTALRM,
    signal.SIGPROF,
    signal.SIGXCPU,
    signal.SIGXFSZ,
    signal.SIGPWR,
    signal.SIGSTKFLT,
    signal.SIGTSTP,
    signal.SIGTTIN,
    signal.SIGTTOU,
    signal.SIGRTMIN,
    signal.SIGRTMIN + 5,
    signal.SIGRTMAX,
]


def _name(signum: int) -> str:
    from regenctl.runtime.signals import signal_name

    return signal_name(signum)


def sim_config(tmp: Path, **changes: dict) -> Path:
    data = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    data.setdefault("loop", {})["lock_memory"] = False
    data["daemon"] = {"status_socket": str(tmp / "status.sock")}
    for section, values in changes.items():
        data.setdefault(section, {}).update(values)
    path = tmp / "c.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


class Notify:
    """A NOTIFY_SOCKET stand-in, read by a thread."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[str] = []
        self.cond = threading.Condition()
        self.closed = False
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        while not self.closed:
            try:
                m = self.sock.recv(65536).decode()
            except TimeoutError:
                continue
            except OSError:
                return
            with self.cond:
                self.messages.append(m)
                self.cond.notify_all()

    def wait_for(self, line: str, timeout_s: float = WAIT_S) -> None:
        with self.cond:
            ok = self.cond.wait_for(
                lambda: any(line in m.splitlines() for m in self.messages), timeout_s
            )
        assert ok, f"no {line!r} in {self.messages[-5:]}"

    def close(self) -> None:
        self.closed = True
        self.sock.close()


class Daemon:
    def __init__(self, tmp: Path, config: Path) -> None:
        self.tmp = tmp
        self.telemetry = tmp / "t.csv"
        self.err_path = tmp / "err.jsonl"
        self.notify = Notify(tmp / "notify.sock")
        env = {**os.environ, "NOTIFY_SOCKET": str(self.notify.path), "WATCHDOG_USEC": "2000000"}
        env.pop("WATCHDOG_PID", None)
        env.pop("JOURNAL_STREAM", None)
        self.err = open(self.err_path, "w")  # noqa: SIM115 - closed in wait()
        self.proc = subprocess.Popen(
            [*REGENCTL, "run", "--config", str(config), "--telemetry", str(self.telemetry)],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=self.err,
            text=True,
        )
        self.stdout = ""

    def handlers_installed(self, timeout_s: float = WAIT_S) -> None:
        """Wait until SIGTERM is caught (SigCgt in /proc): ``main``'s first statement ran."""
        end = time.monotonic() + timeout_s
        bit = 1 << (signal.SIGTERM - 1)
        while time.monotonic() < end:
            try:
                text = Path(f"/proc/{self.proc.pid}/status").read_text()
            except OSError:
                break
            cgt = next(x for x in text.splitlines() if x.startswith("SigCgt:"))
            if int(cgt.split()[1], 16) & bit:
                return
            time.sleep(0.005)
        raise AssertionError("the stop handler never appeared")

    def status(self) -> dict:
        return read_status(self.tmp / "status.sock")

    def wait_status(self, pred, timeout_s: float = WAIT_S) -> dict:
        end = time.monotonic() + timeout_s
        doc = None
        while time.monotonic() < end:
            try:
                doc = self.status()
                if pred(doc):
                    return doc
            except (OSError, ValueError):
                pass
            time.sleep(0.05)
        raise AssertionError(f"status never satisfied the condition: {doc}")

    def events(self, name: str | None = None) -> list[dict]:
        out = []
        for line in self.err_path.read_text().splitlines():
            e = json.loads(line)  # every line the daemon writes is one JSON object
            if name is None or e.get("event") == name:
                out.append(e)
        return out

    def wait(self) -> int:
        try:
            self.stdout, _ = self.proc.communicate(timeout=WAIT_S)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self.err.close()
            self.notify.close()
        return self.proc.returncode


@pytest.fixture
def start(tmp_path):
    made: list[Daemon] = []

    def go(config: Path | None = None) -> Daemon:
        d = Daemon(tmp_path, config or sim_config(tmp_path))
        made.append(d)
        return d

    yield go
    for d in made:
        if d.proc.poll() is None:
            d.proc.kill()
            d.proc.wait()
        d.notify.close()


def summary_rows(stdout: str) -> int:
    line = next(x for x in stdout.splitlines() if "telemetry_rows:" in x)
    return int(line.split(":")[1])


def test_every_signal_that_would_end_it_is_logged_throttled_and_ignored_mid_run(start):
    d = start()
    d.notify.wait_for("READY=1")
    pid = d.proc.pid
    for s in IGNORED:
        os.kill(pid, s)
    for _ in range(3000):  # a storm: one line a second for it, not one per signal
        os.kill(pid, signal.SIGUSR1)
    names = {_name(s) for s in IGNORED}
    doc = d.wait_status(lambda doc: names <= set(doc.get("signals", {})))
    assert doc["mode"] == "control" and d.proc.poll() is None
    cycles_then = doc["cycles"]
    d.wait_status(lambda doc: doc["cycles"] >= cycles_then + 50)  # the loop goes on
    os.kill(pid, signal.SIGTERM)
    assert d.wait() == 0
    ignored = d.events("signal_ignored")
    assert names <= {e["signal"] for e in ignored}
    usr1 = [e for e in ignored if e["signal"] == "SIGUSR1"]
    assert sum(e["count"] for e in usr1) >= 1 and len(usr1) <= 10
    assert all(e["sender_pid"] == os.getpid() for e in ignored)
    parked = d.events("rheostat_parked")
    assert parked and parked[-1]["reached"] is True
    assert d.events("signal")[-1]["signal"] == "SIGTERM"
    rows = d.telemetry.read_text().count("\n") - 1
    assert rows == summary_rows(d.stdout) > 0  # flushed, summary written


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGQUIT])
def test_sigint_and_sigquit_mid_run_park_flush_and_exit_0(start, sig):
    d = start()
    d.notify.wait_for("READY=1")
    d.proc.send_signal(sig)
    assert d.wait() == 0
    assert d.events("rheostat_parked")[-1]["reached"] is True
    assert d.events("signal")[-1]["signal"] == _name(sig)
    assert summary_rows(d.stdout) == d.telemetry.read_text().count("\n") - 1


@settings(
    max_examples=6,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    delay_s=st.floats(0.0, 2.5),
    sig=st.sampled_from([signal.SIGTERM, signal.SIGINT, signal.SIGQUIT]),
    before=st.lists(st.sampled_from([signal.SIGHUP, signal.SIGUSR1, signal.SIGALRM]), max_size=3),
)
def test_a_stop_signal_at_any_moment_of_start_up_exits_0_with_one_line(
    tmp_path_factory, delay_s, sig, before
):
    tmp = tmp_path_factory.mktemp("startup")
    d = Daemon(tmp, sim_config(tmp))
    try:
        d.handlers_installed()
        for s in before:  # any other signal before it: logged, not fatal
            os.kill(d.proc.pid, s)
        time.sleep(delay_s)  # the random moment: the test's input, not a wait for readiness
        os.kill(d.proc.pid, sig)
        assert d.wait() == 0, d.err_path.read_text()[-2000:]
    finally:
        if d.proc.poll() is None:
            d.proc.kill()
            d.proc.wait()
    stops = [e for e in d.events("signal") if e["signal"] == _name(sig)]
    assert len(stops) == 1, d.events()
    if stops[0].get("phase") != "starting":  # it was already running: a run's normal end
        assert d.events("rheostat_parked")
    opened = d.events("loop_start")
    if opened:  # the devices were open: the rheostat was parked
        assert d.events("rheostat_parked")


def test_sigterm_while_waiting_for_a_missing_device_exits_0_at_once(start, tmp_path):
    cfg = sim_config(
        tmp_path,
        hal={"rheostat": "serial", "serial": {"url": str(tmp_path / "no-such-port")}},
        daemon={"status_socket": str(tmp_path / "status.sock"), "device_retry_max_s": 30.0},
    )
    d = start(cfg)
    doc = d.wait_status(lambda doc: doc.get("mode") == "waiting_for_device")
    assert "no-such-port" in doc["waiting_for"]["error"]
    d.wait_status(lambda doc: doc["waiting_for"]["attempts"] >= 2)  # it tries again
    t0 = time.monotonic()
    d.proc.send_signal(signal.SIGTERM)
    assert d.wait() == 0
    assert time.monotonic() - t0 < 10.0  # not after the 30 s back-off (generous under load)
    waits = d.events("waiting_for_device")
    assert waits and waits[0]["level"] == "warning" and "no-such-port" in waits[0]["error"]
    assert d.events("signal")[-1]["phase"] == "starting"
