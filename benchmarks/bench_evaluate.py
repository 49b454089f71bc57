"""Controller comparison figures for docs/evaluation.md, printed as Markdown.

Every table of docs/evaluation.md's comparison sections comes from one section of this script,
at the defaults of config/sim.yaml (the variants change one thing each, named in the section);
the numbers are deterministic (seeded excitation and sensor noise), only the wall times vary.
Each section ends with its wall time and the load average (the machine may be shared).

Sections:
  summary  the headline (the paper's Table 3 / 4 beside both plants on the standard random
           scenario) and where the paper's claim holds (3 scenarios x 2 plants); the same
           comparisons as ``tables`` (run once when both are asked for).
  tables   Table 3 / Table 4 for the standard random scenario, the bump and the sweep, on the
           integrated and the simplified plant (hinf, fixed:0, fixed:50, best-fixed, skyhook).
  levels   why: the standard random scenario scaled x0.5 / x1 / x1.5 / x2 with the Coulomb friction
           at 60 N and at 0 N, both plants: FW-RMS and VDV of hinf against 0 Ohm, 50 Ohm and
           the best fixed resistance.
  rheostat the same at the default rheostat rate (1500 deg/s), the slow case (600 deg/s) and a
           near-instant motor (1e5 deg/s), friction 60 N and 0 N.
  rates    the Fig. 15 check behind the default rate: the sweep's resonance part (its first
           16 s, 1 to 1.8 Hz), hinf against 0 Ohm at 300 to 3000 deg/s, both plants.
  mapping  the closest-force rule (default) against Eq. 23 as written (control.mapping: paper):
           hinf, skyhook and lq on the standard random scenario and the sweep, both plants.
  seeds    the standard random scenario on seeds 0..4 (integrated plant): is the verdict seed-
           dependent?
  dwells   transmissibility from sine dwells (Fig. 18) for hinf, 0 Ohm, 50 Ohm; with --plots
           also the PNG.
  cabin    the standard random scenario with the cabin body mode at 2, 1.5 and 1.2 Hz, scale
           1.01 and 0.7: does a floor with more energy near the seat resonance favour hinf?
  speed    wall time of one 60 s comparison run and of best-fixed.

Usage: .venv/bin/python benchmarks/bench_evaluate.py [SECTION ...] [--duration S]
       [--plots DIR]   (no section: all of them)

On a shared machine run it under ``nice -n 10``: the figures do not change, only the wall times.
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
SECTIONS = (
    "summary",
    "tables",
    "levels",
    "rheostat",
    "rates",
    "mapping",
    "seeds",
    "dwells",
    "cabin",
    "speed",
)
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
        "mtvv",
        "max_abs_seat_acc",
        "crest",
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
    rows4 = [*report.TABLE3_ROWS, "mtvv", "max_abs_seat_acc"]
    print(f"Table 4, {cols[0]} against:\n")
    print("\n".join(md_table({labels[r]: t4[r] for r in rows4}, cols[1:], report.fmt_pct)))
    print()


_COMPARISONS: dict[tuple[str, str], compare.Comparison] = {}


def comparison(cfg: Config, name: str, plant: str, duration: float | None) -> compare.Comparison:
    """The default comparison (:data:`report.DEFAULT_CONTROLLERS`) of scenario ``name`` on
    ``plant``, run once per process (``summary`` and ``tables`` share it)."""
    key = (name, plant)
    if key not in _COMPARISONS:
        _COMPARISONS[key] = compare.evaluate(
            app.with_overrides(cfg, plant=plant),
            parse_scenario(SCENARIOS[name]),
            report.DEFAULT_CONTROLLERS,
            duration if name == "standard random" else None,
        )
    return _COMPARISONS[key]


def _verdict(a: float, b: float) -> str:
    if a < 0 and b < 0:
        return "holds"
    if a > 0 and b > 0:
        return "**fails**"
    return "mixed"


def section_summary(cfg: Config, duration: float | None) -> None:
    print("### Headline: the standard random scenario beside the paper\n")
    paper3 = report.transpose(report.PAPER_TABLE3)
    paper4 = report.table4(paper3, "semi-active", ("fw_rms", "vdv"))
    head = (
        "| | 0 Ohm | 50 Ohm | best fixed | semi-active (hinf) | hinf vs 0 Ohm | hinf vs 50 Ohm "
        "| hinf vs best fixed |"
    )
    print(head)
    print("|---" * 8 + "|")
    for row, unit_fmt in (("fw_rms", "{:.4f}"), ("vdv", "{:.4f}")):
        label = "FW-RMS" if row == "fw_rms" else "VDV"
        p3, p4 = paper3[row], paper4[row]
        print(
            f"| paper, {label} | {p3['0 Ohm']:g} | {p3['50 Ohm']:g} | - | {p3['semi-active']:g} "
            f"| {p4['0 Ohm']:+.2f}% | {p4['50 Ohm']:+.2f}% | - |"
        )
        for plant in PLANTS:
            c = comparison(cfg, "standard random", plant, duration)
            t3, t4, b = c.table3()[row], c.table4()[row], c.best_fixed
            assert b is not None
            v = [unit_fmt.format(t3[k]) for k in ("fixed:0", "fixed:50", "best-fixed", "hinf")]
            print(
                f"| {plant} plant, {label} | {v[0]} | {v[1]} | {v[2]} ({b.re_ohm:.1f} Ohm) | "
                f"{v[3]} | {t4['fixed:0']:+.2f}% | {t4['fixed:50']:+.2f}% | "
                f"{t4['best-fixed']:+.2f}% |"
            )
    c = comparison(cfg, "standard random", "integrated", duration)
    m = c.runs["hinf"].metrics
    print(
        f"\nHarvested under hinf (integrated plant): power RMS {m['power_rms_w']:.2f} W, max "
        f"{m['power_max_w']:.1f} W; current RMS {m['current_rms_a']:.3f} A, max "
        f"{m['current_max_a']:.2f} A.\n"
    )
    print("### Where the paper's claim holds (hinf against each column, Table 4)\n")
    print(
        "| scenario | plant | vs 0 Ohm FW / VDV | vs 50 Ohm FW / VDV | vs best fixed FW / VDV "
        "(Ohm) | peak acc vs 0 / 50 Ohm | end-stop hits hinf / 0 / 50 Ohm |"
    )
    print("|---" * 7 + "|")
    for name in SCENARIOS:
        for plant in PLANTS:
            c = comparison(cfg, name, plant, duration)
            t4, hits, b = c.table4(), c.table3()["end_stop_hits"], c.best_fixed
            assert b is not None
            cells = []
            for col in ("fixed:0", "fixed:50", "best-fixed"):
                fw, vdv = t4["fw_rms"][col], t4["vdv"][col]
                cell = f"{fw:+.1f}% / {vdv:+.1f}%"
                cells.append(
                    f"{cell} ({b.re_ohm:.1f})"
                    if col == "best-fixed"
                    else f"{cell} " + _verdict(fw, vdv)
                )
            pk = t4["max_abs_seat_acc"]
            print(
                f"| {name} | {plant} | " + " | ".join(cells) + f" | {pk['fixed:0']:+.1f}% / "
                f"{pk['fixed:50']:+.1f}% | {hits['hinf']:g} / {hits['fixed:0']:g} / "
                f"{hits['fixed:50']:g} |"
            )
    print()


def section_tables(cfg: Config, duration: float | None) -> None:
    print("### Table 3 / Table 4 per scenario and plant\n")
    for name, scen in SCENARIOS.items():
        for plant in PLANTS:
            c = comparison(cfg, name, plant, duration)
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


#: Rheostat rates of the ``rheostat`` section (deg/s): the default, the slow case, near-instant.
RHEOSTAT_RATES = (1500.0, 600.0, 1e5)
#: Rates of the ``rates`` section (deg/s), and the sweep's resonance part it evaluates (s).
FIG15_RATES = (300.0, 600.0, 1000.0, 1500.0, 3000.0)
FIG15_RESONANCE_S = 16.0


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
            for rate in RHEOSTAT_RATES:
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


def section_rates(cfg: Config) -> None:
    print(
        f"### Rheostat rate and Fig. 15 (the sweep's first {FIG15_RESONANCE_S:g} s, 1 to 1.8 Hz)\n"
    )
    cols = []
    for plant in PLANTS:
        cols += [f"{plant}: hinf FW / peak", "0 Ohm FW / peak", "hinf vs 0 Ohm (FW)"]
    print("| rate (deg/s) | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for rate in FIG15_RATES:
        cells = []
        for plant in PLANTS:
            c = compare.evaluate(
                with_rheostat_rate(app.with_overrides(cfg, plant=plant), rate),
                parse_scenario("sweep"),
                ["hinf", "fixed:0"],
                FIG15_RESONANCE_S,
            )
            t3 = c.table3()
            fw, pk = t3["fw_rms"], t3["max_abs_seat_acc"]
            cells += [
                f"{fw['hinf']:.3f} / {pk['hinf']:.2f}",
                f"{fw['fixed:0']:.3f} / {pk['fixed:0']:.2f}",
                f"{c.table4()['fw_rms']['fixed:0']:+.1f}%",
            ]
        print(f"| {rate:g} | " + " | ".join(cells) + " |")
    print()


def with_mapping(cfg: Config, rule: str) -> Config:
    """``cfg`` with ``control.mapping`` replaced (``closest`` or ``paper``)."""
    return dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, mapping=rule))


def section_mapping(cfg: Config, duration: float | None) -> None:
    print("### Mapping: closest force (default) against Eq. 23 as written\n")
    laws = ["hinf", "skyhook", "lq"]
    rate = cfg.control.rheostat.rate_limit_deg_s
    print(
        "| plant, rate (deg/s) | scenario | "
        + " | ".join(f"{law} closest / paper" for law in laws)
        + " | largest change |"
    )
    print("|---" * (len(laws) + 3) + "|")
    for plant in PLANTS:
        pc = app.with_overrides(cfg, plant=plant)
        for name in ("standard random", "sweep"):
            fw = {}
            for rule in ("closest", "paper"):
                c = compare.evaluate(
                    with_mapping(pc, rule),
                    parse_scenario(SCENARIOS[name]),
                    laws,
                    duration if name == "standard random" else None,
                )
                fw[rule] = c.table3()["fw_rms"]
            change = max(
                abs(report.percent_change(fw["paper"][law], fw["closest"][law])) for law in laws
            )
            print(
                f"| {plant}, {rate:g} | {name} | "
                + " | ".join(f"{fw['closest'][law]:.4f} / {fw['paper'][law]:.4f}" for law in laws)
                + f" | {change:.1f}% |"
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
    runners = {
        "summary": lambda: section_summary(cfg, args.duration),
        "tables": lambda: section_tables(cfg, args.duration),
        "levels": lambda: section_levels(cfg, args.duration),
        "rheostat": lambda: section_rheostat(cfg, args.duration),
        "rates": lambda: section_rates(cfg),
        "mapping": lambda: section_mapping(cfg, args.duration),
        "cabin": lambda: section_cabin(cfg, args.duration),
        "seeds": lambda: section_seeds(cfg, args.duration),
        "dwells": lambda: section_dwells(cfg, args.plots),
        "speed": lambda: section_speed(cfg),
    }
    for name in SECTIONS:
        if name in todo:
            t0 = time.perf_counter()
            runners[name]()
            load = " / ".join(f"{v:.1f}" for v in os.getloadavg())
            print(
                f"({name}: {time.perf_counter() - t0:.0f} s wall; load average {load} "
                f"(1 / 5 / 15 min) on {os.cpu_count()} cores)\n",
                flush=True,
            )


if __name__ == "__main__":
    main()
