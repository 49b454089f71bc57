"""HIL bench latency: from a sensor frame's arrival to the rheostat command leaving the daemon.

Runs the bench as it is used (``regenctl plant`` and ``regenctl run`` on a private copy of
config/bench.yaml: sensors on CAN over udp_multicast, the rheostat on a pty) for ``--seconds``,
then reconstructs every cycle from three records on the one CLOCK_MONOTONIC both processes share:

* the plant's record: when each set of sensor frames had been handed to the bus (``pub``) and
  the values it carried;
* the plant's serial log: when each SET_ANGLE request arrived (``rx``);
* the daemon's telemetry: each cycle's deadline and the sample values it used.

A cycle is matched to the frames it used by their values (seat and base acceleration at the CAN
resolution of 0.001 m/s^2). Its latency is ``rx - pub``: frames sent -> command received at the
plant. This is an upper bound of "arrival -> command leaving" (it also holds the CAN transit,
~80 us, and the pty transit, ~50 us, here). Split into the wait for the deadline
(``deadline - pub``: the frames sit in the socket until the time-triggered cycle reads them) and
the daemon's work after it (``rx - deadline``: read, estimate, law, map, send).
Goal: p99 under 1 ms. Also shown: the share of cycles that found the newest frames.

Prints figures, asserts nothing (a shared 2-vCPU VM: other loads move the tails).

Usage: .venv/bin/python benchmarks/bench_hil_latency.py [--seconds S] [--lead-s S] [--fifo PRIO]
"""

from __future__ import annotations

import argparse
import bisect
import csv
import json
import os
import random
import signal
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


def _config(tmp: str, fifo: int) -> str:
    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    with open(os.path.join(ROOT, "config", "bench.yaml")) as f:
        text = f.read()
    text = text.replace("/tmp/regenctl-bench/rheostat", os.path.join(tmp, "rheostat"))
    text = text.replace("239.74.163.9", f"239.74.163.{rnd.randint(100, 199)}")
    text = text.replace("port=43179", f"port={rnd.randint(43200, 43999)}")
    text = text.replace("realtime_priority: 0", f"realtime_priority: {fifo}")
    path = os.path.join(tmp, "bench.yaml")
    with open(path, "w") as f:
        f.write(text)
    return path


def run_bench(
    tmp: str, seconds: float, lead_s: float | None, fifo: int
) -> tuple[str, str, str, dict]:
    cfg = _config(tmp, fifo)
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
        run = subprocess.run(
            [
                *(sys.executable, "-m", "regenctl.cli", "run", "--config", cfg),
                *("--duration", str(seconds), "--telemetry", tel, "--json"),
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
    finally:
        plant.send_signal(signal.SIGINT)
        plant.wait(timeout=20)
        log.close()
    if run.returncode != 0:
        sys.exit(f"regenctl run failed:\n{run.stderr[-3000:]}")
    return record, record.replace(".csv", ".serial.csv"), tel, json.loads(run.stdout)


def analyse(record: str, requests: str, tel: str) -> None:
    rec, req, t = _csv(record), _csv(requests), _csv(tel)
    # frames by their values at the CAN resolution (0.001 m/s^2)
    by_value: dict[tuple[int, int], int] = {}
    for j, (sa, ba) in enumerate(zip(rec["seat_acc_mps2"], rec["base_acc_mps2"], strict=True)):
        by_value.setdefault((round(sa * 1000), round(ba * 1000)), j)
    rx = req["rx_mono_s"]
    pub = rec["pub_mono_s"]
    total, wait, work, older, unmatched = [], [], [], 0, 0
    for d, sa, ba in zip(t["t_s"], t["seat_acc_mps2"], t["base_acc_mps2"], strict=True):
        j = by_value.get((round(sa * 1000), round(ba * 1000)))
        i = bisect.bisect_left(rx, d)
        if j is None or i >= len(rx) or pub[j] > d:
            unmatched += 1
            continue
        if d - pub[j] > 0.005:  # the cycle read frames published for an earlier deadline
            older += 1
            continue
        total.append(rx[i] - pub[j])
        wait.append(d - pub[j])
        work.append(rx[i] - d)
    n = len(t["t_s"])
    print(
        f"cycles {n}: {len(total)} found the newest frames, {older} an older set, "
        f"{unmatched} not matched"
    )
    print(_fmt("frames sent -> command at the plant (bound)", total))
    print(_fmt("  of which: frames sent -> daemon's deadline", wait))
    print(_fmt("  of which: deadline -> command at the plant", work))
    read = [r * 1e-6 for r in t["read_us"]]
    comp = [c * 1e-6 for c in t["compute_us"]]
    print(_fmt("daemon read (drain CAN, decode)", read))
    print(_fmt("daemon compute (estimate, law, map)", comp))
    wake = [(w - p) for w, p in zip(rec["wake_mono_s"], rec["pub_mono_s"], strict=True)]
    print(_fmt("plant: wake-up -> frames sent", [-x for x in wake]))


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
    args = ap.parse_args()
    tmp = args.keep or tempfile.mkdtemp(prefix="regenctl-hil-")
    os.makedirs(tmp, exist_ok=True)
    record, requests, tel, summary = run_bench(tmp, args.seconds, args.lead_s, args.fifo)
    print(
        f"bench: {args.seconds:g} s, SCHED_FIFO {args.fifo or 'off'}, load average "
        f"{os.getloadavg()[0]:.2f} (2 vCPU shared)"
    )
    print(
        f"daemon: cycles {summary['cycles']}, missed deadlines {summary['missed_deadlines']}, "
        f"faults {summary['faults']}"
    )
    wt = summary["timing"]["write"]
    print(
        f"daemon write (serial exchange incl. 1.74 ms line time): median {wt['p50_us']:.0f} us,"
        f" p99 {wt['p99_us']:.0f} us"
    )
    analyse(record, requests, tel)
    if not args.keep:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
