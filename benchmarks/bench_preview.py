"""Preview benchmark: the best law's share of the comfort bound's gain against preview time and
preview noise (docs/preview.md), and what a stale preview channel costs.

Every cell is one closed-loop simulation of the standard random scenario (seed 2, 60 s after
5 s of settling, the default rheostat at 1500 deg/s) with the simulated seat's preview channel
(``hal.sim.preview``) at the given lead and noise, scored as ``regenctl evaluate`` scores it
(seat FW-RMS, a_w). The share is (best fixed - law) / (best fixed - bound) in a_w
(:func:`regenctl.studies.bound.optimum.captured_pct`, as ``regenctl evaluate --bound``); the best
fixed resistance and the bound of each plant are the figures of docs/friction.md ("The bound on
the frictionless and the Dahl 2 mm plants"), reused rather than recomputed (a bound takes 15 to
35 minutes here): the commands given there produce them again.

Sections (any of them, in this order):

1. ``lead``: the share against preview time (0 = no preview channel: the plan law the preview
   law falls back to, and the row-tuned plan law, the best law without preview).
2. ``noise``: the share against the preview's white noise at one lead.
3. ``stale``: the preview channel frozen all run (``hal.sim.faults.preview: freeze``), dropping
   half its samples, NaN from the middle of the run on (the law falls back to plan), and
   absent, against the plan law without preview.

The preview law gets the row's fallback horizon and tau, and on the friction row its Coulomb
term (:data:`ROW_KEYS`).

Every cell is computed once (a cell shared by two tables is reused) by ``--jobs`` processes.

Usage: .venv/bin/python benchmarks/bench_preview.py [lead] [noise] [stale] [--rows 0,1,2]
       [--law SPEC] [--leads 0.05,0.1,0.2,0.4] [--noise-lead 0.2] [--noises 0.01,0.03,0.09]
       [--smooths 5] [--noise-rows 1,2] [--jobs 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_laws import TUNED, row_config

from hal.sim.params import ChannelFaultParams, FrictionParams, PreviewParams
from regenctl.runtime.config import Config
from regenctl.studies.bound.optimum import captured_pct

#: The evaluated window: 60 s after 5 s of settling (the bound's and docs/friction.md's).
DURATION_S = 60.0
SETTLE_S = 5.0

#: The rows: (label, plant, f0 N, friction model, the row-tuned plan law of bench_laws or None,
#: best fixed a_w, bound a_w (m/s^2), where the two figures come from).
ROWS = (
    (
        "simplified, f0 = 0",
        "simplified",
        0.0,
        "coulomb",
        TUNED["simplified, f0 = 0"],
        0.4934,
        0.3635,
        "docs/friction.md (and docs/evaluation.md, row 1)",
    ),
    (
        "integrated, f0 = 0",
        "integrated",
        0.0,
        "coulomb",
        TUNED["integrated, f0 = 0"],
        0.4778,
        0.3359,
        "docs/friction.md (and docs/evaluation.md, row 2)",
    ),
    (
        "integrated, Dahl 2 mm",
        "integrated",
        60.0,
        "dahl",
        None,
        0.6388,
        0.5675,
        "docs/friction.md, the bound on the Dahl 2 mm plant",
    ),
)


def seat_config(
    row: int, lead_s: float | None, noise: float = 0.0, fault: str = "none", start_s: float = 0.0
) -> Config:
    """The row's config with the preview channel at ``lead_s`` (None: off) and ``noise``, its
    fault ``fault`` (``hal.sim.faults.preview``) from ``start_s`` on the plant clock."""
    _, plant, f0, model, *_ = ROWS[row]
    cfg = row_config(plant, f0, 1500.0)
    sim = cfg.hal.sim
    if model != "coulomb":
        fr = FrictionParams(model=model, presliding_m=0.002)
        sim = dataclasses.replace(
            sim,
            integrated=dataclasses.replace(sim.integrated, friction=fr),
            simplified=dataclasses.replace(sim.simplified, friction=fr),
        )
    if lead_s is not None:
        sim = dataclasses.replace(
            sim, preview=PreviewParams(enabled=True, lead_s=lead_s, noise_std_mps=noise)
        )
        if fault != "none":
            f = ChannelFaultParams(mode=fault, dropout_rate=0.5, start_s=start_s)
            sim = dataclasses.replace(sim, faults=dataclasses.replace(sim.faults, preview=f))
    return dataclasses.replace(cfg, hal=cfg.hal.with_section("sim", sim))


#: A cell: (row, lead s or None, noise m/s, fault, fault start s, law form).
Cell = tuple[int, "float | None", float, str, float, str]


def aw(cell: Cell) -> float:
    """Seat FW-RMS (m/s^2) of the cell's law on its seat, the standard road, 60 s after 5 s."""
    from hal.sim.excitation import parse_scenario
    from regenctl.studies.evaluation import compare

    row, lead, noise, fault, start, spec = cell
    cfg = seat_config(row, lead, noise, fault, start)
    exc = parse_scenario(compare.STANDARD_RANDOM_SCENARIO)
    c = compare.evaluate(cfg, exc, [spec], DURATION_S, settle_s=SETTLE_S, traces=False)
    return float(c.runs[spec].metrics["fw_rms"])


class Cells:
    """Every cell the tables ask for, computed once, ``jobs`` at a time."""

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs
        self.done: dict[Cell, float] = {}

    def compute(self, cells: list[Cell]) -> None:
        todo = list(dict.fromkeys(c for c in cells if c not in self.done))
        if self.jobs > 1 and len(todo) > 1:
            with ProcessPoolExecutor(self.jobs) as pool:
                self.done.update(zip(todo, pool.map(aw, todo), strict=True))
        else:
            self.done.update((c, aw(c)) for c in todo)

    def __getitem__(self, cell: Cell) -> float:
        if cell not in self.done:
            self.compute([cell])
        return self.done[cell]


def share(row: int, a: float) -> float:
    """Share of the bound's gain over best fixed, % (100 = the bound, 0 = best fixed)."""
    return captured_pct(a, ROWS[row][5], ROWS[row][6])


def cell(row: int, a: float) -> str:
    return f"{a:.4f} ({share(row, a):.0f} %)"


#: What the preview law is given on each row, besides its form's own keys: the fallback's
#: horizon and tau of the row-tuned plan law (the integrated plant's are not the defaults,
#: which are the simplified plant's), the Coulomb friction term on a friction row (as
#: ``plan:friction=60``).
ROW_KEYS = ({}, {"horizon": "13", "tau": "0.2086"}, {"friction": "60"})


def law_for(row: int, spec: str, **more: str) -> str:
    """The preview law form ``spec`` for the row (:data:`ROW_KEYS`, then ``more``)."""
    name, _, rest = spec.partition(":")
    keys = dict(kv.split("=", 1) for kv in rest.split(",") if kv)
    for k, v in {**ROW_KEYS[row], **more}.items():
        keys.setdefault(k, v)
    return name + (":" + ",".join(f"{k}={v}" for k, v in keys.items()) if keys else "")


def lead_cells(rows: list[int], spec: str, leads: list[float]) -> list[Cell]:
    out: list[Cell] = []
    for row in rows:
        tuned = ROWS[row][4]
        if tuned:
            out.append((row, None, 0.0, "none", 0.0, tuned))
        law = law_for(row, spec)
        out.append((row, None, 0.0, "none", 0.0, law))
        out += [(row, t, 0.0, "none", 0.0, law) for t in leads]
    return out


def lead_table(cells: Cells, rows: list[int], spec: str, leads: list[float]) -> None:
    print(f"1. share of the bound's gain against preview time ({spec}; a_w m/s^2 (share))\n")
    head = "| row | best fixed | bound | plan, tuned (no preview) | 0 s (fallback) | "
    head += " | ".join(f"{t:g} s" for t in leads) + " |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for row in rows:
        label, *_, tuned, best, bound, _ = ROWS[row]
        law = law_for(row, spec)
        out = [f"{best:.4f}", f"{bound:.4f}"]
        out.append(cell(row, cells[(row, None, 0.0, "none", 0.0, tuned)]) if tuned else "-")
        out.append(cell(row, cells[(row, None, 0.0, "none", 0.0, law)]))
        for t in leads:
            out.append(cell(row, cells[(row, t, 0.0, "none", 0.0, law)]))
        print(f"| {label} | " + " | ".join(out) + " |", flush=True)


def noise_cells(
    rows: list[int], spec: str, lead: float, noises: list[float], smooths: list[int]
) -> list[Cell]:
    return [
        (row, lead, n, "none", 0.0, law_for(row, spec, smooth=str(k)))
        for row in rows
        for k in smooths
        for n in (0.0, *noises)
    ]


def noise_table(
    cells: Cells, rows: list[int], spec: str, lead: float, noises: list[float], smooths: list[int]
) -> None:
    print(f"\n2. share against the preview's white noise at {lead:g} s ({spec})\n")
    head = "| row | smooth | no noise | " + " | ".join(f"{n:g} m/s" for n in noises) + " |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for row in rows:
        for k in smooths:
            law = law_for(row, spec, smooth=str(k))
            out = [cell(row, cells[(row, lead, n, "none", 0.0, law)]) for n in (0.0, *noises)]
            print(f"| {ROWS[row][0]} | {k} | " + " | ".join(out) + " |", flush=True)


#: Where the NaN fault of the stale table starts, s on the plant clock (the middle of the
#: evaluated window: 5 s of settling, 30 s with the preview, 30 s without).
NAN_FROM_S = SETTLE_S + 0.5 * DURATION_S


def stale_cells(rows: list[int], spec: str, lead: float) -> list[Cell]:
    out: list[Cell] = []
    for row in rows:
        law = law_for(row, spec)
        out += [
            (row, None, 0.0, "none", 0.0, law),
            (row, lead, 0.0, "freeze", 0.0, law),
            (row, lead, 0.0, "dropout", 0.0, law),
            (row, lead, 0.0, "nan", NAN_FROM_S, law),
            (row, lead, 0.0, "none", 0.0, law),
        ]
    return out


def stale_table(cells: Cells, rows: list[int], spec: str, lead: float) -> None:
    print(f"\n3. a stale preview channel at {lead:g} s ({spec}) against no preview\n")
    print(
        "| row | no preview channel | frozen all run | half the samples dropped | "
        f"NaN from {NAN_FROM_S:g} s | healthy all run |"
    )
    print("|---|---|---|---|---|---|")
    for row in rows:
        law = law_for(row, spec)
        out = [
            cell(row, cells[(row, None, 0.0, "none", 0.0, law)]),
            cell(row, cells[(row, lead, 0.0, "freeze", 0.0, law)]),
            cell(row, cells[(row, lead, 0.0, "dropout", 0.0, law)]),
            cell(row, cells[(row, lead, 0.0, "nan", NAN_FROM_S, law)]),
            cell(row, cells[(row, lead, 0.0, "none", 0.0, law)]),
        ]
        print(f"| {ROWS[row][0]} | " + " | ".join(out) + " |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sections", nargs="*", choices=("lead", "noise", "stale"), default=["lead"])
    ap.add_argument("--rows", default="0,1,2", help="row indices of ROWS")
    ap.add_argument("--law", default="preview", help="the preview law's form")
    ap.add_argument("--leads", default="0.05,0.1,0.2,0.4")
    ap.add_argument("--noise-lead", type=float, default=0.2)
    ap.add_argument("--noises", default="0.01,0.03,0.09")
    ap.add_argument("--smooths", default="5", help="the law's smooth values in the noise table")
    ap.add_argument("--noise-rows", default="1,2", help="rows of the noise and stale tables")
    ap.add_argument("--jobs", type=int, default=1, help="processes computing the cells")
    args = ap.parse_args()
    rows = [int(r) for r in args.rows.split(",")]
    nrows = [int(r) for r in args.noise_rows.split(",")]
    leads = [float(x) for x in args.leads.split(",")]
    noises = [float(x) for x in args.noises.split(",")]
    smooths = [int(x) for x in args.smooths.split(",")]
    t0 = time.perf_counter()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores, jobs {args.jobs}\n")
    cells = Cells(args.jobs)
    todo: list[Cell] = []
    if "lead" in args.sections:
        todo += lead_cells(rows, args.law, leads)
    if "noise" in args.sections:
        todo += noise_cells(nrows, args.law, args.noise_lead, noises, smooths)
    if "stale" in args.sections:
        todo += stale_cells(nrows, args.law, args.noise_lead)
    cells.compute(todo)
    if "lead" in args.sections:
        lead_table(cells, rows, args.law, leads)
    if "noise" in args.sections:
        noise_table(cells, nrows, args.law, args.noise_lead, noises, smooths)
    if "stale" in args.sections:
        stale_table(cells, nrows, args.law, args.noise_lead)
    for label, *_, source in (ROWS[r] for r in sorted({*rows, *nrows})):
        print(f"- {label}: best fixed and bound from {source}")
    print(f"{len(cells.done)} cells, wall time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
