"""``regenctl evaluate``: controllers compared on one seeded excitation (ISO 2631-1 Wk a_w and
VDV of the seat, Tables 3 and 4; transmissibility, Fig. 18), optionally with the comfort bound."""

from __future__ import annotations

import argparse
import json
import os

from regenctl.cli import common


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_config(p)
    p.add_argument(
        "--scenario",
        metavar="S",
        default=None,
        help="as for simulate (default: the config's excitation)",
    )
    p.add_argument(
        "--controllers",
        metavar="LIST",
        default=None,
        help="comma-separated, first is compared with the others "
        "(default: hinf,fixed:0,fixed:50,best-fixed,skyhook)",
    )
    p.add_argument(
        "--duration",
        metavar="S",
        type=common.positive_seconds,
        default=None,
        help="evaluated length, s (default: the excitation's, or 60 s)",
    )
    p.add_argument("--plant", choices=common.PLANTS, default=None)
    p.add_argument("--seed", type=common.seed, default=None, help="seed for road and sensor noise")
    p.add_argument(
        "--dwells",
        metavar="HZ,...",
        default=None,
        help="sine-dwell frequencies for the transmissibility curves (Fig. 18); "
        "default: H1 estimate from a random run",
    )
    p.add_argument("--plots", metavar="DIR", default=None, help="write PNG plots here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--bound",
        action="store_true",
        help="add the comfort bound (regenctl bound) as a row and each controller's share of "
        "its gain over best fixed (minutes more)",
    )


def frequencies(text: str) -> list[float]:
    """``--dwells``: comma-separated frequencies in (0, 50) Hz."""
    try:
        freqs = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"expected comma-separated frequencies in Hz, got {text!r}") from None
    if not freqs or any(not (0 < f < 50) for f in freqs):
        raise ValueError(f"expected frequencies between 0 and 50 Hz, got {text!r}")
    return freqs


def run(args: argparse.Namespace) -> int:
    from hal.sim.excitation import parse_scenario
    from regenctl.runtime import app
    from regenctl.studies.evaluation import compare, plots, report

    cfg = app.with_overrides(common.load(args.config), plant=args.plant, seed=args.seed)
    common.check_duration(args.duration, cfg)
    exc = cfg.hal.sim.excitation
    if args.scenario:
        exc = common.parsed("--scenario", parse_scenario, args.scenario, cfg.hal.sim.excitation)
    controllers = common.parsed("--controllers", report.parse_controllers, args.controllers)
    for spec in controllers:
        if spec != "best-fixed":
            common.parsed("--controllers", lambda sp: app.build_law(cfg, sp), spec)
    dwells = common.parsed("--dwells", frequencies, args.dwells) if args.dwells else None
    if args.plots:
        common.need_matplotlib()
        os.makedirs(args.plots, exist_ok=True)  # fail now, not after the simulations
    evaluate = compare.evaluate
    if args.bound:  # the bound builds on the comparison (it is not part of it)
        from regenctl.studies.bound import optimum as bound

        common.parsed("--bound", bound.check_evaluate_record, cfg, exc, args.duration)
        evaluate = bound.evaluate_with_bound
    result = common.parsed(
        "--controllers",
        lambda c: evaluate(
            cfg,
            exc,
            c,
            args.duration,
            progress=common.progress(),
            dwells_hz=dwells,
            traces=bool(args.plots),  # ~10 MB a controller, for the plots only
        ),
        controllers,
    )
    if args.plots:
        written = plots.write_comparison_plots(result, args.plots)
    print(json.dumps(result.to_dict(), indent=2) if args.json else result.text())
    if args.plots and not args.json:
        print(f"plots: {len(written)} files in {args.plots}")
    return 0
