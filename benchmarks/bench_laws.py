"""Law benchmark: per-cycle compute cost of each law, alone and inside the control cycle.

Prints figures, asserts nothing (a shared VM: compare ratios within one run). Goal: compute
p99 well under 1 ms for every law at 100 Hz.

1. The law's own call (``force`` or, for the planner, ``resistance``) on random states,
   p50 / p99 / max in microseconds.
2. The whole compute stage of the cycle (estimate + law + map) from the loop's own timing, in
   virtual time on the integrated plant (the standard random scenario), p50 / p99 / max.

Usage: .venv/bin/python benchmarks/bench_laws.py [--calls N] [--seconds S]
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np

from regenctl import app
from regenctl.config import Config
from regenctl.control.laws import parse_controller

LAWS = ("hinf", "skyhook", "lq", "lq:energy=0.3", "plan", "plan:horizon=16,tau=0.2")


def _stats(us: np.ndarray) -> str:
    return (
        f"p50 {np.percentile(us, 50):7.1f}  p99 {np.percentile(us, 99):7.1f}  "
        f"max {us.max():8.1f} us"
    )


def law_calls(n: int) -> None:
    print(f"1. law call alone, {n} calls on random states")
    rng = np.random.default_rng(0)
    states = rng.normal(0.0, [0.02, 0.2, 0.2], size=(n, 3))
    r0 = rng.uniform(0.0, 50.0, size=n)
    for spec in LAWS:
        law = parse_controller(spec)
        planner = getattr(law, "plans_resistance", False)
        out = np.empty(n)
        gc.collect()
        gc.disable()
        try:
            for i in range(n):
                x1, x2, hd = states[i]
                t0 = time.perf_counter_ns()
                if planner:
                    law.resistance(x1, x2, hd, r0[i], 7.5)
                else:
                    law.force(x1, x2, hd)
                out[i] = (time.perf_counter_ns() - t0) / 1e3
        finally:
            gc.enable()
        print(f"  {spec:<28} {_stats(out)}")


def in_cycle(seconds: float) -> None:
    print(f"2. compute stage of the cycle (estimate + law + map), {seconds:g} s simulated")
    cfg = app.with_overrides(Config(), plant="integrated", seed=2)
    app.simulate(cfg, duration_s=1.0)  # warm up (numba compile)
    for spec in LAWS:
        sim = app.simulate(cfg, duration_s=seconds, controller_spec=spec)
        d = sim.loop.timing["compute"]
        print(
            f"  {spec:<28} p50 {d['p50_us']:7.1f}  p99 {d['p99_us']:7.1f}  "
            f"max {d['max_us']:8.1f} us; {sim.loop.real_time_factor:.0f}x real time"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    law_calls(args.calls)
    in_cycle(args.seconds)


if __name__ == "__main__":
    main()
