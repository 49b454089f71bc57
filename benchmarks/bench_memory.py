"""Peak memory (RSS) against run length: long runs must stay flat (issue 10).

Each point runs in a fresh child process (so the peaks do not mix) and prints the child's peak
resident set (``ru_maxrss``) after the run, with the wall time. Modes:

  simulate   what ``regenctl simulate`` does: the loop in virtual time on the simulated seat,
             the seat's 1 kHz true record streamed into the on-the-fly figures
             (``app.simulate(stream_truth=TruthAccumulator(dt))`` + ``simulation_summary``).
  kept       the same run keeping the whole true record (no ``stream_truth`` sink, what
             ``evaluate`` still does per run): the growth streaming removes, ~150 kB per s.
  evaluate   one controller's run as ``regenctl evaluate`` does it (``compare.simulate_run``
             with H1): the evaluated window streams into a WindowAccumulator.
  comparison the whole ``regenctl evaluate`` (``compare.evaluate`` of ``--controllers``, default
             the command's own list, best-fixed search included) without ``--plots``: no
             plot traces kept.
  plots      the same with ``--plots``: each controller's decimated traces kept (600 s at
             250 Hz, about 10 MB each).
  daemon     the daemon's loop (stats line and fault log on, telemetry CSV written, event log
             to a file) on a virtual clock, so a day of operation takes minutes.

Usage: .venv/bin/python benchmarks/bench_memory.py [--durations 60,600,1800]
       [--modes simulate,kept,daemon] [--day]     (--day adds a 86400 s daemon point)
       [--controllers hinf,fixed:0,...]           (the comparison and plots modes)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CHILD = r"""
import json, os, resource, sys, time
mode, duration, tmp, controllers = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[5]
from regenctl.runtime import app
from regenctl.runtime.config import load_config
cfg = load_config(os.path.join(sys.argv[4], "config", "sim.yaml"))
t0 = time.perf_counter()
if mode in ("simulate", "kept"):
    from regenctl.studies.evaluation.runs import TruthAccumulator, simulation_summary
    sink = TruthAccumulator(cfg.hal.sim.dt_s) if mode == "simulate" else None
    sim = app.simulate(cfg, duration_s=duration, stream_truth=sink)
    summary = simulation_summary(sim)
    extra = {"fw_rms_seat_acc": summary["fw_rms_seat_acc"], "cycles": summary["cycles"]}
elif mode == "evaluate":
    from regenctl.studies.evaluation import compare
    run = compare.simulate_run(cfg, cfg.hal.sim.excitation, "hinf", "hinf", duration, 5.0, h1=True)
    extra = {"fw_rms": round(run.metrics["fw_rms"], 6)}
elif mode in ("comparison", "plots"):
    from regenctl.studies.evaluation import compare, report
    names = report.parse_controllers(controllers or None)
    c = compare.evaluate(cfg, cfg.hal.sim.excitation, names, duration, traces=mode == "plots")
    extra = {"runs": len(c.runs), "best_fixed": c.best_fixed.simulations if c.best_fixed else 0}
else:
    from hal.base import VirtualClock
    from regenctl.runtime.log import configure, shutdown
    from regenctl.runtime.telemetry.writer import TelemetryWriter, replace_path
    log = configure("info", "json", os.path.join(tmp, "events.log"))
    clock = VirtualClock()
    sensors, drive = app.build_hal(cfg, clock, log=log)
    controller = app.build_controller(cfg, app.build_law(cfg))
    tel = TelemetryWriter(replace_path(cfg.telemetry, os.path.join(tmp, "t.csv")))
    loop = app.build_loop(cfg, sensors, drive, controller, clock, tel, log, realtime=True)
    res = app.execute(loop, tel, duration)
    shutdown()
    extra = {"cycles": res.cycles, "telemetry_rows": res.telemetry_rows}
wall = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
print(json.dumps({"peak_rss_mb": round(peak, 1), "wall_s": round(wall, 1), **extra}))
"""


def point(mode: str, duration: float, controllers: str = "") -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run(
            [sys.executable, "-c", CHILD, mode, str(duration), tmp, ROOT, controllers],
            capture_output=True,
            text=True,
            check=True,
            cwd=tmp,
        ).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", default="60,600,1800", help="simulated seconds, comma list")
    ap.add_argument("--modes", default="simulate,kept,evaluate,daemon")
    ap.add_argument("--day", action="store_true", help="add a 86400 s point for the daemon")
    ap.add_argument(
        "--controllers", default="", help="comparison/plots modes (default: evaluate's own)"
    )
    args = ap.parse_args()
    durations = [float(x) for x in args.durations.split(",")]
    print("| mode | simulated s | peak RSS MB | wall s | notes |")
    print("|---|---:|---:|---:|---|")
    for mode in args.modes.split(","):
        ds = durations + ([86400.0] if args.day and mode == "daemon" else [])
        for d in ds:
            r = point(mode, d, args.controllers)
            notes = ", ".join(
                f"{k}={v}" for k, v in r.items() if k not in ("peak_rss_mb", "wall_s")
            )
            print(f"| {mode} | {d:g} | {r['peak_rss_mb']:.1f} | {r['wall_s']:.1f} | {notes} |")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
