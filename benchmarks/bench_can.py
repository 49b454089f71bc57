"""CAN backend costs: codec per frame, read() per cycle, and a frame -> command round trip.

Prints figures, asserts nothing (speed goals live here, not in the unit tests).

1. ``codec``: FrameCodec.encode / decode per frame (cantools + alive counter + CRC-8 J1850).
2. ``read``: CanSensorSource.read() with one set of four sensor frames waiting on a python-can
   ``virtual`` bus (drain + checks + Sample), and CanRheostatDrive.command_angle(), without and
   with the preview channel (five frames, ``Sample.preview``); then the
   same read over ``udp_multicast`` (the bench's interface: a select and a recvmsg per frame,
   msgpack, the kernel's time stamps), the four frames sent by another process's node and all
   arrived before the read: the daemon's "drain the period's frames" on the bench.
3. ``round trip`` over udp_multicast on loopback between two processes: the seat side
   (SeatCanNode, a child process) publishes the four sensor frames every 10 ms; the daemon side
   waits for them (select on the bus's file descriptor), reads, and commands at once; the seat
   side measures from sending the last sensor frame to receiving the command (CLOCK_MONOTONIC,
   shared by both processes). That is two loopback hops plus the daemon's CAN path, an upper
   bound of the "sensor frame arrival -> command leaving" time of the daemon's CAN code alone
   (the bench's end-to-end figure, with the controller and the loop's grid, is measured by the
   bench's own benchmark).

Each part starts with ``gc.collect(); gc.freeze()``, as ``ControlLoop.run`` does.

Usage: ``.venv/bin/python benchmarks/bench_can.py [--cycles N]``
"""

from __future__ import annotations

import argparse
import gc
import multiprocessing as mp
import os
import select
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hal.base import Preview, VirtualClock, WallClock  # noqa: E402
from hal.can.backend import create  # noqa: E402
from hal.can.codec import FrameCodec  # noqa: E402
from hal.can.node import SeatCanNode  # noqa: E402
from hal.can.params import PREVIEW_SIGNAL, CanParams, CanSignalsParams  # noqa: E402
from hal.registry import BuildContext  # noqa: E402

DBC = str(ROOT / "config" / "seat.dbc")
VALUES = dict(
    deflection_m=0.012,
    seat_acc_mps2=0.5,
    base_acc_mps2=-0.4,
    current_a=0.3,
    voltage_v=6.0,
    rheostat_angle_deg=40.0,
)


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def _line(name: str, xs_s: list[float]) -> None:
    us = [x * 1e6 for x in xs_s]
    print(
        f"  {name:<44} p50 {statistics.median(us):8.1f} us   p99 {_pct(us, 0.99):8.1f} us"
        f"   max {max(us):9.1f} us   (n={len(us)})"
    )


def bench_codec(n: int) -> None:
    print("codec (per frame):")
    tx = FrameCodec.from_file(DBC)
    rx = FrameCodec.from_file(DBC)
    values = {"SeatAcc": 0.5, "BaseAcc": -0.4}
    enc, dec = [], []
    perf = time.perf_counter
    gc.collect()
    gc.freeze()
    for _ in range(n):
        t0 = perf()
        fid, data = tx.encode("IMU_ACCEL", values)
        t1 = perf()
        rx.decode(fid, data, 6)
        t2 = perf()
        enc.append(t1 - t0)
        dec.append(t2 - t1)
    _line("encode IMU_ACCEL (2 signals + counter + CRC)", enc)
    _line("decode IMU_ACCEL (DLC, CRC, E2E, signals)", dec)


def bench_read(n: int, preview: bool = False) -> None:
    """``preview``: the preview channel on, the PREVIEW frame sent and read with the others."""
    what = " with the preview channel (PREVIEW sent too)" if preview else ""
    print(f"backend on python-can virtual{what} (per cycle):")
    signals = CanSignalsParams(preview=PREVIEW_SIGNAL if preview else "")
    params = CanParams(
        interface="virtual",
        channel=f"bench-{os.getpid()}-{int(preview)}",
        bitrate=0,
        dbc=DBC,
        signals=signals,
    )
    pv = Preview(0.1, 0.1) if preview else None
    clock = VirtualClock()
    ctx = BuildContext(clock=clock)
    sensors = create("sensors", params, ctx)
    drive = create("rheostat", params, ctx)
    node = SeatCanNode(params)
    node.open()
    sensors.open()
    drive.open()
    reads, cmds, empty = [], [], []
    perf = time.perf_counter
    for _ in range(2):  # the E2E reference of each frame, then its confirmation
        node.publish(**VALUES, preview=pv)
        clock.advance(0.01)
        sensors.read()
    gc.collect()
    gc.freeze()  # as ControlLoop.run does: start-up objects are never scanned again
    try:
        for _ in range(n):
            node.publish(**VALUES, preview=pv)
            clock.advance(0.01)
            t0 = perf()
            s = sensors.read()
            t1 = perf()
            drive.command_angle(50.0)
            t2 = perf()
            sensors.read()
            t3 = perf()
            node.poll_command()
            if not s.healthy or (preview and s.preview.health):
                raise SystemExit(f"unhealthy sample in the benchmark: {s}")
            reads.append(t1 - t0)
            cmds.append(t2 - t1)
            empty.append(t3 - t2)
    finally:
        drive.close()
        sensors.close()
        node.close()
    _line(f"read(), 4 sensor frames{' + PREVIEW' if preview else ''} waiting", reads)
    _line("read(), nothing waiting", empty)
    _line("command_angle()", cmds)


def _publisher(params: CanParams, cycles: int, ready: Any, go: Any, done: Any) -> None:
    node = SeatCanNode(params)
    node.open()
    ready.set()
    try:
        for _ in range(cycles):
            if not go.wait(10.0):
                break
            go.clear()
            node.publish(**VALUES)
            done.set()
    finally:
        node.close()


def bench_read_udp(cycles: int) -> None:
    print("read() over udp_multicast, 4 frames from another process waiting (per cycle):")
    pid = os.getpid()
    params = CanParams(
        interface="udp_multicast",
        channel=f"239.74.163.{150 + pid % 50}",
        bus_options=(f"port={47000 + pid % 1000}",),
        bitrate=0,
        dbc=DBC,
    )
    sensors = create("sensors", params, BuildContext(clock=WallClock(spin_s=0.0)))
    try:
        sensors.open()
    except Exception as exc:
        print(f"  skipped: cannot open udp_multicast: {exc}")
        return
    mpc = mp.get_context("spawn")
    ready, go, done = mpc.Event(), mpc.Event(), mpc.Event()
    child = mpc.Process(target=_publisher, args=(params, cycles, ready, go, done))
    child.start()
    codec = sensors.session.codec
    reads: list[float] = []
    perf = time.perf_counter
    try:
        ready.wait(30.0)
        gc.collect()
        gc.freeze()
        for _ in range(cycles):
            want = codec.stats[0x140].received + 1
            go.set()
            done.wait(5.0)
            done.clear()
            time.sleep(0.001)  # the datagrams are in the socket
            t0 = perf()
            s = sensors.read()
            reads.append(perf() - t0)
            if codec.stats[0x140].received != want:
                raise SystemExit("a set of frames did not arrive before the read")
            time.sleep(0.005)
        if not s.healthy:
            raise SystemExit(f"unhealthy sample in the benchmark: {s}")
    finally:
        child.join(timeout=10.0)
        sensors.close()
    _line("read(), 4 frames waiting (drain, E2E, decode)", reads)


def _seat_side(params: CanParams, cycles: int, out: Any, ready: Any) -> None:
    node = SeatCanNode(params)
    node.open()
    gc.collect()
    gc.freeze()
    ready.wait(10.0)
    lat: list[float] = []
    lost = 0
    mono = time.monotonic
    next_t = mono() + 0.05
    try:
        for _ in range(cycles):
            while mono() < next_t:
                time.sleep(0.0005)
            next_t += 0.01
            node.poll_command()  # discard anything late from the previous cycle
            node.publish(**VALUES)
            t_sent = mono()
            deadline = t_sent + 0.008
            got = None
            while got is None and mono() < deadline:
                got = node.poll_command()
            if got is None:
                lost += 1
            else:
                lat.append(mono() - t_sent)
    finally:
        node.close()
    out.put((lat, lost))


def bench_round_trip(cycles: int) -> None:
    print("round trip over udp_multicast, two processes (per cycle):")
    pid = os.getpid()
    params = CanParams(
        interface="udp_multicast",
        channel=f"239.74.163.{200 + pid % 50}",
        bus_options=(f"port={45000 + pid % 1000}",),
        bitrate=0,
        dbc=DBC,
    )
    clock = WallClock(spin_s=0.0)
    ctx = BuildContext(clock=clock)
    sensors = create("sensors", params, ctx)
    drive = create("rheostat", params, ctx)
    try:
        sensors.open()
        drive.open()
    except Exception as exc:
        print(f"  skipped: cannot open udp_multicast: {exc}")
        return
    # spawn, not fork: a forked child shares the parent's open sockets, and the parent's
    # udp_multicast sends then failed with CanTimeoutError here
    mpc = mp.get_context("spawn")
    q = mpc.Queue()
    ready = mpc.Event()
    child = mpc.Process(target=_seat_side, args=(params, cycles, q, ready))
    child.start()
    session = sensors.session
    status = session.codec.stats[0x140]
    fd = session.link.fileno()
    work: list[float] = []
    perf = time.perf_counter
    gc.collect()
    gc.freeze()
    try:
        ready.set()
        seen = status.valid
        # until the seat side reports (it cannot exit before its result is read)
        while q.empty() and child.is_alive():
            r, _, _ = select.select([fd], [], [], 0.1)
            if not r:
                continue
            t0 = perf()
            sensors.read()
            if status.valid != seen:  # the last frame of the set (RHEO_STATUS) is in
                seen = status.valid
                drive.command_angle(50.0)
                work.append(perf() - t0)
        lat, lost = q.get(timeout=30.0)
        diag = drive.diagnostics()
    finally:
        child.join(timeout=10.0)
        drive.close()
        sensors.close()
    if lat:
        _line("last sensor frame sent -> command received", lat)
    _line("daemon: read() + command_angle() on arrival", work)
    print(f"  commands not back within 8 ms: {lost} of {cycles}")
    print(
        "  drive.diagnostics(): frame rx timestamp -> command sent"
        f"   p50 {diag['rx_to_tx_p50_us']:8.1f} us   p99 {diag['rx_to_tx_p99_us']:8.1f} us"
        f"   max {diag['rx_to_tx_max_us']:9.1f} us   (last {min(diag['rx_to_tx_n'], 4096)})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=2000, help="cycles per figure")
    args = ap.parse_args()
    print(f"bench_can: python {sys.version.split()[0]}, pid {os.getpid()}")
    bench_codec(args.cycles * 5)
    bench_read(args.cycles)
    bench_read(args.cycles, preview=True)
    bench_read_udp(args.cycles)
    bench_round_trip(args.cycles)


if __name__ == "__main__":
    main()
