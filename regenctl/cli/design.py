"""``regenctl design``: H-infinity state feedback from the config's seat model (Eq. 20).

numpy, scipy, cvxpy and ruamel.yaml are imported inside :func:`run` (the computation is
:mod:`regenctl.studies.design.hinf`, the file edit :mod:`regenctl.studies.design.configfile`).

Exit status: 0 done; 1 the LMI was infeasible or the design failed its independent check (then
nothing is written); 2 a bad command-line value; 78 a bad config file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from typing import Any

from regenctl.cli import common

DEFAULT_ALPHA = 10.0
DEFAULT_MAX_GAIN = 5000.0
DESCRIPTION = (
    "Solve the LMI of Eq. 20 for control.model of the config (cvxpy + "
    "Clarabel, the extra regenctl[design]), check gamma independently (Hamiltonian "
    "bisection and a frequency sweep), print K, gamma and the closed-loop poles."
)


def _gains(text: str) -> tuple[float, float]:
    try:
        parts = [float(x) for x in text.split(",")]
    except ValueError:
        parts = []
    if len(parts) != 2 or not all(math.isfinite(p) for p in parts):
        raise argparse.ArgumentTypeError(f"expected K1,K2 (two numbers), got {text!r}")
    return parts[0], parts[1]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", default=None, help="YAML config (its control.model)")
    p.add_argument(
        "--alpha",
        type=common.positive,
        default=DEFAULT_ALPHA,
        help=f"deflection weight of Z = [alpha h, zs''], 1/s^2 (default {DEFAULT_ALPHA:g})",
    )
    p.add_argument(
        "--gamma",
        type=common.positive,
        default=None,
        help="fix gamma; K is then the smallest gain that certifies it (default: minimise gamma)",
    )
    p.add_argument(
        "--max-gain",
        type=common.number(0.0, above=True, infinite=True),
        default=DEFAULT_MAX_GAIN,
        metavar="KMAX",
        help=f"bound on ||K|| (default {DEFAULT_MAX_GAIN:g}; 'inf' for none: pure gamma "
        "minimisation then drives K to huge values)",
    )
    p.add_argument(
        "--gains",
        type=_gains,
        default=None,
        metavar="K1,K2",
        help="analyse this K only (poles, H-infinity norm); no LMI is solved",
    )
    p.add_argument(
        "--write",
        metavar="FILE",
        default=None,
        help="put the designed K into FILE's control.gains (comments and layout kept)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")


# --- what is printed ----------------------------------------------------------------------------
@dataclass
class _Report:
    """The text lines, the JSON document and the warnings of one ``design`` run."""

    lines: list[str]
    result: dict[str, Any]
    warnings: list[str] = field(default_factory=list)

    def add_check(self, key: str, check: Any, model: Any) -> None:
        """A gain's closed loop: into the document under ``key``, its lines into the text."""
        self.result[key] = _check_dict(check)
        self.lines += _check_lines(check)
        if not check.stable:
            self.warnings.append(check.unstable_warning(model))

    def show(self, as_json: bool) -> None:
        self.result["warnings"] = self.warnings
        print(json.dumps(self.result, indent=2) if as_json else "\n".join(self.lines))
        for w in self.warnings:
            print(f"warning: {w}", file=sys.stderr)


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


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
        "hinf_norm": _finite_or_none(check.hinf_norm),
        "sweep_peak": check.sweep_peak,
        "sweep_peak_rad_s": _finite_or_none(check.sweep_peak_rad_s),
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


def _how(design: Any) -> str:
    """How K was chosen, in words."""
    if design.mode != "min-gamma":
        bound = design.gain_bound
        return f"gamma fixed; the least gain bound that certifies it: ||K|| <= {bound:.4g}"
    if math.isfinite(design.gain_bound):
        return f"gamma minimised under ||K|| <= {design.gain_bound:g}"
    return "gamma minimised, no gain bound"


def _add_design(report: _Report, design: Any, model: Any) -> None:
    """The designed K, its gamma and the independent check, into the report."""
    k1, k2 = design.gains
    verdict = (
        "consistent (norm <= gamma)"
        if design.agrees
        else "DISAGREE: the solver's gamma is not confirmed"
    )
    report.lines += [
        f"designed ({_how(design)}; Clarabel: {design.solver_status})",
        f"  K = [{k1:.6g}, {k2:.6g}]  (N/m on zs - zv, N s/m on zs'), "
        f"||K|| = {design.gain_norm:.5g}",
        f"  gamma (LMI)              {design.gamma:.6g}",
        *_check_lines(design.check),
        f"  independent check        {verdict}",
    ]
    report.result["design"] = {
        "mode": design.mode,
        "gain_bound": _finite_or_none(design.gain_bound),
        "solver_status": design.solver_status,
        "gamma": design.gamma,
        "gain_norm": design.gain_norm,
        "agrees": design.agrees,
        **_check_dict(design.check),
    }
    if design.ill_conditioned:
        report.warnings.append(
            f"||K|| = {design.gain_norm:.3g} is huge: pure gamma minimisation drives K to "
            "ill-conditioned values; give --max-gain (or a --gamma above the optimum)"
        )


# --- the command --------------------------------------------------------------------------------
def _synthesize(hinf: Any, model: Any, args: argparse.Namespace) -> Any:
    """Eq. 20 solved; None (after an ``error:`` line) when it has no solution."""
    try:
        return hinf.synthesize(model, args.alpha, args.gamma, args.max_gain)
    except hinf.DesignError as exc:
        common.err(f"error: design: {exc}")
        return None
    except ImportError as exc:
        raise common.UsageError(
            f"design needs cvxpy and clarabel ({exc.name} is missing): "
            "pip install 'regenctl[design]'"
        ) from None


def _write(path: str, gains: tuple[float, float]) -> None:
    from regenctl.studies.design.configfile import ConfigWriteError, write_gains

    try:
        write_gains(path, gains)
    except ConfigWriteError as exc:
        raise common.UsageError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    """Solve Eq. 20 (or analyse ``--gains``), check it, optionally write it, and show the
    config's own gains beside it."""
    from regenctl.runtime.config import load_config
    from regenctl.studies.design import hinf

    if args.gains is not None and args.write:
        raise common.UsageError("--write takes a designed K; with --gains nothing is designed")
    path = common.config_path(args.config)
    cfg = load_config(path)
    model, alpha = cfg.control.model, args.alpha
    where = path or "built-in defaults"
    floor = hinf.gamma_floor(model, alpha)
    report = _Report(
        lines=[
            f"regenctl design: Eq. 20 on control.model of {where} "
            f"(m {model.mass_kg:g} kg, k0 {model.k0:g} N/m, c0 {model.c0:g} N s/m), "
            f"alpha {alpha:g} 1/s^2",
            f"  no K gets gamma below sigma_max(D11) = {floor:.4f}",
        ],
        result={
            "config": where,
            "alpha": alpha,
            "model": {"mass_kg": model.mass_kg, "k0": model.k0, "c0": model.c0},
            "gamma_floor": floor,
        },
    )
    if args.gains is not None:
        report.lines.append(f"K = [{args.gains[0]:g}, {args.gains[1]:g}] (given, not designed)")
        report.add_check("analysed", hinf.check_gains(model, alpha, args.gains), model)
    else:
        design = _synthesize(hinf, model, args)
        if design is None:
            return common.EXIT_FAILED
        _add_design(report, design, model)
        if not design.agrees:
            report.show(args.json)
            common.err(
                f"error: design: the independent H-infinity norm {design.check.hinf_norm:.6g} "
                f"exceeds the solver's gamma {design.gamma:.6g} (tolerance "
                f"{hinf.GAMMA_RTOL:g}): not written"
            )
            return common.EXIT_FAILED
        if args.write:
            _write(args.write, design.gains)
            report.lines.append(f"written: control.gains of {args.write}")
            report.result["written"] = args.write
    current = hinf.check_gains(model, alpha, cfg.control.gains)
    if args.gains is None or tuple(args.gains) != tuple(cfg.control.gains):
        report.lines.append(
            f"the config's control.gains K = [{current.gains[0]:g}, {current.gains[1]:g}]"
        )
        report.add_check("config_gains", current, model)
    else:
        report.result["config_gains"] = _check_dict(current)
    report.show(args.json)
    return common.EXIT_OK
