"""One telemetry row as a JSON message, its JSON schema, and the topics (live view and MCAP).

The message holds every column of :data:`~regenctl.runtime.telemetry.schema.COLUMNS` under its
name, in its unit (the schema's), plus three names an engineer reads without a code table:
``fault_name``, ``branch_name`` and ``unhealthy`` (the channels whose ``health`` bit is set).

JSON has no NaN or infinity. A column whose value is NaN (a missing or failed channel) is left
out of the message (a plot shows a gap there); an infinite one is left out too and named in
``infinite`` (``"+power_w"``, ``"-u_n"``), so a record converts back exactly. Whole-number
columns are JSON integers and always present, as are ``t_s`` and ``cycle``.

The JSON schema keeps to what Foxglove's JSON-schema reader takes (one ``type`` per field, no
``"null"`` and no type lists; codes as ``oneOf`` of numbered constants, which Foxglove shows by
name), and every message is valid against it.

The status document (:meth:`regenctl.runtime.daemon.Daemon.status_doc`) goes out as schemaless
JSON on :data:`TOPIC_STATUS`: its keys vary with the backend.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.telemetry.schema import (
    COLUMNS,
    DESCRIPTIONS,
    FAULT_NAMES,
    HEALTH_BITS,
    INTEGER_COLUMN_NAMES,
    UNITS,
)

#: Topic of the telemetry rows (one message per cycle, or per ``view.decimation`` cycles).
TOPIC_ROW = "/regenctl/telemetry"
#: Topic of the status document (schemaless JSON, once per stats line).
TOPIC_STATUS = "/regenctl/status"
#: Schema name of a row message.
ROW_SCHEMA_NAME = "regenctl.TelemetryRow"
#: Encoding of every message here (MCAP ``message_encoding``, Foxglove channel encoding).
ENCODING = "json"
#: Version of the row message's layout; written into the MCAP metadata and channel metadata.
ROW_SCHEMA_VERSION = "1"

#: Columns every row message holds (the rest are left out where NaN or infinite).
REQUIRED: tuple[str, ...] = tuple(c for c in COLUMNS if c in INTEGER_COLUMN_NAMES or c == "t_s")

_INDEX = {c: i for i, c in enumerate(COLUMNS)}
_REQUIRED = frozenset(REQUIRED)
_INTS = tuple(c in INTEGER_COLUMN_NAMES for c in COLUMNS)
_FAULT_TEXT = {0: "none", **FAULT_NAMES}
_BRANCH_TEXT = {int(b): b.name.lower() for b in Branch}


def fault_name(code: int) -> str:
    """Name of a telemetry ``fault`` code (``"none"`` for 0, ``"code_N"`` for an unknown one)."""
    return _FAULT_TEXT.get(code, f"code_{code}")


def branch_name(code: int) -> str:
    """Name of a mapping branch code (``"solved"``, ..., ``"code_N"`` for an unknown one)."""
    return _BRANCH_TEXT.get(code, f"code_{code}")


def unhealthy_channels(mask: int) -> list[str]:
    """Channel names (:data:`~regenctl.runtime.telemetry.schema.HEALTH_BITS`: the sensor
    channels, then the preview) of the bits set in a ``health`` mask."""
    return [HEALTH_BITS[i] for i in range(len(HEALTH_BITS)) if mask >> i & 1]


def _named_constants(names: Mapping[int, str]) -> list[dict[str, Any]]:
    return [{"const": code, "title": name} for code, name in sorted(names.items())]


def row_json_schema() -> dict[str, Any]:
    """The JSON schema of a row message (draft 2020-12), from the telemetry schema."""
    props: dict[str, Any] = {}
    for c in COLUMNS:
        unit = UNITS[c]
        doc = DESCRIPTIONS[c] + (f", {unit}" if unit else "")
        if c == "fault":
            props[c] = {"description": doc, "oneOf": _named_constants(_FAULT_TEXT)}
        elif c == "branch":
            props[c] = {"description": doc, "oneOf": _named_constants(_BRANCH_TEXT)}
        elif c in INTEGER_COLUMN_NAMES:
            props[c] = {"type": "integer", "description": doc}
        else:
            props[c] = {"type": "number", "description": doc + "; absent where NaN or infinite"}
    props["fault_name"] = {"type": "string", "description": "name of the fault code"}
    props["branch_name"] = {"type": "string", "description": "name of the mapping branch"}
    props["unhealthy"] = {
        "type": "array",
        "items": {"type": "string"},
        "description": "channels whose health bit is set (" + ", ".join(HEALTH_BITS) + ")",
    }
    props["infinite"] = {
        "type": "array",
        "items": {"type": "string"},
        "description": "columns that are infinite (absent from the message): '+name' or '-name'",
    }
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": f"urn:regenctl:telemetry-row:{ROW_SCHEMA_VERSION}",
        "title": ROW_SCHEMA_NAME,
        "description": "One control cycle of the regenctl daemon (a telemetry row)",
        "type": "object",
        "properties": props,
        "required": [*REQUIRED, "fault_name", "branch_name", "unhealthy"],
    }


def row_message(row: Sequence[float]) -> dict[str, Any]:
    """The message of one row (a sequence in :data:`COLUMNS` order: the loop's tuple or a
    record's values). Whole-number columns must hold whole numbers (the reader checks that)."""
    if len(row) != len(COLUMNS):
        raise ValueError(f"a telemetry row has {len(COLUMNS)} values, got {len(row)}")
    msg: dict[str, Any] = {}
    infinite: list[str] = []
    for name, is_int, v in zip(COLUMNS, _INTS, row, strict=True):
        if is_int:
            msg[name] = int(v)
        elif v - v == 0.0:  # finite
            msg[name] = float(v)
        elif v == v:  # an infinity
            infinite.append(("+" if v > 0 else "-") + name)
    if "t_s" not in msg:
        raise ValueError(f"t_s is not finite: {row[0]!r}")
    msg["fault_name"] = fault_name(msg["fault"])
    msg["branch_name"] = branch_name(msg["branch"])
    msg["unhealthy"] = unhealthy_channels(msg["health"])
    if infinite:
        msg["infinite"] = infinite
    return msg


def encode(msg: Any) -> bytes:
    """A message as strict JSON bytes (raises ValueError on a NaN or infinity left in it)."""
    return json.dumps(msg, allow_nan=False, separators=(",", ":")).encode()


def row_values(msg: Mapping[str, Any]) -> list[float]:
    """The column values of a row message, in :data:`COLUMNS` order, as floats (a column left
    out, or ``null``, is NaN, or the infinity ``infinite`` names). Raises ValueError naming what
    is missing (a column of :data:`REQUIRED`) or wrong."""
    if not isinstance(msg, Mapping):
        raise ValueError(f"a row message is a JSON object, got {type(msg).__name__}")
    out: list[float] = []
    for name in COLUMNS:
        v = msg.get(name)
        if v is None and name in _REQUIRED:
            raise ValueError(f"no {name!r} in the message")
        if v is None:
            out.append(math.nan)
        elif isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(f"{name}: not a number: {str(v)[:40]!r}")
        else:
            out.append(float(v))
    inf = msg.get("infinite", [])
    if not isinstance(inf, list):
        raise ValueError("infinite: not a list")
    for item in inf:
        name = item[1:] if isinstance(item, str) else ""
        if not (isinstance(item, str) and item[:1] in "+-" and name in _INDEX):
            raise ValueError(f"infinite: not '+column' or '-column': {str(item)[:40]!r}")
        if out[_INDEX[name]] == out[_INDEX[name]]:
            raise ValueError(f"infinite: {name} is not null in the message")
        out[_INDEX[name]] = math.inf if item[0] == "+" else -math.inf
    return out


def json_safe(obj: Any) -> Any:
    """``obj`` (dicts, lists, numbers, strings) with every NaN and infinity replaced by None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def log_time_ns(t_s: float) -> int:
    """A message's log time, ns, from the row's ``t_s`` (the loop clock, s)."""
    return max(0, round(t_s * 1e9))
