"""The row message and its JSON schema: exact round trip, strict JSON, Foxglove-readable schema."""

from __future__ import annotations

import json
import math
import re

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from regenctl.runtime.records import messages as m
from regenctl.runtime.telemetry.schema import COLUMNS, FAULT_NAMES, INTEGER_COLUMNS

_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 5e-324, 1e308, -1e-300, math.nan, math.inf, -math.inf]),
)


def _column(name: str) -> st.SearchStrategy:
    if name == "t_s":  # finite in every record (the reader checks it)
        return st.floats(allow_nan=False, allow_infinity=False)
    if name in INTEGER_COLUMNS:
        lo, hi = INTEGER_COLUMNS[name]
        return st.integers(lo, hi)
    return _floats


rows = st.tuples(*(_column(c) for c in COLUMNS))


def _same(a: float, b: float) -> bool:
    return (a != a and b != b) or (a == b and math.copysign(1, a) == math.copysign(1, b))


@settings(max_examples=200, deadline=None)
@given(rows)
def test_every_row_survives_strict_json_exactly_nan_and_infinities_included(row):
    data = m.encode(m.row_message(row))
    back = m.row_values(json.loads(data))  # strict JSON: no NaN or Infinity tokens
    assert b"NaN" not in data and b"Infinity" not in data
    assert all(_same(float(a), b) for a, b in zip(row, back, strict=True))


def test_the_schema_is_valid_and_every_message_conforms_to_it():
    schema = m.row_json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    row = [0.0] * len(COLUMNS)
    row[COLUMNS.index("fault")] = 7
    row[COLUMNS.index("health")] = 0b101
    row[COLUMNS.index("current_a")] = math.nan
    row[COLUMNS.index("power_w")] = -math.inf
    msg = json.loads(m.encode(m.row_message(row)))
    jsonschema.validate(msg, schema)
    assert msg["fault_name"] == FAULT_NAMES[7]
    assert msg["unhealthy"] == ["deflection", "base_acc"]
    assert "current_a" not in msg and "power_w" not in msg and msg["infinite"] == ["-power_w"]


def test_the_schema_keeps_to_what_foxgloves_json_schema_reader_takes():
    """One string ``type`` per field (Foxglove rejects type lists and "null"), or ``oneOf`` of
    numbered constants with titles (shown by name), objects with ``properties``."""
    schema = m.row_json_schema()
    assert schema["type"] == "object"
    for name, prop in schema["properties"].items():
        if "oneOf" in prop:
            assert all(isinstance(a["const"], int) and a["title"] for a in prop["oneOf"]), name
        else:
            assert prop["type"] in ("number", "integer", "string", "array"), name
            if prop["type"] == "array":
                assert prop["items"]["type"] == "string", name


@pytest.mark.parametrize(
    ("edit", "what"),
    [
        (lambda d: d.pop("t_s"), "no 't_s'"),
        (lambda d: d.pop("fault"), "no 'fault'"),
        (lambda d: d.update(h_m="1.0"), "h_m: not a number"),
        (lambda d: d.update(h_m=True), "h_m: not a number"),
        (lambda d: d.update(infinite=["h_m"]), "infinite: not '+column'"),
        (lambda d: d.update(infinite=["+h_m"]), "h_m is not null"),
        (lambda d: d.update(infinite="+h_m"), "infinite: not a list"),
    ],
)
def test_a_message_that_is_not_a_row_is_refused_by_name(edit, what):
    msg = m.row_message([1.0] * len(COLUMNS))
    edit(msg)
    with pytest.raises(ValueError, match=re.escape(what)):
        m.row_values(msg)


def test_a_column_left_out_is_nan():
    msg = m.row_message([1.0] * len(COLUMNS))
    del msg["h_m"]
    assert math.isnan(m.row_values(msg)[COLUMNS.index("h_m")])


def test_a_row_without_a_finite_time_is_refused():
    with pytest.raises(ValueError, match="t_s is not finite"):
        m.row_message([math.nan] + [0.0] * (len(COLUMNS) - 1))


def test_unknown_codes_get_a_name_not_an_error():
    assert m.fault_name(200) == "code_200"
    assert m.branch_name(99) == "code_99"
    assert m.fault_name(0) == "none"
