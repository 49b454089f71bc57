"""The ride figures of a recorded telemetry file (``regenctl analyze``).

Reads a 100 Hz telemetry record, CSV, MDF4 or MCAP (:func:`regenctl.studies.export.read_record`,
checked as :func:`regenctl.runtime.telemetry.reader.read_telemetry` checks a CSV), keeps the
healthy segments only (fault periods are excluded, not interpolated), and gives the ISO 2631-1
figures of paper Eq. 25 per segment and combined, the harvesting figures, the resistance wanted /
commanded / measured, and optional plots with the excluded spans shaded.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hal.params import param
from regenctl.studies.evaluation.iso2631 import CREST_FACTOR_LIMIT, ride_metrics
from regenctl.studies.evaluation.report import json_floats
from regenctl.studies.evaluation.transmissibility import (
    h1_transmissibility,
)

# --- telemetry ------------------------------------------------------------------------------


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
    """ISO 2631-1 figures of a recorded run (telemetry CSV of :mod:`regenctl.runtime.telemetry`, or
    the MDF4 / MCAP record ``regenctl export`` made of it).

    The seat (``seat_acc_mps2``) and floor (``base_acc_mps2``) accelerations are evaluated at
    the rate implied by ``t_s`` (the median step; 100 Hz for the daemon), on the healthy part
    of the record only. A sample is unhealthy when its cycle is missing from the time grid
    (``cycle`` gaps), its ``fault`` is nonzero (except ``aux_channel``: a bad current, voltage
    or angle channel leaves the seat's accelerations and its control as they were), a control
    channel (deflection, seat or base acceleration) is flagged in ``health``, or the seat or
    floor value is not finite.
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
        path: telemetry CSV, MDF4 or MCAP record.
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
    p = params or TelemetryParams()
    g = _on_grid(path, settle_s)
    seg = healthy_segments(g.ok, g.fs, p)
    if not seg.used:
        raise ValueError(
            f"{path}: no healthy segment of at least {p.min_segment_s:g} s to evaluate"
        )
    good = np.flatnonzero(g.ok)
    for arr in (g.seat, g.base):  # short gaps bridged by linear interpolation
        arr[seg.bridged] = np.interp(np.flatnonzero(seg.bridged), good, arr[good])
    ride = combine_ride_metrics([ride_metrics(g.seat[a:b], g.base[a:b], g.fs) for a, b in seg.used])
    excluded = seg.excluded(g.n)
    spans = [(float(g.tgrid[a]), float(g.tgrid[b - 1] + g.dt)) for a, b in excluded]
    report = _figures(path, g, seg, ride, excluded, spans, deg_per_ohm, p)
    h1 = _transmissibility(g, seg, p)
    if h1 is not None:
        report["transmissibility"] = h1
    report = json_floats(report)
    report["ride"] = json_floats(ride)
    if plots_dir is not None:
        report["plots"] = _plots(path, Path(plots_dir), g, seg, spans, report, deg_per_ohm, title)
    return report


@dataclass
class _Grid:
    """A record on its time grid (rows placed by their ``cycle``; NaN where a row is missing).

    ``d``: the rows' columns after ``settle_s``; ``t``, ``dt`` (s), ``fs`` (Hz): their times,
    median step and rate; ``n``: grid points, ``missing``: grid points without a row,
    ``tgrid``: their times; ``seat``, ``base`` (m/s^2) and ``ok`` (the row is healthy) on it.
    """

    d: dict[str, np.ndarray]
    t: np.ndarray
    dt: float
    fs: float
    n: int
    missing: int
    tgrid: np.ndarray
    seat: np.ndarray
    base: np.ndarray
    ok: np.ndarray


def _on_grid(path: str | Path, settle_s: float) -> _Grid:
    """Read a record (CSV, MDF4 or MCAP, checked alike), skip ``settle_s``, place its rows on
    the time grid and mark the healthy ones (:func:`_healthy_rows`)."""
    from regenctl.studies.export import read_record

    data = read_record(path)
    t_all = data["t_s"]
    keep = t_all >= t_all[0] + settle_s if t_all.size else t_all.astype(bool)
    d = {k: v[keep] for k, v in data.items()}
    t = d["t_s"]
    if t.size < 16:
        raise ValueError(f"{path}: {t.size} rows, too few to evaluate")
    dt = float(np.median(np.diff(t)))
    cycles = d.get("cycle")
    if cycles is not None and np.all(np.isfinite(cycles)):
        pos = (cycles - cycles[0]).astype(np.int64)
        n = int(pos.max()) + 1
        missing = int(n - np.unique(pos).size)
    else:
        pos, n, missing = np.arange(t.size), t.size, 0
    seat = np.full(n, math.nan)
    base = np.full(n, math.nan)
    ok = np.zeros(n, dtype=bool)
    seat[pos], base[pos], ok[pos] = d["seat_acc_mps2"], d["base_acc_mps2"], _healthy_rows(d)
    tgrid = t[0] + np.arange(n) * dt
    return _Grid(d, t, dt, 1.0 / dt, n, missing, tgrid, seat, base, ok)


def _health_bits(d: Mapping[str, np.ndarray]) -> np.ndarray:
    """The ``health`` column as integer bits (-1 where not finite: every bit set)."""
    health = d["health"] if "health" in d else np.zeros_like(d["t_s"])
    return np.where(np.isfinite(health), health, -1).astype(np.int64)


def _healthy_rows(d: Mapping[str, np.ndarray]) -> np.ndarray:
    """Rows whose ride figures count: no fault but ``aux_channel``, no control channel flagged
    (:data:`~regenctl.runtime.telemetry.schema.CONTROL_MASK`), finite seat and floor values."""
    from regenctl.runtime.telemetry.schema import CONTROL_MASK, FAULT_AUX

    fault = d["fault"] if "fault" in d else np.zeros_like(d["t_s"])
    return (
        ((fault == 0) | (fault == FAULT_AUX))
        & ((_health_bits(d) & CONTROL_MASK) == 0)
        & np.isfinite(d["seat_acc_mps2"])
        & np.isfinite(d["base_acc_mps2"])
    )


def _figures(
    path: str | Path,
    g: _Grid,
    seg: Segments,
    ride: Mapping[str, Any],
    excluded: list[tuple[int, int]],
    spans: list[tuple[float, float]],
    deg_per_ohm: float,
    p: TelemetryParams,
) -> dict[str, Any]:
    """Every figure of the report but the transmissibility and the plots."""
    from regenctl.runtime.telemetry.schema import FAULT_NAMES

    d, t, dt, fs = g.d, g.t, g.dt, g.fs
    fault = d["fault"] if "fault" in d else np.zeros_like(t)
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
        "missing_cycles": g.missing,
        "filled_samples": int(np.count_nonzero(seg.bridged)),
        "unhealthy_rows": int(np.count_nonzero(_health_bits(d) != 0)),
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
    return report


def _transmissibility(g: _Grid, seg: Segments, p: TelemetryParams) -> dict[str, Any] | None:
    """H1 seat/floor transmissibility from the longest healthy segment, when it is long enough."""
    a, b = max(seg.used, key=lambda s: s[1] - s[0])
    if (b - a) * g.dt < p.h1_min_s:
        return None
    h1 = h1_transmissibility(g.base[a:b], g.seat[a:b], g.fs, resolution_hz=p.h1_resolution_hz)
    lo, hi = p.h1_band_hz
    band = (h1.freq_hz >= lo) & (h1.freq_hz <= min(hi, g.fs / 2))
    return {
        "method": f"H1 = S_xy / S_xx, {p.h1_resolution_hz:g} Hz bins, longest healthy "
        f"segment ({g.tgrid[a]:.2f} to {g.tgrid[b - 1] + g.dt:.2f} s)",
        "f_hz": h1.freq_hz[band].tolist(),
        "T": h1.magnitude[band].tolist(),
        "coherence": None if h1.coherence is None else h1.coherence[band].tolist(),
    }


def _plots(
    path: str | Path,
    out: Path,
    g: _Grid,
    seg: Segments,
    spans: list[tuple[float, float]],
    report: Mapping[str, Any],
    deg_per_ohm: float,
    title: str | None,
) -> list[str]:
    """The plot set (acceleration, resistance, power, and transmissibility when there is one)
    with the excluded spans shaded; the paths written."""
    from regenctl.studies.evaluation import plots

    d, t = g.d, g.t
    name = title or f"telemetry {Path(path).name}"
    if spans:
        name += f"\n{report['segments']['excluded_s']:.2f} s excluded (unhealthy)"
    shown = np.zeros(g.n, dtype=bool)
    for s0, s1 in seg.used:
        shown[s0:s1] = True
    seat, base = np.where(shown, g.seat, math.nan), np.where(shown, g.base, math.nan)
    files = [
        plots.plot_acceleration(
            {"floor": _finite_series(g.tgrid, base), "seat": _finite_series(g.tgrid, seat)},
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
            {"harvested": _finite_series(t, np.abs(d["current_a"]), d["power_w"])},
            out / "telemetry_power.png",
            f"{name}: current and power",
            shade=spans,
        ),
    ]
    tr = report.get("transmissibility")
    if tr is not None:
        files.append(
            plots.plot_transmissibility(
                {"seat/floor (H1)": (np.array(tr["f_hz"]), np.array(tr["T"]))},
                out / "telemetry_transmissibility.png",
                f"{name}: transmissibility",
            )
        )
    return [str(f) for f in files]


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
