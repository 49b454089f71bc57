"""Tables and names of a comparison: Table 3 / Table 4 layout, the paper's figures, formats.

Pure functions on plain mappings (row -> column -> value);
:class:`regenctl.studies.evaluation.compare. Comparison` and
:mod:`regenctl.studies.evaluation.analysis` print through them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hal.sim.excitation import ExcitationParams

#: The comparison the issue asks for; the first one is the law Table 4 compares.
DEFAULT_CONTROLLERS: tuple[str, ...] = ("hinf", "fixed:0", "fixed:50", "best-fixed", "skyhook")
BEST_FIXED = "best-fixed"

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


def fmt_value(v: float) -> str:
    if not math.isfinite(v):
        return "n/a"
    if v == int(v) and abs(v) < 1e6:
        return f"{int(v)}"
    return f"{v:.4f}" if abs(v) < 100 else f"{v:.1f}"


def fmt_pct(v: float) -> str:
    return f"{v:+.2f}%" if math.isfinite(v) else "n/a"


def json_floats(d: Mapping[str, Any]) -> dict[str, Any]:
    """NaN/inf to None (JSON has no NaN), recursively."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out[k] = json_floats(v)
        elif isinstance(v, float) and not math.isfinite(v):
            out[k] = None
        else:
            out[k] = v
    return out


# --- names ----------------------------------------------------------------------------------
def parse_controllers(text: str | Sequence[str] | None) -> list[str]:
    """``"hinf,fixed:0,fixed:50"`` into a list. A ``:`` form takes the commas after it while
    they are followed by numbers (``hinf:4600,-600``) or by ``key=value`` (``lq:q=300,rho=0.1``).
    None gives :data:`DEFAULT_CONTROLLERS`."""
    if text is None:
        return list(DEFAULT_CONTROLLERS)
    if not isinstance(text, str):
        return [str(t).strip() for t in text if str(t).strip()]
    out: list[str] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        keyed = "=" in part and ":" not in part
        if out and ":" in out[-1] and (_is_number(part) or keyed):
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
    from regenctl.runtime.control.laws import PAPER_GAINS, parse_controller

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
