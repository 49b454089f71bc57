"""The signal mechanism in-process: which signal goes where, the throttled log of ignored ones,
the start-up raise and the running-phase flags (real processes: tests/e2e/test_signals.py)."""

from __future__ import annotations

import signal

import pytest

from regenctl.runtime import signals
from regenctl.runtime.signals import SignalControl, StopRequested, watched_signals


class Log:
    def __init__(self):
        self.lines = []

    def warning(self, event, **kw):
        self.lines.append((event, kw))


def test_every_signal_is_sorted_and_the_harmless_and_fatal_ones_keep_their_defaults():
    w = watched_signals()
    for s in (signal.SIGUSR1, signal.SIGUSR2, signal.SIGALRM, signal.SIGHUP, signal.SIGIO):
        assert s in w
    for s in (signal.SIGXCPU, signal.SIGXFSZ, signal.SIGPWR, signal.SIGSTKFLT, signal.SIGTSTP):
        assert s in w
    assert {signal.SIGTTIN, signal.SIGTTOU, signal.SIGVTALRM, signal.SIGPROF} <= w
    assert set(range(signal.SIGRTMIN, signal.SIGRTMAX + 1)) <= w
    for s in (signal.SIGCHLD, signal.SIGWINCH, signal.SIGURG, signal.SIGCONT, signal.SIGSEGV):
        assert s not in w
    assert signal.SIGABRT not in w  # systemd's watchdog signal: a stuck loop must die
    assert not set(signals.STOP_SIGNALS) & w
    every = {int(s) for s in signal.valid_signals()} - {32, 33}
    assert every == w | set(signals.STOP_SIGNALS) | set(signals.DEFAULTS_KEPT)


def test_a_storm_of_one_signal_gives_one_line_a_second_with_the_count():
    c = SignalControl()
    c.log = Log()
    c.phase = "running"
    for i in range(1000):
        c._received(signal.SIGUSR1, 4242, 1000, 100.0 + i * 0.001)  # 1000 in 1 s
    assert len(c.log.lines) == 1 and c.log.lines[0][1]["count"] == 1
    c._flush_counts(100.5)  # not yet a second since the line
    assert len(c.log.lines) == 1
    c._flush_counts(101.01)
    event, kw = c.log.lines[-1]
    assert event == "signal_ignored" and kw["count"] == 999 and kw["signal"] == "SIGUSR1"
    assert kw["sender_pid"] == 4242 and kw["sender_uid"] == 1000
    assert c.counts["SIGUSR1"] == 1000


def test_sighup_during_start_up_is_kept_for_the_loop_and_coalesced():
    c = SignalControl()
    c.log = Log()
    c._received(signal.SIGHUP, 1, 0, 10.0)
    c._received(signal.SIGHUP, 1, 0, 10.1)
    assert c.hup_pending and c.log.lines[0][0] == "signal_deferred"
    reloads = []
    c.running(on_stop=lambda s: None, on_hup=lambda: reloads.append(1))
    assert reloads == [1] and not c.hup_pending  # one reload for both
    c._received(signal.SIGHUP, 1, 0, 20.0)
    assert reloads == [1, 1]  # running: each goes to the daemon (which coalesces)
    c.stopped()
    c._received(signal.SIGHUP, 1, 0, 30.0)
    assert reloads == [1, 1]


def test_a_stop_raises_during_start_up_once_then_only_counts():
    c = SignalControl()
    with pytest.raises(StopRequested) as err:
        c._on_stop_signal(signal.SIGTERM, None)
    assert err.value.code == 0 and c.stop_signal == "SIGTERM"
    c._on_stop_signal(signal.SIGINT, None)  # parking must not be cut short: no second raise
    assert c.counts == {"SIGTERM": 1, "SIGINT": 1}


def test_a_stop_while_running_calls_the_daemon_and_a_swallowed_raise_is_not_lost():
    c = SignalControl()
    stops = []
    c.running(on_stop=stops.append, on_hup=lambda: None)
    c._on_stop_signal(signal.SIGQUIT, None)
    assert stops == [signal.SIGQUIT] and c.phase == "stopping"
    d = SignalControl()
    with pytest.raises(StopRequested):
        d._on_stop_signal(signal.SIGTERM, None)  # say a finalizer swallowed it
    late = []
    d.running(on_stop=late.append, on_hup=lambda: None)
    assert late == [signal.SIGTERM]  # the loop is told to stop at once


def test_install_leaves_a_library_call_and_other_commands_alone(monkeypatch):
    monkeypatch.setattr(signals, "_CONTROL", None)
    assert signals.install(["run"]) is None  # main([...]) from a test or a tool
    monkeypatch.setattr("sys.argv", ["regenctl", "status"])
    assert signals.install() is None
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_signal_names_cover_the_real_time_signals():
    assert signals.signal_name(signal.SIGTERM) == "SIGTERM"
    assert signals.signal_name(signal.SIGRTMIN + 3) == "SIGRTMIN+3"
