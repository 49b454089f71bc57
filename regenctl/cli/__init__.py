"""The ``regenctl`` command line.

Subcommands:
    run            the daemon in real time (default config: the simulated seat, random road)
    simulate       the same loop in virtual time, as fast as it goes, with a summary
    evaluate       compare controllers on one seeded excitation (ISO 2631-1, Tables 3 and 4)
    analyze        the same figures from a recorded telemetry CSV
    plant          the bench's simulated seat in real time, behind CAN and a serial pty
    replay         re-run a recorded CAN trace (BLF, ASC, candump .log) through the controller
    bound          the comfort bound: the clairvoyant optimum of the resistance sequence
    design         H-infinity gains from the config's seat model (Eq. 20), checked independently
    identify       Table 1 / Table 2 parameters and the rheostat rate from test records
    check-config   validate a config file and print the effective configuration
    tune           search a law's parameters for the best ride comfort (local cores or Dask)
    status         what a running daemon is doing (its status socket)
    campaign       the fault campaign on the simulated seat

Every bad input gives ``error: <what>`` on standard error and exit status 2; nothing starts.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

from regenctl.runtime import signals

DEFAULT_CONFIG = "config/sim.yaml"


class UsageError(Exception):
    """A command-line value that parsed as a string but does not mean anything valid."""


def _parsed(what: str, parse: Any, text: Any, *args: Any) -> Any:
    """``parse(text, *args)``, turning its ValueError into a UsageError naming ``what``
    (an empty ``what`` when the message already names its subject)."""
    try:
        return parse(text, *args)
    except ValueError as exc:
        raise UsageError(f"{what}: {exc}" if what else str(exc)) from None


#: Longest --duration / --settle accepted, s (30 days): beyond it a typo, not a run.
MAX_DURATION_S = 30 * 86400.0
#: Largest --seed (a 64-bit signed integer, as a config's seed).
MAX_SEED = 2**63 - 1


class _Parser(argparse.ArgumentParser):
    """argparse with errors on one line, in the config errors' form (``error: --opt: what``)."""

    def error(self, message: str) -> Any:  # type: ignore[override]
        text = " ".join(message.split())
        if text.startswith("argument "):
            text = text[len("argument ") :]
            opt, sep, rest = text.partition(": ")
            text = f"{opt.split('/')[-1]}: {rest}" if sep else text
        self.exit(2, f"error: {text} (see {self.prog} --help)\n")


def _err(text: str) -> None:
    """One line on standard error. A dead or full standard error (a log reader gone) must not
    change what a command does: the line is dropped and stderr is replaced by /dev/null at the
    Python level (descriptor 2 stays, so the event log still counts its own losses)."""
    try:
        print(text, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        import os

        sys.stderr = open(os.devnull, "w")  # noqa: SIM115 - replaces stderr for good


def _check_run_args(args: argparse.Namespace, cfg: Any) -> None:
    """Reject what the config makes invalid: a law out of range, a run shorter than a cycle."""
    from regenctl.runtime import app

    if getattr(args, "controller", None):
        _parsed("--controller", lambda spec: app.build_law(cfg, spec), args.controller)
    if args.duration is not None and args.duration < cfg.period_s:
        raise UsageError(
            f"--duration: {args.duration:g} s is shorter than one control period "
            f"({cfg.period_s:g} s)"
        )


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}") from None
    if v < 0 or v > MAX_SEED:
        raise argparse.ArgumentTypeError(
            f"expected a whole number >= 0 (at most 2**63 - 1), got {text!r}"
        )
    return v


def _nonnegative_seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected seconds (a number >= 0), got {text!r}"
        ) from None
    if not (v >= 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected seconds (a number >= 0), got {text!r}")
    if v > MAX_DURATION_S:
        raise argparse.ArgumentTypeError(f"{v:g} s is above the maximum {MAX_DURATION_S:g} s")
    return v


def _positive_seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds (a number > 0), got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected seconds (a number > 0), got {text!r}")
    if v > MAX_DURATION_S:
        raise argparse.ArgumentTypeError(f"{v:g} s is above the maximum {MAX_DURATION_S:g} s")
    return v


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="regenctl",
        description="H-infinity controller daemon for an energy-regenerative seat suspension",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument(
            "--config",
            metavar="FILE",
            default=None,
            help=f"YAML config (default: {DEFAULT_CONFIG} if present, else built-in)",
        )
        sp.add_argument(
            "--controller",
            metavar="SPEC",
            default=None,
            help="hinf | hinf:K1,K2 | fixed:<ohm> | skyhook | skyhook:<c> | lq[:key=v,...] | "
            "plan[:key=v,...] (default: control.law of the config)",
        )
        sp.add_argument(
            "--duration", metavar="S", type=_positive_seconds, default=None, help="run time, s"
        )
        sp.add_argument(
            "--telemetry", metavar="PATH", default=None, help="telemetry CSV path ('' disables it)"
        )
        sp.add_argument("--json", action="store_true", help="print the summary as one JSON object")

    r = sub.add_parser("run", help="run the daemon in real time")
    common(r)
    s = sub.add_parser("simulate", help="run the loop in virtual time on the simulated seat")
    common(s)
    s.add_argument(
        "--scenario",
        metavar="S",
        default=None,
        help="sine | sweep | bump | random | replay:<csv>, with optional "
        "key=value overrides, e.g. sine:freq_hz=2 (default: the config's)",
    )
    s.add_argument(
        "--plant",
        choices=("integrated", "simplified"),
        default=None,
        help="simulated plant model (default: the config's)",
    )
    s.add_argument("--seed", type=_seed, default=None, help="seed for road and sensor noise")
    e = sub.add_parser("evaluate", help="compare controllers on one seeded excitation")
    e.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        help=f"YAML config (default: {DEFAULT_CONFIG} if present, else built-in)",
    )
    e.add_argument(
        "--scenario",
        metavar="S",
        default=None,
        help="as for simulate (default: the config's excitation)",
    )
    e.add_argument(
        "--controllers",
        metavar="LIST",
        default=None,
        help="comma-separated, first is compared with the others "
        "(default: hinf,fixed:0,fixed:50,best-fixed,skyhook)",
    )
    e.add_argument(
        "--duration",
        metavar="S",
        type=_positive_seconds,
        default=None,
        help="evaluated length, s (default: the excitation's, or 60 s)",
    )
    e.add_argument("--plant", choices=("integrated", "simplified"), default=None)
    e.add_argument("--seed", type=_seed, default=None, help="seed for road and sensor noise")
    e.add_argument(
        "--dwells",
        metavar="HZ,...",
        default=None,
        help="sine-dwell frequencies for the transmissibility curves (Fig. 18); "
        "default: H1 estimate from a random run",
    )
    e.add_argument("--plots", metavar="DIR", default=None, help="write PNG plots here")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument(
        "--bound",
        action="store_true",
        help="add the comfort bound (regenctl bound) as a row and each controller's share of "
        "its gain over best fixed (minutes more)",
    )
    a = sub.add_parser("analyze", help="ISO 2631-1 figures of a recorded telemetry CSV")
    a.add_argument("telemetry", metavar="TELEMETRY.csv")
    a.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        help="the config the run used, for the rheostat's degrees per Ohm "
        "(default: 2 deg/Ohm, the paper's rheostat)",
    )
    a.add_argument(
        "--settle",
        metavar="S",
        type=_nonnegative_seconds,
        default=0.0,
        help="seconds skipped at the start of the record",
    )
    a.add_argument("--plots", metavar="DIR", default=None, help="write PNG plots here")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    from regenctl.cli import bound as bound_cli

    bound_cli.add_parser(sub, f"YAML config (default: {DEFAULT_CONFIG} if present, else built-in)")
    from regenctl.cli.design import add_parsers as add_design_parsers

    add_design_parsers(sub)  # design, identify (their dependencies load in the handlers)
    rp = sub.add_parser(
        "replay", help="re-run a recorded CAN trace through the controller (hal.can section)"
    )
    rp.add_argument(
        "trace", metavar="TRACE", help="recorded CAN traffic: .blf, .asc, .log (candump), ..."
    )
    rp.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        help=f"YAML config (default: {DEFAULT_CONFIG} if present, else built-in); its hal.can "
        "section names the DBC, signals and timeouts the trace was recorded with",
    )
    rp.add_argument(
        "--realtime",
        action="store_true",
        help="follow the trace in real time (default: as fast as it goes, in virtual time)",
    )
    rp.add_argument(
        "--telemetry", metavar="PATH", default=None, help="telemetry CSV path (default: none)"
    )
    rp.add_argument(
        "--controller",
        metavar="SPEC",
        default=None,
        help="hinf | hinf:K1,K2 | fixed:<ohm> | skyhook | skyhook:<c> | lq[:key=v,...] | "
        "plan[:key=v,...] (default: control.law of the config)",
    )
    rp.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    pl = sub.add_parser(
        "plant", help="the bench's simulated seat in real time, behind CAN and a serial pty"
    )
    pl.add_argument(
        "--config", metavar="FILE", required=True, help="the bench config (config/bench.yaml)"
    )
    pl.add_argument(
        "--duration",
        metavar="S",
        type=_positive_seconds,
        default=None,
        help="run time, s (default: until SIGINT/SIGTERM)",
    )
    pl.add_argument(
        "--record",
        metavar="CSV",
        default=None,
        help="the plant's truth per period (and every serial command, in CSV.serial.csv)",
    )
    pl.add_argument(
        "--no-wait",
        action="store_true",
        help="start the seat at once, not at the first rheostat command",
    )
    pl.add_argument(
        "--lead-s",
        metavar="S",
        type=float,
        default=None,
        help="publish this long before each of the daemon's deadlines (0.0006)",
    )
    pl.add_argument(
        "--no-line-delay", action="store_true", help="serial replies at once (no 8N1 line time)"
    )
    pl.add_argument(
        "--realtime-priority",
        metavar="N",
        type=int,
        default=None,
        help="SCHED_FIFO priority of the plant's threads (needs CAP_SYS_NICE)",
    )
    pl.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    c = sub.add_parser("check-config", help="validate a config file, print the effective config")
    c.add_argument("file", metavar="FILE")
    from regenctl.studies.tune import add_parser as add_tune_parser

    add_tune_parser(sub)
    from regenctl.cli import status
    from regenctl.studies import campaign as faults

    status.add_arguments(sub.add_parser("status", help="what a running daemon is doing"))
    faults.add_arguments(sub.add_parser("campaign", help="the fault campaign (simulated seat)"))
    return p


def _load(path: str | None):
    import os

    from regenctl.runtime.config import load_config

    if path is None:
        if os.path.exists(DEFAULT_CONFIG):
            path = DEFAULT_CONFIG
        else:
            _err(
                f"warning: no --config given and no {DEFAULT_CONFIG} in {os.getcwd()}: "
                "using the built-in defaults"
            )
    cfg = load_config(path)
    for text in cfg.warnings():
        _err(f"warning: {path or 'built-in defaults'}: {text}")
    return cfg


def _print_summary(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, sort_keys=False))
        return

    def show(prefix: str, value: Any) -> None:
        if isinstance(value, dict) and any(isinstance(v, dict) for v in value.values()):
            for k, v in value.items():
                show(f"{prefix}.{k}", v)
        elif isinstance(value, dict):
            inner = ", ".join(f"{k}={v}" for k, v in value.items()) or "none"
            print(f"{prefix:>26}: {inner}")
        else:
            print(f"{prefix:>26}: {value}")

    for key, value in summary.items():
        show(key, value)


def _cmd_run(args: argparse.Namespace) -> int:
    import os

    from regenctl.runtime import app
    from regenctl.runtime.config import check_paths
    from regenctl.runtime.log import configure

    cfg = _load(args.config)
    _check_run_args(args, cfg)
    check_paths(cfg, args.config or "", args.telemetry)
    log = configure(cfg.logging.level, cfg.logging.format, cfg.logging.path)
    reload_from = args.config or (DEFAULT_CONFIG if os.path.exists(DEFAULT_CONFIG) else None)
    result = app.run_realtime(
        cfg,
        log,
        args.duration,
        args.telemetry,
        args.controller,
        config_path=os.path.abspath(reload_from) if reload_from else None,  # SIGHUP re-reads it
    )
    summary = result.as_dict()
    _print_summary(summary, args.json)
    return _telemetry_status(result)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from hal.sim.excitation import parse_scenario
    from regenctl.runtime import app
    from regenctl.runtime.log import configure
    from regenctl.studies.evaluation.runs import TruthAccumulator, simulation_summary

    cfg = app.with_overrides(_load(args.config), plant=args.plant, seed=args.seed)
    log = configure("warning", cfg.logging.format, cfg.logging.path)
    excitation = None
    if args.scenario:
        excitation = _parsed("--scenario", parse_scenario, args.scenario, cfg.hal.sim.excitation)
    _check_run_args(args, cfg)
    sim = app.simulate(
        cfg,
        log,
        duration_s=args.duration,
        excitation=excitation,
        controller_spec=args.controller,
        telemetry_path=args.telemetry or None,
        progress=_sim_progress(),
        stream_truth=TruthAccumulator(cfg.hal.sim.dt_s),  # flat memory over hours
    )
    if sys.stderr.isatty():
        print(file=sys.stderr)
    summary = {"scenario": args.scenario or cfg.hal.sim.excitation.kind, "plant": cfg.hal.sim.plant}
    summary.update(simulation_summary(sim))
    _print_summary(summary, args.json)
    return _telemetry_status(sim.loop)


def _need_matplotlib() -> None:
    """--plots needs the optional plotting dependency; say how to get it."""
    import importlib.util

    if importlib.util.find_spec("matplotlib") is None:
        raise UsageError("--plots needs matplotlib: pip install 'regenctl[plots]'")


def _telemetry_status(result: Any) -> int:
    """Exit status of a run: 1 (with an error line) when telemetry lost rows, else 0."""
    lost = result.telemetry_rows_lost
    if lost:
        _err(
            f"error: telemetry: {lost} of {result.cycles} rows did not reach the file "
            "(see the telemetry_error events)"
        )
        return 1
    return 0


def _progress() -> Any:
    """A progress printer for a terminal; None when standard error is piped."""
    if not sys.stderr.isatty():
        return None
    return lambda line: print(f"  {line}", file=sys.stderr, flush=True)


def _sim_progress() -> Any:
    """A one-line ``simulated 120 / 3600 s`` counter on a terminal; None when piped."""
    if not sys.stderr.isatty():
        return None

    def show(done_s: float, total_s: float | None) -> None:
        total = f" / {total_s:.0f}" if total_s else ""
        print(f"\r  simulated {done_s:.0f}{total} s", end="", file=sys.stderr, flush=True)

    return show


def _frequencies(text: str) -> list[float]:
    try:
        freqs = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"expected comma-separated frequencies in Hz, got {text!r}") from None
    if not freqs or any(not (0 < f < 50) for f in freqs):
        raise ValueError(f"expected frequencies between 0 and 50 Hz, got {text!r}")
    return freqs


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from hal.sim.excitation import parse_scenario
    from regenctl.runtime import app
    from regenctl.studies.evaluation import compare, plots, report

    cfg = app.with_overrides(_load(args.config), plant=args.plant, seed=args.seed)
    exc = cfg.hal.sim.excitation
    if args.scenario:
        exc = _parsed("--scenario", parse_scenario, args.scenario, cfg.hal.sim.excitation)
    controllers = _parsed("--controllers", report.parse_controllers, args.controllers)
    for spec in controllers:
        if spec != "best-fixed":
            _parsed("--controllers", lambda sp: app.build_law(cfg, sp), spec)
    dwells = _parsed("--dwells", _frequencies, args.dwells) if args.dwells else None
    if args.plots:
        import os

        _need_matplotlib()
        os.makedirs(args.plots, exist_ok=True)  # fail now, not after the simulations
    result = _parsed(
        "--controllers",
        lambda c: compare.evaluate(
            cfg, exc, c, args.duration, progress=_progress(), dwells_hz=dwells, bound=args.bound
        ),
        controllers,
    )
    if args.plots:
        result_plots = plots.write_comparison_plots(result, args.plots)
    print(json.dumps(result.to_dict(), indent=2) if args.json else result.text())
    if args.plots and not args.json:
        print(f"plots: {len(result_plots)} files in {args.plots}")
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    import os

    from regenctl.studies.evaluation import analysis

    if not os.path.isfile(args.telemetry):
        raise UsageError(f"{args.telemetry}: no such file")
    if args.plots:
        _need_matplotlib()
    deg_per_ohm = 2.0
    if args.config:
        from regenctl.runtime.config import load_config

        deg_per_ohm = load_config(args.config).control.rheostat.deg_per_ohm
    report = _parsed(
        "",
        lambda p: analysis.analyze_telemetry(
            p, plots_dir=args.plots, settle_s=args.settle, deg_per_ohm=deg_per_ohm
        ),
        args.telemetry,
    )
    print(json.dumps(report, indent=2) if args.json else analysis.telemetry_text(report))
    return 0


def _cmd_bound(args: argparse.Namespace) -> int:
    from regenctl.cli import bound as bound_cli

    return bound_cli.run_command(args, _load(args.config))


def _cmd_replay(args: argparse.Namespace) -> int:
    """``regenctl replay TRACE``: the trace's sensor frames (decoded and checked as the live CAN
    backend does) feed the loop; a drive that only records takes the commands. The run ends with
    the trace; the summary adds the trace's frame counters and how the replayed commands differ
    from the ones recorded in the trace (RHEO_CMD)."""
    import dataclasses

    from hal.base import HalInitError, VirtualClock, WallClock
    from hal.can.replay import RecordingDrive, TraceSensorSource, compare_commands
    from regenctl.runtime import app
    from regenctl.runtime.log import configure
    from regenctl.runtime.telemetry.writer import TelemetryWriter, replace_path

    cfg = _load(args.config)
    # the trace's rheostat followed the recorded commands, not these: no tracking detection
    detect = dataclasses.replace(cfg.loop.detect, tracking_tol_deg=0.0)
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, detect=detect))
    log = configure("warning", cfg.logging.format, cfg.logging.path)
    law = _parsed("--controller", lambda sp: app.build_law(cfg, sp), args.controller)
    clock = WallClock(spin_s=cfg.loop.spin_s) if args.realtime else VirtualClock()
    sensors = TraceSensorSource(args.trace, cfg.hal.section("can"), clock)
    drive = RecordingDrive(clock)
    try:
        sensors.open()
    except HalInitError as exc:
        raise UsageError(str(exc)) from None
    telemetry = None
    if args.telemetry:
        telemetry = TelemetryWriter(replace_path(cfg.telemetry, args.telemetry))
    loop = app.build_loop(
        cfg, sensors, drive, app.build_controller(cfg, law), clock, telemetry, log, args.realtime
    )
    sensors.on_end = loop.request_stop
    try:
        result = app.execute(loop, telemetry, None)
    finally:
        sensors.close()
    summary: dict[str, Any] = {"trace": args.trace, "law": law.spec()}
    summary["trace_s"] = round(sensors.duration_s or 0.0, 6)
    summary["trace_frames"] = sensors.frames_read
    summary.update(result.as_dict())
    summary.update(compare_commands(sensors, drive))
    for key, value in sensors.diagnostics().items():
        if ("." in key and not key.endswith(".received")) or key == "unknown_id":
            summary[key] = value
    if sensors.error:
        summary["trace_error"] = sensors.error
    _print_summary(summary, args.json)
    status = _telemetry_status(result)
    if sensors.error:
        _err(f"error: {args.trace}: damaged after {sensors.frames_read} frames: {sensors.error}")
        status = max(status, 1)
    return status


def _cmd_plant(args: argparse.Namespace) -> int:
    """The bench's plant process; loads only hal (no controller code, see hal.sim.bench)."""
    from hal.sim.bench import plant_overrides, run_plant
    from regenctl.runtime.log import configure

    log = configure("info", "json", "")
    summary = run_plant(args.config, args.duration, args.record, log, **plant_overrides(args))
    _print_summary(summary, args.json)
    return 0


def _cmd_check_config(args: argparse.Namespace) -> int:
    from regenctl.runtime.config import check_paths, load_config, render

    cfg = load_config(args.file)
    check_paths(cfg, args.file)
    print(f"# {args.file}: valid. Effective configuration (defaults filled in).")
    print("# (live) marks the keys a running daemon can take over at a cycle boundary;")
    print("# SIGHUP (systemctl reload regenctl) applies them; other keys need a restart.")
    for text in cfg.warnings():
        print(f"# warning: {text}")
    print(render(cfg))
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    from regenctl.cli import status

    return status.run(args)


def _cmd_campaign(args: argparse.Namespace) -> int:
    from regenctl.studies import campaign as faults

    return faults.run(args)


def _cmd_tune(args: argparse.Namespace) -> int:
    from regenctl.studies.tune import run_cli

    return run_cli(args, _load(args.config))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``regenctl`` console script; returns the exit status."""
    signals.install(argv)  # first: every signal handled or blocked from here on (a daemon)
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # a usage error (one line, printed) or --help
        return exc.code if isinstance(exc.code, int) else 2
    from hal.base import HalError
    from hal.params import ConfigError

    handlers = {
        "run": _cmd_run,
        "simulate": _cmd_simulate,
        "evaluate": _cmd_evaluate,
        "analyze": _cmd_analyze,
        "replay": _cmd_replay,
        "bound": _cmd_bound,
        "check-config": _cmd_check_config,
        "plant": _cmd_plant,
        "tune": _cmd_tune,
        "status": _cmd_status,
        "campaign": _cmd_campaign,
    }
    from regenctl.cli.design import HANDLERS as DESIGN_HANDLERS

    handlers.update(DESIGN_HANDLERS)
    try:
        return handlers[args.command](args)
    except ConfigError as exc:
        _err(f"error: {exc}")
        return 2
    except HalError as exc:
        if isinstance(exc, ValueError):  # a bad input file (e.g. a replay CSV), not the hardware
            _err(f"error: {exc}")
            return 2
        _err(f"error: hardware: {exc}")
        return 3
    except UsageError as exc:
        _err(f"error: {exc}")
        return 2
    except OSError as exc:
        if isinstance(exc, BrokenPipeError):  # `regenctl ... | head`: the reader left
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 1
        where = f"{exc.filename}: " if exc.filename else ""
        _err(f"error: {where}{exc.strerror or exc}")
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
