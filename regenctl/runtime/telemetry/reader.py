"""Reading a telemetry CSV back (``regenctl analyze``, the tests), checked against the schema."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from typing import BinaryIO

import numpy as np

from regenctl.runtime.telemetry.schema import COLUMN_LIMITS, COLUMNS, INTEGER_COLUMNS

#: Largest telemetry file :func:`read_telemetry` loads (bytes); a daemon's files rotate far below.
MAX_READ_BYTES = 2_000_000_000
#: The cycle numbers of a record may span at most this many periods per row (plus
#: :data:`MAX_EXTRA_PERIODS`): the analysis lays the rows on the cycle grid, and a huge jump
#: (a corrupted or hand-edited cycle) must not allocate terabytes.
MAX_PERIODS_PER_ROW = 10
MAX_EXTRA_PERIODS = 1_000_000


class TelemetryFileError(ValueError):
    """A telemetry file that cannot be analysed. ``str()`` gives ``<file>: [line N: ]<what>``."""


def _bad_line(name: str, rows: list[str], ncols: int, first_line: int) -> str:
    """Message for the first row that does not parse as ``ncols`` numbers."""
    for i, row in enumerate(rows):
        cells = row.rstrip("\r\n").split(",")
        if len(cells) != ncols:
            return f"line {first_line + i}: {len(cells)} cells, expected {ncols}"
        for j, cell in enumerate(cells):
            try:
                float(cell)
            except ValueError:
                return f"line {first_line + i}: column {j + 1}: not a number: {cell[:40]!r}"
            if "_" in cell or cell.strip() != cell:
                return f"line {first_line + i}: column {j + 1}: not a plain number: {cell[:40]!r}"
    return "cells that are not numbers"


def _warn_on_stderr(text: str) -> None:
    import sys

    print(f"warning: {text}", file=sys.stderr)


@contextlib.contextmanager
def open_record(path: str | os.PathLike[str], what: str = "record") -> Iterator[BinaryIO]:
    """``path`` open for reading (binary, seekable) through :func:`hal.open_regular`, the
    project's one bounded reader: a regular file of at most
    :data:`MAX_READ_BYTES`, checked on the descriptor it is
    read from. :class:`TelemetryFileError` (``<path>: <what>``) otherwise."""
    from hal.files import FileRefused, open_regular

    try:
        with open_regular(path, MAX_READ_BYTES, what) as f:
            yield f
    except FileRefused as exc:
        reason = exc.strerror
        if reason.startswith("not a regular file"):
            reason = f"{what} is {reason}"
        raise TelemetryFileError(f"{exc.filename}: {reason}") from None


def read_telemetry(
    path: str | os.PathLike[str],
    max_bytes: int = MAX_READ_BYTES,
    warn: Callable[[str], None] | None = _warn_on_stderr,
):
    """Load a telemetry CSV as a dict of float64 numpy arrays keyed by column name.

    A last line without its end of line (the daemon was killed, lost power or found the disk
    full mid-row) is torn: it is skipped and ``warn`` is called with one line saying so
    (``<file>: line N: ...``; by default printed as ``warning: ...`` on standard error; None:
    silent), so a record is readable up to its last complete row. Everything else that is wrong
    is an error (:class:`TelemetryFileError`, a ValueError naming the file and the line), never
    a silent substitution: not a regular file (a directory, FIFO or device), larger than
    ``max_bytes``, missing or repeated columns, no rows, a repeated header (two records joined),
    a row in the middle with the wrong number of cells (a torn row something was appended to), a
    cell that is not a plain number, ``t_s`` or ``cycle`` not finite or not strictly increasing
    (time running backwards), a whole-number column with a fraction or out of range, a finite
    value beyond :data:`COLUMN_LIMITS`, cycle numbers spanning far more periods than there are
    rows. The file is read with :func:`hal.files.read_regular`.
    """
    import numpy as np

    from hal.files import FileRefused, read_regular

    name = os.fspath(path)

    def fail(what: str) -> TelemetryFileError:
        return TelemetryFileError(f"{name}: {what}")

    try:
        raw = read_regular(name, max_bytes, "telemetry file")
    except FileRefused as exc:
        raise fail(exc.strerror) from None
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise fail(f"line {line}: not ASCII text (byte {exc.start})") from None
    del raw
    lines = text.splitlines(keepends=True)
    del text
    header = lines[0].strip().split(",") if lines else []
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise fail(
            "not a regenctl telemetry file (missing columns: "
            f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''})"
        )
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise fail(f"column {dup[0]!r} appears twice in the header")
    ncols = len(header)
    rows = lines[1:]
    del lines
    if rows and not rows[-1].endswith("\n"):  # torn: the writer ends every row with it
        torn = rows.pop()
        if warn is not None:
            warn(
                f"{name}: line {len(rows) + 2}: last row cut short ({len(torn)} bytes, "
                f"{torn.count(',') + 1} of {ncols} cells, no end of line): skipped"
            )
    if not rows:
        raise fail("telemetry file has no rows")
    head = header[0] + ","
    for i, row in enumerate(rows):
        if row.startswith(head) or row.strip() == "":
            what = "empty line" if row.strip() == "" else "repeated header (two records joined?)"
            raise fail(f"line {i + 2}: {what}")
    try:
        data = np.loadtxt(rows, delimiter=",", dtype=float, ndmin=2, comments=None)
        if data.shape[1] != ncols:
            raise ValueError("column count")
    except ValueError:
        raise fail(_bad_line(name, rows, ncols, 2)) from None
    if any("_" in r for r in rows):  # numpy may read 1_000 as 1000; a writer never writes it
        raise fail(_bad_line(name, rows, ncols, 2))
    del rows
    out = {col: np.ascontiguousarray(data[:, j]) for j, col in enumerate(header)}
    del data
    check_telemetry(out, name)
    return out


def check_telemetry(
    out: dict[str, np.ndarray], name: str, *, row: str = "line", first_row: int = 2
) -> None:
    """Check a record's columns (float64 arrays keyed by column name) against the schema.

    The checks of every telemetry record, whatever file it came from (the CSV here, the MDF4 and
    MCAP records of :mod:`regenctl.studies.export`): every column of :data:`COLUMNS` present, at
    least one row, ``t_s`` and ``cycle`` finite and strictly increasing, whole-number columns
    whole and in range, finite values within :data:`COLUMN_LIMITS`, cycle numbers spanning no
    more periods than the rows can. Raises :class:`TelemetryFileError` (``<name>: <row> N:
    <what>``, rows numbered from ``first_row``: a CSV's file lines from 2, a record's rows
    from 1).
    """

    def fail(what: str) -> TelemetryFileError:
        return TelemetryFileError(f"{name}: {what}")

    missing = [c for c in COLUMNS if c not in out]
    if missing:
        raise fail(
            "not a regenctl telemetry file (missing columns: "
            f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''})"
        )
    n = out["t_s"].size
    if n == 0 or any(out[c].shape != (n,) for c in COLUMNS):
        raise fail("telemetry file has no rows" if n == 0 else "columns of unequal length")

    def first(mask: np.ndarray) -> int:
        return int(np.flatnonzero(mask)[0]) + first_row  # row number of the first True

    for col in ("t_s", "cycle"):
        bad = ~np.isfinite(out[col])
        if bad.any():
            raise fail(f"{row} {first(bad)}: {col} is not finite")
    for col, lim in COLUMN_LIMITS.items():
        x = out[col]
        with np.errstate(invalid="ignore"):
            bad = np.isfinite(x) & (np.abs(x) > lim)
        if bad.any():
            i = first(bad)
            v = x[i - first_row]
            raise fail(f"{row} {i}: {col} = {v:g} is out of range (|x| <= {lim:g})")
    for col, (lo, hi) in INTEGER_COLUMNS.items():
        x = out[col]
        fin = np.isfinite(x)
        with np.errstate(invalid="ignore"):
            bad = fin & ((x != np.round(x)) | (x < lo) | (x > hi))
        bad |= ~fin
        if bad.any():
            i = first(bad)
            v = x[i - first_row]
            raise fail(f"{row} {i}: {col} = {v:.9g} is not a whole number in [{lo}, {hi}]")
    if n > 1:
        for col in ("t_s", "cycle"):
            back = np.diff(out[col]) <= 0
            if back.any():
                i = first(back) + 1
                f = ".6f" if col == "t_s" else ".0f"  # as written: any uptime, any cycle number
                raise fail(
                    f"{row} {i}: {col} does not increase ({out[col][i - first_row - 1]:{f}} then "
                    f"{out[col][i - first_row]:{f}}): time runs backwards or rows repeat"
                )
        span = out["cycle"][-1] - out["cycle"][0] + 1
        if span > MAX_PERIODS_PER_ROW * n + MAX_EXTRA_PERIODS:
            jump = int(np.argmax(np.diff(out["cycle"]))) + first_row + 1
            raise fail(
                f"cycle numbers span {span:.0f} periods for {n} rows (largest jump at {row} "
                f"{jump}): not a continuous record"
            )
