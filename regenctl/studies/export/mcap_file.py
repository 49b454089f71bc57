"""Telemetry as MCAP (the mcap library), and back.

One JSON message per row on :data:`~regenctl.runtime.records.messages.TOPIC_ROW`, with the
schema :func:`~regenctl.runtime.records.messages.row_json_schema` (the live view's: a Foxglove
layout made on the live view opens the record and the other way round). A message's log time is
the estimated wall-clock time of its cycle (the first row at the source's estimated start time,
:func:`regenctl.studies.export.source_metadata`, the rest by the loop clock's steps); its
``t_s`` field is the loop clock itself, exact. The file's metadata record ``regenctl`` says
where it came from; the CAN trace of the run, when given, is an attachment with its file name.
Chunks are zstd-compressed (the mcap library's default).
"""

from __future__ import annotations

import datetime
import json
import os
from pathlib import Path

import numpy as np

from regenctl.runtime.records import messages as m
from regenctl.runtime.telemetry.reader import TelemetryFileError, open_record
from regenctl.runtime.telemetry.schema import COLUMNS

#: Name of the MCAP metadata record that describes the source.
METADATA_NAME = "regenctl"
#: Media type of an attached CAN trace, by suffix.
TRACE_MEDIA = {".blf": "application/x-blf", ".asc": "text/plain", ".log": "text/plain"}


def write_mcap(
    data: dict[str, np.ndarray],
    out: str | os.PathLike[str],
    meta: dict[str, str],
    can_trace: Path | None = None,
) -> None:
    """Write a checked record (``data``, float64 arrays by column) as MCAP to ``out``."""
    from mcap.writer import Writer

    t_s = data["t_s"]
    start_ns = round(datetime.datetime.fromisoformat(meta["start_time_utc"]).timestamp() * 1e9)
    offsets_ns = np.round((t_s - t_s[0]) * 1e9).astype(np.int64)
    columns = [data[c].tolist() for c in COLUMNS]
    with open(out, "wb") as f:
        w = Writer(f)
        w.start(profile="", library=meta.get("exporter", "regenctl"))
        schema_id = w.register_schema(
            name=m.ROW_SCHEMA_NAME,
            encoding="jsonschema",
            data=json.dumps(m.row_json_schema()).encode(),
        )
        channel_id = w.register_channel(
            topic=m.TOPIC_ROW,
            message_encoding=m.ENCODING,
            schema_id=schema_id,
            metadata={"schema_version": m.ROW_SCHEMA_VERSION},
        )
        encode, row_message = m.encode, m.row_message
        for i, row in enumerate(zip(*columns, strict=True)):
            t_ns = start_ns + int(offsets_ns[i])
            w.add_message(channel_id, t_ns, encode(row_message(row)), t_ns, sequence=i)
        w.add_metadata(METADATA_NAME, {**meta, "schema_version": m.ROW_SCHEMA_VERSION})
        if can_trace is not None:
            w.add_attachment(
                create_time=round(can_trace.stat().st_mtime * 1e9),
                log_time=start_ns,
                name=can_trace.name,
                media_type=TRACE_MEDIA.get(can_trace.suffix.lower(), "application/octet-stream"),
                data=can_trace.read_bytes(),
            )
        w.finish()


def read_mcap(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """The telemetry rows of an MCAP record (float64 arrays by column, in file order);
    unchecked (see :func:`regenctl.studies.export.read_record`). Raises TelemetryFileError when
    the mcap library cannot read the file, it has no row topic, or a message is not a row."""
    from mcap.reader import make_reader

    name = os.fspath(path)
    table = np.empty((0, len(COLUMNS)))
    n = 0
    try:
        with open_record(name, "MCAP record") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None:
                raise TelemetryFileError(
                    f"{name}: damaged MCAP file: no summary section (cut short while written?)"
                )
            ids = [i for i, ch in summary.channels.items() if ch.topic == m.TOPIC_ROW]
            if not ids:
                raise TelemetryFileError(
                    f"{name}: not a regenctl telemetry record (no {m.TOPIC_ROW} topic)"
                )
            if summary.statistics is not None:
                counts = summary.statistics.channel_message_counts
                expected = sum(counts.get(i, 0) for i in ids)
            else:  # a writer that kept no statistics: count the messages first
                expected = sum(
                    1 for _ in reader.iter_messages(topics=[m.TOPIC_ROW], log_time_order=False)
                )
            table = np.empty((expected, len(COLUMNS)))
            # in file order: the checks must see a row that steps back in time where it is
            rows = reader.iter_messages(topics=[m.TOPIC_ROW], log_time_order=False)
            for _schema, channel, message in rows:
                if channel.message_encoding != m.ENCODING:
                    raise TelemetryFileError(
                        f"{name}: {m.TOPIC_ROW}: message encoding {channel.message_encoding!r}, "
                        f"expected {m.ENCODING!r}"
                    )
                if n >= expected:
                    raise TelemetryFileError(
                        f"{name}: more {m.TOPIC_ROW} messages than its statistics count "
                        f"({expected})"
                    )
                try:
                    table[n] = m.row_values(json.loads(message.data))
                except ValueError as exc:  # JSONDecodeError is one
                    raise TelemetryFileError(
                        f"{name}: row {n + 1}: not a telemetry row: {exc}"
                    ) from None
                n += 1
    except TelemetryFileError:
        raise
    except OSError as exc:
        raise TelemetryFileError(f"{name}: cannot read: {exc.strerror or exc}") from None
    except Exception as exc:  # McapError, struct.error, zstd/lz4 errors of a damaged file
        text = " ".join(str(exc).split())[:200]
        raise TelemetryFileError(
            f"{name}: damaged MCAP file: {type(exc).__name__}{': ' + text if text else ''}"
        ) from None
    if n != expected:
        raise TelemetryFileError(
            f"{name}: damaged MCAP file: {n} {m.TOPIC_ROW} messages, its statistics count "
            f"{expected}"
        )
    return {c: np.ascontiguousarray(table[:, j]) for j, c in enumerate(COLUMNS)}


def read_attachment(path: str | os.PathLike[str]) -> tuple[str, bytes] | None:
    """The first attachment of an MCAP file (its name and bytes), None when it has none."""
    from mcap.reader import make_reader

    with open_record(path, "MCAP record") as f:
        for att in make_reader(f).iter_attachments():
            return att.name, bytes(att.data)
    return None
