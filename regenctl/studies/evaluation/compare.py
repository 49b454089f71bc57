"""Controller comparison on one seeded excitation (the paper's Section 4, Tables 3 and 4).

:func:`evaluate` runs each controller through :func:`regenctl.runtime.app.simulate` on the same
floor motion (the excitation is seeded by ``cfg.hal.sim.seed`` and does not depend on the seat),
takes the ISO 2631-1 figures of paper Eq. 25 from the seat's *true* acceleration at the plant's
internal rate (1 kHz by default), the harvesting figures from the true load current and power,
and keeps only decimated traces for the plots. ``best-fixed`` searches the constant resistance
that minimises FW-RMS (the strongest passive baseline this seat can have).
:func:`regenctl.studies.evaluation.analysis.analyze_telemetry` gives the same figures from a
recorded 100 Hz telemetry CSV; the tables are laid out by :mod:`regenctl.studies.evaluation.report`
and drawn by
:mod:`regenctl.studies.evaluation.plots`.

How the CLI calls this module (``regenctl evaluate``)::

    import json, sys
    from hal.sim.excitation import parse_scenario
    from regenctl.runtime import app
    from regenctl.studies.evaluation import compare, plots, report

    cfg = app.with_overrides(cfg, plant=args.plant)            # plant None keeps the config's
    exc = parse_scenario(args.scenario, cfg.hal.sim.excitation)
    progress = (lambda s: print(s, file=sys.stderr)) if sys.stderr.isatty() else None
    result = compare.evaluate(cfg, exc, report.parse_controllers(args.controllers),
                              args.duration, progress=progress)
    print(json.dumps(result.to_dict(), indent=2) if args.json else result.text())
    if args.plots:
        plots.write_comparison_plots(result, args.plots, args.scenario)

Force in the force-displacement plots: the truth column ``susp_force``, the total suspension
force on the seat mass, equal to m zs'' (spring, generator, friction and end stops together;
Eq. 8 with the rotor inertia term), against the deflection h = zs - zv.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hal.params import param
from hal.sim.excitation import ExcitationParams, make_excitation
from regenctl.studies.evaluation.iso2631 import ride_metrics
from regenctl.studies.evaluation.report import (
    BEST_FIXED,
    DEFAULT_CONTROLLERS,
    EXTRA_ROWS,
    TABLE3_ROWS,
    TABLE4_ROWS,
    describe_excitation,
    display_name,
    fmt_pct,
    fmt_value,
    format_table,
    json_floats,
    table4,
)
from regenctl.studies.evaluation.runs import run_metrics
from regenctl.studies.evaluation.transmissibility import (
    TransmissibilityEstimate,
    dwell_sweep,
    h1_transmissibility,
)

Progress = Callable[[str], None] | None

#: The standard random scenario (docs/evaluation.md): ISO 8608 class C at 34 km/h through the
#: quarter-car cabin filter (body 2 Hz, zeta 0.3; wheel 10 Hz; mass ratio 0.15), scaled so the
#: designed floor a_w is 1.118 m/s^2 (the paper's, from its SEAT values). Evaluate 60 s after
#: 5 s of settling, with :data:`STANDARD_SEED`.
STANDARD_RANDOM_SCENARIO = (
    "random:iso_class=C,speed_kmh=34,cabin=quarter_car,body_freq_hz=2,body_damping=0.3,"
    "wheel_freq_hz=10,mass_ratio=0.15,low_cut_cpm=0.01,envelope_cpm=5,scale=1.01"
)
#: Seed (``hal.sim.seed``) of the standard random scenario: its 60 s realisation has a floor
#: FW-RMS of 1.114 m/s^2, the closest of seeds 0..4 to the design value.
STANDARD_SEED = 2


@dataclass(frozen=True)
class CompareParams:
    """Settings of a comparison (defaults are what ``regenctl evaluate`` uses)."""

    random_settle_s: float = param(
        5.0,
        unit="s",
        lo=0.0,
        hi=600.0,
        doc="random excitation: simulated before the evaluated window (road and seat start at "
        "rest; the road elevation needs about 3 / (2 pi n_c V) s)",
    )
    sine_settle_extra_s: float = param(
        5.0,
        unit="s",
        lo=0.0,
        hi=600.0,
        doc="sine excitation: settling after the fade-in, about 4 time constants of the "
        "softest seat (1 / (zeta wn) = 1.2 s at 50 Ohm)",
    )
    default_duration_s: float = param(
        60.0, unit="s", lo=1.0, hi=1e5, doc="evaluated length of an endless excitation"
    )
    best_fixed_grid_ohm: tuple[float, ...] = param(
        (0.0, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0),
        unit="Ohm",
        lo=0.0,
        hi=1000.0,
        doc="best-fixed: coarse grid of resistances (clipped to the rheostat's range)",
    )
    best_fixed_xatol_ohm: float = param(
        0.5, unit="Ohm", lo=1e-3, hi=50.0, doc="best-fixed: tolerance of the bounded refinement"
    )
    best_fixed_maxiter: int = param(
        12, lo=1, hi=100, doc="best-fixed: most refinement runs after the grid"
    )
    h1_resolution_hz: float = param(
        0.2,
        unit="Hz",
        lo=0.01,
        hi=5.0,
        doc="random runs: Welch bin spacing of the H1 transmissibility",
    )
    h1_band_hz: tuple[float, float] = param(
        (0.3, 10.0), unit="Hz", lo=0.0, hi=500.0, doc="random runs: H1 band kept for plots"
    )
    dwell_acc_mps2: float = param(
        1.5,
        unit="m/s^2",
        lo=0.01,
        hi=50.0,
        doc="sine dwells: floor acceleration amplitude, the same at every frequency",
    )
    dwell_max_amplitude_m: float = param(
        0.1,
        unit="m",
        lo=1e-4,
        hi=0.5,
        doc="sine dwells: cap on the floor displacement amplitude (low frequencies)",
    )
    dwell_measure_periods: float = param(
        8.0, lo=1.0, hi=1000.0, doc="sine dwells: periods fitted after settling (at least 4 s)"
    )
    plot_rate_hz: float = param(
        250.0,
        unit="Hz",
        lo=10.0,
        hi=1e5,
        doc="traces kept for plots are decimated (by stride) to about this rate",
    )


#: Floor frequencies (Hz) of the transmissibility dwells, 0.5 to 8 Hz (the paper's Fig. 18).
DEFAULT_DWELLS_HZ: tuple[float, ...] = (
    0.5,
    0.8,
    1.0,
    1.2,
    1.4,
    1.6,
    1.8,
    2.0,
    2.5,
    3.0,
    4.0,
    5.0,
    6.0,
    8.0,
)


@dataclass
class Traces:
    """Decimated time series of one run, for the plots (SI units; force = m zs'', N)."""

    t: np.ndarray
    seat_acc: np.ndarray
    floor_acc: np.ndarray
    re_ohm: np.ndarray
    current: np.ndarray
    power: np.ndarray
    h: np.ndarray
    force: np.ndarray


@dataclass
class Run:
    """One controller's run: its figures and (for shown runs) decimated traces.

    Attributes:
        controller: the form asked for (``hinf``, ``fixed:0``, ``best-fixed``, ...).
        law: the law that ran, in :func:`regenctl.runtime.control.laws.parse_controller` form.
        metrics: ride figures (:func:`ride_metrics` keys) plus :func:`run_metrics` keys,
            ``end_stop_hits``, ``missed_deadlines``, ``fail_safe_cycles``, ``wall_s``.
        traces: decimated traces (None once dropped).
        h1: H1 transmissibility from the run (random excitation only).
    """

    controller: str
    law: str
    metrics: dict[str, float]
    traces: Traces | None = None
    h1: TransmissibilityEstimate | None = None


@dataclass
class BestFixed:
    """Result of the best-fixed search: the resistance found and every run it took.

    Attributes:
        re_ohm: the resistance found (Ohm).
        fw_rms: its FW-RMS (m/s^2).
        tried: every resistance evaluated with its FW-RMS, ascending.
        reused_from: requested ``fixed:X`` controllers whose runs the search reused instead
            of simulating their resistance again (filled by :func:`evaluate`).
        search_simulations: simulations run for the search itself (``runs`` minus the
            reused ones; filled by :func:`evaluate`).
        simulations: every simulation of its own: ``search_simulations`` plus one more run
            of the chosen resistance with traces when it is not a requested ``fixed:X`` run
            (the search runs keep no traces).
    """

    re_ohm: float
    fw_rms: float
    tried: list[tuple[float, float]]
    simulations: int = 0
    search_simulations: int = 0
    reused_from: list[str] = field(default_factory=list)

    @property
    def runs(self) -> int:
        """Resistances the search evaluated (grid plus refinement, repeats not counted)."""
        return len(self.tried)

    def summary(self) -> str:
        """One line: the resistance, and how many resistances and simulations it took."""
        reused = len(self.reused_from)
        text = (
            f"{self.re_ohm:.2f} Ohm (FW-RMS {self.fw_rms:.4f} m/s^2): {self.runs} resistances "
            f"tried, {self.search_simulations} of them simulated for the search"
        )
        if reused:
            text += f" (the other {reused} reused from the requested {', '.join(self.reused_from)})"
        extra = self.simulations - self.search_simulations
        if extra:
            text += f", plus {extra} run of the chosen resistance with traces"
        return f"{text}; {self.simulations} simulations in all"


@dataclass
class Comparison:
    """Everything :func:`evaluate` found, with Table 3 / Table 4 views."""

    title: str
    plant: str
    seed: int
    duration_s: float
    settle_s: float
    fs_hz: float
    runs: dict[str, Run]
    best_fixed: BestFixed | None = None
    transmissibility: dict[str, TransmissibilityEstimate] = field(default_factory=dict)
    transmissibility_method: str = ""
    #: lines printed after the tables, and extra top-level keys of :meth:`to_dict` (the bound)
    notes: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def controllers(self) -> list[str]:
        return list(self.runs)

    @property
    def floor(self) -> dict[str, float]:
        """Floor (seat base) figures: the same for every controller."""
        m = next(iter(self.runs.values())).metrics
        return {k: m[k] for k in ("floor_rms", "floor_fw_rms", "floor_vdv")}

    def table3(self) -> dict[str, dict[str, float]]:
        """Row key -> controller -> value, for :data:`TABLE3_ROWS` and :data:`EXTRA_ROWS`."""
        rows = {**TABLE3_ROWS, **EXTRA_ROWS}
        return {r: {c: float(run.metrics[r]) for c, run in self.runs.items()} for r in rows}

    def table4(self) -> dict[str, dict[str, float]]:
        """Percent change of the first controller against each other one (:func:`table4`)."""
        return table4(self.table3(), self.controllers[0], TABLE4_ROWS)

    def labels(self) -> dict[str, str]:
        """Controller -> plot label (``best-fixed`` shows the resistance it found)."""
        return {
            c: ("bound" if c == "bound" else display_name(c, run.law))
            for c, run in self.runs.items()
        }

    def text(self) -> str:
        """The report ``regenctl evaluate`` prints: header, Table 3, Table 4."""
        f = self.floor
        cols = self.controllers
        lines = [
            f"Scenario: {self.title}",
            f"Plant: {self.plant}, seed {self.seed}; {self.duration_s:g} s evaluated after "
            f"{self.settle_s:g} s settling; ISO 2631-1 Wk at {self.fs_hz:g} Hz (true plant "
            "signals)",
            f"Floor: RMS {f['floor_rms']:.4f} m/s^2, FW-RMS {f['floor_fw_rms']:.4f} m/s^2, "
            f"VDV {f['floor_vdv']:.4f} m/s^1.75",
        ]
        if self.best_fixed is not None:
            lines.append(f"best-fixed: {self.best_fixed.summary()}")
        lines.append("")
        t3 = self.table3()
        lines.append("Table 3")
        lines += format_table(
            {TABLE3_ROWS.get(r, EXTRA_ROWS.get(r, r)): t3[r] for r in t3}, cols, fmt_value
        )
        if len(cols) > 1:  # one controller: nothing to compare it with
            lines.append("")
            lines.append(
                f"Table 4: {cols[0]} against each other controller, (first - other) / other"
            )
            t4 = self.table4()
            lines += format_table(
                {TABLE3_ROWS.get(r, EXTRA_ROWS.get(r, r)): t4[r] for r in t4}, cols[1:], fmt_pct
            )
        if self.notes:
            lines += ["", *self.notes]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (``regenctl evaluate --json``)."""
        out: dict[str, Any] = {
            "scenario": self.title,
            "plant": self.plant,
            "seed": self.seed,
            "duration_s": self.duration_s,
            "settle_s": self.settle_s,
            "fs_hz": self.fs_hz,
            "controllers": self.controllers,
            "laws": {c: r.law for c, r in self.runs.items()},
            "floor": self.floor,
            "table3": self.table3(),
            "table4": json_floats(self.table4()),
            "runs": {c: json_floats(r.metrics) for c, r in self.runs.items()},
        }
        if self.best_fixed is not None:
            b = self.best_fixed
            out["best_fixed"] = {
                "re_ohm": b.re_ohm,
                "fw_rms": b.fw_rms,
                "runs": b.runs,
                "search_simulations": b.search_simulations,
                "reused_from": list(b.reused_from),
                "simulations": b.simulations,
                "tried": [[re, fw] for re, fw in b.tried],
            }
        if self.transmissibility:
            out["transmissibility"] = {
                "method": self.transmissibility_method,
                "curves": {
                    c: {"f_hz": e.freq_hz.tolist(), "T": e.magnitude.tolist()}
                    for c, e in self.transmissibility.items()
                },
            }
        out.update(self.extra)
        return out


# --- running ----------------------------------------------------------------------------------
def default_settle_s(exc: ExcitationParams, params: CompareParams | None = None) -> float:
    """Time simulated before the evaluated window: random 5 s, sine fade-in + 5 s, else 0
    (a sweep or bump is evaluated whole, as the paper does)."""
    p = params or CompareParams()
    if exc.kind == "random":
        return p.random_settle_s
    if exc.kind == "sine":
        return exc.sine.fade_in_periods / exc.sine.freq_hz + p.sine_settle_extra_s
    return 0.0


def natural_duration_s(
    cfg: Any, exc: ExcitationParams, params: CompareParams | None = None
) -> float:
    """The excitation's own length (sweep T, bump incl. tail, replay file) or the default."""
    p = params or CompareParams()
    d = make_excitation(exc, dt_s=cfg.hal.sim.dt_s, seed=cfg.hal.sim.seed).duration_s
    return float(d) if d else p.default_duration_s


def _window(
    truth: Mapping[str, np.ndarray], settle_s: float, duration_s: float, dt_s: float
) -> dict[str, np.ndarray]:
    """The ``duration_s / dt_s`` truth rows of the steps ending in (settle_s, settle_s +
    duration_s] (row 0 is the state at t = 0, row k the state after step k)."""
    t = truth["t"]
    start = int(np.searchsorted(t, settle_s + 0.5 * dt_s))
    stop = start + round(duration_s / dt_s)
    return {k: v[start:stop] for k, v in truth.items()}


def decimated_traces(w: Mapping[str, np.ndarray], stride: int) -> Traces:
    """The plot traces of a truth record ``w`` (``OUT_COLUMNS``), every ``stride``-th row."""
    s = slice(None, None, stride)
    return Traces(
        t=w["t"][s].copy(),
        seat_acc=w["zs_acc"][s].copy(),
        floor_acc=w["zv_acc"][s].copy(),
        re_ohm=w["re_ohm"][s].copy(),
        current=w["load_current"][s].copy(),
        power=w["power"][s].copy(),
        h=w["h"][s].copy(),
        force=w["susp_force"][s].copy(),
    )


def simulate_run(
    cfg: Any,
    exc: ExcitationParams,
    controller: str,
    law_spec: str,
    duration_s: float,
    settle_s: float,
    params: CompareParams | None = None,
    keep_traces: bool = True,
    h1: bool = False,
) -> Run:
    """One :func:`regenctl.runtime.app.simulate` run of ``law_spec``, reduced to a :class:`Run`.

    Simulates ``settle_s + duration_s`` seconds and evaluates the last ``duration_s``. The
    truth record streams into a :class:`regenctl.studies.evaluation.runs.WindowAccumulator`, so
    memory does not grow with the run: a window of up to ``runs.EXACT_S`` (120 s) is kept whole and
    evaluated as before; a longer one is evaluated on the fly (Wk as the streamed IIR filter,
    Welch H1 segment by segment, traces of its first ``runs.TRACE_MAX_S`` seconds only).
    """
    from regenctl.runtime import app
    from regenctl.studies.evaluation.runs import WindowAccumulator

    p = params or CompareParams()
    dt = float(cfg.hal.sim.dt_s)
    fs = 1.0 / dt
    stride = max(1, round(fs / p.plot_rate_hz))
    acc = WindowAccumulator(dt, settle_s, duration_s, stride, p.h1_resolution_hz if h1 else None)
    wall0 = time.perf_counter()
    # one control period more: the plant's record ends at the last cycle, not at the duration
    sim = app.simulate(
        cfg,
        duration_s=settle_s + duration_s + cfg.period_s,
        excitation=exc,
        controller_spec=law_spec,
        stream_truth=acc,
    )
    wall = time.perf_counter() - wall0
    w = acc.window()
    if w is None:  # a long window, evaluated on the fly
        return _streamed_run(acc, sim, controller, law_spec, wall, p, keep_traces, h1)
    metrics: dict[str, float] = dict(ride_metrics(w["zs_acc"], w["zv_acc"], fs))
    metrics.update(run_metrics(w))
    metrics["end_stop_hits"] = float(sim.end_stop_hits)
    metrics["missed_deadlines"] = float(sim.loop.missed_deadlines)
    metrics["fail_safe_cycles"] = float(sim.loop.fail_safe_cycles)
    metrics["wall_s"] = wall
    run = Run(controller=controller, law=law_spec, metrics=metrics)
    if keep_traces:
        run.traces = decimated_traces(w, max(1, round(fs / p.plot_rate_hz)))
    if h1 and metrics["duration_s"] >= 2.0 / p.h1_resolution_hz:
        lo, hi = p.h1_band_hz
        est = h1_transmissibility(w["zv_acc"], w["zs_acc"], fs, resolution_hz=p.h1_resolution_hz)
        keep = (est.freq_hz >= lo) & (est.freq_hz <= hi)
        run.h1 = TransmissibilityEstimate(
            est.freq_hz[keep],
            est.magnitude[keep],
            est.phase_rad[keep],
            None if est.coherence is None else est.coherence[keep],
        )
    return run


def _streamed_run(
    acc: Any,
    sim: Any,
    controller: str,
    law_spec: str,
    wall: float,
    p: CompareParams,
    keep_traces: bool,
    h1: bool,
) -> Run:
    """:func:`simulate_run`'s :class:`Run` from a streamed WindowAccumulator."""
    metrics: dict[str, float] = dict(acc.ride_metrics())
    metrics.update(acc.run_metrics())
    metrics["end_stop_hits"] = float(sim.end_stop_hits)
    metrics["missed_deadlines"] = float(sim.loop.missed_deadlines)
    metrics["fail_safe_cycles"] = float(sim.loop.fail_safe_cycles)
    metrics["wall_s"] = wall
    run = Run(controller=controller, law=law_spec, metrics=metrics)
    if keep_traces:
        run.traces = decimated_traces(acc.traces(), 1)
    est = acc.h1() if h1 else None
    if est is not None:
        lo, hi = p.h1_band_hz
        keep = (est.freq_hz >= lo) & (est.freq_hz <= hi)
        run.h1 = TransmissibilityEstimate(
            est.freq_hz[keep], est.magnitude[keep], est.phase_rad[keep], est.coherence[keep]
        )
    return run


def _say(progress: Progress, text: str) -> None:
    if progress is not None:
        progress(text)


def _rheostat_range(cfg: Any) -> tuple[float, float]:
    r = cfg.hal.sim.rheostat
    return float(r.r_min_ohm), float(r.r_max_ohm)


def find_best_fixed(
    objective: Callable[[float], float],
    lo_ohm: float,
    hi_ohm: float,
    params: CompareParams | None = None,
) -> BestFixed:
    """Minimise ``objective(Re)`` (FW-RMS) over [lo_ohm, hi_ohm]: the coarse grid first, then
    a bounded scalar refinement (Brent, ``scipy.optimize.minimize_scalar``) on the bracket
    around the best grid point. The result is the best resistance *tried*, so it is never
    worse than any grid point. Repeated resistances are evaluated once."""
    from scipy.optimize import minimize_scalar

    p = params or CompareParams()
    seen: dict[float, float] = {}

    def f(re: float) -> float:
        key = round(float(re), 3)  # 1 mOhm: a refinement step onto a grid point is a repeat
        if key not in seen:
            seen[key] = float(objective(key))
        return seen[key]

    grid = sorted(
        {float(min(max(g, lo_ohm), hi_ohm)) for g in p.best_fixed_grid_ohm} | {lo_ohm, hi_ohm}
    )
    values = [f(g) for g in grid]
    k = int(np.argmin(values))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    if b - a > p.best_fixed_xatol_ohm:
        minimize_scalar(
            f,
            bounds=(a, b),
            method="bounded",
            options={"xatol": p.best_fixed_xatol_ohm, "maxiter": p.best_fixed_maxiter},
        )
    best = min(seen, key=lambda r: (seen[r], r))
    return BestFixed(re_ohm=best, fw_rms=seen[best], tried=sorted(seen.items()))


def evaluate(
    cfg: Any,
    excitation: ExcitationParams,
    controllers: Sequence[str] = DEFAULT_CONTROLLERS,
    duration_s: float | None = None,
    progress: Progress = None,
    settle_s: float | None = None,
    dwells_hz: Sequence[float] | None = None,
    params: CompareParams | None = None,
    title: str | None = None,
    traces: bool = True,
) -> Comparison:
    """Run every controller on the same seeded excitation and compare them (Tables 3 and 4).

    Args:
        cfg: a :class:`regenctl.runtime.config.Config` (plant, seed, controller model, loop rate).
        excitation: the floor motion (e.g. from :func:`hal.sim.excitation.parse_scenario`).
        controllers: forms of :func:`regenctl.runtime.control.laws.parse_controller` or
            ``best-fixed``; the first is the one Table 4 compares against the others.
        duration_s: evaluated length (s); default the excitation's natural length (sweep
            40 s, bump with its tail) or 60 s.
        progress: called with one line per simulation (the CLI passes a stderr printer on a
            terminal only).
        settle_s: simulated before the evaluated window (s); default
            :func:`default_settle_s`.
        dwells_hz: when given, the transmissibility comes from sine dwells at these
            frequencies (Fig. 18) for every controller; otherwise a random excitation gives
            the H1 estimate from each run itself.
        params: comparison settings.
        title: scenario title; default :func:`describe_excitation`.
        traces: keep each run's decimated traces for the plots
            (:func:`~regenctl.studies.evaluation.plots.write_comparison_plots`): about 10 MB per
            controller (600 s at 250 Hz); leave them out when nothing is plotted.

    The comfort bound as one more run: :func:`regenctl.studies.bound.optimum.evaluate_with_bound`
    (the bound builds on this module, not the other way round).

    Raises:
        ValueError: an unknown controller form, a repeated controller, or none.
    """
    p = params or CompareParams()
    names, specs = _checked_controllers(controllers)
    settle = default_settle_s(excitation, p) if settle_s is None else float(settle_s)
    if settle < 0:
        raise ValueError(f"settle_s must be >= 0, got {settle}")
    duration = natural_duration_s(cfg, excitation, p) if duration_s is None else float(duration_s)
    if not duration > 0:
        raise ValueError(f"duration must be positive, got {duration}")
    want_h1 = excitation.kind == "random" and dwells_hz is None
    runner = _Runner(cfg, excitation, duration, settle, p, want_h1, progress)
    runs = {c: runner.run(c, specs[c], True, traces) for c in names if c != BEST_FIXED}
    best = None
    if BEST_FIXED in names:
        best, runs[BEST_FIXED] = _best_fixed_run(cfg, runs, runner, p, traces)
    runs = {c: runs[c] for c in names}
    floors = {round(r.metrics["floor_fw_rms"], 9) for r in runs.values()}
    if len(floors) != 1:
        raise RuntimeError(f"controllers saw different floor motions (FW-RMS {sorted(floors)})")
    result = Comparison(
        title=title or describe_excitation(excitation),
        plant=cfg.hal.sim.plant,
        seed=int(cfg.hal.sim.seed),
        duration_s=duration,
        settle_s=settle,
        fs_hz=1.0 / float(cfg.hal.sim.dt_s),
        runs=runs,
        best_fixed=best,
    )
    if dwells_hz is not None:
        result.transmissibility = dwell_curves(
            cfg, {c: r.law for c, r in runs.items()}, dwells_hz, progress, p
        )
        result.transmissibility_method = (
            f"sine dwells, floor acceleration amplitude {p.dwell_acc_mps2:g} m/s^2 "
            f"(displacement capped at {1000 * p.dwell_max_amplitude_m:g} mm)"
        )
    elif want_h1:
        result.transmissibility = {c: r.h1 for c, r in runs.items() if r.h1 is not None}
        result.transmissibility_method = (
            f"H1 = S_xy / S_xx from the random runs, {p.h1_resolution_hz:g} Hz bins"
        )
    return result


def _checked_controllers(controllers: Sequence[str]) -> tuple[list[str], dict[str, str | None]]:
    """The names in order and each one's law in canonical form (None for best-fixed)."""
    from regenctl.runtime.control.laws import parse_controller

    names = list(controllers)
    if not names:
        raise ValueError("no controllers to compare")
    if len(set(names)) != len(names):
        raise ValueError(f"controllers repeat: {names}")
    return names, {c: (None if c == BEST_FIXED else parse_controller(c).spec()) for c in names}


class _Runner:
    """One comparison's simulations (:func:`simulate_run`), counted and reported one line
    each."""

    def __init__(
        self,
        cfg: Any,
        excitation: ExcitationParams,
        duration_s: float,
        settle_s: float,
        params: CompareParams,
        want_h1: bool,
        progress: Progress,
    ) -> None:
        self.cfg, self.excitation, self.params = cfg, excitation, params
        self.duration_s, self.settle_s = duration_s, settle_s
        self.want_h1, self.progress = want_h1, progress
        self.count = 0

    def run(self, controller: str, spec: str | None, keep: bool, traces: bool = True) -> Run:
        """One simulation; ``keep``: a run of the table (its H1 when wanted, its traces when
        ``traces``), else a search step (figures only)."""
        r = simulate_run(
            self.cfg,
            self.excitation,
            controller,
            spec,  # type: ignore[arg-type]
            self.duration_s,
            self.settle_s,
            self.params,
            keep_traces=keep and traces,
            h1=self.want_h1 and keep,
        )
        self.count += 1
        m = r.metrics
        _say(
            self.progress,
            f"[{self.count}] {controller} ({spec}): FW-RMS {m['fw_rms']:.4f} m/s^2, "
            f"VDV {m['vdv']:.3f}, power RMS {m['power_rms_w']:.2f} W "
            f"({m['wall_s']:.1f} s)",
        )
        return r


def _best_fixed_run(
    cfg: Any, runs: Mapping[str, Run], runner: _Runner, p: CompareParams, traces: bool
) -> tuple[BestFixed, Run]:
    """The best fixed resistance (:func:`find_best_fixed`) and its run; a fixed law already
    among ``runs`` is reused, not simulated again."""
    from regenctl.runtime.control.laws import parse_controller

    known = {
        parse_controller(r.law).fixed_re_ohm: (c, r.metrics["fw_rms"])
        for c, r in runs.items()
        if parse_controller(r.law).fixed_re_ohm is not None
    }
    reused: list[str] = []

    def objective(re: float) -> float:
        if re in known:  # find_best_fixed evaluates each resistance once
            reused.append(known[re][0])
            return known[re][1]
        return runner.run(BEST_FIXED, f"fixed:{re!r}", keep=False).metrics["fw_rms"]

    lo, hi = _rheostat_range(cfg)
    before = runner.count
    best = find_best_fixed(objective, lo, hi, p)
    best.search_simulations = best.simulations = runner.count - before
    best.reused_from = reused
    same = [r for r in runs.values() if parse_controller(r.law).fixed_re_ohm == best.re_ohm]
    if same:
        return best, dataclasses.replace(same[0], controller=BEST_FIXED)
    run = runner.run(BEST_FIXED, f"fixed:{best.re_ohm!r}", True, traces)
    best.simulations += 1
    return best, run


def dwell_curves(
    cfg: Any,
    laws: Mapping[str, str],
    freqs_hz: Sequence[float],
    progress: Progress = None,
    params: CompareParams | None = None,
) -> dict[str, TransmissibilityEstimate]:
    """Transmissibility |a_seat / a_floor| from sine dwells, per controller (Fig. 18).

    Each dwell drives the floor at one frequency with acceleration amplitude
    ``params.dwell_acc_mps2`` (displacement capped at ``dwell_max_amplitude_m``), fades in over
    two periods, settles ``sine_settle_extra_s`` more, and the seat/floor amplitude ratio is
    fitted (:func:`regenctl.studies.evaluation.transmissibility.sine_component`) over at least
    ``dwell_measure_periods`` periods and 4 s of the steady part.

    Args:
        laws: controller name -> law in ``parse_controller`` form.
        freqs_hz: dwell frequencies (Hz).
    """
    from regenctl.runtime import app

    p = params or CompareParams()
    fs = 1.0 / float(cfg.hal.sim.dt_s)
    out: dict[str, TransmissibilityEstimate] = {}
    for name, spec in laws.items():
        t0 = time.perf_counter()
        dwells = []
        for f in freqs_hz:
            amp = min(p.dwell_acc_mps2 / (2 * math.pi * f) ** 2, p.dwell_max_amplitude_m)
            sine = dataclasses.replace(
                ExcitationParams().sine, freq_hz=float(f), amplitude_m=amp, fade_in_periods=2.0
            )
            exc = ExcitationParams(kind="sine", sine=sine)
            settle = default_settle_s(exc, p)
            measure = max(4.0, p.dwell_measure_periods / f)
            sim = app.simulate(
                cfg, duration_s=settle + measure, excitation=exc, controller_spec=spec
            )
            # keep only the steady part (settling differs per frequency), then drop the truth
            start = math.ceil(settle * fs)
            tr = sim.truth
            dwells.append((float(f), tr["zv_acc"][start:].copy(), tr["zs_acc"][start:].copy()))
            del sim, tr
        curve = dwell_sweep(dwells, fs, 0.0)
        out[name] = curve
        ipk = int(np.argmax(curve.magnitude))
        _say(
            progress,
            f"dwells {name} ({spec}): peak T {curve.magnitude[ipk]:.2f} at "
            f"{curve.freq_hz[ipk]:g} Hz, {len(freqs_hz)} dwells "
            f"({time.perf_counter() - t0:.1f} s)",
        )
    return out
