"""Wake-up lateness of the daemon beside cyclictest, in the same run: idle and with a CPU hog,
with and without SCHED_FIFO.

    .venv/bin/python benchmarks/bench_rt.py [--seconds 60] [--priority 80] [--json FILE]

Per case, three processes start together and run for ``--seconds``:

* ``regenctl run`` on the simulated seat (config/sim.yaml with ``loop.realtime_priority`` set,
  telemetry to a temporary file): the daemon as it runs, status server and notify included; its
  lateness and missed periods are read back from the telemetry (``lateness_us``, ``missed``);
* ``cyclictest`` (Debian's rt-tests) at the same interval (10 ms), the same grid phase
  (``--secaligned`` at the daemon's ``loop.phase_offset_s``) and priority: this machine's floor;
* in the ``hog`` cases, ``stress-ng --cpu N`` on every core at normal priority (a python busy
  loop per core when stress-ng is missing).

Printed per case: p50 / p99 / p99.9 / max lateness (us) and missed periods of both, the ratios
daemon / cyclictest, and how many of the daemon's misses coincide (within 50 ms) with a stall
cyclictest saw too (over 2 ms late). cyclictest's samples carry no clock time; the one-second
boundary it aligned to is taken as the one that makes the most stalls coincide, so the
coincidence count is an upper bound by at most that choice. Absolute figures on a shared VM
mean little; the ratios are the point (issue 8: daemon p99 within 1.5x of cyclictest's, no miss
of the daemon's own). Needs root (or RLIMIT_RTPRIO) for the SCHED_FIFO cases.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
INTERVAL_US = 10_000
REGENCTL = [sys.executable, "-m", "regenctl.cli"]


def percentiles(xs: list[float]) -> dict[str, float]:
    if not xs:
        return {"p50": math.nan, "p99": math.nan, "p999": math.nan, "max": math.nan}
    s = sorted(xs)

    def q(p: float) -> float:
        return s[min(len(s) - 1, math.ceil(p * len(s)) - 1)]

    return {"p50": q(0.5), "p99": q(0.99), "p999": q(0.999), "max": s[-1]}


def hog(seconds: float) -> list[subprocess.Popen]:
    n = os.cpu_count() or 1
    if shutil.which("stress-ng"):
        cmd = ["stress-ng", "--cpu", str(n), "--timeout", f"{int(seconds) + 10}s", "--quiet"]
        return [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    busy = "import time\nt=time.time()+%f\nwhile time.time()<t: pass" % (seconds + 10)
    return [subprocess.Popen([sys.executable, "-c", busy]) for _ in range(n)]


def run_case(tmp: Path, seconds: float, fifo: bool, with_hog: bool, prio: int) -> dict:
    cfg = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    cfg.setdefault("loop", {})["realtime_priority"] = prio if fifo else 0
    cfg["daemon"] = {"status_socket": str(tmp / "status.sock")}
    cfg.setdefault("logging", {})["level"] = "warning"
    phase_us = round(cfg["loop"].get("phase_offset_s", 0.0007) * 1e6)
    cpath = tmp / "bench.yaml"
    cpath.write_text(yaml.safe_dump(cfg))
    tel = tmp / "t.csv"
    loops = int(seconds * 1e6 / INTERVAL_US)
    ct_cmd = ["cyclictest", "-t1", "-i", str(INTERVAL_US), "-l", str(loops), "-m", "-v"]
    ct_cmd += ["--secaligned", str(phase_us)]
    ct_cmd += ["--policy=fifo", "-p", str(prio)] if fifo else ["--policy=other", "-p", "0"]
    hogs = hog(seconds) if with_hog else []
    try:
        time.sleep(0.5 if hogs else 0.0)
        tail = ["--telemetry", str(tel), "--json"]
        daemon = subprocess.Popen(
            [*REGENCTL, "run", "--config", str(cpath), "--duration", f"{seconds + 2.0}", *tail],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        time.sleep(2.0)  # the daemon's start-up (imports, plant warm-up) outside the window
        t_launch = time.monotonic()
        ct = subprocess.run(ct_cmd, capture_output=True, text=True, timeout=seconds + 60)
        out, _ = daemon.communicate(timeout=seconds + 60)
    finally:
        for h in hogs:
            h.terminate()
            h.wait()
    ct_lat = []
    for line in ct.stdout.splitlines():
        parts = line.split(":")
        if len(parts) == 3 and parts[0].strip() == "0":
            ct_lat.append(float(parts[2]))
    with open(tel, newline="") as f:
        rows = list(csv.DictReader(f))
    # the daemon's rows inside cyclictest's window (whole seconds after launch)
    t_rows = [float(r["t_s"]) for r in rows]
    lo = math.ceil(t_launch)
    hi = lo + seconds
    sel = [r for r, t in zip(rows, t_rows, strict=True) if lo <= t < hi + 1.0]
    d_lat = [float(r["lateness_us"]) for r in sel]
    d_missed_at = [float(r["t_s"]) for r in sel if int(r["missed"]) > 0]
    d_missed = sum(int(r["missed"]) for r in sel)
    ct_missed = sum(int(x // INTERVAL_US) for x in ct_lat)
    # coincidence: cyclictest's sample k woke at base + k * 10 ms + phase; base unknown by <= 1 s
    best = (0, lo)
    for base in (lo - 1, lo, lo + 1, lo + 2):
        stalls = [
            base + k * INTERVAL_US / 1e6 + phase_us / 1e6 for k, x in enumerate(ct_lat) if x > 2000
        ]
        n = sum(1 for t in d_missed_at if any(abs(t - s) < 0.05 for s in stalls))
        best = max(best, (n, base))
    return {
        "case": f"{'hog' if with_hog else 'idle'} "
        + (f"SCHED_FIFO {prio}" if fifo else "SCHED_OTHER"),
        "seconds": seconds,
        "daemon": {**percentiles(d_lat), "missed": d_missed, "cycles": len(sel)},
        "cyclictest": {**percentiles(ct_lat), "missed": ct_missed, "cycles": len(ct_lat)},
        "daemon_miss_events": len(d_missed_at),
        "daemon_miss_events_seen_by_cyclictest": best[0],
        "daemon_summary": json.loads(out.strip().splitlines()[-1]) if out.strip() else None,
    }


def ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.inf


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="length of each case, s")
    p.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority of both")
    p.add_argument("--json", metavar="FILE", default=None, help="also write the results here")
    p.add_argument("--cases", default="idle-other,idle-fifo,hog-other,hog-fifo")
    args = p.parse_args(argv)
    if shutil.which("cyclictest") is None:
        print("error: cyclictest missing: apt-get install rt-tests", file=sys.stderr)
        return 2
    results = []
    for case in args.cases.split(","):
        load, pol = case.split("-")
        with tempfile.TemporaryDirectory(prefix="bench-rt-") as tmp:
            r = run_case(Path(tmp), args.seconds, pol == "fifo", load == "hog", args.priority)
        results.append(r)
        d, c = r["daemon"], r["cyclictest"]
        print(
            f"{r['case']:<22} {'':>10} {'p50':>9} {'p99':>9} {'p99.9':>9} {'max':>9} {'missed':>7}"
        )
        for name, x in (("daemon", d), ("cyclictest", c)):
            print(
                f"{'':<22} {name:>10} {x['p50']:9.1f} {x['p99']:9.1f} {x['p999']:9.1f} "
                f"{x['max']:9.1f} {x['missed']:7d}"
            )
        print(
            f"{'':<22} {'ratio':>10} {ratio(d['p50'], c['p50']):9.2f} "
            f"{ratio(d['p99'], c['p99']):9.2f} {ratio(d['p999'], c['p999']):9.2f} "
            f"{ratio(d['max'], c['max']):9.2f}   daemon miss events {r['daemon_miss_events']}, "
            f"also stalls for cyclictest {r['daemon_miss_events_seen_by_cyclictest']}",
            flush=True,
        )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
