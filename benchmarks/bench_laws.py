"""Law benchmark: per-cycle compute cost of each law, alone and inside the control cycle.

Prints figures, asserts nothing (a shared VM: compare ratios within one run). Goal: compute
p99 well under 1 ms for every law at 100 Hz.

1. The law's own call (``force`` or, for the planner, ``resistance``) on random states,
   p50 / p99 / max in microseconds, wall clock and the thread's CPU time (on a shared VM the
   wall-clock tail is other processes preempting this one: it comes in multiples of the 4 ms
   scheduler tick; the CPU time is the law's own cost).
2. The whole compute stage of the cycle (estimate + law + map) from the loop's own timing, in
   virtual time on the integrated plant (the standard random scenario), p50 / p99 / max.

   The preview laws get a preview every call (lead ``PREVIEW_LEAD_S``), so the figures are of
   the preview path (without a preview the law is the plan law, and costs what it costs).

3. ``table``: the comparison table of docs/evaluation.md ("Laws beyond the paper"): three
   plants (simplified without friction, integrated without friction, integrated with 60 N) at
   the default rheostat (1500 deg/s) and the slow one (600 deg/s), on the standard random
   scenario (seed 2, 60 s after 5 s): best fixed, the paper's H-infinity, the new laws with
   their defaults, and the plan law with the parameters ``regenctl tune`` found for that row.

4. ``tune``: the row-tuned plan laws of the table (``TUNED``), found again (about 2 minutes
   per row on 2 cores).

5. ``kernel``: the planning laws (``plan``, ``preview``, with and without friction) with their
   compiled trajectory cost and trajectories (``regenctl.runtime.control._planner``) against the
   same law on the numpy form of both (what runs where the kernel is not built), interleaved
   call by call in one run so that the ratio holds on a VM whose speed drifts; the same
   decisions checked (every call's resistance equal to 1e-9 Ohm). Beside them the VM's speed
   now: ``sum(range(1000))``, 26-29 us on this VM when it runs fast and about 42 us when slow.

Usage: .venv/bin/python benchmarks/bench_laws.py [cost] [table] [tune] [kernel] [--calls N]
[--seconds S]
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import os
import time

import numpy as np

from regenctl.runtime import app
from regenctl.runtime.config import Config
from regenctl.runtime.control.laws import parse_controller

LAWS = (
    "hinf",
    "skyhook",
    "lq",
    "lq:energy=0.3",
    "plan",
    "plan:horizon=16,tau=0.2",
    "preview",
    "preview:friction=60",
)
#: The preview channel the preview laws get in the cost sections: lead 0.4 s (the longest the
#: law uses by default), so every call takes the preview path.
PREVIEW_LEAD_S = 0.4


def _stats(us: np.ndarray) -> str:
    return (
        f"p50 {np.percentile(us, 50):7.1f}  p99 {np.percentile(us, 99):7.1f}  "
        f"max {us.max():8.1f} us"
    )


def law_calls(n: int) -> None:
    from hal.base import ALL_OK, Preview, Sample

    print(f"1. law call alone, {n} calls on random states")
    rng = np.random.default_rng(0)
    states = rng.normal(0.0, [0.02, 0.2, 0.2], size=(n, 3))
    r0 = rng.uniform(0.0, 50.0, size=n)
    floor = rng.normal(0.0, 0.09, size=n)  # the preview's floor velocity, m/s
    for spec in LAWS:
        law = parse_controller(spec)
        planner = getattr(law, "plans_resistance", False)
        observes = law.observes_sample
        out = np.empty(n)
        cpu = np.empty(n)
        cmd = np.empty(n)
        gc.collect()
        gc.disable()
        try:
            for i in range(n):
                x1, x2, hd = states[i]
                if observes:  # the sample's preview, outside the timing (the loop's read)
                    pv = Preview(float(floor[i]), PREVIEW_LEAD_S)
                    law.observe(Sample(i * 0.01, x1, 0.0, 0.0, 0.0, 0.0, 50.0, ALL_OK, pv))
                c0 = time.thread_time_ns()
                t0 = time.perf_counter_ns()
                if planner:
                    cmd[i] = law.resistance(x1, x2, hd, r0[i], 7.5)
                else:
                    cmd[i] = law.force(x1, x2, hd)
                out[i] = (time.perf_counter_ns() - t0) / 1e3
                cpu[i] = (time.thread_time_ns() - c0) / 1e3
        finally:
            gc.enable()
        print(f"  {spec:<28} wall {_stats(out)}")
        print(f"  {'':<28} CPU  {_stats(cpu)}")
        unit = "Ohm" if planner else "N"
        print(f"  {'':<28} sum of the commands {cmd.sum():.6f} {unit} (compare versions)")


def in_cycle(seconds: float) -> None:
    print(f"   load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"2. compute stage of the cycle (estimate + law + map), {seconds:g} s simulated")
    from hal.sim.params import PreviewParams

    cfg = app.with_overrides(Config(), plant="integrated", seed=2)
    pv = PreviewParams(enabled=True, lead_s=PREVIEW_LEAD_S)
    cfg_pv = dataclasses.replace(
        cfg, hal=cfg.hal.with_section("sim", dataclasses.replace(cfg.hal.sim, preview=pv))
    )
    app.simulate(cfg, duration_s=1.0)  # warm up (numba compile)
    for spec in LAWS:
        c = cfg_pv if spec.startswith("preview") else cfg
        sim = app.simulate(c, duration_s=seconds, controller_spec=spec)
        d = sim.loop.timing["compute"]
        print(
            f"  {spec:<28} p50 {d['p50_us']:7.1f}  p99 {d['p99_us']:7.1f}  "
            f"max {d['max_us']:8.1f} us; {sim.loop.real_time_factor:.0f}x real time"
        )


#: The table's rows: (label, plant, friction N, rheostat deg/s).
ROWS = (
    ("simplified, f0 = 0", "simplified", 0.0, 1500.0),
    ("integrated, f0 = 0", "integrated", 0.0, 1500.0),
    ("integrated, f0 = 60 N", "integrated", 60.0, 1500.0),
    ("simplified, f0 = 0, slow", "simplified", 0.0, 600.0),
    ("integrated, f0 = 0, slow", "integrated", 0.0, 600.0),
    ("integrated, f0 = 60 N, slow", "integrated", 60.0, 600.0),
)
#: Row-tuned plan laws: what ``tune`` (section ``tune`` of this script, the same search as
#: ``regenctl tune --law plan``) found for each row.
TUNED: dict[str, str] = {
    "simplified, f0 = 0": "plan:q=731.9,rho=0.05062,horizon=11,tau=0.2641",
    "integrated, f0 = 0": "plan:q=1196.0,rho=0.09177,horizon=13,tau=0.2086",
    "integrated, f0 = 60 N": "plan:q=1056.0,rho=0.01,horizon=6,friction=60.0,tau=0.1904",
    "simplified, f0 = 0, slow": "plan:q=541.2,rho=0.1247,horizon=14,tau=0.17",
    "integrated, f0 = 0, slow": "plan:q=706.7,rho=0.04491,horizon=16,tau=0.1997",
    "integrated, f0 = 60 N, slow": "plan:q=257.0,rho=0.01245,horizon=10,friction=60.0,tau=0.1664",
}


def row_config(plant: str, f0_n: float, rate_deg_s: float) -> Config:
    """The default config with the plant, its friction and both rheostat rates replaced."""
    cfg = app.with_overrides(Config(), plant=plant, seed=2)
    sim = cfg.hal.sim
    sim = dataclasses.replace(
        sim,
        integrated=dataclasses.replace(sim.integrated, f0_n=f0_n),
        simplified=dataclasses.replace(sim.simplified, f0_n=f0_n),
        rheostat=dataclasses.replace(sim.rheostat, rate_limit_deg_s=rate_deg_s),
    )
    ctl = dataclasses.replace(
        cfg.control,
        rheostat=dataclasses.replace(cfg.control.rheostat, rate_limit_deg_s=rate_deg_s),
    )
    return dataclasses.replace(cfg, hal=cfg.hal.with_section("sim", sim), control=ctl)


def table() -> None:
    from hal.sim.excitation import parse_scenario
    from regenctl.studies.evaluation import compare

    exc = parse_scenario(compare.STANDARD_RANDOM_SCENARIO)
    print("3. standard random scenario, seat FW-RMS (m/s^2); % against best fixed\n")
    head = "| row | best fixed (Ohm) | hinf | lq | plan | plan, tuned for the row |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for label, plant, f0, rate in ROWS:
        cfg = row_config(plant, f0, rate)
        plan = "plan:friction=60" if f0 > 0 else "plan"
        laws = ["hinf", "lq", plan]
        tuned = TUNED.get(label)
        if tuned:
            laws.append(tuned)
        c = compare.evaluate(cfg, exc, [*laws, "best-fixed"], 60.0, settle_s=5.0)
        best = c.runs["best-fixed"].metrics["fw_rms"]
        cells = [f"{best:.4f} ({c.best_fixed.re_ohm:.1f})"]
        for name in laws:
            v = c.runs[name].metrics["fw_rms"]
            cells.append(f"{v:.4f} ({100 * (v - best) / best:+.1f}%)")
        if not tuned:
            cells.append("-")
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)
    for label, spec in TUNED.items():
        print(f"- {label}: `{spec}`")


def tune_rows() -> None:
    """Tune the plan law on every row (16 + 2 x 8 candidates, all cores), print the specs."""
    from hal.sim.excitation import parse_scenario
    from regenctl.studies import tune
    from regenctl.studies.evaluation import compare

    exc = [parse_scenario(compare.STANDARD_RANDOM_SCENARIO)]
    with tune.LocalExecutor() as ex:
        for label, plant, f0, rate in ROWS:
            fixed = {"friction": 60.0} if f0 > 0 else {}
            r = tune.tune(row_config(plant, f0, rate), exc, "plan", fixed=fixed, executor=ex)
            print(f"    {label!r}: {r.best.spec!r},  # {r.best.objective:.4f}", flush=True)


#: The planning laws of the ``kernel`` section.
PLANNERS = ("plan", "plan:friction=60", "preview", "preview:friction=60")


def _numpy_twin(law):
    """The same law with the numpy form of the planner's cost and trajectories."""
    from regenctl.runtime.control.planner import CondensedPlan, TrajectoryFamily

    twin = parse_controller(law.spec())
    for name in ("_cplan", "_condensed"):
        plan = getattr(twin, name, None)
        if plan is not None:
            object.__setattr__(twin, name, CondensedPlan(twin.design, plan.n, kernel=False))
    for name in ("_family", "_family_ahead"):
        fam = getattr(twin, name, None)
        if fam is not None:
            numpy_fam = TrajectoryFamily(fam._targets[:-1], fam.n, fam._switch, kernel=False)
            object.__setattr__(twin, name, numpy_fam)
    return twin


def _vm_speed_us() -> float:
    """``sum(range(1000))``, best of 5 x 2000 calls, us (the VM's speed now)."""
    import timeit

    return min(timeit.repeat("sum(range(1000))", number=2000, repeat=5)) / 2000 * 1e6


def kernel_vs_numpy(n: int) -> None:
    from hal.base import ALL_OK, Preview, Sample

    print(f"5. planners, compiled kernel against numpy, {n} calls each, interleaved")
    print(f"   VM speed: sum(range(1000)) {_vm_speed_us():.1f} us")
    rng = np.random.default_rng(0)
    states = rng.normal(0.0, [0.02, 0.2, 0.2], size=(n, 3))
    r0 = rng.uniform(0.0, 50.0, size=n)
    floor = rng.normal(0.0, 0.09, size=n)
    for spec in PLANNERS:
        fast = parse_controller(spec)
        slow = _numpy_twin(fast)
        assert fast._cplan.kernel == "compiled" and slow._cplan.kernel == "numpy"
        us = {"compiled": np.empty(n), "numpy": np.empty(n)}
        worst = 0.0
        gc.collect()
        gc.disable()
        try:
            for i in range(n):
                x1, x2, hd = states[i]
                got = {}
                for name, law in (("compiled", fast), ("numpy", slow)):
                    if law.observes_sample:
                        pv = Preview(float(floor[i]), PREVIEW_LEAD_S)
                        law.observe(Sample(i * 0.01, x1, 0.0, 0.0, 0.0, 0.0, 50.0, ALL_OK, pv))
                    c0 = time.thread_time_ns()
                    got[name] = law.resistance(x1, x2, hd, r0[i], 7.5)
                    us[name][i] = (time.thread_time_ns() - c0) / 1e3
                worst = max(worst, abs(got["compiled"] - got["numpy"]))
        finally:
            gc.enable()
        ratio = np.percentile(us["numpy"], 50) / np.percentile(us["compiled"], 50)
        print(f"  {spec:<22} compiled CPU {_stats(us['compiled'])}")
        print(f"  {'':<22} numpy    CPU {_stats(us['numpy'])}")
        print(f"  {'':<22} numpy / compiled p50 {ratio:.2f}; largest difference {worst:.2g} Ohm")
    print(f"   VM speed: sum(range(1000)) {_vm_speed_us():.1f} us")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "sections", nargs="*", choices=("cost", "table", "tune", "kernel"), default=["cost"]
    )
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    if "cost" in args.sections:
        law_calls(args.calls)
        in_cycle(args.seconds)
    if "kernel" in args.sections:
        kernel_vs_numpy(min(args.calls, 5000))
    if "tune" in args.sections:
        tune_rows()
    if "table" in args.sections:
        table()


if __name__ == "__main__":
    main()
