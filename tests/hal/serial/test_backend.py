"""SerialRheostatDrive against a device on a pty, over loop:// and socket://, and with a fake clock.

No timed assertions: a bound on the time of a command is checked on a fake clock; on real ports
only a hang guard (a second, against a budget of milliseconds) is used.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import subprocess
import sys
import threading
import time
from types import SimpleNamespace
from unittest import mock

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.base import HalInitError, HalIOError, HalTimeout, Health, VirtualClock
from hal.registry import BuildContext, create
from hal.serial import backend
from hal.serial.backend import SerialRheostatDrive
from hal.serial.params import min_attempt_s
from hal.serial.protocol import (
    REPLY_LEN,
    REPLY_SOF,
    Command,
    FrameScanner,
    Status,
    decode_reply,
    decode_request,
    encode_reply,
    encode_request,
)
from hal.serial.server import RheostatServer, byte_time_s, open_pty_pair

from .conftest import FakeClock, Motor, ScriptedPort, TimedPort, params, start_device

#: A hang guard, not a speed check: the budget is 6.5 ms; a blocking read would wait 1 s or more.
HANG_GUARD_S = 1.0


def _wait_until(cond, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def _command_retrying(drive, angle: float, tries: int = 50) -> None:
    """Command until one attempt succeeds (a VM stall may time out a single exchange)."""
    for _ in range(tries):
        try:
            drive.command_angle(angle)
            return
        except HalTimeout:
            time.sleep(0.01)
    raise AssertionError(f"no successful command in {tries} tries: {drive.diagnostics()}")


@pytest.fixture
def drive_on(device):
    d = SerialRheostatDrive(params(device.link))
    d.open()
    yield d
    d.close()


# --- one daemon per device ------------------------------------------------------------------
def test_a_second_drive_on_the_same_device_fails_at_open_naming_the_lock(device, drive_on):
    second = SerialRheostatDrive(params(device.link))
    with pytest.raises(HalInitError, match="exclusively lock"):
        second.open()
    drive_on.close()  # the first one gone, the port is free again
    second.open()
    second.close()


# --- round trip ---------------------------------------------------------------------------
def test_commands_reach_the_device_and_replies_become_feedback(device, drive_on):
    for angle in (10.0, 55.5, 99.99):
        _command_retrying(drive_on, angle)
        assert device.motor.targets[-1] == pytest.approx(angle, abs=0.005)
        fb_angle, health = drive_on.feedback()
        assert health == Health.OK and fb_angle == pytest.approx(angle, abs=0.005)
    diag = drive_on.diagnostics()
    assert diag["replies"] >= 3 and diag["crc_errors"] == 0 and diag["connected"] == 1
    assert drive_on.at_target(99.99)


def _read_status_retrying(drive, tries: int = 50):
    """READ until one exchange succeeds (a VM stall may time out one: its 2 attempts of 3 ms
    failed once in 10 runs of the process tests beside two busy loops at load 8)."""
    for _ in range(tries):
        try:
            return drive.read_status(timeout_s=1.0)
        except HalTimeout:
            time.sleep(0.01)
    raise AssertionError(f"no successful READ in {tries} tries: {drive.diagnostics()}")


def test_read_status_does_not_move_the_rheostat(device, drive_on):
    device.motor.angle_deg = 33.0
    reply = _read_status_retrying(drive_on)
    assert reply.cmd == Command.READ and reply.angle_deg == pytest.approx(33.0)
    assert device.motor.targets == []


def test_round_trip_with_line_time_of_115200_baud(tmp_path):
    dev = start_device(os.fspath(tmp_path / "r"), byte_time_s=byte_time_s(115200))
    drive = SerialRheostatDrive(params(dev.link))
    try:
        drive.open()
        _command_retrying(drive, 20.0)
        assert dev.motor.targets[-1] == pytest.approx(20.0)
        # the simulated line makes an exchange at least as long as 20 bytes at 115200 baud
        assert drive.diagnostics()["last_exchange_s"] >= 20 * byte_time_s(115200)
    finally:
        drive.close()
        dev.stop()


def test_non_finite_command_is_refused_without_sending(device, drive_on):
    with pytest.raises(HalIOError):
        drive_on.command_angle(math.nan)
    assert drive_on.diagnostics()["requests"] == 0


def test_feedback_is_missing_before_any_reply_and_stale_when_old(device):
    drive = SerialRheostatDrive(params(device.link, stale_after_s=0.02))
    drive.open()
    try:
        assert drive.feedback()[1] == Health.MISSING
        _command_retrying(drive, 40.0)
        time.sleep(0.05)  # older than stale_after_s: waiting longer can only make it staler
        angle, health = drive.feedback()
        assert health == Health.STALE and angle == pytest.approx(40.0)
    finally:
        drive.close()


def test_fault_status_makes_feedback_invalid_until_cleared(device, drive_on):
    device.motor.status = int(Status.OVERTEMP)
    _command_retrying(drive_on, 10.0)
    assert drive_on.feedback()[1] == Health.INVALID
    device.motor.status = int(Status.REACHED)
    _command_retrying(drive_on, 10.0)
    assert drive_on.feedback()[1] == Health.OK
    assert drive_on.diagnostics()["fault_replies"] >= 1


def test_stall_is_counted_but_the_measured_angle_stays_valid(device, drive_on):
    device.motor.status = int(Status.STALLED)
    _command_retrying(drive_on, 10.0)
    assert drive_on.feedback()[1] == Health.OK
    assert drive_on.diagnostics()["stall_replies"] >= 1


def test_probe_at_open_reads_the_device_state(device):
    device.motor.angle_deg = 12.0
    drive = SerialRheostatDrive(params(device.link, open_probe_timeout_s=1.0))
    drive.open()
    try:
        assert drive.feedback() == (pytest.approx(12.0), Health.OK)
    finally:
        drive.close()


# --- a port that stops answering, late and garbled replies ---------------------------------
def test_silent_device_times_out_within_the_budget_and_counts(device, drive_on):
    device.server.mute = True
    t0 = time.monotonic()
    with pytest.raises(HalTimeout):
        drive_on.command_angle(30.0)
    assert time.monotonic() - t0 < HANG_GUARD_S
    diag = drive_on.diagnostics()
    assert diag["timeouts"] >= 1 and diag["commands_failed"] == 1
    assert diag["requests"] == diag["timeouts"] <= 1 + drive_on.params.retries
    device.server.mute = False
    _command_retrying(drive_on, 30.0)
    assert drive_on.feedback()[1] == Health.OK


def test_late_replies_are_recognised_by_seq_and_discarded(device, drive_on):
    device.server.extra_delay_s = 0.05  # far beyond the whole budget
    for _ in range(5):  # a VM stall longer than the delay could let one reply in on time
        try:
            drive_on.command_angle(5.0)
        except HalTimeout:
            break
    else:
        pytest.fail("no command timed out against a device 50 ms late")
    device.server.extra_delay_s = 0.0
    time.sleep(0.1)  # let the late replies land
    _command_retrying(drive_on, 6.0)
    diag = drive_on.diagnostics()
    assert diag["stale_replies"] >= 1
    assert drive_on.feedback()[0] == pytest.approx(6.0)


def _flip_crc(frame: bytes) -> bytes:
    return frame[:-1] + bytes([frame[-1] ^ 0x5A])


@pytest.mark.parametrize(
    ("corrupt", "counter"),
    [
        (_flip_crc, "crc_errors"),
        (lambda f: f[:7], "truncated"),
        (lambda f: bytes(reversed(f)), "junk_bytes"),
        (lambda f: b"\x5a" * 12, "crc_errors"),
    ],
    ids=["bad-crc", "truncated", "reversed", "sof-run"],
)
def test_garbled_replies_are_counted_and_never_taken(device, drive_on, corrupt, counter):
    device.motor.angle_deg = 77.0
    device.server.corrupt = corrupt
    # a garbled reply delayed past the budget (a VM stall) is counted by the next exchange
    for _ in range(20):
        with pytest.raises(HalTimeout):
            drive_on.command_angle(10.0)
        if drive_on.diagnostics()[counter]:
            break
    diag = drive_on.diagnostics()
    assert diag[counter] >= 1 and diag["replies"] == 0
    assert drive_on.feedback()[1] == Health.MISSING
    device.server.corrupt = None
    _command_retrying(drive_on, 11.0)
    assert drive_on.feedback()[1] == Health.OK


def test_a_device_one_reply_behind_is_never_believed():
    """Each reply carries the previous request's seq (as after a missed reply): all stale."""
    last: list[bytes] = []

    def respond(req: bytes) -> bytes:
        out = b""
        if last:
            r = decode_request(last[-1])
            out = encode_reply(r.seq, r.cmd, r.angle_deg, r.angle_deg, 0)
        last.append(req)
        return out

    port = ScriptedPort(respond)
    drive = SerialRheostatDrive(
        params("unused://", reply_timeout_s=0.002, cycle_budget_s=0.0065),
        monotonic=FakeClock(0.5e-3),
        open_port=lambda _p: port,
    )
    drive.open()
    for _ in range(3):
        with pytest.raises(HalTimeout):
            drive.command_angle(10.0)
    diag = drive.diagnostics()
    assert diag["replies"] == 0 and diag["stale_replies"] == len(port.written) - 1 >= 2
    assert drive.feedback()[1] == Health.MISSING


#: A further attempt needs one exchange on the line at 115200 baud (1.74 ms) + 0.1 ms.
LEAST_S = min_attempt_s(115200)


@pytest.mark.parametrize(
    ("retries", "budget_s", "attempts"),
    [
        # attempt k (from 0) starts about k * 3.03 ms into the budget, while >= 1.84 ms remain
        (5, 0.0075, 2),  # 1.44 ms left at 6.06 ms: no third
        (5, 0.0080, 3),  # 1.94 ms left at 6.06 ms: a third, cut short at the budget's end
        (5, 0.0110, 4),  # 1.91 ms left at 9.09 ms: a fourth
        (2, 0.0110, 3),  # room for a fourth, but retries 2
    ],
)
def test_command_time_is_bounded_by_the_budget_on_a_fake_clock(retries, budget_s, attempts):
    """A port that answers nothing: every read returns nothing, time moves 10 us per look."""
    clock = FakeClock(step_s=10e-6)
    port = TimedPort(clock, [])
    p = params("unused://", reply_timeout_s=0.003, retries=retries, cycle_budget_s=budget_s)
    drive = SerialRheostatDrive(p, monotonic=clock, open_port=lambda _p: port)
    drive.open()
    t0 = clock.t
    with pytest.raises(HalTimeout, match=f"in {attempts} attempt"):
        drive.command_angle(1.0)
    # the budget, plus the fake clock's own looks: the command's first, the last poll's
    # overshoot of the deadline (under one step), the deadline check and the final timing look
    assert clock.t - t0 <= p.cycle_budget_s + 4 * clock.step_s
    assert len(port.written) == attempts
    deadline = t0 + clock.step_s + p.cycle_budget_s  # the command's first look at the clock
    # each further attempt was started (one look before its write) with LEAST_S still left
    assert all(deadline - (t - clock.step_s) >= LEAST_S for t in port.t_written[1:])
    diag = drive.diagnostics()
    assert diag["retries"] == attempts - 1 and diag["timeouts"] == attempts


def test_a_reply_later_than_the_timeout_is_retried_within_the_budget():
    """The bench's setting: 4 ms timeout, 8 ms budget, 1 retry. The first reply is 0.5 ms late;
    the retry's comes in 2 ms. The retry is made, the late first reply (the old seq) arrives
    during it and is discarded, and the command succeeds with the retry's reply."""
    clock = FakeClock(step_s=10e-6)
    port = TimedPort(clock, [4.5e-3, 2.0e-3])
    p = params("unused://", reply_timeout_s=0.004, retries=1, cycle_budget_s=0.008)
    drive = SerialRheostatDrive(p, monotonic=clock, open_port=lambda _p: port)
    drive.open()
    t0 = clock.t
    drive.command_angle(20.0)
    assert clock.t - t0 <= p.cycle_budget_s
    diag = drive.diagnostics()
    assert (diag["requests"], diag["timeouts"], diag["retries"]) == (2, 1, 1)
    assert diag["stale_replies"] == 1 and diag["replies"] == 1 and diag["commands_failed"] == 0
    assert drive.feedback() == (pytest.approx(101.0), Health.OK)  # the second request's reply


@pytest.mark.parametrize(
    ("left_s", "retried"),
    [
        (1.70e-3, False),  # less than one exchange on the line (1.74 ms)
        (1.80e-3, False),  # the line time, but not the 0.1 ms margin
        (1.95e-3, True),  # enough: a retry shorter than reply_timeout_s, which succeeds
    ],
)
def test_no_further_attempt_without_one_exchange_on_the_line_left(left_s, retried):
    """The VM pauses during the first attempt until ``left_s`` of the budget remain (measured
    at the retry decision, two looks at the clock after the pause)."""
    clock = FakeClock(step_s=10e-6)
    port = TimedPort(clock, [None, 1.80e-3])  # the retry's reply: line time + 60 us
    p = params("unused://", reply_timeout_s=0.003, retries=1, cycle_budget_s=0.0065)
    drive = SerialRheostatDrive(p, monotonic=clock, open_port=lambda _p: port)
    drive.open()
    t0 = clock.t
    deadline = t0 + clock.step_s + p.cycle_budget_s
    clock.stall(at=t0 + 1e-3, to=deadline - left_s - 2 * clock.step_s)
    if retried:
        drive.command_angle(30.0)
        assert drive.feedback() == (pytest.approx(101.0), Health.OK)
    else:
        with pytest.raises(HalTimeout, match="in 1 attempt"):
            drive.command_angle(30.0)
    assert len(port.written) == 1 + retried
    assert drive.diagnostics()["retries"] == int(retried)
    assert clock.t - t0 <= p.cycle_budget_s + 4 * clock.step_s  # as in the test above


_NO_WAIT = SimpleNamespace(sleep=lambda _s: None)  # the fake clock moves; no real poll sleeps


@settings(max_examples=150, deadline=None)
@given(
    timeout_ms=st.floats(1.8, 6.0),
    extra_ms=st.floats(0.001, 8.0),
    retries=st.integers(0, 5),
    delays_ms=st.lists(st.none() | st.floats(0.0, 12.0), max_size=6),
    stall=st.none() | st.tuples(st.floats(0.1, 8.0), st.floats(0.0, 8.0)),
)
def test_retry_rule_holds_for_any_timing(timeout_ms, extra_ms, retries, delays_ms, stall):
    """Any timeout, budget, retries, reply delays and one VM pause: the command ends within the
    budget; every further attempt started with a whole exchange on the line (+ margin) left; it
    gave up only out of retries or out of room; a taken reply is the newest request's."""
    least_ms = LEAST_S * 1e3
    budget_ms = timeout_ms + (least_ms if retries else 0.0) + extra_ms
    clock = FakeClock(step_s=20e-6)
    port = TimedPort(clock, [None if d is None else d * 1e-3 for d in delays_ms])
    p = params(
        "unused://",
        reply_timeout_s=timeout_ms * 1e-3,
        retries=retries,
        cycle_budget_s=budget_ms * 1e-3,
    )
    drive = SerialRheostatDrive(p, monotonic=clock, open_port=lambda _p: port)
    drive.open()
    t0 = clock.t
    deadline = t0 + clock.step_s + p.cycle_budget_s
    if stall is not None:
        clock.stall(at=t0 + stall[0] * 1e-3, to=t0 + (stall[0] + stall[1]) * 1e-3)
    with mock.patch.object(backend, "time", _NO_WAIT):
        try:
            drive.command_angle(40.0)
            ok = True
        except HalTimeout:
            ok = False
    n = len(port.written)
    assert 1 <= n <= 1 + retries
    # a pause between the decision and the look that ends the command comes on top
    assert clock.t - t0 <= p.cycle_budget_s + 4 * clock.step_s + (stall or (0, 0))[1] * 1e-3
    # the decision is the look before the request's time stamp
    assert all(deadline - clock.look_before(t) >= LEAST_S for t in port.t_written[1:])
    diag = drive.diagnostics()
    assert diag["retries"] == n - 1
    if ok:
        assert drive.feedback()[0] == pytest.approx(100.0 + n - 1)  # never a stale reply
        assert diag["replies"] == 1 and diag["timeouts"] == n - 1
    else:
        assert diag["replies"] == 0 and diag["timeouts"] == n
        # out of retries, or out of room at the last decision (the look before the final one)
        assert n == 1 + retries or deadline - (clock.t - clock.step_s) < LEAST_S


def test_loop_port_echo_is_discarded_not_taken_as_a_reply():
    """On loop:// (and a half-duplex RS-485 line) the host hears its own request."""
    drive = SerialRheostatDrive(params("loop://"))
    drive.open()
    try:
        with pytest.raises(HalTimeout):
            drive.command_angle(10.0)
        diag = drive.diagnostics()
        assert diag["echoes"] >= 1 and diag["replies"] == 0 and diag["junk_bytes"] == 0
    finally:
        drive.close()


def test_scripted_device_reply_with_wrong_command_is_rejected():
    def respond(req: bytes) -> bytes:
        r = decode_request(req)
        return encode_reply(r.seq, Command.READ, 1.0, 1.0, 0)  # answers as if READ

    drive = SerialRheostatDrive(
        params("unused://", reply_timeout_s=0.002, cycle_budget_s=0.0065),
        monotonic=FakeClock(0.5e-3),
        open_port=lambda _p: ScriptedPort(respond),
    )
    drive.open()
    with pytest.raises(HalTimeout):
        drive.command_angle(10.0)
    assert drive.diagnostics()["bad_replies"] >= 1


# --- a port that disappears and comes back --------------------------------------------------
def test_pty_that_disappears_and_comes_back_is_reconnected(tmp_path):
    link = os.fspath(tmp_path / "rheostat")
    dev = start_device(link)
    drive = SerialRheostatDrive(params(link))
    drive.open()
    try:
        _command_retrying(drive, 10.0)
        dev.stop()  # the line vanishes: master closed, symlink removed
        with pytest.raises(HalIOError):
            for _ in range(3):
                drive.command_angle(11.0)
        assert drive.diagnostics()["port_losses"] == 1
        assert drive.feedback()[1] == Health.STALE
        t0 = time.monotonic()
        with pytest.raises(HalIOError):
            drive.command_angle(12.0)  # down: refused at once, never waits for the port
        assert time.monotonic() - t0 < HANG_GUARD_S
        dev = start_device(link)  # a new pty behind the same symlink
        assert _wait_until(lambda: _tries(drive, 13.0)), drive.diagnostics()
        diag = drive.diagnostics()
        assert diag["reconnects"] == 1 and diag["connected"] == 1
        assert dev.motor.targets[-1] == pytest.approx(13.0)
        assert drive.feedback()[1] == Health.OK
    finally:
        drive.close()
        dev.stop()


def _tries(drive, angle: float) -> bool:
    try:
        drive.command_angle(angle)
    except HalIOError:
        return False
    return True


class _TcpDevice:
    """A motor controller behind a TCP port (what a serial-to-Ethernet converter offers)."""

    def __init__(self, port: int = 0) -> None:
        self.motor = Motor()
        self.listener = socket.create_server(("127.0.0.1", port))
        self.port = self.listener.getsockname()[1]
        self.conn: socket.socket | None = None
        self.server: RheostatServer | None = None
        self._t = threading.Thread(target=self._accept, daemon=True)
        self._t.start()

    def _accept(self) -> None:
        with contextlib.suppress(OSError):
            conn, _ = self.listener.accept()
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.conn = conn
            self.server = RheostatServer(conn, self.motor.set_angle, self.motor.get_state)
            self.server.start()

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()
        for s in (self.conn, self.listener):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)
                s.close()


def test_socket_device_that_goes_away_and_comes_back_is_reconnected():
    dev = _TcpDevice()
    url = f"socket://127.0.0.1:{dev.port}"
    drive = SerialRheostatDrive(params(url))
    drive.open()
    try:
        _command_retrying(drive, 21.0)
        assert dev.motor.targets[-1] == pytest.approx(21.0)
        dev.stop()
        assert _wait_until(lambda: drive.diagnostics()["port_losses"] == 1 or _lost(drive, 22.0))
        dev = _TcpDevice(int(url.rsplit(":", 1)[1]))
        assert _wait_until(lambda: _tries(drive, 23.0)), drive.diagnostics()
        assert drive.diagnostics()["reconnects"] == 1
        assert dev.motor.targets[-1] == pytest.approx(23.0)
    finally:
        drive.close()
        dev.stop()


def _lost(drive, angle: float) -> bool:
    with contextlib.suppress(HalIOError):
        drive.command_angle(angle)
    return drive.diagnostics()["port_losses"] == 1


def test_open_of_a_missing_port_is_an_init_error(tmp_path):
    drive = SerialRheostatDrive(params(os.fspath(tmp_path / "nothing")))
    with pytest.raises(HalInitError):
        drive.open()


# --- registry -----------------------------------------------------------------------------
def test_registry_builds_the_serial_rheostat_only(device):
    ctx = BuildContext(clock=VirtualClock(), period_s=0.01)
    drive = create("rheostat", "serial", params(device.link), ctx)
    assert isinstance(drive, SerialRheostatDrive)
    with pytest.raises(HalInitError):
        create("sensors", "serial", params(device.link), ctx)


def test_budget_not_inside_the_period_is_refused(device):
    ctx = BuildContext(clock=VirtualClock(), period_s=0.005)
    with pytest.raises(HalInitError, match="cycle_budget_s"):
        create("rheostat", "serial", params(device.link, cycle_budget_s=0.006), ctx)


def test_params_reject_a_timeout_shorter_than_the_line_time():
    with pytest.raises(ValueError, match="baud"):
        params("loop://", baudrate=9600, reply_timeout_s=0.003)


def test_params_reject_retries_that_could_never_be_used():
    """4 ms timeout in a 5.5 ms budget leaves 1.5 ms after a first attempt: no retry fits."""
    with pytest.raises(ValueError, match=r"retries \(1\) could never be used.*1\.84 ms"):
        params("loop://", reply_timeout_s=0.004, cycle_budget_s=0.0055, retries=1)
    assert params("loop://", reply_timeout_s=0.004, cycle_budget_s=0.0055, retries=0).retries == 0
    assert params("loop://", reply_timeout_s=0.004, cycle_budget_s=0.008).retries == 1  # bench


def test_bench_config_leaves_room_for_its_retry():
    from hal.params import build, load_yaml
    from hal.serial.params import SerialParams

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    section = load_yaml(os.path.join(root, "config", "bench.yaml"))["hal"]["serial"]
    p = build(SerialParams, section, "hal.serial")
    assert p.retries >= 1 and p.cycle_budget_s - p.reply_timeout_s >= LEAST_S


def test_params_module_does_not_import_pyserial():
    code = "import sys, hal.serial.params; print('serial' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_device_counts_bad_requests_and_reports_them(device):
    """Server side: junk before a request is counted and reported in the reply's rx_errors."""
    port = serial.serial_for_url(device.link, timeout=1.0)
    try:
        port.write(b"\x00\x13\x37" + encode_request(5, Command.READ))
        raw = port.read(REPLY_LEN)
    finally:
        port.close()
    (_sof, frame), *_ = FrameScanner({REPLY_SOF: REPLY_LEN}).feed(raw)
    reply = decode_reply(frame)
    assert reply.seq == 5 and reply.rx_errors == 3 == device.server.rx_errors


def test_a_device_that_reads_nothing_blocks_no_command(tmp_path):
    """The line's output buffer is full (the device stopped reading): never wait on the write."""
    master, _slave = open_pty_pair(os.fspath(tmp_path / "rheostat"))
    filler = os.open(master.link_path, os.O_WRONLY | os.O_NONBLOCK | os.O_NOCTTY)
    try:
        drive = SerialRheostatDrive(params(master.link_path))
        drive.open()

        def fill() -> None:
            """Fill to the last byte until it stays full: the kernel moves a pty's data on to
            the other side's queue asynchronously, making room again for a while."""
            for _ in range(200):
                for chunk in (1024, 1):
                    with contextlib.suppress(BlockingIOError):
                        while True:
                            os.write(filler, b"\0" * chunk)
                time.sleep(0.01)
                try:
                    os.write(filler, b"\0")
                except BlockingIOError:
                    return

        for _ in range(5):
            fill()
            t0 = time.monotonic()
            with pytest.raises(HalTimeout):
                drive.command_angle(10.0)
            assert time.monotonic() - t0 < HANG_GUARD_S
            if drive.diagnostics()["writes_blocked"]:
                break
        diag = drive.diagnostics()
        assert diag["writes_blocked"] >= 1 and diag["connected"] == 1
        # a blocked write is an attempt too: at most 1 + retries per command, no spinning
        assert diag["retries"] <= diag["commands"] * drive.params.retries
        drive.close()
    finally:
        os.close(filler)
        master.close()
