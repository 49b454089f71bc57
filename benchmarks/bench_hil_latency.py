"""HIL bench latency: from a sensor frame's arrival to the rheostat command leaving the daemon.

Runs the bench as it is used (``regenctl plant`` and ``regenctl run`` on a private copy of
config/bench.yaml: sensors on CAN over udp_multicast, the rheostat on a pty, or on CAN with
``--rheostat can``) for ``--seconds``, then reconstructs every cycle from three records on the
one CLOCK_MONOTONIC both processes share:

* the plant's record: when each set of sensor frames had been handed to the bus (``pub``) and
  the values it carried;
* the plant's command log: when each command arrived (``rx``; the SET_ANGLE requests on the
  pty, or the RHEO_CMD frames its command thread took);
* the daemon's telemetry: each cycle's deadline, its lateness (the read starts at deadline +
  lateness) and the sample values it used.

A cycle is matched to the set of frames it used by their values (seat and base acceleration at
the CAN resolution of 0.001 m/s^2) and classified against the set the plant published for the
cycle's grid point (it wakes ``lead`` before it):

* ``own set``: the cycle used the set of its grid point;
* ``own set late``: an older set, because its own was sent after the cycle's read (the plant
  published late: a loaded machine);
* ``older``: an older set though its own had been sent (E2E discarded it, or it was lost);
* ``held``: values that several sets carried (the plant at rest before the first command);
* ``not matched``: values no set carried (a sample mixing two sets, or a stale channel).

The latency of an ``own set`` cycle is ``rx - pub``: frames sent -> command received at the
plant. This is an upper bound of "arrival -> command leaving" (it also holds the CAN transit,
~80 us, and the pty transit, ~50 us, here). Split into the wait for the read (``read - pub``:
the frames sit in the socket until the time-triggered cycle reads them) and the daemon's work
after it (``rx - read``: read, estimate, law, map, send). Goal: p99 under 1 ms. With
``--frame-driven`` (``hal.can.frame_driven: true``) the cycle starts when the frames are in,
before its grid point (negative lateness): the wait is then the wake-up on the bus.

``--serial-exchange`` measures the serial exchange alone (the pty and the plant's motor
controller thread with its 8N1 line time, no plant loop, no daemon loop), then with a thread in
the server's process holding the GIL 1 ms in every 10 ms (as the plant's publishing loop does):
what the bench's own exchange time is made of.

Prints figures, asserts nothing (a shared 2-vCPU VM: other loads move the tails).

Usage: .venv/bin/python benchmarks/bench_hil_latency.py [--seconds S] [--lead-s S] [--fifo PRIO]
       [--rheostat serial|can] [--frame-driven] [--keep DIR]
       .venv/bin/python benchmarks/bench_hil_latency.py --serial-exchange
"""

from __future__ import annotations

import argparse
import bisect
import csv
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _csv(path: str) -> dict[str, list[float]]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: [float(r[k]) for r in rows] for k in rows[0]} if rows else {}


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    if not s:
        return float("nan")
    i = min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))
    return s[i]


def _fmt(name: str, xs_s: list[float]) -> str:
    us = [x * 1e6 for x in xs_s]
    return (
        f"{name:<44} n {len(us):5d}  median {_pct(us, 50):7.0f} us  p90 {_pct(us, 90):7.0f}"
        f"  p99 {_pct(us, 99):7.0f}  max {_pct(us, 100):7.0f}"
    )


def _config(tmp: str, fifo: int, rheostat: str = "serial", frame_driven: bool = False) -> str:
    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    with open(os.path.join(ROOT, "config", "bench.yaml")) as f:
        text = f.read()
    text = text.replace("/tmp/regenctl-bench/rheostat", os.path.join(tmp, "rheostat"))
    text = text.replace("239.74.163.9", f"239.74.163.{rnd.randint(100, 199)}")
    text = text.replace("port=43179", f"port={rnd.randint(43200, 43999)}")
    text = text.replace("realtime_priority: 0", f"realtime_priority: {fifo}")
    text = text.replace("  rheostat: serial", f"  rheostat: {rheostat}")
    if frame_driven:
        dbc = "    dbc: config/seat.dbc\n"
        text = text.replace(dbc, dbc + "    frame_driven: true\n")
    text += f"daemon:\n  status_socket: {os.path.join(tmp, 'status.sock')}\n"
    path = os.path.join(tmp, "bench.yaml")
    with open(path, "w") as f:
        f.write(text)
    return path


def run_bench(
    tmp: str,
    seconds: float,
    lead_s: float | None,
    fifo: int,
    rheostat: str = "serial",
    frame_driven: bool = False,
) -> tuple[str, str, str, dict]:
    cfg = _config(tmp, fifo, rheostat, frame_driven)
    record = os.path.join(tmp, "plant.csv")
    tel = os.path.join(tmp, "telemetry.csv")
    plant_cmd = [sys.executable, "-m", "regenctl.cli", "plant", "--config", cfg]
    probe = subprocess.run([*plant_cmd[:4], "--help"], capture_output=True, cwd=ROOT)
    if probe.returncode != 0:  # before the CLI had its plant subcommand
        plant_cmd = [sys.executable, "-m", "hal.sim.bench", "--config", cfg]
    plant_cmd += ["--record", record]
    if lead_s is not None:
        plant_cmd += ["--lead-s", str(lead_s)]
    if fifo:
        plant_cmd += ["--realtime-priority", str(fifo)]
    log = open(os.path.join(tmp, "plant.log"), "w")  # noqa: SIM115
    plant = subprocess.Popen(plant_cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    try:
        link = os.path.join(tmp, "rheostat")
        end = time.monotonic() + 30
        while not os.path.islink(link) and plant.poll() is None and time.monotonic() < end:
            time.sleep(0.05)
        err = open(os.path.join(tmp, "daemon.log"), "w+")  # noqa: SIM115
        run = subprocess.Popen(
            [
                *(sys.executable, "-m", "regenctl.cli", "run", "--config", cfg),
                *("--duration", str(seconds), "--telemetry", tel, "--json"),
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
        )
        status = _late_status(os.path.join(tmp, "status.sock"), run, seconds)
        out, _ = run.communicate()
        err.seek(0)
        errors = err.read()
        err.close()
    finally:
        plant.send_signal(signal.SIGINT)
        plant.wait(timeout=20)
        log.close()
    if run.returncode != 0:
        sys.exit(f"regenctl run failed:\n{errors[-3000:]}")
    log_name = ".serial.csv" if rheostat == "serial" else ".can.csv"
    summary = json.loads(out)
    summary["status"] = status
    return record, record.replace(".csv", log_name), tel, summary


def _status(path: str) -> dict | None:
    """The daemon's status document (tests/e2e/conftest.py's read_status), None without one."""
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(2.0)
            s.connect(path)
            data = b""
            while chunk := s.recv(65536):
                data += chunk
        return json.loads(data)
    except (OSError, ValueError):
        return None


def _late_status(path: str, run: subprocess.Popen, seconds: float) -> dict | None:
    """The status 90 % through the run (the CAN source's frame_wakes/grid_wakes are there, not
    in the summary): asked twice only (once it answers, then once late), so that rendering it
    in the daemon costs at most two of its cycles a little."""
    first = None
    while first is None and run.poll() is None:
        first = _status(path)
        if first is None:
            time.sleep(0.05)
    if first is None:
        return None
    time.sleep(max(0.0, 0.9 * seconds - first.get("cycles", 0) * 0.01))
    return _status(path) or first


def analyse(
    record: str,
    requests: str,
    tel: str,
    lead_s: float = 0.0006,
    period_s: float = 0.01,
    phase_s: float = 0.0007,
) -> None:
    rec, req, t = _csv(record), _csv(requests), _csv(tel)
    # frames by their values at the CAN resolution (0.001 m/s^2)
    by_value: dict[tuple[int, int], list[int]] = {}
    for j, (sa, ba) in enumerate(zip(rec["seat_acc_mps2"], rec["base_acc_mps2"], strict=True)):
        by_value.setdefault((round(sa * 1000), round(ba * 1000)), []).append(j)
    # each set's grid point: the plant woke lead_s before it (late by less than half a period)
    own: dict[int, int] = {}
    for j, w in enumerate(rec["wake_mono_s"]):
        own.setdefault(round((w + lead_s - phase_s) / period_s), j)
    rx = req["rx_mono_s"]
    pub = rec["pub_mono_s"]
    total, wait, work = [], [], []
    kinds = dict.fromkeys(("own set", "own set late", "older", "held", "not matched"), 0)
    for d, late, sa, ba in zip(
        t["t_s"], t["lateness_us"], t["seat_acc_mps2"], t["base_acc_mps2"], strict=True
    ):
        read = d + late * 1e-6  # negative lateness: a frame-driven cycle started early
        sets = by_value.get((round(sa * 1000), round(ba * 1000)))
        mine = own.get(round((d - phase_s) / period_s))
        if not sets:
            kinds["not matched"] += 1
            continue
        if len(sets) > 1:
            kinds["held"] += 1
            continue
        j = sets[0]
        if mine is None or j != mine:
            # the set for this grid point came after the read (the plant was late), or the
            # cycle used an older one though its own was in (E2E discarded it, or it was lost)
            late_set = mine is not None and pub[mine] > read
            kinds["own set late" if late_set else "older"] += 1
            continue
        kinds["own set"] += 1
        i = bisect.bisect_left(rx, read)
        if i >= len(rx):
            continue
        total.append(rx[i] - pub[j])
        wait.append(max(0.0, read - pub[j]))
        work.append(rx[i] - max(read, pub[j]))
    n = len(t["t_s"])
    print(f"cycles {n}: " + ", ".join(f"{v} {k}" for k, v in kinds.items()))
    early = sum(1 for late in t["lateness_us"] if late < 0.0)
    print(f"cycles started before their grid point (by their frames): {early} of {n}")
    print(_fmt("frames sent -> command at the plant (bound)", total))
    print(_fmt("  of which: frames sent -> daemon's read", wait))
    print(_fmt("  of which: read -> command at the plant", work))
    read_us = [r * 1e-6 for r in t["read_us"]]
    comp = [c * 1e-6 for c in t["compute_us"]]
    write = [w * 1e-6 for w in t["write_us"]]
    print(_fmt("daemon read (drain CAN, E2E, decode)", read_us))
    print(_fmt("daemon compute (estimate, law, map)", comp))
    print(_fmt("daemon write (the command)", write))
    wake = [(p - w) for w, p in zip(rec["wake_mono_s"], rec["pub_mono_s"], strict=True)]
    print(_fmt("plant: wake-up -> frames sent", wake))
    late = sum(1 for p, w in zip(pub, rec["wake_mono_s"], strict=True) if p - w > lead_s)
    print(
        f"plant: {late} of {len(pub)} sets took longer to send than the lead "
        f"({lead_s * 1e3:.2f} ms): sent after the daemon's deadline"
    )


def _serial_server(link: str, ready: object, stop: object, busy: bool) -> None:
    import threading

    from hal.base import WallClock
    from hal.serial.server import RheostatServer, byte_time_s, open_pty_pair

    sys.setswitchinterval(0.0005)  # as the plant process sets it
    master, _slave = open_pty_pair(link)
    state = {"angle": 50.0}
    srv = RheostatServer(
        master,
        lambda a: state.__setitem__("angle", a),
        lambda: (state["angle"], 0),
        byte_time_s=byte_time_s(115200),
    )
    srv.start()
    if busy:

        def work() -> None:  # ~1 ms of Python holding the GIL every 10 ms, as a plant period
            wall = WallClock(spin_s=300e-6)
            t = time.monotonic()
            while not stop.is_set():  # type: ignore[attr-defined]
                t += 0.01
                wall.sleep_until(t)
                end = time.perf_counter() + 0.001
                while time.perf_counter() < end:
                    pass

        threading.Thread(target=work, daemon=True).start()
    ready.set()  # type: ignore[attr-defined]
    stop.wait()  # type: ignore[attr-defined]
    srv.stop()
    master.close()


def serial_exchange(n: int = 1000) -> None:
    """The serial exchange alone, then beside a busy thread in the server's process."""
    import multiprocessing as mp

    sys.path.insert(0, ROOT)
    from hal.serial.backend import SerialRheostatDrive
    from hal.serial.params import SerialParams

    print(f"serial exchange at 115200 8N1 (1.74 ms on the line), load {os.getloadavg()[0]:.2f}:")
    for busy in (False, True):
        tmp = tempfile.mkdtemp(prefix="regenctl-serial-")
        link = os.path.join(tmp, "rheostat")
        ctx = mp.get_context("spawn")
        ready, stop = ctx.Event(), ctx.Event()
        proc = ctx.Process(target=_serial_server, args=(link, ready, stop, busy))
        proc.start()
        ready.wait(30)
        drive = SerialRheostatDrive(
            SerialParams(url=link, reply_timeout_s=0.05, cycle_budget_s=0.1, retries=0)
        )
        drive.open()
        times = []
        for i in range(n):
            t0 = time.perf_counter()
            drive.command_angle(40.0 + i % 10)
            times.append(time.perf_counter() - t0)
            time.sleep(0.008)
        drive.close()
        stop.set()
        proc.join(10)
        over = sum(1 for x in times if x > 0.004)
        what = "server process busy 1 ms per 10 ms" if busy else "idle server process"
        print(_fmt(f"  exchange, {what}", times) + f"  over 4 ms: {over}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--lead-s", type=float, default=None, help="plant's publishing lead, s")
    ap.add_argument("--keep", default=None, metavar="DIR", help="keep the records here")
    ap.add_argument(
        "--fifo",
        type=int,
        default=0,
        metavar="PRIO",
        help="SCHED_FIFO priority for the daemon's control thread and the plant's threads "
        "(needs CAP_SYS_NICE; default 0: normal scheduling)",
    )
    ap.add_argument(
        "--rheostat",
        choices=("serial", "can"),
        default="serial",
        help="the rheostat on the pty (bench.yaml) or on CAN (RHEO_CMD)",
    )
    ap.add_argument(
        "--frame-driven",
        action="store_true",
        help="hal.can.frame_driven: the daemon's cycle starts when the period's frames are in",
    )
    ap.add_argument(
        "--serial-exchange",
        action="store_true",
        help="measure the serial exchange alone (no bench run)",
    )
    args = ap.parse_args()
    if args.serial_exchange:
        serial_exchange()
        return
    tmp = args.keep or tempfile.mkdtemp(prefix="regenctl-hil-")
    os.makedirs(tmp, exist_ok=True)
    load0 = os.getloadavg()[0]
    record, requests, tel, summary = run_bench(
        tmp, args.seconds, args.lead_s, args.fifo, args.rheostat, args.frame_driven
    )
    print(
        f"bench: {args.seconds:g} s, rheostat on {args.rheostat}, "
        f"{'frame-driven' if args.frame_driven else 'grid'} cycle, SCHED_FIFO "
        f"{args.fifo or 'off'}, load average {load0:.2f} before, {os.getloadavg()[0]:.2f} after"
        " (2 vCPU shared)"
    )
    faults = summary["faults"]
    print(
        f"daemon: cycles {summary['cycles']}, missed deadlines {summary['missed_deadlines']}, "
        f"write errors {faults.get('write_error', 0)}, tracking faults "
        f"{faults.get('rheostat_tracking', 0)}, faults {faults}"
    )
    lead = args.lead_s
    if lead is None:  # the plant's default (hal.sim.bench.FRAME_DRIVEN_LEAD_S when frame-driven)
        lead = 0.002 if args.frame_driven else 0.0006
    analyse(record, requests, tel, lead)
    status = summary.get("status") or {}
    can = (status.get("hal") or {}).get("sensors") or {}
    if "frame_wakes" in can:
        wakes = can["frame_wakes"] + can["grid_wakes"]
        print(
            f"CAN source, at cycle {status.get('cycles')}: frame_wakes {can['frame_wakes']}, "
            f"grid_wakes {can['grid_wakes']} ({100.0 * can['frame_wakes'] / max(1, wakes):.1f} % "
            "of the waits ended by the period's frames)"
        )
    if can.get("rx_to_tx_n"):  # the CAN drive's own figure (RHEO_CMD on the same session)
        print(
            f"CAN source: newest frame received -> command sent, median "
            f"{can['rx_to_tx_p50_us']:.0f} us, p99 {can['rx_to_tx_p99_us']:.0f} us "
            f"(over the last {min(4096, can['rx_to_tx_n'])} commands)"
        )
    drive = (status.get("hal") or {}).get("rheostat") or {}
    if "retries" in drive:  # the serial drive's counters (at the late status: 90 % of the run)
        print(
            f"serial drive, at cycle {status.get('cycles')}: commands {drive['commands']}, "
            f"failed {drive['commands_failed']}, timeouts {drive['timeouts']}, retries "
            f"{drive['retries']} (a retry after a timeout that answered in the budget is no "
            f"write error), stale replies {drive['stale_replies']}"
        )
    if not args.keep:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
