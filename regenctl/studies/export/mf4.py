"""Telemetry as ASAM MDF 4.10 (asammdf), and back.

One data group / channel group ``regenctl telemetry`` holds every row: the master channel
``time`` is seconds since the first row (what asammdf, CANape and INCA plot against; the header's
start time is the estimated wall-clock time of that row, see
:func:`regenctl.studies.export.source_metadata`); ``t_s`` keeps the loop clock itself, so the
record converts back exactly. Each column of the telemetry schema is a channel with its unit and
description. Codes carry MDF conversions the tools display by name:

* ``fault``: value-to-text (``none``, ``read_error``, ..., :data:`FAULT_NAMES`);
* ``branch``: value-to-text (the mapping branches, ``regenctl.runtime.control.mapping.Branch``);
* ``health``: bit-field text table, one bit per channel (``deflection|seat_acc`` where both
  are unhealthy; empty when all are OK).

Whole-number columns are stored as integers (``cycle`` and ``missed`` uint64, ``fault`` uint8,
``health`` uint32, ``branch`` int16), the rest as float64 (NaN where the CSV has NaN). The CAN
trace of the run, when given, is an embedded attachment (deflate-compressed) with its file name.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from hal.base import CHANNELS
from regenctl.runtime.records.messages import branch_name
from regenctl.runtime.telemetry.reader import TelemetryFileError, open_record
from regenctl.runtime.telemetry.schema import COLUMNS, DESCRIPTIONS, FAULT_NAMES, UNITS

#: Name of the channel group that holds the telemetry.
GROUP = "regenctl telemetry"
#: Storage type of the whole-number columns.
INTEGER_DTYPES: dict[str, str] = {
    "cycle": "u8",
    "branch": "i2",
    "health": "u4",
    "fault": "u1",
    "missed": "u8",
}
#: Media type of an attached CAN trace, by suffix.
TRACE_MEDIA = {".blf": "application/octet-stream", ".asc": "text/plain", ".log": "text/plain"}


def _value_table(names: dict[int, str]) -> dict[str, Any]:
    conv: dict[str, Any] = {}
    for i, (code, text) in enumerate(sorted(names.items())):
        conv[f"val_{i}"] = code
        conv[f"text_{i}"] = text
    conv["default_addr"] = "unknown"
    return conv


def _bitfield_table() -> dict[str, Any]:
    conv: dict[str, Any] = {}
    for i, channel in enumerate(CHANNELS):
        bit = 1 << i
        conv[f"mask_{i}"] = bit
        conv[f"text_{i}"] = {"val_0": bit, "text_0": channel, "default_addr": ""}
    return conv


def conversions() -> dict[str, dict[str, Any]]:
    """The MDF conversions of the coded columns (asammdf's conversion dicts)."""
    from regenctl.runtime.control.mapping import Branch

    return {
        "fault": _value_table({0: "none", **FAULT_NAMES}),
        "branch": _value_table({int(b): branch_name(int(b)) for b in Branch}),
        "health": _bitfield_table(),
    }


def write_mf4(
    data: dict[str, np.ndarray],
    out: str | os.PathLike[str],
    meta: dict[str, str],
    can_trace: Path | None = None,
) -> None:
    """Write a checked record (``data``, float64 arrays by column) as MDF 4.10 to ``out``."""
    import datetime

    from asammdf import MDF, Signal

    t_s = data["t_s"]
    time = t_s - t_s[0]
    conv = conversions()
    signals = []
    for c in COLUMNS:
        x = data[c]
        if c in INTEGER_DTYPES:
            x = x.astype(INTEGER_DTYPES[c])
        signals.append(
            Signal(
                x,
                time,
                name=c,
                unit=UNITS[c],
                comment=DESCRIPTIONS[c],
                conversion=conv.get(c),
                master_metadata=("time", 1),
            )
        )
    mdf = MDF(version="4.10")
    try:
        mdf.header.start_time = datetime.datetime.fromisoformat(meta["start_time_utc"])
        mdf.header.comment = (
            "<HDcomment><TX>regenctl telemetry: one row per control cycle. "
            + "; ".join(f"{k}={v}" for k, v in meta.items())
            + "</TX></HDcomment>"
        )
        mdf.append(signals, acq_name=GROUP, comment=GROUP, common_timebase=True)
        if can_trace is not None:
            mdf.attach(
                can_trace.read_bytes(),
                file_name=can_trace.name,
                comment="CAN trace of the same run (python-can; its own clock)",
                mime=TRACE_MEDIA.get(can_trace.suffix.lower(), "application/octet-stream"),
                embedded=True,
                compression=True,
            )
        mdf.save(os.fspath(out), overwrite=True, compression=2)
    finally:
        mdf.close()


def read_mf4(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """The telemetry columns of an MDF4 record (raw values, float64); unchecked (see
    :func:`regenctl.studies.export.read_record`). Raises TelemetryFileError when asammdf cannot
    read it or a column is missing."""
    from asammdf import MDF

    name = os.fspath(path)
    with open_record(name, "MDF record") as f:
        try:
            mdf = MDF(f)
        except Exception as exc:  # asammdf raises many kinds for a damaged file
            raise TelemetryFileError(f"{name}: not a readable MDF file: {_why(exc)}") from None
        try:
            return _columns(mdf, name)
        finally:
            mdf.close()


def _columns(mdf: Any, name: str) -> dict[str, np.ndarray]:
    """Every column of :data:`COLUMNS` from the open MDF ``mdf`` (raw values, float64)."""
    missing = [c for c in COLUMNS if c not in mdf.channels_db]
    if missing:
        raise TelemetryFileError(
            f"{name}: not a regenctl telemetry record (missing channels: "
            f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''})"
        )
    out: dict[str, np.ndarray] = {}
    for c in COLUMNS:
        try:
            sig = mdf.get(c, raw=True)
        except Exception as exc:
            raise TelemetryFileError(f"{name}: channel {c}: cannot read: {_why(exc)}") from None
        samples = np.asarray(sig.samples)
        if samples.ndim != 1 or samples.dtype.kind not in "iuf":
            raise TelemetryFileError(f"{name}: channel {c}: not a numeric channel")
        out[c] = samples.astype(np.float64)
    return out


def read_attachment(path: str | os.PathLike[str]) -> tuple[str, bytes] | None:
    """The first embedded attachment of an MDF4 file (its name and bytes), None when it has none."""
    from asammdf import MDF

    with open_record(path, "MDF record") as f:
        return _first_attachment(MDF(f))


def _first_attachment(mdf: Any) -> tuple[str, bytes] | None:
    try:
        if not mdf.attachments:
            return None
        data, file_name, _md5 = mdf.extract_attachment(0)
        return str(file_name), bytes(data)
    finally:
        mdf.close()


def _why(exc: BaseException) -> str:
    text = " ".join(str(exc).split())[:200]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
