"""Preview benchmark: the best law's share of the comfort bound's gain against preview time and
preview noise (docs/preview.md), and what a stale preview channel costs.

Every cell is one closed-loop simulation of the standard random scenario (seed 2, 60 s after
5 s of settling, the default rheostat at 1500 deg/s) with the simulated seat's preview channel
(``hal.sim.preview``) at the given lead and noise, scored as ``regenctl evaluate`` scores it
(seat FW-RMS, a_w). The share is (best fixed - law) / (best fixed - bound) in a_w; the best
fixed resistance and the bound of each plant are the figures of docs/evaluation.md (frictionless
rows, "The laws on three plants") and docs/evaluation.md "The bound with pre-sliding friction"
(Dahl 2 mm), reused rather than recomputed (a bound takes 5 to 35 minutes here):
``regenctl bound --plant P [--no-friction]`` gives them again.

Sections (any of them, in this order):

1. ``lead``: the share against preview time (0 = no preview channel: the plan law the preview
   law falls back to, and the row-tuned plan law, the best law without preview).
2. ``noise``: the share against the preview's white noise at one lead.
3. ``stale``: the preview channel frozen (``hal.sim.faults.preview: freeze``), dropping half its
   samples, and absent, against the plan law without preview.

The preview law gets the row's fallback horizon and tau, and on the friction row its Coulomb
term (:data:`ROW_KEYS`).

Usage: .venv/bin/python benchmarks/bench_preview.py [lead] [noise] [stale] [--rows 0,1,2]
       [--law SPEC] [--leads 0.05,0.1,0.2,0.4] [--noise-lead 0.2] [--noises 0.01,0.03,0.09]
       [--smooths 1,5]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_laws import TUNED, row_config

from hal.sim.params import ChannelFaultParams, FrictionParams, PreviewParams
from regenctl.runtime.config import Config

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
        "docs/evaluation.md, row 1",
    ),
    (
        "integrated, f0 = 0",
        "integrated",
        0.0,
        "coulomb",
        TUNED["integrated, f0 = 0"],
        0.4778,
        0.3359,
        "docs/evaluation.md, row 2",
    ),
    (
        "integrated, Dahl 2 mm",
        "integrated",
        60.0,
        "dahl",
        None,
        0.6388,
        0.5675,
        "docs/evaluation.md, the bound with pre-sliding friction",
    ),
)


def seat_config(row: int, lead_s: float | None, noise: float = 0.0, fault: str = "none") -> Config:
    """The row's config with the preview channel at ``lead_s`` (None: off) and ``noise``."""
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
            f = ChannelFaultParams(mode=fault, dropout_rate=0.5)
            sim = dataclasses.replace(sim, faults=dataclasses.replace(sim.faults, preview=f))
    return dataclasses.replace(cfg, hal=cfg.hal.with_section("sim", sim))


def aw(cfg: Config, spec: str) -> float:
    """Seat FW-RMS (m/s^2) of ``spec`` on ``cfg``'s seat, the standard road, 60 s after 5 s."""
    from hal.sim.excitation import parse_scenario
    from regenctl.studies.evaluation import compare

    exc = parse_scenario(compare.STANDARD_RANDOM_SCENARIO)
    c = compare.evaluate(cfg, exc, [spec], 60.0, settle_s=5.0)
    return float(c.runs[spec].metrics["fw_rms"])


def share(row: int, a: float) -> float:
    """Share of the bound's gain, %."""
    best, bound = ROWS[row][5], ROWS[row][6]
    return 100.0 * (best - a) / (best - bound)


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


def lead_table(rows: list[int], spec: str, leads: list[float]) -> None:
    print(f"1. share of the bound's gain against preview time ({spec}; a_w m/s^2 (share))\n")
    head = "| row | best fixed | bound | plan, tuned (no preview) | 0 s (fallback) | "
    head += " | ".join(f"{t:g} s" for t in leads) + " |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for row in rows:
        label, *_, tuned, best, bound, _ = ROWS[row]
        law = law_for(row, spec)
        cells = [f"{best:.4f}", f"{bound:.4f}"]
        cells.append(cell(row, aw(seat_config(row, None), tuned)) if tuned else "-")
        cells.append(cell(row, aw(seat_config(row, None), law)))
        for t in leads:
            cells.append(cell(row, aw(seat_config(row, t), law)))
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)


def noise_table(
    rows: list[int], spec: str, lead: float, noises: list[float], smooths: list[int]
) -> None:
    print(f"\n2. share against the preview's white noise at {lead:g} s ({spec})\n")
    head = "| row | smooth | no noise | " + " | ".join(f"{n:g} m/s" for n in noises) + " |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for row in rows:
        for k in smooths:
            law = law_for(row, spec, smooth=str(k))
            cells = [cell(row, aw(seat_config(row, lead, n), law)) for n in (0.0, *noises)]
            print(f"| {ROWS[row][0]} | {k} | " + " | ".join(cells) + " |", flush=True)


def stale_table(rows: list[int], spec: str, lead: float) -> None:
    print(f"\n3. a stale preview channel at {lead:g} s ({spec}) against no preview\n")
    print("| row | no preview channel | frozen all run | half the samples dropped |")
    print("|---|---|---|---|")
    for row in rows:
        law = law_for(row, spec)
        cells = [
            cell(row, aw(seat_config(row, None), law)),
            cell(row, aw(seat_config(row, lead, fault="freeze"), law)),
            cell(row, aw(seat_config(row, lead, fault="dropout"), law)),
        ]
        print(f"| {ROWS[row][0]} | " + " | ".join(cells) + " |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sections", nargs="*", choices=("lead", "noise", "stale"), default=["lead"])
    ap.add_argument("--rows", default="0,1,2", help="row indices of ROWS")
    ap.add_argument("--law", default="preview", help="the preview law's form")
    ap.add_argument("--leads", default="0.05,0.1,0.2,0.4")
    ap.add_argument("--noise-lead", type=float, default=0.2)
    ap.add_argument("--noises", default="0.01,0.03,0.09")
    ap.add_argument("--smooths", default="1,5", help="the law's smooth values in the noise table")
    args = ap.parse_args()
    rows = [int(r) for r in args.rows.split(",")]
    t0 = time.perf_counter()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores\n")
    if "lead" in args.sections:
        lead_table(rows, args.law, [float(x) for x in args.leads.split(",")])
    if "noise" in args.sections:
        noises = [float(x) for x in args.noises.split(",")]
        smooths = [int(x) for x in args.smooths.split(",")]
        noise_table(rows, args.law, args.noise_lead, noises, smooths)
    if "stale" in args.sections:
        stale_table(rows, args.law, args.noise_lead)
    for label, *_, source in (ROWS[r] for r in rows):
        print(f"- {label}: best fixed and bound from {source}")
    print(f"wall time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
