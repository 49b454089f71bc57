"""Loop benchmark: per-cycle compute cost, virtual-time speed, and wall-clock lateness.

Prints figures, asserts nothing (this is a shared VM: compare ratios within one run).

0. The loop's own cost per cycle: CPU time (``time.thread_time``, so a loaded machine
   inflates it little) of :class:`ControlLoop` around a null HAL (two alternating samples, a
   drive that does nothing), a controller that returns one constant command and a telemetry
   sink that drops the row, with every detector on (frozen sensor, tracking, overrun storm);
   then the same with the real controller (H-infinity law). Median of ``--repeats`` runs.
1. Per-cycle compute time (estimate + law + map, and the telemetry record), median / p99 / max,
   in virtual time on the integrated plant. Goal: p99 under 200 us.
2. Closed-loop real-time factor in virtual time, integrated and simplified plants.
   Goal: at least 200x real time with the integrated plant.
3. Wall-clock wake-up lateness of the 100 Hz loop on the simulated seat: telemetry off, telemetry
   on (batched writer thread), and a naive row-by-row writer thread for contrast, against
   ``cyclictest`` (Debian rt-tests) run at the same time as a baseline when installed.

Usage: .venv/bin/python benchmarks/bench_loop.py [--seconds S] [--overhead-only]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import statistics
import subprocess
import tempfile
import time

from hal.base import ALL_OK, Sample, VirtualClock, WallClock
from regenctl.runtime import app
from regenctl.runtime.config import Config, load_config
from regenctl.runtime.control.controller import Command
from regenctl.runtime.loop import ControlLoop, FaultDetection
from regenctl.runtime.telemetry.schema import COLUMNS
from regenctl.runtime.telemetry.writer import TelemetryConfig, TelemetryWriter

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _cfg() -> Config:
    return load_config(os.path.join(ROOT, "config", "sim.yaml"))


def virtual_speed(cfg: Config, plant: str, seconds: float) -> None:
    cfg = app.with_overrides(cfg, plant=plant)
    app.simulate(cfg, duration_s=1.0)  # warm up (numba compile, caches)
    with tempfile.TemporaryDirectory() as d:
        cpu0 = time.thread_time()
        sim = app.simulate(cfg, duration_s=seconds, telemetry_path=os.path.join(d, "t.csv"))
        cpu = time.thread_time() - cpu0
    r = sim.loop
    t = r.timing
    print(
        f"  {plant:<10} {seconds:.0f} s simulated in {r.wall_s:.2f} s wall: "
        f"{r.real_time_factor:.0f}x real time; cycles {r.cycles}, rows {r.telemetry_rows}; "
        f"loop thread CPU {cpu / r.cycles * 1e6:.1f} us per cycle (plant included)"
    )
    print(f"  {'':<10} per cycle (us):")
    for key, what in (
        ("read", "read (plant + sensors)"),
        ("compute", "estimate + law + map"),
        ("write", "rheostat command"),
        ("record", "telemetry record"),
    ):
        d = t[key]
        print(
            f"  {'':<12}{what:<24} p50 {d['p50_us']:7.1f}  p99 {d['p99_us']:7.1f}  "
            f"max {d['max_us']:8.1f}"
        )


class _NullSensors:
    """Two prebuilt samples in turn (values differ, so no channel looks frozen)."""

    def __init__(self) -> None:
        self._samples = (
            Sample(0.0, 0.001, 0.1, 0.2, 0.1, 1.0, 20.0, ALL_OK),
            Sample(0.0, 0.002, 0.2, 0.1, 0.2, 2.0, 20.5, ALL_OK),
        )
        self._i = 0

    def read(self) -> Sample:
        self._i ^= 1
        return self._samples[self._i]


class _NullDrive:
    def command_angle(self, angle_deg: float) -> None:
        pass


class _ConstantController:
    """Returns one prebuilt command (20 deg, as the null sensors measure)."""

    _cmd = Command(0.0, 0.0, 0.0, 1.0, 2.0, 0, 10.0, 20.0, 10.0, 1.0)

    def step(self, sample: Sample) -> Command:
        return self._cmd

    def fail_safe(self, sample: Sample | None = None) -> Command:
        return self._cmd


class _NullTelemetry:
    errors = 0
    error = None
    rows_dropped = 0

    def record(self, row: tuple) -> None:
        pass


def loop_overhead(cfg: Config, cycles: int, repeats: int) -> None:
    """CPU time per cycle of the loop alone, then with the real controller (section 0)."""
    det = FaultDetection(
        stuck_cycles=50,
        tracking_tol_deg=3.0,
        tracking_cycles=5,
        storm_window=100,
        storm_overruns=10,
    )
    for name, make in (
        ("loop alone (constant controller)", lambda: _ConstantController()),
        ("loop + controller (hinf)", lambda: app.build_controller(cfg, app.build_law(cfg))),
    ):
        per_cycle = []
        for _ in range(repeats):
            loop = ControlLoop(
                _NullSensors(),
                _NullDrive(),
                make(),
                VirtualClock(),
                cfg.period_s,
                telemetry=_NullTelemetry(),
                stats_interval_s=0.0,
                detection=det if "alone" in name else det._replace(tracking_tol_deg=0.0),
            )
            t = time.thread_time()
            res = loop.run(cycles * cfg.period_s)
            per_cycle.append((time.thread_time() - t) / res.cycles * 1e6)
        print(
            f"  {name:<34} CPU per cycle: median {statistics.median(per_cycle):6.2f} us, "
            f"min {min(per_cycle):6.2f} us ({repeats} runs of {cycles} cycles)"
        )


class NaiveWriter(TelemetryWriter):
    """Hands every row to the writer thread on its own (no batching), for contrast."""

    def record(self, row):  # type: ignore[override]
        self.rows_recorded += 1
        self._queue.put([row])


def wall_run(cfg: Config, seconds: float, mode: str, tmp: str) -> dict:
    clock = WallClock(spin_s=cfg.loop.spin_s)
    sensors, drive = app.build_hal(cfg, clock)
    controller = app.build_controller(cfg, app.build_law(cfg))
    telemetry = None
    if mode != "off":
        tcfg = TelemetryConfig(path=os.path.join(tmp, f"{mode}.csv"))
        telemetry = (NaiveWriter if mode == "naive" else TelemetryWriter)(tcfg)
    loop = ControlLoop(
        sensors,
        drive,
        controller,
        clock,
        cfg.period_s,
        telemetry=telemetry,
        phase_offset_s=cfg.loop.phase_offset_s,
        stats_interval_s=0.0,
    )
    sensors.open()
    drive.open()
    if telemetry:
        telemetry.open()
    try:
        res = loop.run(seconds)
    finally:
        if telemetry:
            telemetry.close()
        drive.close()
        sensors.close()
    lat = res.timing["lateness"]
    return {
        "mode": mode,
        "cycles": res.cycles,
        "missed": res.missed_deadlines,
        "rows": telemetry.rows_written if telemetry else None,
        **lat,
    }


def cyclictest(seconds: float) -> subprocess.Popen | None:
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    loops = int(seconds * 100)
    return subprocess.Popen(
        [exe, "-q", "-i", "10000", "-l", str(loops), "-m", "-h", "200000"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _cyclictest_report(p: subprocess.Popen) -> str:
    out, _ = p.communicate()
    hist: list[tuple[int, int]] = []
    maxv = None
    for line in out.splitlines():
        if line and line[0].isdigit():
            parts = line.split()
            us, n = int(parts[0]), int(parts[1])
            if n:
                hist.append((us, n))
        elif line.startswith("# Max Latencies"):
            maxv = line.split(":")[1].split()[0]
    total = sum(n for _, n in hist)
    if not total:
        return "cyclictest: no samples"

    def pct(q: float) -> int:
        acc = 0
        for us, n in hist:
            acc += n
            if acc >= q * total:
                return us
        return hist[-1][0]

    return (
        f"cyclictest (C, clock_nanosleep, same run): p50 {pct(0.5)} us, p99 {pct(0.99)} us, "
        f"p99.9 {pct(0.999)} us, max {maxv} us over {total} wake-ups"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0, help="wall-clock run per mode")
    ap.add_argument("--sim-seconds", type=float, default=120.0, help="virtual run length")
    ap.add_argument("--cycles", type=int, default=50000, help="cycles per overhead run")
    ap.add_argument("--repeats", type=int, default=7, help="overhead runs (median reported)")
    ap.add_argument("--overhead-only", action="store_true", help="section 0 only")
    args = ap.parse_args()
    cfg = _cfg()
    cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
    print(f"telemetry columns: {len(COLUMNS)}; loop rate {cfg.loop.rate_hz:.0f} Hz")
    print("0. the loop's own cost (null HAL, virtual clock, every detector on):")
    loop_overhead(cfg, args.cycles, args.repeats)
    if args.overhead_only:
        return
    print("1+2. virtual time (closed loop, hinf law, random road):")
    for plant in ("integrated", "simplified"):
        virtual_speed(cfg, plant, args.sim_seconds)

    print(f"3. wall clock, {args.seconds:.0f} s per mode, lateness in us:")
    with tempfile.TemporaryDirectory() as tmp:
        ct = cyclictest(3 * args.seconds)
        for mode in ("off", "batched", "naive"):
            r = wall_run(cfg, args.seconds, mode, tmp)
            print(
                f"  telemetry {r['mode']:<8} cycles {r['cycles']:>5} missed {r['missed']:>3} "
                f"rows {r['rows']!s:>5} | p50 {r['p50_us']:>8.1f} p99 {r['p99_us']:>8.1f} "
                f"p99.9 {r['p999_us']:>8.1f} max {r['max_us']:>9.1f}"
            )
        if ct is not None:
            print("  " + _cyclictest_report(ct))
        else:
            print("  cyclictest not installed (apt-get install rt-tests) - no C baseline")


if __name__ == "__main__":
    main()
