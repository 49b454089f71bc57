"""Telemetry records in the formats engineers' tools open: ASAM MDF4 and MCAP (``regenctl export``).

The daemon writes CSV (:mod:`regenctl.runtime.telemetry`); these are made from it afterwards, at
the desk. Why not in the daemon: an MDF4 writer (asammdf) keeps the whole measurement in memory
and lays out its blocks at ``save()``, and pulls numpy, pandas and its block machinery into the
process: nothing a 100 Hz loop should share a GIL with, and a file that exists only once the run
ended cleanly. The CSV is appended a batch at a time, survives a kill up to its last complete row,
and converts losslessly afterwards (every value, NaN where NaN, is in the MDF4 and MCAP).

* :mod:`.mf4`: ASAM MDF 4.10 through asammdf: one channel group, master ``time`` (s since the
  first row), every column a channel with the schema's unit and description, ``fault`` and
  ``branch`` with value-to-text tables, ``health`` with a bit-field table of the channel names.
* :mod:`.mcap_file`: MCAP through the mcap library: one JSON message per row on
  :data:`~regenctl.runtime.records.messages.TOPIC_ROW` with the live view's JSON schema.
* the CAN trace of the same run (BLF, ASC, candump .log), when given, is embedded whole as an
  attachment in both: its frames keep their own clock, which nothing here can align with the
  loop's exactly (the loop runs on CLOCK_MONOTONIC, python-can stamps frames in epoch time).

:func:`read_record` reads any of the three (by content, the name must agree) and checks it with
:func:`regenctl.runtime.telemetry.reader.check_telemetry`, the same checks as the CSV:
``regenctl analyze`` takes all three.

asammdf and mcap are an optional extra (``pip install 'regenctl[records]'``), imported only when
such a file is written or read.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from regenctl.runtime.telemetry.reader import (
    TelemetryFileError,
    check_telemetry,
    open_record,
)
from regenctl.runtime.telemetry.schema import COLUMNS

#: The formats ``regenctl export --to`` writes, with their file suffix.
FORMATS: dict[str, str] = {"mf4": ".mf4", "mcap": ".mcap"}
#: File suffixes taken as each kind of record (a file whose content is another kind is refused).
SUFFIXES: dict[str, str] = {".csv": "csv", ".mf4": "mf4", ".mdf": "mf4", ".mcap": "mcap"}
#: The first bytes of each binary kind: MDF's identification block, MCAP's magic.
MAGIC: dict[str, bytes] = {"mf4": b"MDF     ", "mcap": b"\x89MCAP0\r\n"}
#: What each kind is called in a message.
KIND_NAMES: dict[str, str] = {"csv": "telemetry CSV", "mf4": "ASAM MDF file", "mcap": "MCAP file"}
#: Suffixes of the CAN traces that can be attached (python-can's writers and readers).
TRACE_SUFFIXES: tuple[str, ...] = (".blf", ".asc", ".log")


def _need(module: str, what: str) -> None:
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise TelemetryFileError(f"{what} needs {module}: pip install 'regenctl[records]'")


def regular_file(path: str | os.PathLike[str], what: str = "file") -> int:
    """Size of ``path`` (bytes) after checking that it is a regular file of at most
    :data:`~regenctl.runtime.telemetry.reader.MAX_READ_BYTES` (:func:`open_record`);
    :class:`TelemetryFileError` (``<path>: <what>``) otherwise."""
    with open_record(path, what) as f:
        return os.fstat(f.fileno()).st_size


def record_kind(path: str | os.PathLike[str]) -> str:
    """``"csv"``, ``"mf4"`` or ``"mcap"``: the kind of record in ``path``, from its first bytes.

    A name ending in ``.csv``, ``.mf4``/``.mdf`` or ``.mcap`` must hold that kind (a CSV named
    ``.mf4`` is an error, not a CSV); any other name is taken for what its content is.
    """
    name = os.fspath(path)
    with open_record(name, "the record") as f:
        head = f.read(8)
    found = next((k for k, magic in MAGIC.items() if head == magic), "csv")
    named = SUFFIXES.get(Path(name).suffix.lower())
    if named is not None and named != found:
        if named == "csv":
            what = f"named .csv, but it is an {KIND_NAMES[found]}"
        else:
            got = KIND_NAMES[found] if found != "csv" else "no known record"
            what = (
                f"not an {KIND_NAMES[named]} (named {Path(name).suffix}, but it starts with "
                f"{head[:8]!r}: {got})"
            )
        raise TelemetryFileError(f"{name}: {what}")
    return found


def read_record(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """A telemetry record (CSV, MDF4 or MCAP) as float64 arrays keyed by column name, checked
    by :func:`~regenctl.runtime.telemetry.reader.check_telemetry`.

    Raises :class:`~regenctl.runtime.telemetry.reader.TelemetryFileError` (a ValueError,
    ``<file>: <what>``) for anything wrong, including a damaged or truncated MDF4 or MCAP file.
    """
    kind = record_kind(path)
    name = os.fspath(path)
    if kind == "csv":
        from regenctl.runtime.telemetry.reader import read_telemetry

        return read_telemetry(path)
    if kind == "mf4":
        _need("asammdf", "reading an MDF4 record")
        from regenctl.studies.export.mf4 import read_mf4

        data = read_mf4(name)
    else:
        _need("mcap", "reading an MCAP record")
        from regenctl.studies.export.mcap_file import read_mcap

        data = read_mcap(name)
    check_telemetry(data, name, row="row", first_row=1)
    return data


def default_output(source: str | os.PathLike[str], fmt: str) -> Path:
    """Where ``regenctl export SOURCE --to FMT`` writes without ``--out``: beside the source."""
    return Path(source).with_suffix(FORMATS[fmt])


def check_trace(path: str | os.PathLike[str]) -> Path:
    """A CAN trace to attach: a regular file with a python-can suffix that python-can opens and
    whose first frame it reads. Raises TelemetryFileError naming the trace otherwise."""
    p = Path(path)
    if p.suffix.lower() not in TRACE_SUFFIXES:
        raise TelemetryFileError(
            f"{p}: not a CAN trace (expected {', '.join(TRACE_SUFFIXES)}, got {p.suffix!r})"
        )
    regular_file(p, "the CAN trace")
    import can

    try:
        reader = can.LogReader(os.fspath(p))
        try:
            first = next(iter(reader), None)
        finally:
            reader.stop()
    except Exception as exc:  # python-can raises what its parsers raise
        raise TelemetryFileError(f"{p}: not a readable CAN trace: {exc}") from None
    if first is None:
        raise TelemetryFileError(f"{p}: the CAN trace has no frames")
    return p


def export_record(
    source: str | os.PathLike[str],
    fmt: str,
    out: str | os.PathLike[str] | None = None,
    can_trace: str | os.PathLike[str] | None = None,
) -> Path:
    """Write the telemetry record ``source`` (CSV, or another record) as ``fmt`` (``"mf4"`` or
    ``"mcap"``) to ``out`` (default beside the source), with the CAN trace ``can_trace`` attached.

    The output is written to a temporary file beside it and renamed into place, so a failed
    export leaves no half-written record under the final name. Returns the output path.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r} (expected {', '.join(FORMATS)})")
    _need({"mf4": "asammdf", "mcap": "mcap"}[fmt], f"writing {fmt.upper()}")
    data = read_record(source)
    target = Path(out) if out is not None else default_output(source, fmt)
    suffix = FORMATS[fmt]
    if target.suffix.lower() != suffix:
        raise TelemetryFileError(
            f"{target}: an {fmt} record's name ends in {suffix} (tools and regenctl analyze "
            "tell the kind by it)"
        )
    if target.exists() and os.path.samefile(target, source):
        raise TelemetryFileError(f"{target}: the output would overwrite the source")
    trace = check_trace(can_trace) if can_trace is not None else None
    meta = source_metadata(source, data)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.stem}.{os.getpid()}.tmp{suffix}")
    try:
        if fmt == "mf4":
            from regenctl.studies.export.mf4 import write_mf4

            write_mf4(data, tmp, meta, trace)
        else:
            from regenctl.studies.export.mcap_file import write_mcap

            write_mcap(data, tmp, meta, trace)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    return target


def source_metadata(source: str | os.PathLike[str], data: dict[str, np.ndarray]) -> dict[str, str]:
    """What a record says about where it came from (strings, for MDF's comment and MCAP's
    metadata): the source file, its rows, the loop-clock span, and the wall-clock time of the
    first row, estimated as the source file's modification time minus the record's span (the
    writer flushes within a second of the last row; the loop's clock is not wall time)."""
    import datetime
    from importlib.metadata import PackageNotFoundError, version

    try:
        exporter = f"regenctl {version('regenctl')}"
    except PackageNotFoundError:
        exporter = "regenctl"
    t = data["t_s"]
    span = float(t[-1] - t[0])
    mtime = os.stat(source).st_mtime
    start = datetime.datetime.fromtimestamp(mtime - span, tz=datetime.UTC)
    return {
        "source": os.path.abspath(source),
        "rows": str(t.size),
        "t_s_first": repr(float(t[0])),
        "t_s_last": repr(float(t[-1])),
        "start_time_utc": start.isoformat(),
        "start_time_note": "estimated: source file modification time minus the record's span",
        "columns": ",".join(COLUMNS),
        "exporter": exporter,
    }
