"""Controller comparison figures for docs/evaluation.md (issue 4), printed as Markdown.

Every table of docs/evaluation.md comes from one section of this script; the numbers are
deterministic (seeded excitation and sensor noise), only the wall times vary.

Sections:
  tables   Table 3 / Table 4 for the standard random scenario, the bump and the sweep, on the
           integrated and the simplified plant (hinf, fixed:0, fixed:50, best-fixed, skyhook).
  levels   why: the standard random scenario scaled x0.5 / x1 / x1.5 / x2 with the Coulomb friction
           at 60 N and at 0 N, both plants: FW-RMS and VDV of hinf against 0 Ohm, 50 Ohm and
           the best fixed resistance.
  rheostat the same with the rheostat motor's 600 deg/s limit against a near-instant one
           (1e5 deg/s), friction 60 N and 0 N.
  cabin    the standard random scenario with the cabin body mode at 2, 1.5 and 1.2 Hz, scale
           1.01 and 0.7: does a floor with more energy near the seat resonance favour hinf?
  seeds    the standard random scenario on seeds 0..4 (integrated plant): is the verdict seed-
           dependent?
  dwells   transmissibility from sine dwells (Fig. 18) for hinf, 0 Ohm, 50 Ohm; with --plots
           also the PNG.
  speed    wall time of one 60 s comparison run and of best-fixed.

Usage: .venv/bin/python benchmarks/bench_evaluate.py [SECTION ...] [--duration S]
       [--plots DIR]   (no section: all of them)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from typing import Any

from hal.sim.excitation import parse_scenario
from regenctl.runtime import app
from regenctl.runtime.config import Config, load_config
from regenctl.studies.evaluation import compare, report

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SECTIONS = ("tables", "levels", "rheostat", "cabin", "seeds", "dwells", "speed")
PLANTS = ("integrated", "simplified")
SCENARIOS = {
    "standard random": compare.STANDARD_RANDOM_SCENARIO,
    "bump": "bump",
    "sweep": "sweep",
}
PAPER_COLUMNS = {"fixed:0": "0 Ohm", "fixed:50": "50 Ohm"}


def base_config() -> Config:
    path = os.path.join(ROOT, "config", "sim.yaml")
    cfg = load_config(path if os.path.exists(path) else None)
    return app.with_overrides(cfg, seed=compare.STANDARD_SEED)


def with_friction(cfg: Config, f0_n: float) -> Config:
    """``cfg`` with the Coulomb friction f0 (N) of both plants replaced."""
    sim = cfg.hal.sim
    sim = dataclasses.replace(
        sim,
        integrated=dataclasses.replace(sim.integrated, f0_n=f0_n),
        simplified=dataclasses.replace(sim.simplified, f0_n=f0_n),
    )
    return dataclasses.replace(cfg, hal=cfg.hal.with_section("sim", sim))


def scaled(scenario: str, factor: float) -> Any:
    exc = parse_scenario(scenario)
    return dataclasses.replace(
        exc, random=dataclasses.replace(exc.random, scale=exc.random.scale * factor)
    )


def md_table(rows: dict[str, dict[str, float]], columns: list[str], fmt: Any) -> list[str]:
    out = ["| | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for label, vals in rows.items():
        out.append(f"| {label} | " + " | ".join(fmt(vals[c]) for c in columns) + " |")
    return out


def print_comparison(c: compare.Comparison, heading: str) -> None:
    cols = c.controllers
    f = c.floor
    print(f"#### {heading}\n")
    print(
        f"Floor RMS {f['floor_rms']:.3f} m/s^2, FW-RMS {f['floor_fw_rms']:.3f} m/s^2, VDV "
        f"{f['floor_vdv']:.3f} m/s^1.75; {c.duration_s:g} s evaluated after {c.settle_s:g} s."
    )
    if c.best_fixed is not None:
        b = c.best_fixed
        print(
            f"best-fixed = {b.re_ohm:.2f} Ohm ({b.runs} resistances tried, "
            f"{b.simulations} simulations).\n"
        )
    t3 = c.table3()
    labels = {**report.TABLE3_ROWS, **report.EXTRA_ROWS}
    shown = [
        *report.TABLE3_ROWS,
        "max_abs_seat_acc",
        "power_rms_w",
        "power_max_w",
        "energy_j",
        "current_max_a",
        "max_deflection_m",
        "end_stop_hits",
    ]
    print("\n".join(md_table({labels[r]: t3[r] for r in shown}, cols, report.fmt_value)))
    print()
    t4 = c.table4()
    rows4 = [*report.TABLE3_ROWS, "max_abs_seat_acc"]
    print(f"Table 4, {cols[0]} against:\n")
    print("\n".join(md_table({labels[r]: t4[r] for r in rows4}, cols[1:], report.fmt_pct)))
    print()


def section_tables(cfg: Config, duration: float | None) -> None:
    print("### Table 3 / Table 4 per scenario and plant\n")
    for name, scen in SCENARIOS.items():
        for plant in PLANTS:
            c = compare.evaluate(
                app.with_overrides(cfg, plant=plant),
                parse_scenario(scen),
                report.DEFAULT_CONTROLLERS,
                duration if name == "standard random" else None,
            )
            print_comparison(c, f"{name}, {plant} plant (`{scen}`)")


def section_levels(cfg: Config, duration: float | None) -> None:
    print("### Excitation level and friction (standard random scenario scaled)\n")
    print(
        "| plant | f0 (N) | scale | floor FW-RMS | hinf | 0 Ohm | 50 Ohm | best fixed (Ohm) | "
        "hinf vs 0 | vs 50 | vs best | VDV: hinf vs 0 | vs 50 | vs best | end-stop hits "
        "hinf / 0 / 50 |"
    )
    print("|---" * 15 + "|")
    for plant in PLANTS:
        for f0 in (60.0, 0.0):
            c0 = with_friction(app.with_overrides(cfg, plant=plant), f0)
            for k in (0.5, 1.0, 1.5, 2.0):
                c = compare.evaluate(
                    c0,
                    scaled(compare.STANDARD_RANDOM_SCENARIO, k),
                    ["hinf", "fixed:0", "fixed:50", "best-fixed"],
                    duration,
                )
                t3, t4 = c.table3(), c.table4()
                fw, fw4, vdv4 = t3["fw_rms"], t4["fw_rms"], t4["vdv"]
                hits = t3["end_stop_hits"]
                b = c.best_fixed
                assert b is not None
                print(
                    f"| {plant} | {f0:g} | {k:g} | {c.floor['floor_fw_rms']:.3f} | "
                    f"{fw['hinf']:.3f} | {fw['fixed:0']:.3f} | {fw['fixed:50']:.3f} | "
                    f"{fw['best-fixed']:.3f} ({b.re_ohm:.1f}) | {fw4['fixed:0']:+.1f}% | "
                    f"{fw4['fixed:50']:+.1f}% | {fw4['best-fixed']:+.1f}% | "
                    f"{vdv4['fixed:0']:+.1f}% | {vdv4['fixed:50']:+.1f}% | "
                    f"{vdv4['best-fixed']:+.1f}% | {hits['hinf']:g} / {hits['fixed:0']:g} / "
                    f"{hits['fixed:50']:g} |"
                )
    print()


def with_rheostat_rate(cfg: Config, rate_deg_s: float) -> Config:
    """``cfg`` with the rheostat motor's rate limit replaced, in the plant and in the
    controller's view of it."""
    sim = cfg.hal.sim
    sim = dataclasses.replace(
        sim, rheostat=dataclasses.replace(sim.rheostat, rate_limit_deg_s=rate_deg_s)
    )
    ctl = dataclasses.replace(
        cfg.control,
        rheostat=dataclasses.replace(cfg.control.rheostat, rate_limit_deg_s=rate_deg_s),
    )
    return dataclasses.replace(cfg, hal=cfg.hal.with_section("sim", sim), control=ctl)


def section_rheostat(cfg: Config, duration: float | None) -> None:
    print("### Rheostat motor speed and friction (standard random scenario)\n")
    print(
        "| plant | f0 (N) | rate (deg/s) | hinf | skyhook | 0 Ohm | 50 Ohm | best fixed (Ohm) "
        "| hinf vs best |"
    )
    print("|---" * 9 + "|")
    exc = parse_scenario(compare.STANDARD_RANDOM_SCENARIO)
    for plant in PLANTS:
        for f0 in (60.0, 0.0):
            for rate in (600.0, 1e5):
                c = compare.evaluate(
                    with_rheostat_rate(
                        with_friction(app.with_overrides(cfg, plant=plant), f0), rate
                    ),
                    exc,
                    ["hinf", "skyhook", "fixed:0", "fixed:50", "best-fixed"],
                    duration,
                )
                fw, b = c.table3()["fw_rms"], c.best_fixed
                assert b is not None
                print(
                    f"| {plant} | {f0:g} | {rate:g} | {fw['hinf']:.3f} | {fw['skyhook']:.3f} | "
                    f"{fw['fixed:0']:.3f} | {fw['fixed:50']:.3f} | {fw['best-fixed']:.3f} "
                    f"({b.re_ohm:.1f}) | {c.table4()['fw_rms']['best-fixed']:+.1f}% |"
                )
    print()


def section_cabin(cfg: Config, duration: float | None) -> None:
    print("### Cabin body mode (standard random scenario with another body_freq_hz / scale)\n")
    print(
        "| plant | body mode (Hz) | scale | floor FW-RMS | hinf | 0 Ohm | 50 Ohm | best fixed "
        "(Ohm) | hinf vs 50 | hinf vs best |"
    )
    print("|---" * 10 + "|")
    for plant in PLANTS:
        for body_hz in (2.0, 1.5, 1.2):
            for scale in (1.01, 0.7):
                exc = parse_scenario(compare.STANDARD_RANDOM_SCENARIO)
                exc = dataclasses.replace(
                    exc,
                    random=dataclasses.replace(exc.random, body_freq_hz=body_hz, scale=scale),
                )
                c = compare.evaluate(
                    app.with_overrides(cfg, plant=plant),
                    exc,
                    ["hinf", "fixed:0", "fixed:50", "best-fixed"],
                    duration,
                )
                fw, t4, b = c.table3()["fw_rms"], c.table4()["fw_rms"], c.best_fixed
                assert b is not None
                print(
                    f"| {plant} | {body_hz:g} | {scale:g} | {c.floor['floor_fw_rms']:.3f} | "
                    f"{fw['hinf']:.3f} | {fw['fixed:0']:.3f} | {fw['fixed:50']:.3f} | "
                    f"{fw['best-fixed']:.3f} ({b.re_ohm:.1f}) | {t4['fixed:50']:+.1f}% | "
                    f"{t4['best-fixed']:+.1f}% |"
                )
    print()


def section_seeds(cfg: Config, duration: float | None) -> None:
    print("### Seeds (standard random scenario, integrated plant)\n")
    print(
        "| seed | floor FW-RMS | hinf | 0 Ohm | 50 Ohm | best (Ohm) | hinf vs 0 | vs 50 | vs best |"
    )
    print("|---" * 9 + "|")
    for seed in range(5):
        c = compare.evaluate(
            app.with_overrides(cfg, plant="integrated", seed=seed),
            parse_scenario(compare.STANDARD_RANDOM_SCENARIO),
            ["hinf", "fixed:0", "fixed:50", "best-fixed"],
            duration,
        )
        fw, t4 = c.table3()["fw_rms"], c.table4()["fw_rms"]
        b = c.best_fixed
        assert b is not None
        print(
            f"| {seed} | {c.floor['floor_fw_rms']:.3f} | {fw['hinf']:.3f} | {fw['fixed:0']:.3f}"
            f" | {fw['fixed:50']:.3f} | {fw['best-fixed']:.3f} ({b.re_ohm:.1f}) | "
            f"{t4['fixed:0']:+.1f}% | {t4['fixed:50']:+.1f}% | {t4['best-fixed']:+.1f}% |"
        )
    print()


def section_dwells(cfg: Config, plots_dir: str | None) -> None:
    print("### Transmissibility from sine dwells (Fig. 18)\n")
    p = compare.CompareParams()
    for plant in PLANTS:
        pc = app.with_overrides(cfg, plant=plant)
        laws = {"hinf": "hinf", "fixed:0": "fixed:0", "fixed:50": "fixed:50"}
        curves = compare.dwell_curves(pc, laws, compare.DEFAULT_DWELLS_HZ, params=p)
        print(
            f"{plant} plant, floor acceleration amplitude {p.dwell_acc_mps2:g} m/s^2 "
            f"(displacement capped at {1000 * p.dwell_max_amplitude_m:g} mm):\n"
        )
        freqs = [f"{f:g}" for f in compare.DEFAULT_DWELLS_HZ]
        rows = {c: dict(zip(freqs, e.magnitude.tolist(), strict=True)) for c, e in curves.items()}
        print("\n".join(md_table(rows, freqs, lambda v: f"{v:.2f}")))
        print()
        if plots_dir:
            from regenctl.studies.evaluation import plots

            path = plots.plot_transmissibility(
                {
                    report.display_name(c, laws[c]): (e.freq_hz, e.magnitude)
                    for c, e in curves.items()
                },
                os.path.join(plots_dir, f"dwells_{plant}.png"),
                f"Transmissibility from sine dwells, {plant} plant, "
                f"{p.dwell_acc_mps2:g} m/s² floor amplitude",
            )
            print(f"plot: {path}\n")


def section_speed(cfg: Config) -> None:
    print("### Speed\n")
    exc = parse_scenario(compare.STANDARD_RANDOM_SCENARIO)
    for plant in PLANTS:
        pc = app.with_overrides(cfg, plant=plant)
        compare.evaluate(pc, exc, ["fixed:0"], 2.0)  # warm-up (numba caches)
        t0 = time.perf_counter()
        c = compare.evaluate(pc, exc, report.DEFAULT_CONTROLLERS, 60.0)
        wall = time.perf_counter() - t0
        sims = len(c.runs) - 1 + (c.best_fixed.simulations if c.best_fixed else 0)
        per = [r.metrics["wall_s"] for k, r in c.runs.items() if k != "best-fixed"]
        print(
            f"- {plant}: full comparison (5 controllers, 65 s simulated each) {wall:.1f} s "
            f"wall, {sims} simulations, {sum(per) / len(per):.2f} s per run\n"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sections", nargs="*", help=f"any of {', '.join(SECTIONS)} (default all)")
    ap.add_argument(
        "--duration",
        type=float,
        default=None,
        help="evaluated seconds of the random runs (default 60)",
    )
    ap.add_argument("--plots", default=None, help="write PNGs of the dwells here")
    args = ap.parse_args()
    bad = [s for s in args.sections if s not in SECTIONS]
    if bad:
        ap.error(f"unknown section(s) {bad}; choose from {', '.join(SECTIONS)}")
    cfg = base_config()
    todo = args.sections or list(SECTIONS)
    if "tables" in todo:
        section_tables(cfg, args.duration)
    if "levels" in todo:
        section_levels(cfg, args.duration)
    if "rheostat" in todo:
        section_rheostat(cfg, args.duration)
    if "cabin" in todo:
        section_cabin(cfg, args.duration)
    if "seeds" in todo:
        section_seeds(cfg, args.duration)
    if "dwells" in todo:
        section_dwells(cfg, args.plots)
    if "speed" in todo:
        section_speed(cfg)


if __name__ == "__main__":
    main()
