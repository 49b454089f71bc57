"""The daemon's parts in-process: sd_notify, the hooks on the loop, the real-time setup."""

from __future__ import annotations

import os
import socket

import pytest

from hal.base import VirtualClock
from regenctl.runtime import app
from regenctl.runtime.config import Config, parse_config
from regenctl.runtime.loop import FaultDetection
from regenctl.runtime.service.daemon import Daemon, config_diff
from regenctl.runtime.service.notify import Notifier
from regenctl.runtime.service.realtime import RealtimeState, realtime_setup, realtime_undo
from regenctl.runtime.service.status import default_status_path


class Log:
    def __init__(self):
        self.events = []

    def _add(self, level, event, **kw):
        self.events.append((level, event, kw))

    def info(self, event, **kw):
        self._add("info", event, **kw)

    def warning(self, event, **kw):
        self._add("warning", event, **kw)

    def error(self, event, **kw):
        self._add("error", event, **kw)

    def named(self, name):
        return [e for e in self.events if e[1] == name]


@pytest.fixture
def listener(tmp_path):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(tmp_path / "notify.sock"))
    s.setblocking(False)
    yield s
    s.close()


def received(sock) -> list[str]:
    out = []
    try:
        while True:
            out.append(sock.recv(4096).decode())
    except BlockingIOError:
        return out


def test_notifier_sends_datagrams_to_a_path_socket(listener, tmp_path):
    n = Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "notify.sock")})
    assert n.enabled and n.send("READY=1", "STATUS=ok")
    assert received(listener) == ["READY=1\nSTATUS=ok"]


def test_notifier_reaches_an_abstract_socket():
    name = f"regenctl-test-{os.getpid()}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    try:
        assert Notifier(env={"NOTIFY_SOCKET": "@" + name}).send("WATCHDOG=1")
        assert s.recv(100) == b"WATCHDOG=1"
    finally:
        s.close()


def test_a_listener_that_never_reads_makes_sends_drop_not_block(listener, tmp_path):
    n = Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "notify.sock")})
    results = [n.send("WATCHDOG=1") for _ in range(500)]  # returns: MSG_DONTWAIT
    assert not all(results) and n.dropped == results.count(False) > 0


def test_notifier_without_socket_is_a_no_op_and_watchdog_follows_the_environment():
    assert not Notifier(env={}).send("READY=1")
    assert Notifier(env={"WATCHDOG_USEC": "2000000"}).watchdog_interval_s == 0.5
    other = Notifier(env={"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_interval_s is None  # systemd asked another process
    mine = Notifier(env={"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())})
    assert mine.watchdog_interval_s == 0.5
    assert Notifier(env={"WATCHDOG_USEC": "0"}).watchdog_interval_s is None


def test_config_diff_separates_live_keys_from_restart_only_keys():
    old = Config()
    new = parse_config({"control": {"gains": [1000.0, -200.0]}, "loop": {"rate_hz": 50.0}})
    live, restart = config_diff(old, old, new)
    assert live == ["control.gains"]
    assert restart == ["loop.rate_hz"]


def test_status_socket_path_prefers_config_then_runtime_directory():
    assert str(default_status_path("/x/s.sock")) == "/x/s.sock"
    env = {"RUNTIME_DIRECTORY": "/run/regenctl"}
    assert str(default_status_path("", env)) == "/run/regenctl/status.sock"
    env = {"XDG_RUNTIME_DIR": "/run/user/7"}
    assert str(default_status_path("", env)) == "/run/user/7/regenctl/status.sock"


def test_realtime_refusal_is_logged_and_shown_as_degraded():
    log = Log()
    st = realtime_setup(0, 4095, log, RealtimeState())  # no CPU 4095 on this machine
    try:
        assert st.cpu is None and st.degraded and "CPU 4095" in st.degraded[0]
        assert log.named("realtime_degraded")[0][0] == "error"
    finally:
        realtime_undo(st)


def sim_loop(tmp_path, **cfg_changes):
    cfg = parse_config(
        {
            "daemon": {"status_socket": str(tmp_path / "s.sock"), "status_max_clients": 0},
            "loop": {"lock_memory": False},
            **cfg_changes,
        }
    )
    clock = VirtualClock()
    sensors, drive = app.build_hal(cfg, clock)
    ctl = app.build_controller(cfg, app.build_law(cfg))
    loop = app.build_loop(cfg, sensors, drive, ctl, clock, None, Log(), realtime=False)
    return cfg, loop


def make_daemon(cfg, loop, notifier, config_path=None):
    return Daemon(
        cfg,
        loop,
        Log(),
        config_path=config_path,
        load=lambda p: parse_config(__import__("yaml").safe_load(open(p)), p),
        make_change=app.build_live_change,
        notifier=notifier,
        law_spec="hinf",
    )


def test_ready_after_the_first_good_cycle_then_watchdog_and_stopping(tmp_path, listener):
    cfg, loop = sim_loop(tmp_path)
    env = {"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "1"}
    d = make_daemon(cfg, loop, Notifier(env=env))
    with d.attached(), app._opened(loop.sensors, loop.rheostat):
        loop.run(0.05)
    msgs = received(listener)
    assert msgs[0].startswith("READY=1\nSTATUS=control")
    assert msgs[1:6] == ["WATCHDOG=1"] * 5  # one a cycle: the interval (0.25 us) is shorter
    assert msgs[-1] == "STOPPING=1"


def test_no_watchdog_while_an_overrun_storm_lasts(tmp_path, listener):
    cfg, loop = sim_loop(tmp_path)
    env = {"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "1"}
    d = make_daemon(cfg, loop, Notifier(env=env))
    d._after_cycle(loop_snapshot_like(storm=False))
    d._after_cycle(loop_snapshot_like(storm=True))
    d._after_cycle(loop_snapshot_like(storm=True))
    msgs = received(listener)
    assert msgs.count("WATCHDOG=1") == 1
    realtime_undo(d.rt)


def loop_snapshot_like(storm: bool):
    from regenctl.runtime.loop import LoopSnapshot

    return LoopSnapshot(
        0.0, 0, 1, 0, 0, 0, 0, (0,) * 6, 0, (), 0.0, 5.0, 5.0, 10.0, 10.0, 0.1, 0.0, storm
    )


def test_reload_applies_live_keys_at_a_cycle_boundary_and_reports_restart_keys(tmp_path):
    cfg, loop = sim_loop(tmp_path)
    path = tmp_path / "c.yaml"
    path.write_text(
        "control: {gains: [1000.0, -100.0], fail_safe_ohm: 8.0,\n"
        "          rheostat: {rate_limit_deg_s: 300}}\n"
        "loop: {rate_hz: 50, lock_memory: false, detect: {stuck_cycles: 7}}\n"
        f"daemon: {{status_socket: {tmp_path / 's.sock'}, status_max_clients: 0}}\n"
    )
    d = make_daemon(cfg, loop, Notifier(env={}), config_path=str(path))
    assert d.reload()
    assert loop.controller.fail_safe_ohm == 5.0  # nothing before the boundary
    with app._opened(loop.sensors, loop.rheostat):
        loop.run(0.02)
    assert loop.controller.law.gains == (1000.0, -100.0)
    assert loop.controller.fail_safe_ohm == 8.0
    assert loop.controller.limiter.max_step_deg == pytest.approx(3.0)  # 300 deg/s at 100 Hz
    assert loop.detection == FaultDetection(7, 3.0, 5, 100, 10)
    assert d.restart_pending == ["loop.rate_hz"] and loop.period_s == 0.01  # not half-applied
    assert d.last_reload["result"] == "applied" and d.last_reload["changed"] == [
        "loop.detect.stuck_cycles",
        "control.gains",
        "control.fail_safe_ohm",
        "control.rheostat.rate_limit_deg_s",
    ]


def test_invalid_reload_keeps_the_running_config_and_says_why(tmp_path):
    cfg, loop = sim_loop(tmp_path)
    path = tmp_path / "c.yaml"
    path.write_text("control: {gains: [1.0, 2.0, 3.0]}\n")
    d = make_daemon(cfg, loop, Notifier(env={}), config_path=str(path))
    d.load = __import__("regenctl.runtime.config", fromlist=["load_config"]).load_config
    assert not d.reload()
    (_, _, kw) = d.log.named("reload_rejected")[0]
    assert kw["error"] == f"error: {path}: control.gains: expected 2 numbers, got 3"
    assert loop._pending is None and d.reloads["rejected"] == 1


def _locked_kb() -> int:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmLck:"):
                return int(line.split()[1])
    return 0


def test_memory_locked_for_a_run_is_unlocked_after_it() -> None:
    """A process that goes on after a run (a test, a tool) must not stay mlockall'ed."""
    from regenctl.runtime.service.realtime import RealtimeState, lock_memory, realtime_undo

    st = RealtimeState()
    lock_memory(st)
    if not st.memory_locked:
        pytest.skip(f"mlockall refused here: {st.degraded}")
    assert _locked_kb() > 0
    realtime_undo(st)
    assert not st.memory_locked
    assert _locked_kb() == 0


class MissingThenThere:
    """A device whose open fails as a missing serial port would, ``misses`` times."""

    def __init__(self, misses: int, error: BaseException | None = None):
        self.misses = misses
        self.error = error
        self.opens = 0

    def open(self):
        from hal.base import HalInitError

        self.opens += 1
        if self.opens <= self.misses:
            cause = self.error or FileNotFoundError(2, "No such file or directory")
            raise HalInitError("serial rheostat: cannot open '/dev/ttyUSB0'") from cause


def test_a_missing_device_is_tried_again_with_a_back_off_and_said_in_status_and_log(
    tmp_path, listener, monkeypatch
):
    from regenctl.runtime.service import daemon as dmod

    cfg, loop = sim_loop(tmp_path)
    d = make_daemon(cfg, loop, Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "notify.sock")}))
    waits, docs = [], []

    def sleep(s):
        waits.append(s)
        docs.append(d.status_doc())

    monkeypatch.setattr(dmod.time, "sleep", sleep)
    dev = MissingThenThere(misses=6)
    d.open_device(dev)
    assert dev.opens == 7
    assert waits == [0.5, 1.0, 2.0, 4.0, 8.0, 10.0]  # doubling up to daemon.device_retry_max_s
    assert docs[0]["mode"] == "waiting_for_device"
    assert "/dev/ttyUSB0" in docs[0]["waiting_for"]["error"]
    assert docs[-1]["waiting_for"]["attempts"] == 6
    assert d.waiting is None and d.status_doc()["mode"] == "starting"
    lines = [e for e in d.log.events if e[1] == "waiting_for_device"]
    assert len(lines) == 6 and lines[0][0] == "warning"
    assert d.log.named("device_ready")
    msgs = received(listener)
    assert msgs[0].startswith("STATUS=waiting for device:")
    assert "EXTEND_TIMEOUT_USEC=10500000" in msgs[0]  # the start timeout outlasts the wait


@pytest.mark.parametrize(
    "cause",
    [PermissionError(16, "Device or resource busy"), ValueError("bad DBC"), None],
)
def test_what_is_not_a_missing_device_fails_at_once(tmp_path, cause):
    import errno

    from hal.base import HalInitError

    cfg, loop = sim_loop(tmp_path)
    d = make_daemon(cfg, loop, Notifier(env={}))
    if cause is not None and isinstance(cause, PermissionError):
        cause.errno = errno.EBUSY  # locked by another daemon: waiting would hide it
    dev = MissingThenThere(misses=1, error=cause or RuntimeError("driver says no"))
    with pytest.raises(HalInitError):
        d.open_device(dev)
    assert dev.opens == 1


def test_no_wait_when_device_retry_max_s_is_0(tmp_path):
    from hal.base import HalInitError

    cfg, loop = sim_loop(tmp_path, daemon={"status_max_clients": 0, "device_retry_max_s": 0})
    d = make_daemon(cfg, loop, Notifier(env={}))
    with pytest.raises(HalInitError):
        d.open_device(MissingThenThere(misses=1))


def test_a_can_interface_or_can_stack_not_there_yet_counts_as_missing():
    from hal.base import HalInitError
    from regenctl.runtime.service.daemon import device_missing

    for code, text in ((19, "No such device"), (97, "Address family not supported by protocol")):
        try:
            try:
                raise OSError(code, text)
            except OSError as cause:
                raise HalInitError("cannot open CAN bus interface='socketcan'") from cause
        except HalInitError as exc:
            assert device_missing(exc)


@pytest.mark.parametrize(
    "fault, active, ready",
    [
        (0, (), True),
        (7, ("aux_channel",), True),  # a channel the law can do without: controlling, degraded
        (0, ("aux_channel",), True),  # the episode lasts, this cycle's row is clean
        (2, ("unhealthy_sample",), False),  # a control channel
        (7, ("aux_channel", "rheostat_tracking"), False),
        (3, ("write_error",), False),
    ],
)
def test_ready_waits_for_a_cycle_with_no_fault_but_an_aux_channel(
    tmp_path, listener, fault, active, ready
):
    """A current sensor that is broken, or a preview sender that never came, must not keep a
    controlling daemon from READY (systemd would fail the start and restart it in a loop);
    the STATUS line names the fault."""
    cfg, loop = sim_loop(tmp_path)
    env = {"NOTIFY_SOCKET": str(tmp_path / "notify.sock")}
    d = make_daemon(cfg, loop, Notifier(env=env))
    snap = loop_snapshot_like(storm=False)._replace(fault=fault, active_faults=active)
    d._after_cycle(snap)
    msgs = received(listener)
    assert d.ready is ready
    if ready:
        assert msgs[0].startswith("READY=1\nSTATUS=control")
        assert ("faults: " + (",".join(active) or "none")) in msgs[0]
    else:
        assert not any(m.startswith("READY=1") for m in msgs)
        d._after_cycle(loop_snapshot_like(storm=False))  # the next clean cycle
        assert d.ready and received(listener)[-1].startswith("READY=1")
    realtime_undo(d.rt)


def test_fail_safe_is_never_ready(tmp_path, listener):
    from regenctl.runtime.control.mapping import Branch

    cfg, loop = sim_loop(tmp_path)
    d = make_daemon(cfg, loop, Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "notify.sock")}))
    d._after_cycle(loop_snapshot_like(storm=False)._replace(branch=int(Branch.FAIL_SAFE)))
    assert not d.ready
    realtime_undo(d.rt)
