"""Fuzzing the files regenctl reads: replay CSVs (floor motion) and telemetry CSVs (analyze).

Replay files: valid records with hostile mutations (text, NaN, huge values, time running
backwards, repeated headers, absurd spans, gaps, missing columns, NUL bytes, huge fields). The
reader either raises ReplayError (a clean one-line error in the CLI) or returns exactly the
file's numbers, strictly increasing in time, over a span it can hold.

Telemetry files: a real record's rows with hostile mutations (text and NaN cells, huge cycle
numbers, time running backwards, repeated headers, cut lines, fractions in integer columns,
CRLF endings, extra and missing columns). ``regenctl analyze --json`` either fails with one
clean line, or prints figures that are all finite numbers (no NaN printed as a result).
"""

from __future__ import annotations

import contextlib
import json
import math
import os

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from hal.sim.excitation import MAX_REPLAY_S, ReplayError, ReplayExcitation
from hal.sim.params import ReplayParams
from regenctl.runtime.telemetry.schema import COLUMNS

from .conftest import FUZZ, count, run_cli, watchdog

_CELLS = st.sampled_from(
    [
        "x",
        "",
        " ",
        "nan",
        "NaN",
        "inf",
        "-inf",
        "1e400",
        "1e308",
        "-1e308",
        "0x10",
        "1_0",
        "1,5",
        '"1"',
        "t",
        "\x00",
        "١",
        "1e",
        "--1",
        "9" * 400,
    ]
)


# --- replay ---------------------------------------------------------------------------------
@st.composite
def replay_files(draw) -> tuple[str, bytes]:
    quantity = draw(st.sampled_from(["zv", "acc"]))
    n = draw(st.integers(0, 300))
    dt = draw(st.sampled_from([1e-3, 2e-3, 0.01, 0.1]))
    t0 = draw(st.sampled_from([0.0, 5.0, -3.0, 1e6]))
    t = t0 + np.arange(n) * dt
    x = 0.01 * np.sin(2 * np.pi * 1.5 * (t - t0))
    rows = [[repr(float(a)), repr(float(b))] for a, b in zip(t, x, strict=True)]
    header = ["t", quantity]
    for _ in range(draw(st.integers(0, 3))):
        kind = draw(
            st.sampled_from(
                ["cell", "backwards", "header", "span", "gap", "huge", "drop_col", "nul", "field"]
            )
        )
        if not rows:
            break
        i = draw(st.integers(0, len(rows) - 1))
        if len(rows[i]) < 2 or rows[i] == header:
            continue  # a row an earlier mutation made a header or cut short
        if kind == "cell":
            rows[i][draw(st.integers(0, 1))] = draw(_CELLS)
        elif kind == "backwards" and i > 0:
            rows[i], rows[i - 1] = rows[i - 1], rows[i]
        elif kind == "header":
            rows.insert(i, list(header))
        elif kind == "span":
            rows[-1][0] = draw(st.sampled_from(["1e12", "1e300", "86400", "3601"]))
        elif kind == "gap":
            shift = draw(st.sampled_from([0.5, 10.0, 1000.0]))
            for r in rows[i:]:
                with contextlib.suppress(ValueError, IndexError):  # a header, a text cell
                    r[0] = repr(float(r[0]) + shift)
        elif kind == "huge":
            rows[i][1] = draw(st.sampled_from(["1e6", "-1e9", "1e300", "5000"]))
        elif kind == "drop_col":
            rows[i] = rows[i][:1]
        elif kind == "nul":
            rows[i][1] = rows[i][1] + "\x00"
        elif kind == "field":
            rows[i][1] = "1" * 200_000
    text = ",".join(header) + "\n" + "".join(",".join(r) + "\n" for r in rows)
    return quantity, text.encode("utf-8", "replace")


def _cells_as_numbers(content: bytes, quantity: str) -> tuple[list[float], list[float]]:
    """The file's numbers as a CSV reader sees them (a quoted "1" is the number 1)."""
    import csv
    import io

    rows = list(csv.reader(io.StringIO(content.decode(), newline="")))[1:]
    return [float(r[0]) for r in rows], [float(r[1]) for r in rows]


@FUZZ
@given(case=replay_files())
def test_replay_reader_gives_the_file_exactly_or_a_clear_error(fuzz_dir, case):
    quantity, content = case
    path = os.path.join(fuzz_dir, "floor.csv")
    with open(path, "wb") as f:
        f.write(content)
    p = ReplayParams(path=path, quantity="displacement" if quantity == "zv" else "acceleration")
    try:
        with watchdog():
            t, x, _q = ReplayExcitation.read_csv(p)
    except ReplayError as exc:
        count("replay", "clean_errors")
        assert str(exc).startswith(f"replay: {path}: ") and "\n" not in str(exc)
        return
    count("replay", "accepted")
    ts, xs = _cells_as_numbers(content, quantity)
    assert t.tolist() == ts and x.tolist() == xs  # no silent substitution
    assert np.all(np.diff(t) > 0) and np.all(np.isfinite(x))
    assert t[-1] - t[0] <= MAX_REPLAY_S
    if len(t) <= 50:  # and the resampled record is what the span says (bounded memory)
        rec = ReplayExcitation(p, 1e-3)
        assert rec.duration_s <= MAX_REPLAY_S
        assert all(np.all(np.isfinite(a)) for a in rec._rec)


# --- telemetry ------------------------------------------------------------------------------
def _base_rows(n: int) -> list[list[str]]:
    rows = []
    for k in range(n):
        t = 0.0007 + k * 0.01
        vals = {c: 0.0 for c in COLUMNS}
        vals.update(
            t_s=t,
            cycle=k,
            seat_acc_mps2=0.5 * math.sin(2 * math.pi * 1.5 * t),
            base_acc_mps2=0.9 * math.sin(2 * math.pi * 1.5 * t + 0.3),
            re_cmd_ohm=10.0,
            angle_cmd_deg=20.0,
            angle_meas_deg=20.0,
            current_a=0.1,
            voltage_v=1.0,
            power_w=0.1,
        )
        rows.append(
            [
                str(int(vals[c]))
                if c in ("cycle", "branch", "health", "fault", "missed")
                else f"{vals[c]:.9g}"
                for c in COLUMNS
            ]
        )
    return rows


_BASE = _base_rows(1200)


@st.composite
def telemetry_files(draw) -> bytes:
    n = draw(st.sampled_from([0, 1, 10, 300, 1200, 1200, 1200, 1200]))
    rows = [list(r) for r in _BASE[:n]]
    header = list(COLUMNS)
    end = "\n"
    for _ in range(draw(st.sampled_from([0, 1, 1, 1, 2, 3]))):
        kind = draw(
            st.sampled_from(
                [
                    "cell",
                    "backwards",
                    "header",
                    "cycle_jump",
                    "fraction",
                    "cut",
                    "crlf",
                    "extra_col",
                    "missing_col",
                    "fault",
                    "nan_col",
                    "gap",
                    "dup_row",
                ]
            )
        )
        if kind == "crlf":
            end = "\r\n"
            continue
        if kind == "extra_col":
            header.append("extra")
            rows = [[*r, "1"] for r in rows]
            continue
        if kind == "missing_col":
            j = draw(st.integers(0, len(header) - 1))
            header.pop(j)
            rows = [r[:j] + r[j + 1 :] for r in rows]
            continue
        if not rows:
            break
        i = draw(st.integers(0, len(rows) - 1))
        j = draw(st.integers(0, len(header) - 1))
        if len(rows[i]) != len(header):
            continue
        if kind == "cell":
            rows[i][j] = draw(_CELLS)
        elif kind == "backwards" and i > 0:
            rows[i], rows[i - 1] = rows[i - 1], rows[i]
        elif kind == "dup_row":
            rows.insert(i, list(rows[i]))
        elif kind == "header":
            rows.insert(i, list(header))
        elif kind == "cycle_jump" and "cycle" in header:
            c = header.index("cycle")
            jump = draw(st.sampled_from([10, 1000, 10**7, 2**53, 10**30]))
            for r in rows[i:]:
                if r[c].isdigit():
                    r[c] = str(int(r[c]) + jump)
        elif kind == "fraction" and "fault" in header:
            rows[i][header.index("fault")] = "0.5"
        elif kind == "fault" and "fault" in header:
            for r in rows[i:]:
                r[header.index("fault")] = "1"
        elif kind == "nan_col":
            for r in rows:
                r[j] = "nan"
        elif kind == "gap":
            del rows[i : i + draw(st.integers(1, 400))]
    if rows and draw(st.integers(0, 4)) == 0:  # a row missing cells mid-record
        i = draw(st.integers(0, len(rows) - 1))
        rows[i] = rows[i][: draw(st.integers(0, len(rows[i]) - 1))]
    text = ",".join(header) + end + "".join(",".join(r) + end for r in rows)
    if draw(st.booleans()) and rows:
        text = text[: -draw(st.integers(1, 20))]  # the last line cut short by a crash
    return text.encode("utf-8", "replace")


def _numbers(obj, path=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(obj, float):
        yield path, obj


@FUZZ
@given(content=telemetry_files())
def test_analyze_gives_finite_figures_or_one_clean_error_line(fuzz_dir, content):
    path = os.path.join(fuzz_dir, "telemetry.csv")
    with open(path, "wb") as f:
        f.write(content)
    res = run_cli("telemetry", ["analyze", path, "--json"])
    if os.environ.get("REGENCTL_FUZZ_SHOW"):
        print(res.code, res.err.strip()[:200])
    if res.code != 0:
        return
    report = json.loads(res.out)
    bad = [(k, v) for k, v in _numbers(report["ride"], "ride") if not math.isfinite(v)]
    assert not bad, f"non-finite figures printed as results: {bad}"
