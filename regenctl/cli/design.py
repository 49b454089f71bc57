"""``regenctl design`` and ``regenctl identify``: parsers and handlers.

``regenctl/cli/__init__.py`` calls :func:`add_parsers` on its subparsers and takes
:data:`HANDLERS`. This module imports only the standard library at the top: numpy, scipy, cvxpy,
ruamel.yaml and matplotlib are imported inside the handlers, so building the parser (as ``regenctl
run`` does) pulls none of them in.

Exit status: 0 done; 1 the design failed its independent check, the LMI was infeasible, or an
identification fit did not converge; 2 a bad input (usage, config, a malformed record file),
with a one-line ``error:`` on standard error.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

DEFAULT_ALPHA = 10.0
DEFAULT_MAX_GAIN = 5000.0


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (v > 0.0 and not math.isnan(v)):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def _finite_positive(text: str) -> float:
    v = _positive(text)
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def _gains(text: str) -> tuple[float, float]:
    try:
        parts = [float(x) for x in text.split(",")]
    except ValueError:
        parts = []
    if len(parts) != 2 or not all(math.isfinite(p) for p in parts):
        raise argparse.ArgumentTypeError(f"expected K1,K2 (two numbers), got {text!r}")
    return parts[0], parts[1]


def add_parsers(sub: Any) -> None:
    """Add the ``design`` and ``identify`` subparsers to ``sub`` (an argparse subparsers)."""
    d = sub.add_parser(
        "design",
        help="H-infinity state feedback from the config's seat model (Eq. 20)",
        description="Solve the LMI of Eq. 20 for control.model of the config (cvxpy + "
        "Clarabel, the extra regenctl[design]), check gamma independently (Hamiltonian "
        "bisection and a frequency sweep), print K, gamma and the closed-loop poles.",
    )
    d.add_argument("--config", metavar="FILE", default=None, help="YAML config (its control.model)")
    d.add_argument(
        "--alpha",
        type=_finite_positive,
        default=DEFAULT_ALPHA,
        help=f"deflection weight of Z = [alpha h, zs''], 1/s^2 (default {DEFAULT_ALPHA:g})",
    )
    d.add_argument(
        "--gamma",
        type=_finite_positive,
        default=None,
        help="fix gamma; K is then the smallest gain that certifies it (default: minimise gamma)",
    )
    d.add_argument(
        "--max-gain",
        type=_positive,
        default=DEFAULT_MAX_GAIN,
        metavar="KMAX",
        help=f"bound on ||K|| (default {DEFAULT_MAX_GAIN:g}; 'inf' for none: pure gamma "
        "minimisation then drives K to huge values)",
    )
    d.add_argument(
        "--gains",
        type=_gains,
        default=None,
        metavar="K1,K2",
        help="analyse this K only (poles, H-infinity norm); no LMI is solved",
    )
    d.add_argument(
        "--write",
        metavar="FILE",
        default=None,
        help="put the designed K into FILE's control.gains (comments and layout kept)",
    )
    d.add_argument("--json", action="store_true", help="print one JSON object")

    i = sub.add_parser(
        "identify",
        help="identify Table 1/2 parameters from force-displacement test records",
        description="Read force-displacement CSVs (time_s, deflection_m, force_n, "
        "resistance_ohm) and rheostat step CSVs (time_s, command_deg, angle_deg); print the "
        "equivalent stiffness and damping per test, Table 2 (Eq. 11-12), the integrated "
        "model's ke, Ri, f0, ks and bias (Eq. 1-10), and the rheostat rate limit.",
    )
    i.add_argument(
        "records",
        nargs="*",
        metavar="CSV",
        help="record files, or directories whose *.csv files are read",
    )
    i.add_argument(
        "--generate",
        metavar="DIR",
        default=None,
        help="write simulated test records (the paper's Fig. 7-9 tests and a rheostat step) "
        "into DIR from the config's simulated seat, then stop",
    )
    i.add_argument("--config", metavar="FILE", default=None, help="YAML config (hal.sim)")
    i.add_argument("--seed", type=int, default=0, help="noise seed for --generate")
    i.add_argument("--plots", metavar="DIR", default=None, help="write PNG plots here")
    i.add_argument("--json", action="store_true", help="print one JSON object")


# --- design -----------------------------------------------------------------------------------
def _poles_text(poles: Any) -> str:
    out = []
    for p in poles:
        if abs(p.imag) < 1e-9 * max(1.0, abs(p.real)):
            out.append(f"{p.real:.4g} 1/s")
        elif p.imag > 0:
            wn = abs(p)
            out.append(
                f"{p.real:.4g} +- {p.imag:.4g}j 1/s (wn {wn:.3g} rad/s, zeta {-p.real / wn:.3g})"
            )
    return ", ".join(out)


def _check_dict(check: Any) -> dict[str, Any]:
    return {
        "gains": list(check.gains),
        "poles": [[p.real, p.imag] for p in check.poles],
        "stable": check.stable,
        "hinf_norm": check.hinf_norm if math.isfinite(check.hinf_norm) else None,
        "sweep_peak": check.sweep_peak,
        "sweep_peak_rad_s": (
            check.sweep_peak_rad_s if math.isfinite(check.sweep_peak_rad_s) else None
        ),
    }


def _check_lines(check: Any) -> list[str]:
    state = "stable" if check.stable else "UNSTABLE"
    norm = f"{check.hinf_norm:.6g}" if math.isfinite(check.hinf_norm) else "inf (unstable)"
    where = (
        f"at {check.sweep_peak_rad_s:.4g} rad/s"
        if math.isfinite(check.sweep_peak_rad_s)
        else "at infinite frequency (D11)"
    )
    lines = [
        f"  closed-loop poles        {_poles_text(check.poles)}: {state}",
        f"  H-inf norm (Hamiltonian) {norm}",
    ]
    if check.stable:  # an unstable loop's sweep peak is no norm
        lines.append(f"  peak of a sweep          {check.sweep_peak:.6g} {where}")
    return lines


def _config_path(path: str | None) -> str | None:
    import os

    from regenctl.cli import DEFAULT_CONFIG

    if path is None and os.path.exists(DEFAULT_CONFIG):
        return DEFAULT_CONFIG
    return path


def cmd_design(args: argparse.Namespace) -> int:
    """``regenctl design``: solve Eq. 20 (or analyse ``--gains``), check, optionally write."""
    from regenctl.cli import UsageError
    from regenctl.runtime.config import load_config
    from regenctl.studies.design import hinf

    if args.gains is not None and args.write:
        raise UsageError("--write takes a designed K; with --gains nothing is designed")
    path = _config_path(args.config)
    cfg = load_config(path)
    model = cfg.control.model
    where = path or "built-in defaults"
    current = hinf.check_gains(model, args.alpha, cfg.control.gains)
    result: dict[str, Any] = {
        "config": where,
        "alpha": args.alpha,
        "model": {"mass_kg": model.mass_kg, "k0": model.k0, "c0": model.c0},
        "gamma_floor": hinf.gamma_floor(model, args.alpha),
    }
    lines = [
        f"regenctl design: Eq. 20 on control.model of {where} "
        f"(m {model.mass_kg:g} kg, k0 {model.k0:g} N/m, c0 {model.c0:g} N s/m), "
        f"alpha {args.alpha:g} 1/s^2",
        f"  no K gets gamma below sigma_max(D11) = {result['gamma_floor']:.4f}",
    ]
    warnings: list[str] = []
    status = 0
    if args.gains is not None:
        check = hinf.check_gains(model, args.alpha, args.gains)
        result["analysed"] = _check_dict(check)
        lines.append(f"K = [{check.gains[0]:g}, {check.gains[1]:g}] (given, not designed)")
        lines += _check_lines(check)
        if not check.stable:
            warnings.append(check.unstable_warning(model))
    else:
        try:
            design = hinf.synthesize(model, args.alpha, args.gamma, args.max_gain)
        except hinf.DesignError as exc:
            print(f"error: design: {exc}", file=sys.stderr)
            return 1
        except ImportError as exc:
            raise UsageError(
                f"design needs cvxpy and clarabel ({exc.name} is missing): "
                "pip install 'regenctl[design]'"
            ) from None
        check = design.check
        k1, k2 = design.gains
        if design.mode == "min-gamma":
            how = (
                f"gamma minimised under ||K|| <= {design.gain_bound:g}"
                if math.isfinite(design.gain_bound)
                else "gamma minimised, no gain bound"
            )
        else:
            how = (
                f"gamma fixed; the least gain bound that certifies it: ||K|| <= "
                f"{design.gain_bound:.4g}"
            )
        verdict = (
            "consistent (norm <= gamma)"
            if design.agrees
            else "DISAGREE: the solver's gamma is not confirmed"
        )
        lines += [
            f"designed ({how}; Clarabel: {design.solver_status})",
            f"  K = [{k1:.6g}, {k2:.6g}]  (N/m on zs - zv, N s/m on zs'), "
            f"||K|| = {design.gain_norm:.5g}",
            f"  gamma (LMI)              {design.gamma:.6g}",
            *_check_lines(check),
            f"  independent check        {verdict}",
        ]
        result["design"] = {
            "mode": design.mode,
            "gain_bound": design.gain_bound if math.isfinite(design.gain_bound) else None,
            "solver_status": design.solver_status,
            "gamma": design.gamma,
            "gain_norm": design.gain_norm,
            "agrees": design.agrees,
            **_check_dict(check),
        }
        if design.ill_conditioned:
            warnings.append(
                f"||K|| = {design.gain_norm:.3g} is huge: pure gamma minimisation drives K to "
                "ill-conditioned values; give --max-gain (or a --gamma above the optimum)"
            )
        if not design.agrees:
            print("\n".join(lines) if not args.json else json.dumps(result, indent=2))
            norm = check.hinf_norm
            print(
                f"error: design: the independent H-infinity norm {norm:.6g} exceeds the "
                f"solver's gamma {design.gamma:.6g} (tolerance {hinf.GAMMA_RTOL:g}): "
                "not written",
                file=sys.stderr,
            )
            return 1
        if args.write:
            from regenctl.studies.design.configfile import ConfigWriteError, write_gains

            try:
                write_gains(args.write, design.gains)
            except ConfigWriteError as exc:
                raise UsageError(str(exc)) from None
            lines.append(f"written: control.gains of {args.write}")
            result["written"] = args.write
    result["config_gains"] = _check_dict(current)
    if args.gains is None or tuple(args.gains) != tuple(cfg.control.gains):
        lines.append(f"the config's control.gains K = [{current.gains[0]:g}, {current.gains[1]:g}]")
        lines += _check_lines(current)
        if not current.stable:
            warnings.append(current.unstable_warning(model))
    result["warnings"] = warnings
    print(json.dumps(result, indent=2) if args.json else "\n".join(lines))
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    return status


# --- identify ---------------------------------------------------------------------------------
def cmd_identify(args: argparse.Namespace) -> int:
    """``regenctl identify``: generate records, or identify the models from records."""
    from regenctl.cli import UsageError
    from regenctl.studies.design import identify, records

    if args.plots:
        import importlib.util

        if importlib.util.find_spec("matplotlib") is None:
            raise UsageError("--plots needs matplotlib: pip install 'regenctl[plots]'")
    if args.generate:
        if args.records:
            raise UsageError("--generate writes records; give no record files with it")
        from regenctl.runtime.config import load_config

        cfg = load_config(_config_path(args.config))
        try:
            written = records.generate(args.generate, cfg.hal.sim, seed=args.seed)
        except records.RecordError as exc:
            raise UsageError(str(exc)) from None
        print(f"wrote {len(written)} records into {args.generate}")
        for p in written:
            print(f"  {p}")
        return 0
    if not args.records:
        raise UsageError("give record files (or a directory of them), or --generate DIR")
    try:
        loaded = records.read_many(args.records)
    except records.RecordError as exc:
        raise UsageError(str(exc)) from None
    known = None
    if args.config is not None or _config_path(None) is not None:
        from regenctl.runtime.config import load_config

        known = load_config(_config_path(args.config)).hal.sim.integrated
    try:
        report = identify.identify(loaded, known=known)
    except identify.IdentifyError as exc:
        raise UsageError(str(exc)) from None
    if args.plots:
        from regenctl.studies.design import plots

        files = plots.write_identify_plots(report, loaded, args.plots)
        report.plots = [str(f) for f in files]
    print(json.dumps(report.to_dict(), indent=2) if args.json else report.text())
    return 0 if report.converged else 1


HANDLERS = {"design": cmd_design, "identify": cmd_identify}
