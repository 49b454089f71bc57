"""Every standard signal on a real `regenctl run` process, mid-run and during start-up.

Handshakes only, no fixed sleeps: the notify socket's READY=1 (the loop runs), the status socket
(what the daemon counted), ``/proc/<pid>/status`` (the stop handlers are installed, the first
statement of ``main``) and the exit of the process. A stop signal at any moment after the first
statement exits 0 with one ``signal`` line (and the rheostat parked once it was opened); every
other signal that would end the process by default is logged (throttled) and ignored.
"""

from __future__ import annotations

import os
import signal
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from .conftest import Daemon, csv_rows, sim_config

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


def _rows_as_summarised(d: Daemon) -> int:
    """Rows in the telemetry file, checked against the end-of-run summary's count."""
    rows = len(csv_rows(d.telemetry))
    assert rows == d.summary["telemetry_rows"]
    return rows


def test_every_signal_that_would_end_it_is_logged_throttled_and_ignored_mid_run(daemon):
    d = daemon(watchdog_usec=2_000_000)
    d.wait_ready()
    pid = d.pid
    for s in IGNORED:
        os.kill(pid, s)
    for _ in range(3000):  # a storm: one line a second for it, not one per signal
        os.kill(pid, signal.SIGUSR1)
    names = {_name(s) for s in IGNORED}
    doc = d.wait_status(lambda doc: names <= set(doc.get("signals", {})), "every signal seen")
    assert doc["mode"] == "control" and d.popen.poll() is None
    d.wait_cycles(doc["cycles"] + 50)  # the loop goes on
    assert d.stop(signal.SIGTERM) == 0
    ignored = d.events("signal_ignored")
    assert names <= {e["signal"] for e in ignored}
    usr1 = [e for e in ignored if e["signal"] == "SIGUSR1"]
    assert sum(e["count"] for e in usr1) >= 1 and len(usr1) <= 10
    assert all(e["sender_pid"] == os.getpid() for e in ignored)
    parked = d.events("rheostat_parked")
    assert parked and parked[-1]["reached"] is True
    assert d.events("signal")[-1]["signal"] == "SIGTERM"
    assert _rows_as_summarised(d) > 0  # flushed, summary written
    assert d.non_json_lines() == []  # every line the daemon writes is one JSON object


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGQUIT])
def test_sigint_and_sigquit_mid_run_park_flush_and_exit_0(daemon, sig):
    d = daemon(watchdog_usec=2_000_000)
    d.wait_ready()
    assert d.stop(sig) == 0
    assert d.events("rheostat_parked")[-1]["reached"] is True
    assert d.events("signal")[-1]["signal"] == _name(sig)
    _rows_as_summarised(d)
    assert d.non_json_lines() == []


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
    d = Daemon(tmp, sim_config(tmp / "c.yaml"), telemetry=tmp / "t.csv", watchdog_usec=2_000_000)
    try:
        d.wait_handlers_installed()
        for s in before:  # any other signal before it: logged, not fatal
            os.kill(d.pid, s)
        time.sleep(delay_s)  # the random moment: the test's input, not a wait for readiness
        assert d.stop(sig) == 0, d.log_tail()
    finally:
        d.kill()
        d.notify.close()
    assert d.non_json_lines() == []
    stops = [e for e in d.events("signal") if e["signal"] == _name(sig)]
    assert len(stops) == 1, d.events()
    if stops[0].get("phase") != "starting":  # it was already running: a run's normal end
        assert d.events("rheostat_parked")
    opened = d.events("loop_start")
    if opened:  # the devices were open: the rheostat was parked
        assert d.events("rheostat_parked")


def test_sigterm_while_waiting_for_a_missing_device_exits_0_at_once(daemon, tmp_path):
    cfg = sim_config(
        tmp_path / "c.yaml",
        hal={"rheostat": "serial", "serial": {"url": str(tmp_path / "no-such-port")}},
        daemon={"device_retry_max_s": 30.0},
    )
    d = daemon(config=cfg, watchdog_usec=2_000_000)
    doc = d.wait_status(lambda doc: doc.get("mode") == "waiting_for_device", "waiting")
    assert "no-such-port" in doc["waiting_for"]["error"]
    d.wait_status(lambda doc: doc["waiting_for"]["attempts"] >= 2, "a second attempt")
    t0 = time.monotonic()
    assert d.stop(signal.SIGTERM) == 0
    assert time.monotonic() - t0 < 10.0  # not after the 30 s back-off (generous under load)
    waits = d.events("waiting_for_device")
    assert waits and waits[0]["level"] == "warning" and "no-such-port" in waits[0]["error"]
    assert d.events("signal")[-1]["phase"] == "starting"
