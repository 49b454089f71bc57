"""Comparison plots of scenario runs (PNG), one file per function, for `evaluate`/`analyze`.

Inputs are plain arrays keyed by controller name, e.g. ``{"0 Ohm": (t, acc), "H-infinity":
(t, acc)}``; every function writes one PNG of :data:`FIGSIZE_IN` x :data:`DPI` (1000 x 600
pixels), creates the parent directory if needed and returns the file's path. A controller keeps
the same colour and line style in every plot (:func:`controller_style`); the best fixed
resistance (``best 48.9 Ohm``, ``best-fixed``) is drawn dashed in its own colour on top, so a run
identical to it (best-fixed = 50 Ohm) still shows in the gaps. The caller's ``title`` should
name the scenario (excitation, load); it becomes the figure's title.

matplotlib is imported only when a plot is drawn, and only its object-oriented API is used
(``Figure`` with an Agg canvas): no display, no pyplot global state, nothing left open, so the
functions are safe in a headless daemon or a worker thread.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from regenctl.studies.evaluation.compare import Comparison, Traces

#: Figure size (inches) and resolution (dots per inch): 1000 x 600 pixel PNGs.
FIGSIZE_IN = (10.0, 6.0)
DPI = 100

# Fixed colours for the controllers the paper compares (names normalised: lower case, letters
# and digits only), so that e.g. "0 Ohm", "fixed_0" and "Re0" share one colour. Every colour
# here and among the spares is far from every other one (no second red beside H-infinity's).
_KNOWN_COLORS = {
    "#d62728": ("hinf", "hinfinity", "semiactive", "controller", "hinfinitycontroller"),
    "#1f77b4": ("0ohm", "fixed0", "fixed0ohm", "re0", "re0ohm", "shortcircuit"),
    "#2ca02c": ("50ohm", "fixed50", "fixed50ohm", "re50", "re50ohm"),
    "#ff7f0e": ("passive", "passiveseat"),
    "#9467bd": ("skyhook",),
    "#7f7f7f": ("floor", "base", "excitation", "input"),
}
_NAME_TO_COLOR = {alias: color for color, aliases in _KNOWN_COLORS.items() for alias in aliases}
#: Colour of the best fixed resistance (any name starting "best": "best 48.9 Ohm", "best-fixed").
BEST_FIXED_COLOR = "#000000"
_BEST_FIXED = re.compile(r"^best(fixed|\d)")
_SPARE_COLORS = ("#17becf", "#e377c2", "#bcbd22", "#8c564b")  # brown last: the reddest
_assigned: dict[str, str] = {}


def _normalise(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def controller_color(name: str) -> str:
    """Colour (hex) for a controller name, the same in every plot of the process.

    Known names (H-infinity/semi-active red, 0 Ohm blue, 50 Ohm green, passive orange, skyhook
    purple, floor grey, best fixed resistance black) have fixed colours; other names take spare
    colours in first-seen order (cycling after four).
    """
    key = _normalise(name)
    if key in _NAME_TO_COLOR:
        return _NAME_TO_COLOR[key]
    if _BEST_FIXED.match(key):
        return BEST_FIXED_COLOR
    if key not in _assigned:
        _assigned[key] = _SPARE_COLORS[len(_assigned) % len(_SPARE_COLORS)]
    return _assigned[key]


def controller_style(name: str) -> dict[str, Any]:
    """matplotlib line keywords for a controller: ``color``, ``linestyle`` and ``zorder``.

    The best fixed resistance is dashed and drawn above the solid lines of the others.
    """
    best = _BEST_FIXED.match(_normalise(name)) is not None
    return {
        "color": controller_color(name),
        "linestyle": "--" if best else "-",
        "zorder": 2.5 if best else 2.0,
    }


def _new_figure() -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png", dpi=DPI)
    return out


def _check_runs(runs: Mapping[str, Any], what: str) -> None:
    if not runs:
        raise ValueError(f"no {what} to plot")


def _arrays(*items: Any) -> tuple[np.ndarray, ...]:
    arrays = tuple(np.asarray(a, dtype=float) for a in items)
    if any(a.ndim != 1 or a.size != arrays[0].size for a in arrays):
        raise ValueError("each run needs one-dimensional arrays of equal length")
    return arrays


def _figure_legend(fig: Figure, ax: Axes, ncols: int = 3) -> None:
    """One legend for the whole figure, below the panels, so it never hides data."""
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="outside lower center",
        ncols=min(ncols, len(labels)),
        fontsize="small",
        frameon=False,
    )


def _decade_ticks(ax: Axes) -> None:
    """Label a log-frequency axis at 1-2-5 steps in plain numbers (0.5, 1, 2, 5, 10 Hz)."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    lo, hi = ax.get_xlim()
    ticks = [m * 10.0**e for e in range(-3, 5) for m in (1, 2, 5) if lo <= m * 10.0**e <= hi]
    ax.xaxis.set_major_locator(FixedLocator(ticks))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _pos: f"{x:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())


#: Fill colour of the spans a plot marks as excluded (``shade``): unhealthy or missing data.
SHADE_COLOR = "#d62728"
Spans = Sequence[tuple[float, float]]


def _shade(ax: Axes, spans: Spans, label: bool = True) -> None:
    """Mark ``spans`` ((start s, end s), excluded data) on a time axis; one legend entry."""
    for i, (a, b) in enumerate(spans):
        ax.axvspan(
            a,
            b,
            color=SHADE_COLOR,
            alpha=0.12,
            lw=0,
            zorder=0,
            label="excluded (unhealthy or missing)" if label and i == 0 else None,
        )


def _broken(t: np.ndarray, *ys: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(t, *ys)`` with a NaN inserted at every time gap longer than 1.5 median steps, so a
    line is not drawn across missing or excluded data (figures are taken from the inputs)."""
    if t.size < 3:
        return (t, *ys)
    dt = np.diff(t)
    cut = np.flatnonzero(dt > 1.5 * np.median(dt)) + 1
    if not cut.size:
        return (t, *ys)
    gap_t = 0.5 * (t[cut - 1] + t[cut])
    return (np.insert(t, cut, gap_t), *(np.insert(y, cut, np.nan) for y in ys))


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x)))


def _auto_zoom(runs: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> tuple[float, float]:
    """A window around the largest |acceleration| of all runs, a tenth of the record long
    (0.5 to 5 s)."""
    best_t, best_a, t_lo, t_hi = 0.0, -1.0, np.inf, -np.inf
    for t, a in runs.values():
        i = int(np.argmax(np.abs(a)))
        if abs(a[i]) > best_a:
            best_t, best_a = float(t[i]), float(abs(a[i]))
        t_lo, t_hi = min(t_lo, float(t[0])), max(t_hi, float(t[-1]))
    width = float(np.clip((t_hi - t_lo) / 10, 0.5, 5.0))
    start = float(np.clip(best_t - width / 2, t_lo, max(t_lo, t_hi - width)))
    return start, start + width


def plot_acceleration(
    runs: Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: str | Path,
    title: str,
    zoom: tuple[float, float] | None = None,
    shade: Spans = (),
) -> Path:
    """Seat acceleration over time (m/s^2), whole record on top and a zoom panel below.

    Args:
        runs: controller name -> (time s, seat acceleration m/s^2).
        path: PNG file to write.
        title: figure title (the scenario).
        zoom: (start s, end s) of the zoom panel; default a window around the largest peak.
        shade: (start s, end s) spans to mark as excluded; lines break at gaps in time.
    """
    _check_runs(runs, "acceleration runs")
    data = {name: _arrays(t, a) for name, (t, a) in runs.items()}
    z0, z1 = zoom if zoom is not None else _auto_zoom(data)
    if not z1 > z0:
        raise ValueError(f"zoom window must have end > start, got {(z0, z1)}")
    fig = _new_figure()
    full, detail = fig.subplots(2, 1)
    for name, (t, a) in data.items():
        style = controller_style(name)
        full.plot(
            *_broken(t, a),
            **style,
            lw=0.8,
            label=f"{name} (RMS {_rms(a):.3f}, peak {np.max(np.abs(a)):.3f} m/s²)",
        )
        inside = (t >= z0) & (t <= z1)
        detail.plot(*_broken(t[inside], a[inside]), **style, lw=1.2, label=name)
    full.axvspan(z0, z1, color="0.85", zorder=0, label="zoomed window")
    _shade(full, shade)
    _shade(detail, shade, label=False)
    full.set(xlabel="Time (s)", ylabel="Seat acceleration (m/s²)", title="Whole record")
    detail.set(
        xlabel="Time (s)",
        ylabel="Seat acceleration (m/s²)",
        xlim=(z0, z1),
        title=f"Zoom {z0:.2f} to {z1:.2f} s",
    )
    for ax in (full, detail):
        ax.grid(True, alpha=0.3)
        ax.axhline(0.0, color="0.5", lw=0.5)
    _figure_legend(fig, full)
    fig.suptitle(title)
    return _save(fig, path)


def plot_transmissibility(
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]], path: str | Path, title: str
) -> Path:
    """Seat/floor acceleration transmissibility against frequency (log axis), line at 1.

    Args:
        curves: controller name -> (frequency Hz, transmissibility -).
        path: PNG file to write.
        title: figure title (the scenario).
    """
    _check_runs(curves, "transmissibility curves")
    fig = _new_figure()
    ax = fig.subplots()
    for name, (f, tr) in curves.items():
        f, tr = _arrays(f, tr)
        order = np.argsort(f)
        f, tr = f[order], tr[order]
        ipk = int(np.nanargmax(tr))
        ax.semilogx(
            f,
            tr,
            **controller_style(name),
            lw=1.5,
            marker="." if f.size < 60 else "",
            label=f"{name} (peak {tr[ipk]:.2f} at {f[ipk]:.2f} Hz)",
        )
    ax.axhline(1.0, color="0.35", ls=":", lw=1.2, label="1 (no isolation)")
    ax.set(
        xlabel="Frequency (Hz)", ylabel="Transmissibility |a_seat / a_floor| (-)", ylim=(0.0, None)
    )
    _decade_ticks(ax)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize="small")
    fig.suptitle(title)
    return _save(fig, path)


def plot_resistance(
    runs: Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: str | Path,
    title: str,
    shade: Spans = (),
) -> Path:
    """Rheostat load resistance Re (Ohm) over time, with its distribution beside it.

    Args:
        runs: controller name -> (time s, resistance Ohm).
        path: PNG file to write.
        title: figure title (the scenario).
        shade: (start s, end s) spans to mark as excluded; lines break at gaps in time.
    """
    _check_runs(runs, "resistance runs")
    data = {name: _arrays(t, r) for name, (t, r) in runs.items()}
    lo = min(0.0, *(float(r.min()) for _, r in data.values()))
    hi = max(50.0, *(float(r.max()) for _, r in data.values()))
    bins = np.linspace(lo, hi, 51)
    fig = _new_figure()
    series, hist = fig.subplots(1, 2, sharey=True, width_ratios=(3, 1))
    for name, (t, r) in data.items():
        style = controller_style(name)
        series.plot(*_broken(t, r), **style, lw=0.8, label=f"{name} (mean {r.mean():.1f} Ω)")
        hist.hist(
            r,
            bins=bins,
            orientation="horizontal",
            histtype="step",
            **style,
            lw=1.5,
            weights=np.full(r.size, 100.0 / r.size),
            label=name,
        )
    _shade(series, shade)
    margin = 0.02 * (hi - lo)
    series.set(
        xlabel="Time (s)",
        ylabel="Load resistance Re (Ω)",
        ylim=(lo - margin, hi + margin),
        title="Resistance over time",
    )
    # Log scale: a fixed-resistance run (100 % in one bin) must not flatten the others.
    hist.set(xlabel="Share of samples (%)", title="Distribution", xscale="log", xlim=(0.05, 150.0))
    for ax in (series, hist):
        ax.grid(True, alpha=0.3)
    _figure_legend(fig, series)
    fig.suptitle(title)
    return _save(fig, path)


def plot_power(
    runs: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    path: str | Path,
    title: str,
    shade: Spans = (),
) -> Path:
    """Harvested current (A) and power (W) over time, RMS and maximum in the legend.

    Args:
        runs: controller name -> (time s, load current A, harvested power W).
        path: PNG file to write.
        title: figure title (the scenario).
        shade: (start s, end s) spans to mark as excluded; lines break at gaps in time.
    """
    _check_runs(runs, "power runs")
    fig = _new_figure()
    cur_ax, pow_ax = fig.subplots(2, 1, sharex=True)
    for name, (t, i_a, p_w) in runs.items():
        t, i_a, p_w = _arrays(t, i_a, p_w)
        style = controller_style(name)
        energy_j = float(np.sum(0.5 * (p_w[1:] + p_w[:-1]) * np.diff(t)))
        cur_ax.plot(
            *_broken(t, i_a),
            **style,
            lw=0.8,
            label=f"{name}: I rms {_rms(i_a):.3f}, max {np.max(np.abs(i_a)):.3f} A;"
            f" P rms {_rms(p_w):.2f}, max {p_w.max():.2f} W; E {energy_j:.1f} J",
        )
        pow_ax.plot(*_broken(t, p_w), **style, lw=0.8)
    _shade(cur_ax, shade)
    _shade(pow_ax, shade, label=False)
    cur_ax.set(ylabel="Load current (A)", title="Current")
    pow_ax.set(xlabel="Time (s)", ylabel="Harvested power (W)", title="Power")
    for ax in (cur_ax, pow_ax):
        ax.grid(True, alpha=0.3)
    _figure_legend(fig, cur_ax, ncols=1)  # long labels: one per line, never clipped
    fig.suptitle(title)
    return _save(fig, path)


def plot_force_displacement(
    runs: Mapping[str, tuple[np.ndarray, np.ndarray]], path: str | Path, title: str
) -> Path:
    """Suspension force (N) against deflection h = zs - zv (shown in mm): hysteresis loops.

    Args:
        runs: controller name -> (deflection m, force N).
        path: PNG file to write.
        title: figure title (the scenario).
    """
    _check_runs(runs, "force-displacement runs")
    fig = _new_figure()
    ax: Axes = fig.subplots()
    for name, (h_m, f_n) in runs.items():
        h_m, f_n = _arrays(h_m, f_n)
        ax.plot(
            1000.0 * h_m,
            f_n,
            **controller_style(name),
            lw=1.0,
            alpha=0.85,
            label=f"{name} (force {f_n.min():.0f} to {f_n.max():.0f} N)",
        )
    ax.axhline(0.0, color="0.5", lw=0.5)
    ax.axvline(0.0, color="0.5", lw=0.5)
    ax.set(xlabel="Deflection h = zs - zv (mm)", ylabel="Suspension force (N)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize="small")
    fig.suptitle(title)
    return _save(fig, path)


# --- a whole comparison -------------------------------------------------------------------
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


def write_comparison_plots(
    comparison: Comparison, out_dir: str | Path, scenario_title: str | None = None
) -> list[Path]:
    """The comparison's PNGs in ``out_dir``: seat acceleration (with zoom), transmissibility
    (when computed), resistance over time and histogram, current and power, and
    force-displacement loops (force = m zs'', the total suspension force on the seat, over a
    4 s window around the largest deflection). Returns the files written."""
    out = Path(out_dir)
    title = scenario_title or comparison.title

    def head(what: str, note: str = "") -> str:
        return f"{what}, {comparison.plant} plant\n{title}" + (f"\n{note}" if note else "")

    labels = comparison.labels()
    tr = {labels[c]: r.traces for c, r in comparison.runs.items() if r.traces is not None}
    if not tr:
        raise ValueError("no traces kept to plot")
    files = [
        plot_acceleration(
            {n: (x.t, x.seat_acc) for n, x in tr.items()},
            out / "acceleration.png",
            head("Seat acceleration"),
        ),
    ]
    if comparison.transmissibility:
        files.append(
            plot_transmissibility(
                {
                    labels[c]: (e.freq_hz, e.magnitude)
                    for c, e in comparison.transmissibility.items()
                },
                out / "transmissibility.png",
                head("Transmissibility", comparison.transmissibility_method),
            )
        )
    files.append(
        plot_resistance(
            {n: (x.t, x.re_ohm) for n, x in tr.items()},
            out / "resistance.png",
            head("Load resistance"),
        )
    )
    files.append(
        plot_power(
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
        plot_force_displacement(
            loops,
            out / "force_displacement.png",
            head(f"Suspension force m·zs'' vs deflection, {z0:.1f} to {z1:.1f} s"),
        )
    )
    return files
