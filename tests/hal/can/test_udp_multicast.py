"""Node <-> backend over python-can's udp_multicast on loopback: two bus objects, the same
frames as between the bench's two processes (needs msgpack)."""

from __future__ import annotations

import os
import time
from collections import Counter

import pytest

from hal.base import HalInitError, VirtualClock
from hal.can.backend import create
from hal.can.node import SeatCanNode
from hal.registry import BuildContext

from .conftest import make_params
from .test_backend import VALUES

pytest.importorskip("msgpack", reason="python-can's udp_multicast interface needs msgpack")


#: Seconds after which a wait counts as a hang (delivery, not speed, is tested).
HANG_S = 60.0


def _wait(predicate, timeout_s: float = HANG_S):
    """Poll ``predicate`` every millisecond until it returns something truthy, or the deadline."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.001)
    return predicate()


def _has_read_everything(pid: int) -> bool:
    """Whether process ``pid`` is idle with nothing left to read: each of its threads is asleep
    (state S: blocked, here in the bus's select) and each of its UDP sockets has an empty
    receive queue (/proc/PID/net/udp). Then every datagram sent to it before has been taken
    and handled; nothing is still on its way to its log file."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    queued = 0
    with open(f"/proc/{pid}/net/udp") as f:
        for line in f.readlines()[1:]:
            cols = line.split()
            if cols[9] in inodes:
                queued += int(cols[4].split(":")[1], 16)  # tx_queue:rx_queue, bytes
    if queued:
        return False
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
        if state != "S":
            return False
    return True


def _threads(pid: int) -> dict[str, str]:
    """State and kernel wait channel of each thread of ``pid`` (for a hang's message)."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                state = f.read().rsplit(")", 1)[1].split()[0]
            with open(f"/proc/{pid}/task/{tid}/wchan") as f:
                out[tid] = f"{state} {f.read().strip()}"
        except OSError as exc:
            out[tid] = str(exc)
    return out


def test_frames_and_command_cross_between_two_udp_multicast_buses() -> None:
    pid = os.getpid()
    params = make_params(
        interface="udp_multicast",
        channel=f"239.74.163.{100 + pid % 100}",
        bus_options=(f"port={44000 + pid % 1000}",),
    )
    clock = VirtualClock(1.0)
    ctx = BuildContext(clock=clock)
    sensors = create("sensors", params, ctx)
    drive = create("rheostat", params, ctx)
    node = SeatCanNode(params)
    try:
        try:
            node.open()
            sensors.open()
            drive.open()
        except HalInitError as exc:
            pytest.skip(f"this machine refuses IPv4 multicast on loopback: {exc}")
        node.publish(**VALUES)
        if node.send_failures:
            pytest.skip(f"multicast send refused: {node.diagnostics()['last_error']}")
        # the first set is the E2E reference, the next one a period later confirms it
        assert _wait(lambda: sensors.read() and sensors.session.codec.stats[0x140].valid)
        clock.advance(0.01)
        node.publish(**VALUES)
        sample = _wait(lambda: (s := sensors.read()).healthy and s)
        assert sample, f"no frames arrived: {sensors.diagnostics()}"
        assert sample.deflection_m == pytest.approx(VALUES["deflection_m"], abs=1e-5)
        assert sample.rheostat_angle_deg == pytest.approx(VALUES["rheostat_angle_deg"], abs=0.01)
        drive.command_angle(77.7)
        got = _wait(node.poll_command)
        assert got == pytest.approx(77.7, abs=0.005)
        for _ in range(5):  # udp_multicast hands a sender its own frames back: not another's
            drive.command_angle(77.7)
            time.sleep(0.002)
            sensors.read()
        assert sensors.diagnostics()["foreign_commands"] == 0
        d = sensors.diagnostics()
        assert d["LASER_DEFLECTION.corrupted"] == 0 and d["bus_state"] == "active"
    finally:
        drive.close()
        sensors.close()
        node.close()


def test_python_can_logger_records_the_bus_and_cantools_decodes_it(tmp_path) -> None:
    """The README's outside-tool commands: ``python -m can.logger`` on the bench bus, then
    ``cantools decode config/seat.dbc`` on its candump-format file."""
    import signal
    import subprocess
    import sys
    from pathlib import Path

    pid = os.getpid()
    group, port = f"239.74.163.{150 + pid % 50}", 46000 + pid % 1000
    log_file = tmp_path / "bench.log"
    # ``python -m can.logger``, with Python's Ctrl-C handler whatever this process inherited: a
    # shell's background job (``cmd &``) ignores SIGINT, its children inherit that, and a Python
    # started with SIGINT ignored installs no KeyboardInterrupt: can.logger would never stop
    run_logger = (
        "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "sys.argv[0] = 'can.logger'; runpy.run_module('can.logger', run_name='__main__')"
    )
    logger = subprocess.Popen(
        [
            sys.executable,
            "-c",
            run_logger,
            "-i",
            "udp_multicast",
            "-c",
            group,
            "--bus-kwargs",
            f"port={port}",
            "-f",
            str(log_file),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        banner = ""
        for _ in range(20):  # "Connected to ...", then "Can Logger (Started on ...)"
            line = logger.stdout.readline()
            banner += line
            if "Started" in line or not line:
                break
        if "Started" not in banner:
            pytest.skip(f"python -m can.logger could not listen on {group}: {banner.strip()}")
        params = make_params(
            interface="udp_multicast", channel=group, bus_options=(f"port={port}",)
        )
        import can

        # a listener of the test's own: once it has every frame, so has the logger's socket
        # (the kernel hands a multicast datagram to all members at once)
        seen: Counter[int] = Counter()

        def all_in() -> bool:
            msg = probe.recv(0.05)
            if msg is not None:
                seen[msg.arbitration_id] += 1
            return seen[0x110] >= 5 and seen[0x140] >= 5

        with (
            can.Bus(interface="udp_multicast", channel=group, port=port) as probe,
            SeatCanNode(params) as node,
        ):
            for k in range(5):
                node.publish(**{**VALUES, "deflection_m": 0.001 * k})
            assert _wait(all_in), f"frames seen: {dict(seen)}"
        # the logger has taken every frame before it is told to stop (it drops what is queued)
        assert _wait(lambda: _has_read_everything(logger.pid)), "can.logger kept reading"
    finally:
        logger.send_signal(signal.SIGINT)  # can.logger finishes its file on Ctrl-C
        try:
            logger.communicate(timeout=HANG_S)  # 0.7 s at load 8.5 beside the suite
        except subprocess.TimeoutExpired:
            where = _threads(logger.pid)
            logger.kill()
            out = logger.communicate()[0]
            pytest.fail(f"can.logger ignored SIGINT for {HANG_S:g} s; threads {where}; {out!r}")
    text = log_file.read_text()
    assert text.count(" 110#") == 5 and text.count(" 140#") == 5
    exe = Path(sys.executable).with_name("cantools")
    out = subprocess.run(
        [str(exe), "decode", "--single-line", str(Path(__file__).parents[3] / "config/seat.dbc")],
        input=text,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert out.count("LASER_DEFLECTION(") == 5 and out.count("RHEO_STATUS(") == 5
    assert "Deflection: 0.004 m" in out
