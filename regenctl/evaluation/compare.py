"""Controller comparison on one seeded excitation (the paper's Section 4, Tables 3 and 4).

:func:`evaluate` runs each controller through :func:`regenctl.app.simulate` on the same floor
motion (the excitation is seeded by ``cfg.hal.sim.seed`` and does not depend on the seat), takes
the ISO 2631-1 figures of paper Eq. 25 from the seat's *true* acceleration at the plant's
internal rate (1 kHz by default), the harvesting figures from the true load current and power,
and keeps only decimated traces for the plots. ``best-fixed`` searches the constant resistance
that minimises FW-RMS (the strongest passive baseline this seat can have).
:func:`analyze_telemetry` gives the same figures from a recorded 100 Hz telemetry CSV.

How the CLI calls this module (``regenctl evaluate`` / ``regenctl analyze``)::

    import json, sys
    from hal.sim.excitation import parse_scenario
    from regenctl import app
    from regenctl.evaluation import compare

    cfg = app.with_overrides(cfg, plant=args.plant)            # plant None keeps the config's
    exc = parse_scenario(args.scenario, cfg.hal.sim.excitation)
    progress = (lambda s: print(s, file=sys.stderr)) if sys.stderr.isatty() else None
    result = compare.evaluate(cfg, exc, compare.parse_controllers(args.controllers),
                              args.duration, progress=progress)
    print(json.dumps(result.to_dict(), indent=2) if args.json else result.text())
    if args.plots:
        compare.write_plots(result, args.plots, args.scenario)

    report = compare.analyze_telemetry(args.telemetry, plots_dir=args.plots)
    print(json.dumps(report, indent=2) if args.json else compare.telemetry_text(report))

Force in the force-displacement plots: the truth column ``susp_force``, the total suspension
force on the seat mass, equal to m zs'' (spring, generator, friction and end stops together;
Eq. 8 with the rotor inertia term), against the deflection h = zs - zv.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hal.base import CHANNEL_INDEX
from hal.params import param
from hal.sim.excitation import ExcitationParams, make_excitation
from regenctl.evaluation.iso2631 import CREST_FACTOR_LIMIT, ride_metrics
from regenctl.evaluation.runs import run_metrics
from regenctl.evaluation.transmissibility import (
    TransmissibilityEstimate,
    dwell_sweep,
    h1_transmissibility,
)

Progress = Callable[[str], None] | None

#: The comparison the issue asks for; the first one is the law Table 4 compares.
DEFAULT_CONTROLLERS: tuple[str, ...] = ("hinf", "fixed:0", "fixed:50", "best-fixed", "skyhook")
BEST_FIXED = "best-fixed"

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

#: The paper's Table 3 (random excitation, 80 kg): column -> row -> value.
PAPER_TABLE3: dict[str, dict[str, float]] = {
    "0 Ohm": {"rms": 0.9884, "fw_rms": 0.7372, "vdv": 2.072, "seat": 0.6594, "vdv_ratio": 0.5351},
    "50 Ohm": {"rms": 0.8496, "fw_rms": 0.6056, "vdv": 2.43, "seat": 0.5417, "vdv_ratio": 0.6276},
    "passive": {"rms": 0.9473, "fw_rms": 0.6922, "vdv": 1.962, "seat": 0.6191, "vdv_ratio": 0.5067},
    "semi-active": {
        "rms": 0.7694,
        "fw_rms": 0.5341,
        "vdv": 1.451,
        "seat": 0.4777,
        "vdv_ratio": 0.3747,
    },
}

#: Table 3 rows (the paper's five), key -> label.
TABLE3_ROWS: dict[str, str] = {
    "rms": "RMS (m/s^2)",
    "fw_rms": "FW-RMS (m/s^2)",
    "vdv": "VDV (m/s^1.75)",
    "seat": "SEAT",
    "vdv_ratio": "VDV ratio",
}
#: Further rows: peaks and the cost side (harvesting, stroke, end stops).
EXTRA_ROWS: dict[str, str] = {
    "mtvv": "MTVV (m/s^2)",
    "max_abs_seat_acc": "peak acc (m/s^2)",
    "crest": "crest factor",
    "power_rms_w": "power RMS (W)",
    "power_max_w": "power max (W)",
    "energy_j": "energy (J)",
    "current_rms_a": "current RMS (A)",
    "current_max_a": "current max (A)",
    "mean_re_ohm": "mean Re (Ohm)",
    "max_deflection_m": "max deflection (m)",
    "end_stop_hits": "end-stop hits",
}
#: Rows of Table 4 (percent change of the first controller against each other one): the
#: vibration figures only (a percentage of harvested power against 0 Ohm, which harvests
#: nothing, means nothing).
TABLE4_ROWS: tuple[str, ...] = (*TABLE3_ROWS, "mtvv", "max_abs_seat_acc")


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
        law: the law that ran, in :func:`regenctl.control.laws.parse_controller` form.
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
        return {c: display_name(c, run.law) for c, run in self.runs.items()}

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
            {TABLE3_ROWS.get(r, EXTRA_ROWS.get(r, r)): t3[r] for r in t3}, cols, _fmt_value
        )
        if len(cols) > 1:  # one controller: nothing to compare it with
            lines.append("")
            lines.append(
                f"Table 4: {cols[0]} against each other controller, (first - other) / other"
            )
            t4 = self.table4()
            lines += format_table(
                {TABLE3_ROWS.get(r, EXTRA_ROWS.get(r, r)): t4[r] for r in t4}, cols[1:], _fmt_pct
            )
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
            "table4": _json_floats(self.table4()),
            "runs": {c: _json_floats(r.metrics) for c, r in self.runs.items()},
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
        return out


# --- arithmetic -----------------------------------------------------------------------------
def percent_change(first: float, other: float) -> float:
    """(first - other) / other * 100 (percent; negative = ``first`` is lower). NaN if other = 0."""
    return (first - other) / other * 100.0 if other != 0 else math.nan


def table4(
    table3: Mapping[str, Mapping[str, float]], first: str, rows: Iterable[str] | None = None
) -> dict[str, dict[str, float]]:
    """Paper Table 4 from a Table 3 (row -> column -> value): percent change of column
    ``first`` against every other column, for ``rows`` (default all rows of ``table3``)."""
    keys = list(rows) if rows is not None else list(table3)
    out: dict[str, dict[str, float]] = {}
    for r in keys:
        row = table3[r]
        out[r] = {c: percent_change(row[first], v) for c, v in row.items() if c != first}
    return out


def transpose(columns: Mapping[str, Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Column -> row -> value into row -> column -> value (e.g. :data:`PAPER_TABLE3`)."""
    rows: dict[str, dict[str, float]] = {}
    for c, col in columns.items():
        for r, v in col.items():
            rows.setdefault(r, {})[c] = v
    return rows


def format_table(
    rows: Mapping[str, Mapping[str, float]],
    columns: Sequence[str],
    fmt: Callable[[float], str],
) -> list[str]:
    """Aligned plain-text lines: a header of ``columns``, then one line per row label."""
    width0 = max([len(r) for r in rows] + [1])
    cells = {r: [fmt(vals[c]) for c in columns] for r, vals in rows.items()}
    widths = [
        max(len(c), *(len(cells[r][j]) for r in rows)) if rows else len(c)
        for j, c in enumerate(columns)
    ]
    lines = [" " * width0 + "".join(f"  {c:>{w}}" for c, w in zip(columns, widths, strict=True))]
    for r, cs in cells.items():
        lines.append(
            f"{r:<{width0}}" + "".join(f"  {s:>{w}}" for s, w in zip(cs, widths, strict=True))
        )
    return lines


def _fmt_value(v: float) -> str:
    if not math.isfinite(v):
        return "n/a"
    if v == int(v) and abs(v) < 1e6:
        return f"{int(v)}"
    return f"{v:.4f}" if abs(v) < 100 else f"{v:.1f}"


def _fmt_pct(v: float) -> str:
    return f"{v:+.2f}%" if math.isfinite(v) else "n/a"


def _json_floats(d: Mapping[str, Any]) -> dict[str, Any]:
    """NaN/inf to None (JSON has no NaN), recursively."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out[k] = _json_floats(v)
        elif isinstance(v, float) and not math.isfinite(v):
            out[k] = None
        else:
            out[k] = v
    return out


# --- names ----------------------------------------------------------------------------------
def parse_controllers(text: str | Sequence[str] | None) -> list[str]:
    """``"hinf,fixed:0,fixed:50"`` into a list. A ``:`` form takes the commas after it while
    they are followed by numbers (``hinf:4600,-600``). None gives :data:`DEFAULT_CONTROLLERS`."""
    if text is None:
        return list(DEFAULT_CONTROLLERS)
    if not isinstance(text, str):
        return [str(t).strip() for t in text if str(t).strip()]
    out: list[str] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        if out and ":" in out[-1] and _is_number(part):
            out[-1] += "," + part
        else:
            out.append(part)
    return out


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def display_name(controller: str, law: str) -> str:
    """Label for plots and docs: ``H-infinity``, ``0 Ohm``, ``best 23.4 Ohm`` (best-fixed), ..."""
    from regenctl.control.laws import PAPER_GAINS, parse_controller

    if controller == BEST_FIXED:
        return f"best {parse_controller(law).fixed_re_ohm:.1f} Ohm"
    lw = parse_controller(law)
    if lw.fixed_re_ohm is not None:
        return f"{lw.fixed_re_ohm:g} Ohm"
    if getattr(lw, "gains", None) == PAPER_GAINS:
        return "H-infinity"
    return controller


def describe_excitation(exc: ExcitationParams) -> str:
    """One line naming an excitation and its main settings (plot and table titles)."""
    k = exc.kind
    if k == "sine":
        s = exc.sine
        return f"sine {s.freq_hz:g} Hz, {1000 * s.amplitude_m:g} mm"
    if k == "sweep":
        s = exc.sweep
        return (
            f"sweep {s.f0_hz:g} to {s.f1_hz:g} Hz in {s.duration_s:g} s, "
            f"{1000 * s.amplitude_m:g} mm"
        )
    if k == "bump":
        b = exc.bump
        return f"bump {1000 * b.height_m:g} mm x {b.length_m:g} m at {b.speed_kmh:g} km/h"
    if k == "random":
        r = exc.random
        cabin = (
            f"quarter-car cabin {r.body_freq_hz:g} Hz, zeta {r.body_damping:g}"
            if r.cabin == "quarter_car"
            else "no cabin filter"
        )
        scale = f", scale {r.scale:g}" if r.scale != 1.0 else ""
        return f"random ISO 8608 class {r.iso_class} at {r.speed_kmh:g} km/h, {cabin}{scale}"
    return f"replay {Path(exc.replay.path).name}"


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


def _decimated(w: Mapping[str, np.ndarray], stride: int) -> Traces:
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
    """One :func:`regenctl.app.simulate` run of ``law_spec``, reduced to a :class:`Run`.

    Simulates ``settle_s + duration_s`` seconds and evaluates the last ``duration_s``; the
    truth record is dropped before returning (only decimated traces are kept).
    """
    from regenctl import app

    p = params or CompareParams()
    wall0 = time.perf_counter()
    # one control period more: the plant's record ends at the last cycle, not at the duration
    sim = app.simulate(
        cfg,
        duration_s=settle_s + duration_s + cfg.period_s,
        excitation=exc,
        controller_spec=law_spec,
    )
    wall = time.perf_counter() - wall0
    dt = float(cfg.hal.sim.dt_s)
    fs = 1.0 / dt
    w = _window(sim.truth, settle_s, duration_s, dt)
    sim.truth = {}
    metrics: dict[str, float] = dict(ride_metrics(w["zs_acc"], w["zv_acc"], fs))
    metrics.update(run_metrics(w))
    metrics["end_stop_hits"] = float(sim.end_stop_hits)
    metrics["missed_deadlines"] = float(sim.loop.missed_deadlines)
    metrics["fail_safe_cycles"] = float(sim.loop.fail_safe_cycles)
    metrics["wall_s"] = wall
    run = Run(controller=controller, law=law_spec, metrics=metrics)
    if keep_traces:
        run.traces = _decimated(w, max(1, round(fs / p.plot_rate_hz)))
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
) -> Comparison:
    """Run every controller on the same seeded excitation and compare them (Tables 3 and 4).

    Args:
        cfg: a :class:`regenctl.config.Config` (plant, seed, controller model, loop rate).
        excitation: the floor motion (e.g. from :func:`hal.sim.excitation.parse_scenario`).
        controllers: forms of :func:`regenctl.control.laws.parse_controller` or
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

    Raises:
        ValueError: an unknown controller form, a repeated controller, or none.
    """
    from regenctl.control.laws import parse_controller

    p = params or CompareParams()
    names = list(controllers)
    if not names:
        raise ValueError("no controllers to compare")
    if len(set(names)) != len(names):
        raise ValueError(f"controllers repeat: {names}")
    specs = {c: (None if c == BEST_FIXED else parse_controller(c).spec()) for c in names}
    settle = default_settle_s(excitation, p) if settle_s is None else float(settle_s)
    if settle < 0:
        raise ValueError(f"settle_s must be >= 0, got {settle}")
    duration = natural_duration_s(cfg, excitation, p) if duration_s is None else float(duration_s)
    if not duration > 0:
        raise ValueError(f"duration must be positive, got {duration}")
    want_h1 = excitation.kind == "random" and dwells_hz is None
    total = [0]

    def run(controller: str, spec: str, keep: bool) -> Run:
        r = simulate_run(
            cfg,
            excitation,
            controller,
            spec,
            duration,
            settle,
            p,
            keep_traces=keep,
            h1=want_h1 and keep,
        )
        total[0] += 1
        m = r.metrics
        _say(
            progress,
            f"[{total[0]}] {controller} ({spec}): FW-RMS {m['fw_rms']:.4f} m/s^2, "
            f"VDV {m['vdv']:.3f}, power RMS {m['power_rms_w']:.2f} W "
            f"({m['wall_s']:.1f} s)",
        )
        return r

    runs: dict[str, Run] = {}
    for c in names:
        if c != BEST_FIXED:
            runs[c] = run(c, specs[c], keep=True)  # type: ignore[arg-type]
    best: BestFixed | None = None
    if BEST_FIXED in names:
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
            r = run(BEST_FIXED, f"fixed:{re!r}", keep=False)
            return r.metrics["fw_rms"]

        lo, hi = _rheostat_range(cfg)
        before = total[0]
        best = find_best_fixed(objective, lo, hi, p)
        best.search_simulations = best.simulations = total[0] - before
        best.reused_from = reused
        same = [r for r in runs.values() if parse_controller(r.law).fixed_re_ohm == best.re_ohm]
        if same:
            runs[BEST_FIXED] = dataclasses.replace(same[0], controller=BEST_FIXED)
        else:
            runs[BEST_FIXED] = run(BEST_FIXED, f"fixed:{best.re_ohm!r}", keep=True)
            best.simulations += 1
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
    fitted (:func:`regenctl.evaluation.transmissibility.sine_component`) over at least
    ``dwell_measure_periods`` periods and 4 s of the steady part.

    Args:
        laws: controller name -> law in ``parse_controller`` form.
        freqs_hz: dwell frequencies (Hz).
    """
    from regenctl import app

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


# --- telemetry ------------------------------------------------------------------------------
#: Fault codes of the telemetry ``fault`` column (regenctl.loop).
FAULT_NAMES: dict[int, str] = {1: "read_error", 2: "unhealthy_sample", 3: "write_error"}


@dataclass(frozen=True)
class TelemetryParams:
    """Settings of :func:`analyze_telemetry` (defaults are what ``regenctl analyze`` uses)."""

    max_gap_samples: int = param(
        5,
        lo=0,
        hi=100,
        doc="unhealthy or missing stretches of at most this many samples between healthy ones "
        "(50 ms at 100 Hz) are bridged by linear interpolation; longer ones are excluded",
    )
    min_segment_s: float = param(
        5.0,
        unit="s",
        lo=0.1,
        hi=3600.0,
        doc="healthy segments shorter than this are dropped (and counted): the Wk weighting "
        "of each segment starts at rest, and its 0.4 Hz high-pass needs a few seconds",
    )
    h1_min_s: float = param(
        20.0,
        unit="s",
        lo=1.0,
        hi=3600.0,
        doc="H1 transmissibility only from a healthy segment at least this long",
    )
    h1_resolution_hz: float = param(
        0.2, unit="Hz", lo=0.01, hi=5.0, doc="Welch bin spacing of the H1 transmissibility"
    )
    h1_band_hz: tuple[float, float] = param(
        (0.3, 10.0), unit="Hz", lo=0.0, hi=500.0, doc="H1 band kept (capped at fs/2)"
    )


@dataclass(frozen=True)
class Segments:
    """Healthy stretches of a record on its sample grid (indices, ``[start, stop)``).

    Attributes:
        used: segments evaluated (each at least the minimum length).
        dropped: healthy segments shorter than the minimum, left out.
        bridged: boolean mask of the samples to fill by interpolation (short gaps inside a
            used or dropped segment).
    """

    used: list[tuple[int, int]]
    dropped: list[tuple[int, int]]
    bridged: np.ndarray

    def excluded(self, n: int) -> list[tuple[int, int]]:
        """``[start, stop)`` of the samples of an ``n``-sample grid outside :attr:`used`."""
        inside = np.zeros(n, dtype=bool)
        for a, b in self.used:
            inside[a:b] = True
        return _true_runs(~inside)


def _true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` index pairs of the runs of True in a boolean array."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(
        zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True)
    )


def healthy_segments(
    ok: np.ndarray, fs_hz: float, params: TelemetryParams | None = None
) -> Segments:
    """Split a record into the healthy segments to evaluate.

    A run of at most ``params.max_gap_samples`` bad samples with good samples on both sides is
    bridged (interpolated); a longer run, or one at either end of the record, splits the
    record. Healthy segments (bridged gaps included) shorter than ``params.min_segment_s``
    are dropped.

    Args:
        ok: per-sample health on the record's time grid (True = usable).
        fs_hz: sampling rate (Hz).
    """
    p = params or TelemetryParams()
    ok = np.asarray(ok, dtype=bool)
    bridged = np.zeros(ok.size, dtype=bool)
    for a, b in _true_runs(~ok):
        if a > 0 and b < ok.size and b - a <= p.max_gap_samples:
            bridged[a:b] = True
    min_n = math.ceil(p.min_segment_s * fs_hz - 1e-9)
    used, dropped = [], []
    for a, b in _true_runs(ok | bridged):
        (used if b - a >= min_n else dropped).append((a, b))
    return Segments(used=used, dropped=dropped, bridged=bridged)


def combine_ride_metrics(parts: Sequence[Mapping[str, float | bool]]) -> dict[str, float | bool]:
    """:func:`ride_metrics` of separately evaluated segments combined as the metrics combine
    over time (ISO 2631-1 Eq. 1, 3, 4).

    RMS and a_w (seat and floor): time-weighted mean square, sqrt(sum T_i a_i^2 / sum T_i).
    VDV: fourth root of the sum of the fourth-power integrals, (sum VDV_i^4)^(1/4). MTVV: the
    largest segment MTVV. Crest: the largest weighted peak (crest_i a_w,i) over the combined
    a_w. SEAT and VDV ratio: from the combined seat and floor figures. ``duration_s``: the sum.
    One segment gives its own figures unchanged.
    """
    if not parts:
        raise ValueError("no segments to combine")
    if len(parts) == 1:
        return dict(parts[0])
    dur = np.array([float(m["duration_s"]) for m in parts])
    total = float(dur.sum())

    def ms(key: str) -> float:
        v = np.array([float(m[key]) for m in parts])
        return float(np.sqrt(np.sum(dur * v * v) / total))

    def dose(key: str) -> float:
        return float(np.sum([float(m[key]) ** 4 for m in parts]) ** 0.25)

    fw_rms, floor_fw_rms = ms("fw_rms"), ms("floor_fw_rms")
    seat_vdv, floor_vdv = dose("vdv"), dose("floor_vdv")
    peak = max(float(m["crest"]) * float(m["fw_rms"]) if m["fw_rms"] > 0 else 0.0 for m in parts)
    crest = peak / fw_rms if fw_rms > 0 else math.inf
    return {
        "rms": ms("rms"),
        "fw_rms": fw_rms,
        "vdv": seat_vdv,
        "mtvv": max(float(m["mtvv"]) for m in parts),
        "crest": crest,
        "crest_over_limit": bool(crest > CREST_FACTOR_LIMIT),
        "seat": fw_rms / floor_fw_rms if floor_fw_rms > 0 else math.nan,
        "vdv_ratio": seat_vdv / floor_vdv if floor_vdv > 0 else math.nan,
        "floor_rms": ms("floor_rms"),
        "floor_fw_rms": floor_fw_rms,
        "floor_vdv": floor_vdv,
        "duration_s": total,
    }


def _stats(x: np.ndarray) -> dict[str, float]:
    """mean / rms / min / max of the finite samples; ``skipped`` counts the others."""
    finite = np.isfinite(x)
    skipped = int(x.size - np.count_nonzero(finite))
    x = x[finite]
    if not x.size:
        nan = math.nan
        return {"mean": nan, "rms": nan, "min": nan, "max": nan, "skipped": skipped}
    return {
        "mean": float(np.mean(x)),
        "rms": float(np.sqrt(np.mean(x * x))),
        "min": float(np.min(x)),
        "max": float(np.max(x)),
        "skipped": skipped,
    }


def _finite_series(t: np.ndarray, *ys: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(t, *ys)`` restricted to the samples where every ``ys`` is finite (for plots)."""
    keep = np.logical_and.reduce([np.isfinite(y) for y in ys])
    return (t[keep], *(y[keep] for y in ys))


def analyze_telemetry(
    path: str | Path,
    plots_dir: str | Path | None = None,
    deg_per_ohm: float = 2.0,
    settle_s: float = 0.0,
    title: str | None = None,
    params: TelemetryParams | None = None,
) -> dict[str, Any]:
    """ISO 2631-1 figures of a recorded run (telemetry CSV of :mod:`regenctl.telemetry`).

    The seat (``seat_acc_mps2``) and floor (``base_acc_mps2``) accelerations are evaluated at
    the rate implied by ``t_s`` (the median step; 100 Hz for the daemon), on the healthy part
    of the record only. A sample is unhealthy when its cycle is missing from the time grid
    (``cycle`` gaps), its ``fault`` is nonzero, a control channel (deflection, seat or base
    acceleration) is flagged in ``health``, or the seat or floor value is not finite.
    Unhealthy stretches of at most ``params.max_gap_samples`` samples (5 = 50 ms at 100 Hz)
    between healthy ones are bridged by linear interpolation; longer ones are excluded, and
    each healthy segment of at least ``params.min_segment_s`` is weighted on its own and the
    figures combined by :func:`combine_ride_metrics` (shorter segments are dropped and
    counted). A 100 Hz record carries nothing above 50 Hz, so Wk is applied up to the Nyquist
    frequency only (the output's ``note`` says so); for a seat whose vibration sits below
    10 Hz this loses little.

    Power, current, voltage and resistance statistics use every recorded row (fault periods
    included: the fail-safe resistance harvests too) but finite samples only; each statistic
    has a ``skipped`` count, and the energy is the sum of the finite power samples times the
    step.

    Args:
        path: telemetry CSV.
        plots_dir: when given, write the plot set there (paths under ``"plots"``).
        deg_per_ohm: rheostat rotation per Ohm, to turn the commanded and measured angles into
            resistances.
        settle_s: seconds skipped at the start of the record.
        title: plot title; default the file name.
        params: bridging, segment and H1 settings.

    Returns:
        A JSON-able dict: ``source``, ``rows``, ``duration_s``, ``fs_hz``, ``ride`` (the
        :func:`ride_metrics` keys over the evaluated segments), ``segments`` (``count``,
        ``evaluated_s``, ``excluded_s``, ``excluded_spans_s``, ``dropped_short``,
        ``dropped_short_s``, ``max_gap_samples``, ``min_segment_s``), ``power_w``,
        ``current_a``, ``voltage_v``, ``re_wanted_ohm`` (the mapping's Re before the rate
        limit, column ``re_cmd_ohm``), ``re_commanded_ohm`` (``angle_cmd_deg / deg_per_ohm``),
        ``re_meas_ohm`` (``angle_meas_deg / deg_per_ohm``) (mean/rms/min/max/skipped),
        ``energy_j``, ``energy_skipped_samples``, ``faults``, ``missed_periods``,
        ``missing_cycles``, ``filled_samples`` (bridged by interpolation), ``unhealthy_rows``,
        ``note``, ``transmissibility`` (H1 from the longest segment when long enough),
        ``plots``.

    Raises:
        ValueError: too few rows, or no healthy segment long enough.
    """
    from regenctl.loop import CONTROL_CHANNELS
    from regenctl.telemetry import read_telemetry

    p = params or TelemetryParams()
    data = read_telemetry(path)
    t_all = data["t_s"]
    keep = t_all >= t_all[0] + settle_s if t_all.size else t_all.astype(bool)
    d = {k: v[keep] for k, v in data.items()}
    t = d["t_s"]
    if t.size < 16:
        raise ValueError(f"{path}: {t.size} rows, too few to evaluate")
    dt = float(np.median(np.diff(t)))
    fs = 1.0 / dt
    cycles = d.get("cycle")
    if cycles is not None and np.all(np.isfinite(cycles)):
        pos = (cycles - cycles[0]).astype(np.int64)
        n_grid = int(pos.max()) + 1
        missing = int(n_grid - np.unique(pos).size)
    else:
        pos, n_grid, missing = np.arange(t.size), t.size, 0
    tgrid = t[0] + np.arange(n_grid) * dt

    fault = d["fault"] if "fault" in d else np.zeros_like(t)
    health = d["health"] if "health" in d else np.zeros_like(t)
    control_mask = sum(1 << CHANNEL_INDEX[c] for c in CONTROL_CHANNELS)
    health_bits = np.where(np.isfinite(health), health, -1).astype(np.int64)
    row_ok = (
        (fault == 0)
        & ((health_bits & control_mask) == 0)
        & np.isfinite(d["seat_acc_mps2"])
        & np.isfinite(d["base_acc_mps2"])
    )
    seat = np.full(n_grid, math.nan)
    base = np.full(n_grid, math.nan)
    ok = np.zeros(n_grid, dtype=bool)
    seat[pos], base[pos], ok[pos] = d["seat_acc_mps2"], d["base_acc_mps2"], row_ok
    seg = healthy_segments(ok, fs, p)
    if not seg.used:
        raise ValueError(
            f"{path}: no healthy segment of at least {p.min_segment_s:g} s to evaluate"
        )
    good = np.flatnonzero(ok)
    for arr in (seat, base):
        arr[seg.bridged] = np.interp(np.flatnonzero(seg.bridged), good, arr[good])
    parts = [ride_metrics(seat[a:b], base[a:b], fs) for a, b in seg.used]
    ride = combine_ride_metrics(parts)
    excluded = seg.excluded(n_grid)
    spans = [(float(tgrid[a]), float(tgrid[b - 1] + dt)) for a, b in excluded]

    power = d["power_w"]
    finite_power = power[np.isfinite(power)]
    report: dict[str, Any] = {
        "source": str(path),
        "rows": int(t.size),
        "duration_s": float(t[-1] - t[0] + dt),
        "fs_hz": fs,
        "ride": ride,
        "segments": {
            "count": len(seg.used),
            "evaluated_s": float(ride["duration_s"]),
            "excluded_s": float(sum(b - a for a, b in excluded) * dt),
            "excluded_spans_s": [list(s) for s in spans],
            "dropped_short": len(seg.dropped),
            "dropped_short_s": float(sum(b - a for a, b in seg.dropped) * dt),
            "max_gap_samples": p.max_gap_samples,
            "min_segment_s": p.min_segment_s,
        },
        "power_w": _stats(power),
        "energy_j": float(np.sum(finite_power) * dt),
        "energy_skipped_samples": int(power.size - finite_power.size),
        "current_a": _stats(np.abs(d["current_a"])),
        "voltage_v": _stats(np.abs(d["voltage_v"])),
        "re_wanted_ohm": _stats(d["re_cmd_ohm"]),
        "re_commanded_ohm": _stats(d["angle_cmd_deg"] / deg_per_ohm),
        "re_meas_ohm": _stats(d["angle_meas_deg"] / deg_per_ohm),
        "faults": {name: int(np.sum(fault == code)) for code, name in FAULT_NAMES.items()},
        "missed_periods": int(np.nansum(d["missed"])) if "missed" in d else 0,
        "missing_cycles": missing,
        "filled_samples": int(np.count_nonzero(seg.bridged)),
        "unhealthy_rows": int(np.count_nonzero(health_bits != 0)),
        "note": (
            f"Sampled at {fs:.4g} Hz: ISO 2631-1 Wk is applied up to the Nyquist frequency "
            f"{fs / 2:.4g} Hz only; content above it is not in the record (Wk reaches to "
            "80-100 Hz). Figures from sensor readings (noise and bias included) over the "
            "healthy segments only (faults, unhealthy control channels, non-finite values and "
            f"missing cycles excluded; gaps of at most {p.max_gap_samples} samples bridged)."
        ),
    }
    if "compute_us" in d:
        cu = d["compute_us"][np.isfinite(d["compute_us"])]
        if cu.size:
            report["compute_us"] = {
                "p50": float(np.percentile(cu, 50)),
                "p99": float(np.percentile(cu, 99)),
                "max": float(np.max(cu)),
            }
    a, b = max(seg.used, key=lambda s: s[1] - s[0])
    h1 = None
    if (b - a) * dt >= p.h1_min_s:
        h1 = h1_transmissibility(base[a:b], seat[a:b], fs, resolution_hz=p.h1_resolution_hz)
        lo, hi = p.h1_band_hz
        band = (h1.freq_hz >= lo) & (h1.freq_hz <= min(hi, fs / 2))
        report["transmissibility"] = {
            "method": f"H1 = S_xy / S_xx, {p.h1_resolution_hz:g} Hz bins, longest healthy "
            f"segment ({tgrid[a]:.2f} to {tgrid[b - 1] + dt:.2f} s)",
            "f_hz": h1.freq_hz[band].tolist(),
            "T": h1.magnitude[band].tolist(),
            "coherence": None if h1.coherence is None else h1.coherence[band].tolist(),
        }
    report = _json_floats(report)
    report["ride"] = _json_floats(ride)
    if plots_dir is not None:
        from regenctl.evaluation import plots

        name = title or f"telemetry {Path(path).name}"
        if spans:
            name += f"\n{report['segments']['excluded_s']:.2f} s excluded (unhealthy)"
        out = Path(plots_dir)
        shown = np.zeros(n_grid, dtype=bool)
        for s0, s1 in seg.used:
            shown[s0:s1] = True
        masked_seat, masked_base = np.where(shown, seat, math.nan), np.where(shown, base, math.nan)
        files = [
            plots.plot_acceleration(
                {
                    "floor": _finite_series(tgrid, masked_base),
                    "seat": _finite_series(tgrid, masked_seat),
                },
                out / "telemetry_acceleration.png",
                f"{name}: seat and floor acceleration",
                shade=spans,
            ),
            plots.plot_resistance(
                {
                    "wanted": _finite_series(t, d["re_cmd_ohm"]),
                    "commanded": _finite_series(t, d["angle_cmd_deg"] / deg_per_ohm),
                    "measured": _finite_series(t, d["angle_meas_deg"] / deg_per_ohm),
                },
                out / "telemetry_resistance.png",
                f"{name}: load resistance",
                shade=spans,
            ),
            plots.plot_power(
                {"harvested": _finite_series(t, np.abs(d["current_a"]), power)},
                out / "telemetry_power.png",
                f"{name}: current and power",
                shade=spans,
            ),
        ]
        if h1 is not None:
            tr = report["transmissibility"]
            files.append(
                plots.plot_transmissibility(
                    {"seat/floor (H1)": (np.array(tr["f_hz"]), np.array(tr["T"]))},
                    out / "telemetry_transmissibility.png",
                    f"{name}: transmissibility",
                )
            )
        report["plots"] = [str(f) for f in files]
    return report


def _counts(counts: Mapping[str, int]) -> str:
    """``name=count, ...`` (``none`` when empty)."""
    return ", ".join(f"{k}={v}" for k, v in counts.items()) or "none"


def telemetry_text(report: Mapping[str, Any]) -> str:
    """Plain-text form of :func:`analyze_telemetry`'s report (``regenctl analyze``)."""
    r = report["ride"]
    s = report["segments"]

    def g(v: Any, spec: str = ".4f") -> str:
        return "n/a" if v is None else format(v, spec)

    def skipped(*stats: Mapping[str, Any]) -> str:
        n = max(int(st.get("skipped", 0)) for st in stats)
        return f" ({n} non-finite samples skipped)" if n else ""

    spans = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in s["excluded_spans_s"])
    pw, cur = report["power_w"], report["current_a"]
    wanted, cmd, meas = report["re_wanted_ohm"], report["re_commanded_ohm"], report["re_meas_ohm"]
    lines = [
        f"Telemetry: {report['source']} ({report['rows']} rows, {report['duration_s']:.2f} s "
        f"at {report['fs_hz']:.4g} Hz)",
        report["note"],
        f"Evaluated: {s['evaluated_s']:.2f} s in {s['count']} healthy segment"
        f"{'' if s['count'] == 1 else 's'}; excluded {s['excluded_s']:.2f} s"
        f"{f' ({spans})' if spans else ''}; {s['dropped_short']} segments under "
        f"{s['min_segment_s']:g} s dropped ({s['dropped_short_s']:.2f} s); "
        f"{report['filled_samples']} samples bridged (gaps of at most {s['max_gap_samples']} "
        "samples)",
        "",
        f"Seat:  RMS {g(r['rms'])} m/s^2, FW-RMS {g(r['fw_rms'])} m/s^2, VDV {g(r['vdv'])} "
        f"m/s^1.75, MTVV {g(r['mtvv'])} m/s^2, crest {g(r['crest'], '.2f')}",
        f"Floor: RMS {g(r['floor_rms'])} m/s^2, FW-RMS {g(r['floor_fw_rms'])} m/s^2, VDV "
        f"{g(r['floor_vdv'])} m/s^1.75",
        f"SEAT {g(r['seat'])}, VDV ratio {g(r['vdv_ratio'])}",
        f"Power: RMS {g(pw['rms'], '.3f')} W, max {g(pw['max'], '.3f')} W, energy "
        f"{g(report['energy_j'], '.2f')} J{skipped(pw)}",
        f"Current: RMS {g(cur['rms'])} A, max {g(cur['max'])} A{skipped(cur)}",
        f"Re mean: wanted {g(wanted['mean'], '.2f')} Ohm (mapping, before the rate limit), "
        f"commanded {g(cmd['mean'], '.2f')} Ohm (angle command), measured "
        f"{g(meas['mean'], '.2f')} Ohm{skipped(wanted, cmd, meas)}",
        f"Faults: {_counts(report['faults'])}; missed periods {report['missed_periods']}, "
        f"missing cycles {report['missing_cycles']}, unhealthy rows {report['unhealthy_rows']}",
    ]
    for p in report.get("plots", []):
        lines.append(f"plot: {p}")
    return "\n".join(lines)


# --- plots ----------------------------------------------------------------------------------
def _fd_window(runs: Mapping[str, Traces], width_s: float = 4.0) -> tuple[float, float]:
    """A window of ``width_s`` centred on the largest deflection of any run."""
    best_t, best_h, lo, hi = 0.0, -1.0, math.inf, -math.inf
    for tr in runs.values():
        i = int(np.argmax(np.abs(tr.h)))
        if abs(tr.h[i]) > best_h:
            best_t, best_h = float(tr.t[i]), float(abs(tr.h[i]))
        lo, hi = min(lo, float(tr.t[0])), max(hi, float(tr.t[-1]))
    width = min(width_s, hi - lo)
    start = min(max(best_t - width / 2, lo), hi - width)
    return start, start + width


def write_plots(
    comparison: Comparison, out_dir: str | Path, scenario_title: str | None = None
) -> list[Path]:
    """The comparison's PNGs in ``out_dir``: seat acceleration (with zoom), transmissibility
    (when computed), resistance over time and histogram, current and power, and
    force-displacement loops (force = m zs'', the total suspension force on the seat, over a
    4 s window around the largest deflection). Returns the files written."""
    from regenctl.evaluation import plots

    out = Path(out_dir)
    title = scenario_title or comparison.title

    def head(what: str, note: str = "") -> str:
        return f"{what}, {comparison.plant} plant\n{title}" + (f"\n{note}" if note else "")

    labels = comparison.labels()
    tr = {labels[c]: r.traces for c, r in comparison.runs.items() if r.traces is not None}
    if not tr:
        raise ValueError("no traces kept to plot")
    files = [
        plots.plot_acceleration(
            {n: (x.t, x.seat_acc) for n, x in tr.items()},
            out / "acceleration.png",
            head("Seat acceleration"),
        ),
    ]
    if comparison.transmissibility:
        files.append(
            plots.plot_transmissibility(
                {
                    labels[c]: (e.freq_hz, e.magnitude)
                    for c, e in comparison.transmissibility.items()
                },
                out / "transmissibility.png",
                head("Transmissibility", comparison.transmissibility_method),
            )
        )
    files.append(
        plots.plot_resistance(
            {n: (x.t, x.re_ohm) for n, x in tr.items()},
            out / "resistance.png",
            head("Load resistance"),
        )
    )
    files.append(
        plots.plot_power(
            {n: (x.t, x.current, x.power) for n, x in tr.items()},
            out / "power.png",
            head("Harvested current and power"),
        )
    )
    z0, z1 = _fd_window(tr)
    loops = {}
    for n, x in tr.items():
        inside = (x.t >= z0) & (x.t <= z1)
        loops[n] = (x.h[inside], x.force[inside])
    files.append(
        plots.plot_force_displacement(
            loops,
            out / "force_displacement.png",
            head(f"Suspension force m·zs'' vs deflection, {z0:.1f} to {z1:.1f} s"),
        )
    )
    return files
