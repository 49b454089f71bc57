"""The comfort bound on the standard random scenario: figures and wall time.

For three plants (simplified without friction, integrated without friction, integrated with its
60 N Coulomb friction; cases 15 to 19: the integrated plant with the friction models of
docs/friction.md, Dahl at x_ps 2 and 5 mm and LuGre with the bristle damping that matches the
20 mm loops) at five rheostat motor rates (at 2 deg/Ohm: 1500 deg/s = 750 Ohm/s, the
config's default; 600 deg/s = 300 Ohm/s, the slow case and the issue's "300 Ohm/s slew";
100000 deg/s, in effect instant: 50 Ohm per 1 ms step; 2000 deg/s = 1000 Ohm/s; 150 deg/s =
75 Ohm/s, a very slow motor), prints best fixed, the bound, its gain, both starts and the wall
time of each (every cost evaluation is one forward and one adjoint pass over the 65 s record at
1 kHz). Figures only; nothing is asserted. The same numbers come from
``regenctl bound --config config/sim.yaml --plant P [--no-friction] --rate-limit R`` (for a
friction model: a config with ``hal.sim.integrated.friction`` set, as in docs/friction.md).

    .venv/bin/python benchmarks/bench_bound.py [--duration 60] [--cases all|N,N,...] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

from hal.sim.excitation import parse_scenario
from hal.sim.params import FrictionParams, SimSeatParams
from regenctl.studies.bound.optimum import BoundParams, compute_bound, sim_for
from regenctl.studies.evaluation.compare import STANDARD_RANDOM_SCENARIO, STANDARD_SEED

#: Friction of a case: none (f0 = 0), or a model at the plant's 60 N.
FRICTIONS: dict[str, FrictionParams | None] = {
    "none": None,
    "coulomb": FrictionParams(),
    "dahl-2mm": FrictionParams(model="dahl", presliding_m=0.002),
    "dahl-5mm": FrictionParams(model="dahl", presliding_m=0.005),
    "lugre-2mm-626": FrictionParams(model="lugre", presliding_m=0.002, bristle_damping_nspm=626.0),
}
#: (plant, friction, rate limit deg/s)
CASES: tuple[tuple[str, str, float], ...] = (
    ("simplified", "none", 100000.0),
    ("simplified", "none", 600.0),
    ("integrated", "none", 100000.0),
    ("integrated", "none", 600.0),
    ("integrated", "coulomb", 100000.0),
    ("integrated", "coulomb", 600.0),
    ("simplified", "none", 2000.0),
    ("integrated", "none", 2000.0),
    ("integrated", "coulomb", 2000.0),
    ("simplified", "none", 150.0),
    ("integrated", "none", 150.0),
    ("integrated", "coulomb", 150.0),
    ("simplified", "none", 1500.0),
    ("integrated", "none", 1500.0),
    ("integrated", "coulomb", 1500.0),
    ("integrated", "dahl-2mm", 1500.0),
    ("integrated", "dahl-5mm", 1500.0),
    ("integrated", "lugre-2mm-626", 1500.0),
    ("integrated", "dahl-2mm", 100000.0),
    ("integrated", "dahl-5mm", 100000.0),
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="evaluated s (after 5 s)")
    ap.add_argument("--cases", default="all", help="indices into CASES, comma-separated")
    ap.add_argument("--maxiter", type=int, default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    idx = range(len(CASES)) if args.cases == "all" else [int(c) for c in args.cases.split(",")]
    exc = parse_scenario(STANDARD_RANDOM_SCENARIO)
    params = BoundParams() if args.maxiter is None else BoundParams(maxiter=args.maxiter)
    print(f"cpus available: {len(os.sched_getaffinity(0))}; numba threads not used")
    rows = []
    for i in idx:
        plant, friction, rate = CASES[i]
        model = FRICTIONS[friction]
        sim = sim_for(
            SimSeatParams(plant=plant, seed=STANDARD_SEED),
            no_friction=model is None,
            rate_limit_deg_s=rate,
        )
        if model is not None:
            section = dataclasses.replace(getattr(sim, plant), friction=model)
            sim = dataclasses.replace(sim, **{plant: section})
        t0 = time.perf_counter()
        res = compute_bound(sim, exc, args.duration, 5.0, 0.01, params)
        wall = time.perf_counter() - t0
        d = res.to_dict()
        rows.append(d)
        cmd = (
            f"regenctl bound --config config/sim.yaml --plant {plant}"
            f"{' --no-friction' if model is None else ''} --rate-limit {rate:g}"
            f" --duration {args.duration:g}"
        )
        if args.json:
            print(json.dumps(d))
        else:
            print(f"[{i}] {cmd}{'' if model is None else f' ({friction} friction)'}")
            print("    " + res.text().replace("\n", "\n    "))
            print(f"    wall {wall:.1f} s")
    if not args.json:
        print()
        print(
            "| plant | friction | rheostat (Ohm/s) | best fixed (Ohm) | a_w best fixed |"
            " a_w bound | gain | start best-fixed | start mid-range | wall (s) |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        for d in rows:
            s = {x["name"]: x["true_aw"] for x in d["starts"]}
            print(
                f"| {d['plant']} | {d['friction']} | {d['rate_limit_ohm_s']:g} | "
                f"{d['best_fixed_ohm']:.2f} | {d['best_fixed_aw']:.4f} | {d['bound_aw']:.4f} | "
                f"{d['gain_pct']:+.1f} % | {s.get('best-fixed', float('nan')):.4f} | "
                f"{s.get('mid-range', float('nan')):.4f} | {d['wall_s']:.0f} |"
            )


if __name__ == "__main__":
    main()
