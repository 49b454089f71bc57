"""How much faster than real time the simulated seat runs (one core, 1 kHz internal step).

Prints, for each plant: the first-call cost of the kernels (numba compile, or loading them from
the cache), the bare kernel advancing large blocks, and the whole seat through
``SimulatedSeat.read()`` at 100 Hz (10 internal steps per read, sensors on), alone and with a
``command_angle()`` per cycle as in the closed loop; then the bare kernel with each friction model
(``hal.sim.params.FrictionParams``: Coulomb, Dahl 2 mm, LuGre with bristle damping and Stribeck).
Each figure is given on the wall clock and in CPU time of this process (``time.process_time``:
on a loaded machine the CPU figure is the one to compare). Figures only; nothing is asserted.

    .venv/bin/python benchmarks/bench_plant.py [--seconds 60] [--repeat 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from hal.base import VirtualClock
from hal.sim.excitation import SineExcitation, SineParams
from hal.sim.params import SimSeatParams
from hal.sim.plant import N_OUT, kernel_for, new_state, pack_params
from hal.sim.seat import SimulatedSeat


def bench_kernel(params: SimSeatParams, sim_seconds: float, block: int) -> tuple[float, float]:
    """Real-time factor of the bare kernel advancing ``block`` steps per call: (wall, CPU)."""
    kernel = kernel_for(params.plant)
    p = pack_params(params)
    state = new_state(params)
    t = np.arange(block) * params.dt_s
    w = 2 * np.pi * 1.5
    zv, vv, av = 0.02 * np.sin(w * t), 0.02 * w * np.cos(w * t), -0.02 * w * w * np.sin(w * t)
    out = np.empty((block, N_OUT))
    calls = max(1, round(sim_seconds / (block * params.dt_s)))
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(calls):
        kernel(block, state, p, zv, vv, av, 0, out, 0)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim = calls * block * params.dt_s
    return sim / wall, sim / max(cpu, 1e-9)


def bench_seat(
    params: SimSeatParams, sim_seconds: float, command: bool
) -> tuple[float, float, float]:
    """(wall us per cycle, real-time factor, CPU us per cycle) of read() [+ command_angle()]
    at 100 Hz."""
    clock = VirtualClock()
    seat = SimulatedSeat(params, SineExcitation(SineParams(amplitude_m=0.02), params.dt_s), clock)
    seat.open()
    cycles = round(sim_seconds / 0.01)
    for _ in range(200):  # warm the caches
        clock.advance(0.01)
        seat.read()
    t0, c0 = time.perf_counter(), time.process_time()
    if command:
        for k in range(cycles):
            clock.advance(0.01)
            seat.read()
            seat.command_angle(100.0 if k & 64 else 0.0)
    else:
        for _ in range(cycles):
            clock.advance(0.01)
            seat.read()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return wall / cycles * 1e6, cycles * 0.01 / wall, cpu / cycles * 1e6


_COLD = """
import time
t0 = time.perf_counter()
from hal.base import VirtualClock
from hal.sim.excitation import SineExcitation, SineParams
from hal.sim.params import SimSeatParams
from hal.sim.seat import SimulatedSeat
t1 = time.perf_counter()
for plant in ("integrated", "simplified"):
    p = SimSeatParams(plant=plant)
    clock = VirtualClock()
    seat = SimulatedSeat(p, SineExcitation(SineParams(), p.dt_s), clock)
    seat.open()
    clock.advance(0.01)
    seat.read()
print(f"{t1 - t0:.2f} {time.perf_counter() - t1:.2f}")
"""


def cold_compile_s() -> tuple[float, float]:
    """(import s, compile s) of a fresh process with an empty numba cache."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
        res = subprocess.run(
            [sys.executable, "-c", _COLD], env=env, capture_output=True, text=True, check=True
        )
    imp, comp = res.stdout.split()
    return float(imp), float(comp)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per figure")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure (best is printed)")
    args = ap.parse_args()

    imp, comp = cold_compile_s()
    print(
        f"cold start (empty numba cache): import {imp:.2f} s, compile both plants and the "
        f"sensor kernel {comp:.2f} s (excluded from the figures below)"
    )

    for plant in ("integrated", "simplified"):
        params = dataclasses.replace(SimSeatParams(), plant=plant)
        t0 = time.perf_counter()
        bench_kernel(params, 0.01, 10)
        clock = VirtualClock()
        seat = SimulatedSeat(params, SineExcitation(SineParams(), params.dt_s), clock)
        seat.open()
        clock.advance(0.01)
        seat.read()
        first = time.perf_counter() - t0
        print(f"[{plant}] first call in this process (numba cache load): {first:.2f} s")

        for block in (10, 1000, 100_000):
            runs = [bench_kernel(params, 4 * args.seconds, block) for _ in range(args.repeat)]
            rt, rt_cpu = max(r[0] for r in runs), max(r[1] for r in runs)
            print(
                f"[{plant}] bare kernel, {block:>6} steps/call: {rt:10.0f} x real time "
                f"({1e6 / rt:.0f} ns/step wall, {1e6 / rt_cpu:.0f} ns/step CPU)"
            )
        for command in (False, True):
            runs = [bench_seat(params, args.seconds, command) for _ in range(args.repeat)]
            us, rt, cpu = min(r[0] for r in runs), max(r[1] for r in runs), min(r[2] for r in runs)
            what = "read()+command_angle()" if command else "read()               "
            print(
                f"[{plant}] SimulatedSeat {what} at 100 Hz, 10 steps/read: "
                f"{us:6.2f} us/cycle ({cpu:.2f} CPU), {rt:7.0f} x real time"
            )
        for name, friction in _friction_models():
            section = dataclasses.replace(getattr(params, plant), friction=friction)
            fp = dataclasses.replace(params, **{plant: section})
            runs = [bench_kernel(fp, 4 * args.seconds, 1000) for _ in range(args.repeat)]
            rt, rt_cpu = max(r[0] for r in runs), max(r[1] for r in runs)
            print(
                f"[{plant}] bare kernel, 1000 steps/call, friction {name:<24}: {rt:8.0f} x real "
                f"time ({1e6 / rt:.0f} ns/step wall, {1e6 / rt_cpu:.0f} ns/step CPU)"
            )


def _friction_models() -> list[tuple[str, object]]:
    """The friction models to time (none before hal.sim had them: the before/after run)."""
    try:
        from hal.sim.params import FrictionParams
    except ImportError:
        return []
    return [
        ("coulomb", FrictionParams()),
        ("dahl 2 mm", FrictionParams(model="dahl", presliding_m=0.002)),
        (
            "lugre 2 mm, sigma1, Stribeck",
            FrictionParams(
                model="lugre",
                presliding_m=0.002,
                bristle_damping_nspm=500.0,
                viscous_nspm=20.0,
                static_n=80.0,
                stribeck_mps=0.01,
            ),
        ),
    ]


if __name__ == "__main__":
    main()
