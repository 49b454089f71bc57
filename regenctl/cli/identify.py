"""``regenctl identify``: Table 1 / Table 2 parameters and the rheostat rate from test records
(the computation is :mod:`regenctl.studies.design.identify`, imported inside :func:`run`).

Exit status: 0 done; 1 an identification fit did not converge; 2 a bad command-line value or a
malformed record file; 78 a bad config file.
"""

from __future__ import annotations

import argparse
import json

from regenctl.cli import common

DESCRIPTION = (
    "Read force-displacement CSVs (time_s, deflection_m, force_n, "
    "resistance_ohm) and rheostat step CSVs (time_s, command_deg, angle_deg); print the "
    "equivalent stiffness and damping per test, Table 2 (Eq. 11-12), the integrated "
    "model's ke, Ri, f0, ks and bias (Eq. 1-10), and the rheostat rate limit."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "records",
        nargs="*",
        metavar="CSV",
        help="record files, or directories whose *.csv files are read",
    )
    p.add_argument(
        "--generate",
        metavar="DIR",
        default=None,
        help="write simulated test records (the paper's Fig. 7-9 tests and a rheostat step) "
        "into DIR from the config's simulated seat, then stop",
    )
    p.add_argument("--config", metavar="FILE", default=None, help="YAML config (hal.sim)")
    p.add_argument("--seed", type=common.seed, default=0, help="noise seed for --generate")
    p.add_argument("--plots", metavar="DIR", default=None, help="write PNG plots here")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _generate(args: argparse.Namespace) -> int:
    """``--generate DIR``: simulated test records from the config's seat."""
    from regenctl.runtime.config import load_config
    from regenctl.studies.design import records

    if args.records:
        raise common.UsageError("--generate writes records; give no record files with it")
    cfg = load_config(common.config_path(args.config))
    try:
        written = records.generate(args.generate, cfg.hal.sim, seed=args.seed)
    except records.RecordError as exc:
        raise common.UsageError(str(exc)) from None
    print(f"wrote {len(written)} records into {args.generate}")
    for p in written:
        print(f"  {p}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Generate records, or identify the models from records."""
    from regenctl.studies.design import identify, records

    if args.plots:
        common.need_matplotlib()
    if args.generate:
        return _generate(args)
    if not args.records:
        raise common.UsageError("give record files (or a directory of them), or --generate DIR")
    try:
        loaded = records.read_many(args.records)
    except records.RecordError as exc:
        raise common.UsageError(str(exc)) from None
    known = None
    source = common.config_path(args.config)
    if source is not None:
        from regenctl.runtime.config import load_config

        known = load_config(source).hal.sim.integrated
    try:
        report = identify.identify(loaded, known=known)
    except identify.IdentifyError as exc:
        raise common.UsageError(str(exc)) from None
    if args.plots:
        from regenctl.studies.design import plots

        files = plots.write_identify_plots(report, loaded, args.plots)
        report.plots = [str(f) for f in files]
    print(json.dumps(report.to_dict(), indent=2) if args.json else report.text())
    return 0 if report.converged else common.EXIT_FAILED
